"""The S3000 telegram codec: CRC, both size conventions, flags, framing, resync, fuzz."""
from __future__ import annotations

import binascii
import struct

import numpy as np
import pytest

from pallet_bench.sources.s3000.codec import (
    CRC_TABLE, FLAG_PROTECTIVE, FLAG_REFLECTOR, FLAG_WARNING, GEOMETRIES, MAX_CODE, StreamDecoder,
    crc16, crc16_table, decode_bytes, encode_telegram, encode_values)
from pallet_bench.sources.s3000.fuzz import mutated_stream


def values_for(n, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.integers(1, MAX_CODE, n).astype(np.uint16)
    v |= (rng.integers(0, 8, n).astype(np.uint16) << 13)
    return v


def test_crc_check_value_both_implementations():
    assert crc16(b"123456789") == 0x29B1
    assert crc16_table(b"123456789") == 0x29B1
    assert CRC_TABLE[1] == 0x1021 and CRC_TABLE[255] == 0x1EF0


def test_crc_table_agrees_on_high_bytes():
    # bytes >= 0x80 are where a signed-char table index goes wrong
    data = bytes(range(256)) * 3 + bytes(np.random.default_rng(1).integers(0, 256, 1000, np.uint8))
    assert crc16_table(data) == crc16(data) == binascii.crc_hqx(data, 0xFFFF)


@pytest.mark.parametrize("n", [761, 381, 541])
@pytest.mark.parametrize("protocol", ["1.02", "1.03"])
def test_round_trip(n, protocol):
    v = values_for(n, seed=n)
    data = encode_telegram(v, protocol=protocol, scan_number=123456, telegram_number=7)
    assert len(data) == 24 + 2 * n + 2
    size = struct.unpack(">H", data[6:8])[0]
    assert size == n + (11 if protocol == "1.02" else 6)
    (tel,), c = decode_bytes(data)
    assert c.telegrams == 1 and c.crc_errors == 0 and c.bytes_skipped == 0
    assert tel.protocol == protocol and tel.scan_number == 123456 and tel.telegram_number == 7
    np.testing.assert_array_equal(tel.values, v)
    scan = tel.to_scan(1.5)
    g = GEOMETRIES[n]
    assert scan.beams == n and scan.stamp == 1.5
    assert scan.angle_min == pytest.approx(np.radians(g.angle_min_deg))
    assert scan.angle_increment == pytest.approx(np.radians(g.increment_deg))
    assert np.degrees(scan.angle_max) == pytest.approx(-g.angle_min_deg)
    np.testing.assert_allclose(scan.ranges, (v & MAX_CODE) * 0.01, rtol=1e-6)
    np.testing.assert_array_equal(scan.flags, v >> 13)


def test_761_values_are_1548_bytes_in_both_conventions():
    v = values_for(761)
    assert len(encode_telegram(v, protocol="1.02")) == len(encode_telegram(v, protocol="1.03")) == 1548
    assert encode_telegram(v, protocol="1.02")[6:8] == struct.pack(">H", 772)
    assert encode_telegram(v, protocol="1.03")[6:8] == struct.pack(">H", 767)


def test_no_return_codes_and_flag_bits():
    v = np.array([0, MAX_CODE, 150, 150 | 1 << 13, 150 | 1 << 14, 150 | 1 << 15, MAX_CODE | 7 << 13]
                 + [100] * (381 - 7), np.uint16)
    (tel,), _ = decode_bytes(encode_telegram(v))
    s = tel.to_scan(0.0)
    assert np.isnan(s.ranges[[0, 1, 6]]).all()
    assert s.ranges[2:6] == pytest.approx([1.5] * 4)
    assert list(s.flags[:7]) == [0, 0, 0, FLAG_REFLECTOR, FLAG_PROTECTIVE, FLAG_WARNING, 7]


def test_encode_values_maps_invalid_to_no_return():
    v = encode_values([np.nan, np.inf, -1.0, 0.0, 1.234, 100.0], [0, 1, 2, 4, 0, 0])
    assert list(v & MAX_CODE) == [MAX_CODE, MAX_CODE, MAX_CODE, MAX_CODE, 123, MAX_CODE]
    assert list(v >> 13) == [0, 1, 2, 4, 0, 0]


def test_crc_mismatch_counted_and_skipped():
    good = [encode_telegram(values_for(381, i), scan_number=i) for i in range(3)]
    bad = bytearray(good[1])
    bad[100] ^= 0x40
    tels, c = decode_bytes(good[0] + bytes(bad) + good[2])
    assert [t.scan_number for t in tels] == [0, 2]
    assert c.crc_errors >= 1 and c.bytes_skipped >= len(bad)


def test_resync_after_garbage():
    rng = np.random.default_rng(3)
    fake_header = b"\x00" * 6 + struct.pack(">H", 772) + b"\xff\x07" + bytes(30)   # looks like a start
    parts = [bytes(rng.integers(0, 256, 333, np.uint8)), encode_telegram(values_for(761, 1), scan_number=1),
             fake_header, encode_telegram(values_for(541, 2), scan_number=2, protocol="1.03"),
             bytes(rng.integers(0, 256, 50, np.uint8)), encode_telegram(values_for(381, 3), scan_number=3)]
    tels, c = decode_bytes(b"".join(parts))
    assert [t.scan_number for t in tels] == [1, 2, 3]
    assert [t.count for t in tels] == [761, 541, 381]
    assert c.bytes_skipped == 333 + len(fake_header) + 50


def test_truncated_telegram_at_stream_end():
    a, b = encode_telegram(values_for(761, 1), scan_number=1), encode_telegram(values_for(761, 2), scan_number=2)
    tels, c = decode_bytes(a + b[:900])
    assert [t.scan_number for t in tels] == [1]
    assert c.truncated == 1 and c.bytes_skipped == 900


def test_feeding_byte_by_byte_equals_feeding_at_once():
    data = b"".join(encode_telegram(values_for(381, i), scan_number=i, protocol=("1.02", "1.03")[i % 2])
                    for i in range(4))
    data = b"junk" + data[:1000] + b"\x00\x00\x00" + data[1000:]
    whole, _ = decode_bytes(data)
    d = StreamDecoder()
    pieces = [t for i in range(len(data)) for t in d.feed(data[i:i + 1])]
    d.finish()
    assert [t.scan_number for t in pieces] == [t.scan_number for t in whole]
    assert [t.start for t in pieces] == [t.start for t in whole]


def test_other_blocks_and_unknown_counts_are_counted_not_decoded():
    io = bytearray(encode_telegram(values_for(20)))
    io[20:22] = b"\xaa\xaa"
    io[-2:] = struct.pack("<H", crc16(bytes(io[4:-2])))
    odd = encode_telegram(values_for(100))          # 100 values: no known geometry
    tels, c = decode_bytes(bytes(io) + odd + encode_telegram(values_for(381), scan_number=9))
    assert [t.scan_number for t in tels] == [9]
    assert c.other_blocks == 1 and c.unsupported == 1 and c.crc_errors == 0


def test_lockout_status_is_kept():
    (tel,), _ = decode_bytes(encode_telegram(values_for(381), status=0x0100))
    assert tel.status == 0x0100


def test_mutation_fuzz_recovers_every_intact_telegram():
    """3000 seeded mutated streams: no crash, every untouched telegram decoded, in order,
    nothing decoded that was not sent."""
    rng = np.random.default_rng(2024)
    intact_total = 0
    for _ in range(3000):
        data, sent = mutated_stream(rng, telegrams=int(rng.integers(1, 6)))
        tels, c = decode_bytes(data)
        got = [(t.scan_number, t.values.tobytes()) for t in tels]
        intact = [(k, v.tobytes()) for k, v, ok in sent if ok]
        all_sent = {(k, v.tobytes()) for k, v, _ in sent}
        assert set(intact) <= set(got)
        assert set(got) <= all_sent
        assert [k for k, _ in got] == sorted(k for k, _ in got)
        intact_total += len(intact)
    assert intact_total > 3000


def test_to_scan_equals_the_preprocessing_rule():
    from pallet_bench.scan import Scan

    v = values_for(761, 5)
    v[:5] = [0, MAX_CODE, 1, MAX_CODE - 1, 0 | 1 << 15]
    (tel,), _ = decode_bytes(encode_telegram(v))
    fast = tel.to_scan(2.0)
    ref = Scan.create(((v & MAX_CODE) * 0.01).astype(np.float32), fast.angle_min, fast.angle_increment, 2.0,
                      range_min=0.0, range_max=81.91, flags=v >> 13)
    np.testing.assert_array_equal(fast.ranges, ref.ranges)
    np.testing.assert_array_equal(fast.flags, ref.flags)
    assert fast.ranges.dtype == np.float32 and fast.flags.dtype == np.uint8


def test_a_damaged_capture_is_read_and_warned_about_once(tmp_path, caplog):
    """A capture with a corrupted and a cut-off telegram gives its good scans (the run goes
    on, exit 0) and one warning saying what was skipped; `inspect`'s counters say it too.
    (It used to say nothing during `run`.)"""
    import logging

    from pallet_bench.sources import open_dataset

    good = [encode_telegram(values_for(761, i), scan_number=i) for i in range(4)]
    bad = bytearray(good[1])
    bad[200] ^= 0x10
    cap = tmp_path / "damaged.bin"
    cap.write_bytes(good[0] + bytes(bad) + good[2] + good[3][:700])
    with caplog.at_level(logging.WARNING):
        scans = [f.scan for f in open_dataset(f"s3000:{cap}").frames()]
    assert len(scans) == 2
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "1 telegram(s) with a bad CRC and 1 cut off skipped" in warned[0], warned
    caplog.clear()
    clean = tmp_path / "clean.bin"
    clean.write_bytes(good[0] + good[2])
    with caplog.at_level(logging.WARNING):
        assert len(list(open_dataset(f"s3000:{clean}").frames())) == 2
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]
