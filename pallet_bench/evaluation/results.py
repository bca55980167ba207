"""The results JSON: its schema name and the one reader that checks a file before anyone
trusts it (docs/results.md). `run` writes one results object, `compare` a list of them.

Two levels of checking, one implementation:
- strict (`load_results`, `validate`): every key the runner writes is there; for scripts
  that recompute figures and for the tests of the writer.
- lenient (`load_results(path, strict=False)`, what the report uses): the schema name, the
  identifying keys and the summary sections, so older or minimal files still render with
  their missing parts noted.
Either way a bad file ends in one `ResultsError` line naming the file, the item and the key."""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import ResultsError

SCHEMA = "pallet-bench/results/1"

# The keys docs/interfaces.md promises, and the ones this schema adds.
INTERFACE_KEYS = ("detector", "dataset", "sequences", "frames", "detection", "classification",
                  "localisation", "tracking", "timing", "per_sequence")
SCHEMA_KEYS = ("schema", "frames_hash", "config", "versions", "command", "weights", "failures",
               "failure_examples", "details")
SECTION_KEYS = {
    "detection": ("ap", "precision", "recall", "f1", "tp", "fp", "fn", "match_radius_m", "score_threshold"),
    "classification": ("accuracy", "frames_with_pallet", "frames_without"),
    "localisation": ("position_rmse_m", "position_median_m", "yaw_rmse_deg", "yaw_median_deg"),
    "timing": ("detector_ms_median", "tracker_ms_median", "total_ms_median", "hz"),
}
# The summary sections every results object has: each an object of figures (a figure may be null).
SECTIONS = ("detection", "classification", "localisation", "tracking", "timing")
# What the lenient check asks for.
LENIENT_KEYS = ("detector", "dataset", "frames") + SECTIONS


def label(result: dict) -> str:
    """A result's name in tables and reports: its `label` (a `compare --detectors` entry
    with settings), else the detector's name (results written before labels existed)."""
    return str(result.get("label") or result.get("detector") or "detector")


def _keys(keys) -> str:
    return ("key" if len(keys) == 1 else "keys") + " " + ", ".join(f'"{k}"' for k in keys)


def validate(result: dict, where: str = "results", strict: bool = True) -> dict:
    """Check one results object: the schema name, and every promised key (strict) or the
    identifying keys and summary sections (lenient). Returns it."""
    if not isinstance(result, dict):
        raise ResultsError(f"{where}: expected a results object, found {type(result).__name__}")
    schema = result.get("schema")
    if schema is None:
        raise ResultsError(f'{where}: no "schema" key; not a pallet-bench results file (expected "{SCHEMA}")')
    if schema != SCHEMA:
        raise ResultsError(f'{where}: schema "{schema}" is not supported (expected "{SCHEMA}")')
    missing = [k for k in (INTERFACE_KEYS + SCHEMA_KEYS if strict else LENIENT_KEYS) if k not in result]
    if missing:
        raise ResultsError(f"{where}: missing {_keys(missing)}")
    for k in SECTIONS:
        if result.get(k) is not None and not isinstance(result[k], dict):
            raise ResultsError(f'{where}: "{k}" must be an object, found {type(result[k]).__name__}')
    if not isinstance(result.get("details") or {}, dict):
        raise ResultsError(f'{where}: "details" must be an object')
    if strict:
        inner = [f"{section}.{k}" for section, keys in SECTION_KEYS.items()
                 if isinstance(result.get(section), dict) for k in keys if k not in result[section]]
        if inner:
            raise ResultsError(f"{where}: missing {_keys(inner)}")
    return result


def check_results(data, where: str = "results", strict: bool = True) -> list[dict]:
    """Parsed results JSON (one object or a list of them) as a non-empty list of checked objects."""
    items = data if isinstance(data, list) else [data]
    if not items:
        raise ResultsError(f"{where}: an empty list, expected at least one results object")
    return [validate(r, f"{where}[{i}]" if isinstance(data, list) else where, strict)
            for i, r in enumerate(items)]


def load_results(path: str | os.PathLike, strict: bool = True) -> list[dict]:
    """A results JSON file (one object or a list of them) as a list of checked objects.
    Raises `ResultsError` naming the file for a missing, unreadable, truncated or foreign file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ResultsError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ResultsError(f"{path}: is a folder, expected a results JSON") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if not text.strip():
        raise ResultsError(f"{path}: empty file, expected a results JSON")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        # a file cut off mid-write ends inside a value or a string
        hint = " (truncated?)" if exc.pos >= len(text.rstrip()) or exc.msg.startswith("Unterminated") else ""
        raise ResultsError(f"{path}: not valid JSON{hint} at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    return check_results(data, str(path), strict)
