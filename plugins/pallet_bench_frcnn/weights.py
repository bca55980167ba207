"""Weights files: a plain dict (metadata of plain types + two state_dicts, a third for
the optional fine stage) written with
`torch.save` and read with `torch.load(weights_only=True)`; the shipped ones are found
through importlib.resources, so a non-editable install finds them too."""
from __future__ import annotations

import hashlib
import json
import importlib.resources as resources
from pathlib import Path

from pallet_bench.errors import ConfigError

FORMAT = "pallet-bench-frcnn/1"


class WeightsError(ConfigError):
    """A weights file that is missing, unreadable or not ours."""


def shipped_path(config: str) -> Path:
    ref = resources.files("pallet_bench_frcnn") / "weights" / f"frcnn_{config}.pt"
    return Path(str(ref))


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def plain(meta: dict) -> dict:
    """Metadata as plain Python types only (what `weights_only=True` accepts): NumPy
    scalars become numbers, tuples lists."""
    return json.loads(json.dumps(meta, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def save(path, meta: dict, region_state: dict, classifier_state: dict, fine_state: dict | None = None) -> str:
    import torch

    meta = plain(meta)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    data = {"format": FORMAT, "meta": meta, "region": region_state, "classifier": classifier_state}
    if fine_state is not None:   # the optional fine stage (fine.py); files without it load as before
        data["fine"] = fine_state
    torch.save(data, tmp)
    tmp.replace(path)
    return sha256(path)


def load(path) -> dict:
    """The weights dict, or one WeightsError line naming the file."""
    import pickle
    import zipfile

    import torch

    path = Path(path)
    if path.is_dir():
        raise WeightsError(f"{path}: is a folder, expected a weights file")
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, RuntimeError, EOFError, ValueError, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if first.startswith("Weights only load failed"):   # torch's advice on weights_only does not apply
            first = "not a torch.save file of plain tensors"
        raise WeightsError(f"{path}: not a readable weights file ({first[:120]})") from None
    except Exception as exc:   # random bytes reach the unpickler's internals (IndexError, KeyError, ...)
        raise WeightsError(f"{path}: not a readable weights file ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise WeightsError(f"{path}: not a pallet-bench frcnn weights file (expected format {FORMAT})")
    for key in ("meta", "region", "classifier"):
        if not isinstance(data.get(key), dict):
            raise WeightsError(f"{path}: weights file lacks '{key}'")
    for key in ("region", "classifier"):   # NaN weights load fine and then never detect anything
        for name, t in data[key].items():
            if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
                raise WeightsError(f"{path}: tensor {key}.{name} has non-finite values (a diverged training?)")
    for key in ("region", "classifier", "fine"):
        flush_subnormals(data.get(key) or {})
    return data


def flush_subnormals(state: dict) -> None:
    """Set the subnormal values (below the dtype's smallest normal number) of a state dict's
    float tensors to 0, in place. A handful of them in a network makes the CPU take its slow
    path on every product with them: a region network trained on PDT and the simulated
    suites had 18 % of its weights subnormal and ran 4x slower (35 vs 8.7 ms a frame). Their
    value, < 1.2e-38, changes no output."""
    import torch

    with torch.no_grad():
        for t in state.values():
            if isinstance(t, torch.Tensor) and t.is_floating_point():
                t[t.abs() < torch.finfo(t.dtype).tiny] = 0.0
