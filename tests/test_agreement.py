"""The label/detector agreement analysis (pallet_bench.evaluation.agreement)."""
import json

import numpy as np
import pytest

from pallet_bench.evaluation import agreement as ag


def _noisy(truth, rng, pos_std, yaw_std, score=0.9):
    n = truth.shape[0]
    return np.column_stack([np.full(n, score), truth[:, 0] + rng.normal(0, pos_std, n),
                            truth[:, 1] + rng.normal(0, pos_std, n), truth[:, 2] + rng.normal(0, yaw_std, n)])


def test_three_cornered_hat_recovers_each_sources_error():
    rng = np.random.default_rng(3)
    n = 4000
    world = np.column_stack([rng.uniform(1, 3, n), rng.uniform(-1, 1, n), rng.uniform(2.5, 3.8, n)])
    label = _noisy(world, rng, 0.025, 0.03)[:, 1:]
    dets = {"a": [r[None] for r in _noisy(world, rng, 0.005, 0.005)],
            "b": [r[None] for r in _noisy(world, rng, 0.010, 0.010)]}
    res = ag.agreement(label, dets, radius=0.3)
    assert res["frames_all_matched"] == n
    rayleigh = np.sqrt(2 * np.log(2))   # median of |2D N(0, s^2 I)| / s
    half_normal = 0.6745                # median of |N(0, s^2)| / s
    for name, s_pos, s_yaw in (("label", 0.025, 0.03), ("b", 0.010, 0.010)):
        assert res["median_error_m"][name] == pytest.approx(s_pos * rayleigh, rel=0.15)
        assert res["median_error_deg"][name] == pytest.approx(np.degrees(s_yaw * half_normal), rel=0.15)
    pair = next(p for p in res["pairs"] if (p["a"], p["b"]) == ("a", "b"))
    assert pair["median_position_m"] == pytest.approx(np.hypot(0.005, 0.010) * rayleigh, rel=0.1)


def test_offset_in_the_label_face_frame_and_frames_not_matched_by_all():
    # label faces look along +x (yaw 0): a detector 2 cm further along the normal and
    # 1 cm to the left shows that offset; a frame one detector misses is left out
    label = np.array([[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [3.0, 0.0, 0.0]])
    shifted = [np.array([[0.9, x + 0.02, y + 0.01, 0.0]]) for x, y, _ in label]
    other = [np.array([[0.8, x, y, 0.0]]) for x, y, _ in label[:2]] + [np.zeros((0, 4))]
    res = ag.agreement(label, {"s": shifted, "o": other})
    assert res["frames_all_matched"] == 2
    p = next(p for p in res["pairs"] if (p["a"], p["b"]) == ("label", "s"))
    assert p["mean_offset_normal_m"] == pytest.approx(0.02)
    assert p["mean_offset_along_m"] == pytest.approx(0.01)
    assert p["median_position_m"] == pytest.approx(np.hypot(0.02, 0.01))
    far = [np.array([[0.9, x + 0.5, y, 0.0]]) for x, y, _ in label]  # beyond the radius
    assert ag.agreement(label, {"s": shifted, "far": far})["frames_all_matched"] == 0


def test_two_sources_cannot_be_split():
    label = np.array([[2.0, 0.0, 0.0]])
    res = ag.agreement(label, {"a": [np.array([[0.9, 2.01, 0.0, 0.0]])]})
    assert res["median_error_m"] == {"label": None, "a": None}


def test_cli_on_simulated_frames(tmp_path, capsys):
    from pallet_bench.evaluation.runner import frame_truth, load_sequences

    seqs, _ = load_sequences("sim:smoke")
    lines = []
    rng = np.random.default_rng(0)
    for seq in seqs:
        for i in range(len(seq.scans)):
            t, _, _ = frame_truth(seq, i)
            dets = [] if t is None else [{"score": 0.9, "x": float(g[0] + rng.normal(0, 0.01)),
                                         "y": float(g[1]), "yaw": float(g[2])} for g in t]
            lines.append(json.dumps({"sequence": seq.name, "frame": i, "detections": dets, "tracks": []}))
    f = tmp_path / "d.jsonl"
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "a.json"
    assert ag.main(["--dataset", "sim:smoke", "--detections", f"a={f}", "--detections", f"b={f}",
                    "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["frames_all_matched"] > 0
    pair = next(p for p in res["pairs"] if (p["a"], p["b"]) == ("a", "b"))
    assert pair["median_position_m"] == 0.0
    assert "three-cornered hat" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--detections", "nofile"], "expected NAME=FILE.jsonl"),
    (["--detections", "label=x.jsonl"], "expected NAME=FILE.jsonl"),
    (["--detections", "a=/nonexistent/x.jsonl"], "cannot read"),
])
def test_cli_bad_input_is_one_error(args, message, capsys):
    assert ag.main(["--dataset", "sim:smoke", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_cli_detections_of_another_dataset(tmp_path, capsys):
    f = tmp_path / "d.jsonl"
    f.write_text(json.dumps({"sequence": "nope", "frame": 0, "detections": [], "tracks": []}) + "\n")
    assert ag.main(["--dataset", "sim:smoke", "--detections", f"a={f}"]) == 2
    assert "no record of" in capsys.readouterr().err
