"""Options shared by several subcommands, and small helpers for writing output."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from ..errors import UserError
from ..evaluation.records import std_stream

DEFAULT_DATASET = "sim:standard"


def add_dataset(p, required: bool = True, default: str | None = None) -> None:
    p.add_argument("--dataset", required=required and default is None, default=default,
                   metavar="SPEC", help="sim:SUITE | pdt:DIR | npz:PATH | rosbag:PATH[#TOPIC] | s3000:DEVICE[@BAUD] | s3000:FILE.bin"
                   + (f" (default {default})" if default else ""))
    p.add_argument("--seed", type=int, default=0, help="seed of simulated suites (default 0)")


def add_detector_settings(p) -> None:
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="a detector setting (repeatable); see `pallet-bench detectors --json`")
    p.add_argument("--config", metavar="FILE.toml", help="detector settings from a TOML file")


def _stream(path: Path) -> bool:
    """A device or pipe, or /dev/stdout and the like even when redirected to a file: written
    in place, never replaced (that would swap the node, or the shell's file, for a new one)."""
    if str(path).startswith(("/dev/", "/proc/self/fd/")) and path.exists():
        return True
    return path.exists() and not path.is_file() and not path.is_dir()


def check_writable(path: str | os.PathLike, stream_ok: bool = False) -> Path:
    """Fail early, before a long run, when an output path cannot be written. `stream_ok`:
    the output is written in place, so a device or pipe will do."""
    if str(path) == "-":   # not stdout: the tables and progress go there
        raise UserError("'-': output to stdout is not supported here; give a file name")
    path = Path(path)
    if _stream(path):
        if stream_ok:
            return path
        # this output is written to a temporary name and renamed over the path: that would
        # replace the device node (as root, /dev/stdout itself)
        raise UserError(f"{path}: not a regular file (a device or pipe); give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot create folder {parent}: {exc.strerror}") from None
    if path.is_dir():
        raise UserError(f"{path}: is a folder, expected a file name")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UserError(f"{path}: not writable")
    try:   # os.access says yes to root on any folder (e.g. /proc); a real file says the truth
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        raise UserError(f"{path}: not writable: {exc.strerror}") from None
    return path


def write_json(path: str | os.PathLike, data) -> Path:
    """Write JSON atomically (temporary file, then rename), or in place to a device or
    pipe such as /dev/stdout; through a symlink, to the file it points at."""
    path = check_writable(path, stream_ok=True)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    if _stream(path):
        std = std_stream(path)
        try:
            if std is not None:   # through Python's own stream: in order with what it printed
                std.write(text)
                std.flush()
            else:
                with open(path, "w") as fh:
                    fh.write(text)
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None
        return path
    target = Path(os.path.realpath(path))
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    return path


def _input_files(dataset: str | None) -> list[Path]:
    """The files a file-based dataset spec reads (npz file or folder, bag, capture)."""
    kind, _, arg = (dataset or "").partition(":")
    path = Path(arg.partition("#")[0] if kind == "rosbag" else arg)
    if kind not in ("npz", "rosbag", "s3000") or not arg or not path.exists():
        return []
    if path.is_dir():
        return sorted(path.glob("*.npz")) if kind == "npz" else [path]
    return [path] + ([path.with_name(path.name + ".times")] if kind == "s3000" else [])


def check_distinct(outputs: dict[str, str | os.PathLike | None], dataset: str | None = None) -> None:
    """Two outputs on one path lose one of them silently; an output on an input file
    overwrites the data being read. Both are refused before any work."""
    def key(p):
        return os.path.realpath(os.path.expanduser(os.fspath(p)))

    seen: dict[str, str] = {}
    for flag, path in outputs.items():
        if not path or _stream(Path(path)):   # /dev/stdout twice is a choice, not a collision
            continue
        k = key(path)
        if k in seen:
            raise UserError(f"{flag} {path}: the same file as {seen[k]}; give each output its own name")
        seen[k] = f"{flag} {path}"
    inputs = {key(f): f for f in _input_files(dataset)}
    for k, what in seen.items():
        if k in inputs:
            raise UserError(f"{what}: is the input {inputs[k]}; it would overwrite the data being read")
        if any(k.startswith(i + os.sep) for i in inputs if os.path.isdir(i)):   # a ROS 2 bag folder
            raise UserError(f"{what}: is inside the input folder of {dataset}; it would change the data being read")
