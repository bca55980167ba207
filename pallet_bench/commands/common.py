"""Options shared by several subcommands, and small helpers for writing output."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from ..errors import UserError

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


def check_writable(path: str | os.PathLike) -> Path:
    """Fail early, before a long run, when an output path cannot be written."""
    if str(path) == "-":   # not stdout: the tables and progress go there
        raise UserError("'-': output to stdout is not supported here; give a file name")
    path = Path(path)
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
    """Write JSON atomically (temporary file, then rename)."""
    path = check_writable(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    return path
