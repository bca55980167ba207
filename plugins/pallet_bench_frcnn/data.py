"""Training frames from dataset specs: scan points, the visible faces in the sensor
frame, and the group (dataset + sequence) that folds and splits must keep together.

Several specs are joined with commas: ``pdt:../shared/datasets/pdt#train,sim:standard``.
A comma starts a new spec only where a known source kind and ':' follow, so a spec's own
commas (e.g. PDT selectors) stay inside it. Frames whose ground truth is unknown (the
PDT trajectories) are skipped: they can neither be positives nor negatives.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from pallet_bench.errors import DatasetError
from pallet_bench.sources import SOURCES, open_dataset


@dataclass
class Frame:
    points: np.ndarray      # (M, 2) float64, sensor frame
    faces: np.ndarray       # (K, 3) visible faces [x, y, yaw], sensor frame; (0, 3) = no pallet
    group: str              # "spec|sequence": frames of one group never straddle folds


def split_specs(text: str) -> list[str]:
    kinds = "|".join(map(re.escape, SOURCES))
    parts = re.split(rf",(?=(?:{kinds}):)", text.strip())
    specs = [p.strip() for p in parts if p.strip()]
    if not specs:
        raise DatasetError("--dataset: no dataset spec given")
    return specs


def load_frames(text: str, seed: int = 0) -> tuple[list[Frame], dict]:
    """Labelled frames of every spec, and what the sensor looked like (for the model card)."""
    frames: list[Frame] = []
    incs, fovs, rmax = [], [], []
    for spec in split_specs(text):
        for seq in open_dataset(spec, seed=seed).sequences():
            if seq.truth.pallets is None:
                continue
            for t, scan in enumerate(seq.scans):
                faces = seq.truth.in_sensor_frame(t, partly=True)   # a partly seen face is a pallet too
                frames.append(Frame(scan.points(), np.asarray(faces, float).reshape(-1, 3), f"{spec}|{seq.name}"))
                incs.append(scan.angle_increment)
                fovs.append(scan.fov)
                if np.isfinite(scan.range_max):
                    rmax.append(scan.range_max)
    if not frames:
        raise DatasetError(f"--dataset {text}: no frame with known ground truth (pallet poses or 'no pallet')")
    face_r = [float(np.hypot(f[0], f[1])) for fr in frames for f in fr.faces]
    sensor = {
        "angle_increment": float(np.median(incs)), "fov": float(np.max(fovs)),
        "range_max_m": float(np.max(rmax)) if rmax else None,
        "face_range_m": [round(min(face_r), 3), round(max(face_r), 3)] if face_r else None,
        "frames": len(frames), "frames_with_pallet": sum(len(f.faces) > 0 for f in frames),
        "groups": len({f.group for f in frames}),
    }
    return frames, sensor


def fold_of_groups(groups: list[str], folds: int, seed: int) -> dict[str, int]:
    """Each distinct group -> a fold in [0, folds), balanced, shuffled by `seed`."""
    uniq = sorted(set(groups))
    if len(uniq) < 2:   # folds split by sequence: one sequence cannot be held out from itself
        raise DatasetError(f"cross-validation needs at least 2 sequences (folds split by sequence); "
                           f"the dataset has {len(uniq)}")
    if folds < 2 or folds > len(uniq):
        raise DatasetError(f"--folds {folds}: need 2..{len(uniq)} (there are {len(uniq)} sequences)")
    order = np.random.default_rng(seed).permutation(len(uniq))
    return {uniq[k]: i % folds for i, k in enumerate(order)}
