"""Detections and the detector protocol every plugin implements.

A detector turns one `Scan` into a list of `Detection`s and keeps no state across
frames (memory is the tracker's job). Poses are in the sensor frame of that scan: x, y
of the pallet's front-face centre in metres, yaw of the face normal (pointing out of
the face, towards the sensor side) in radians, or None where the detector cannot tell.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from .errors import ConfigError
from .scan import Scan


@dataclass(frozen=True)
class Detection:
    score: float                    # [0, 1]
    x: float                        # metres, sensor frame
    y: float
    yaw: float | None = None        # radians, face normal; None = not estimated
    box: tuple[float, float, float, float] | None = None  # bitmap pixels [x0, y0, x1, y1]

    def to_json(self) -> dict:
        d = {"score": round(float(self.score), 6), "x": round(float(self.x), 5),
             "y": round(float(self.y), 5), "yaw": None if self.yaw is None else round(float(self.yaw), 5)}
        if self.box is not None:
            d["box"] = [round(float(v), 2) for v in self.box]
        return d


def checked_detections(detections) -> list[Detection]:
    """What a detector returned, as a list, or a TypeError/ValueError saying what breaks
    the contract: an item that is not a `Detection`, a non-finite score or position, a
    yaw that is neither None nor finite (NaN is not "no yaw": it poisons the tracker's
    filter and cannot be written as JSON), or a score outside [0, 1] (the tracker's
    decision rules read it as a probability). `run` and `live` both call it, so a plugin's
    bad frame counts as a failed frame in each rather than ending the command."""
    out = list(detections)
    for d in out:
        if not isinstance(d, Detection):
            raise TypeError(f"detect() returned {type(d).__name__}, not Detection")
        if not (math.isfinite(d.score) and math.isfinite(d.x) and math.isfinite(d.y)
                and (d.yaw is None or math.isfinite(d.yaw))):
            raise ValueError(f"detect() returned a non-finite detection {d}")
        if not 0.0 <= d.score <= 1.0:
            raise ValueError(f"detect() returned a score outside [0, 1]: {d}")
    return out


@runtime_checkable
class Detector(Protocol):
    """What `run`, `compare` and `live` call. `config` is the detector's dataclass."""

    config: Any

    def detect(self, scan: Scan) -> list[Detection]:
        """Detections in one scan, in the scan's sensor frame; no state across calls."""
        ...


@dataclass(frozen=True)
class DetectorSpec:
    """How a plugin declares a detector (returned by the `register_detectors` hook).

    `build(config)` makes a ready detector from an instance of `config_class`;
    `default_threshold` is the score at and above which a detection counts as a
    pallet for precision/recall/F1 and the frame-level accuracy."""

    name: str
    kind: str                        # "learned" | "classical"
    config_class: type
    build: Callable[[Any], Detector]
    default_threshold: float = 0.5
    description: str = ""
    # Optional: `trainer(args) -> int` and `cross_validator(args) -> int` serve
    # `pallet-bench train` / `cv` for learned detectors (args: the parsed CLI namespace).
    trainer: Callable[[Any], int] | None = None
    cross_validator: Callable[[Any], int] | None = None
    distribution: str = ""           # filled in by the plugin manager
    version: str = ""

    def make(self, overrides: dict[str, Any] | None = None) -> Detector:
        return self.build(make_config(self.config_class, overrides or {}))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Turn a CLI string (or TOML value) into the type of a config field."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if isinstance(value, str) and value.lower() in ("none", "null"):
            return None
        tp = args[0] if args else str
        origin = typing.get_origin(tp)
    if origin in (tuple, list):
        inner = (typing.get_args(tp) or (float,))[0]
        if not isinstance(value, (str, list, tuple)):
            raise ConfigError(f"setting {key} = {value!r}: expected a list")
        items = value.split(",") if isinstance(value, str) else list(value)
        return (tuple if origin is tuple else list)(_coerce(v, inner, key) for v in items)
    if not isinstance(value, str):
        return _check_typed(value, tp, key)
    try:
        if tp is bool:
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if tp in (int, float):
            out = tp(value)
            if out != out:   # NaN passes every bound a config checks; no setting means it
                raise ConfigError(f"--set {key}={value}: expected a number, not NaN")
            return out
    except ValueError:
        raise ConfigError(f"--set {key}={value}: expected {getattr(tp, '__name__', tp)}") from None
    return value


def _check_typed(value: Any, tp: Any, key: str) -> Any:
    """A typed value (TOML, Python) for a bool/int/float/str field: converted when lossless,
    else a ConfigError, so a wrong type never reaches a detector's frame loop."""
    if tp not in (bool, int, float, str):
        return value
    flag = isinstance(value, (bool, np.bool_))
    number = isinstance(value, numbers.Real) and not flag
    ok = {bool: flag, str: isinstance(value, str), float: number,
          int: number and (isinstance(value, numbers.Integral) or float(value).is_integer())}[tp]
    if not ok:
        raise ConfigError(f"setting {key} = {value!r}: expected {tp.__name__}")
    if tp is float and value != value:
        raise ConfigError(f"setting {key} = nan: expected a number, not NaN")
    return tp(value)


def make_config(config_class: type, overrides: dict[str, Any]) -> Any:
    """An instance of a detector's config dataclass with `overrides` applied (strings from
    `--set key=value` are converted to the field's type). Unknown keys are an error."""
    if not dataclasses.is_dataclass(config_class):
        raise ConfigError(f"{config_class!r} is not a dataclass")
    hints = typing.get_type_hints(config_class)
    names = {f.name for f in dataclasses.fields(config_class)}
    values = {}
    for key, value in overrides.items():
        if key not in names:
            raise ConfigError(f"unknown setting '{key}' for {config_class.__name__}; "
                              f"known: {', '.join(sorted(names))}")
        values[key] = _coerce(value, hints[key], key)
    try:
        return config_class(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{config_class.__name__}: {exc}") from None


def parse_settings(pairs: list[str] | None, toml_file: str | None = None) -> dict[str, Any]:
    """Settings from a TOML file (flat table, or a `[detector]` table) and then
    `--set key=value` pairs, the latter winning."""
    out: dict[str, Any] = {}
    if toml_file:
        try:
            data = tomllib.loads(Path(toml_file).read_text())
        except FileNotFoundError:
            raise ConfigError(f"{toml_file}: no such configuration file") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{toml_file}: not valid TOML: {exc}") from None
        except OSError as exc:   # a folder, no permission
            raise ConfigError(f"{toml_file}: cannot read the configuration file: {exc.strerror}") from None
        table = data.get("detector", data)
        if not isinstance(table, dict):
            raise ConfigError(f"{toml_file}: 'detector' must be a table of settings, got {table!r}")
        others = sorted(set(data) - {"detector"}) if "detector" in data else []
        if others:   # silently ignored before, e.g. a [tracker] table
            raise ConfigError(f"{toml_file}: only the [detector] table is read, not {', '.join(others)} "
                              f"(tracker settings: --track key=value)")
        out.update(table)
    for pair in pairs or []:
        if "=" not in pair:
            raise ConfigError(f"--set {pair}: expected key=value")
        k, v = pair.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def config_to_dict(config: Any) -> dict:
    return dataclasses.asdict(config) if dataclasses.is_dataclass(config) else {}
