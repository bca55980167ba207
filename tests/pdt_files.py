"""Tiny PDT folders in tmp_path for tests: symlinks to a few of the shared files (nothing
is copied into the repository)."""
from __future__ import annotations

import os
from pathlib import Path

ALLDATA = Path("Pallet_Detection") / "AllData"
LABEL_FILES = ("DataSet565.mat", "PalletImages/PalletWidth_Box250size.mat")   # what the labels need


def pdt_subset(tmp_path: Path, pdt_dir: Path, files) -> Path:
    """A PDT folder under tmp_path holding symlinks to exactly `files` (paths under AllData)."""
    root = tmp_path / "pdt"
    for f in files:
        dst = root / ALLDATA / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(pdt_dir / ALLDATA / f, dst)
    return root
