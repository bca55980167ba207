"""The HTML report, built from results JSON alone (what `run --json` / `compare --json` write).

One self-contained file that opens offline: inline CSS, figures inline (SVG for line
plots, palette PNG for scans), no scripts or fonts fetched from anywhere::

    from pallet_bench.report import load_results, write_report
    write_report(load_results("results.json"), "report.html")

A figure the results cannot support is shown as "n/a"; a missing `details` part skips its
figure with a short note.
"""
from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

from ..errors import UserError
from ..evaluation.results import label
from . import figures as fg
from .results import SCHEMA, check_results, get, load_results
from .summary import COUNTS, config_table, failure_examples, fmt_plain, frame_checks, per_sequence_table, summary_table

__all__ = ["render_report", "write_report", "load_results", "check_results", "SCHEMA"]

FRAME_ORDER = ("worst", "missed", "false_confirmation", "best")


def _names(runs: list[dict]) -> list[str]:
    """Detector names, made unique when the same detector ran twice (e.g. two settings)."""
    out: list[str] = []
    for run in runs:
        base = label(run)
        name, k = base, 2
        while name in out:
            name, k = f"{base} ({k})", k + 1
        out.append(name)
    return out


def _missing_note(runs: list[fg.Run], have: list[fg.Run], what: str, key: str) -> str | None:
    lacking = [r.name for r in runs if r not in have]
    if not lacking:
        return None
    return f"No {what} for {', '.join(lacking)}: the results have no details.{key}."


def _has(run: fg.Run, key: str, inner: str | None = None) -> bool:
    value = run.details(key)
    if inner is not None:
        value = value.get(inner) if isinstance(value, dict) else None
    if isinstance(value, dict):
        return any(bool(v) for v in value.values())
    return bool(value)


def _section(runs, key, what, markup, inner=None) -> dict:
    have = [r for r in runs if _has(r, key, inner)]
    note = _missing_note(runs, have, what, key)
    if markup is None and not note:
        note = f"No {what}: the results hold no usable data for it."
    return {"figure": markup, "note": note}


def _frames(runs: list[fg.Run]) -> list[dict]:
    galleries = []
    for k, run in enumerate(runs):
        truth_of_track = {}
        for t in run.details("confirmed_tracks") or []:
            if isinstance(t, dict):
                truth_of_track[(str(t.get("sequence")), t.get("id"))] = t.get("true")
        frames = [f for f in run.details("frames") or [] if isinstance(f, dict)]
        threshold = (run.results.get("detection") or {}).get("score_threshold")
        frames.sort(key=lambda f: FRAME_ORDER.index(f.get("why")) if f.get("why") in FRAME_ORDER else len(FRAME_ORDER))
        items = []
        for i, frame in enumerate(frames):
            markup = fg.topdown(frame, run, truth_of_track, f"f{k}-{i}")
            why = str(frame.get("why"))
            dets = [d for d in frame.get("detections") or [] if isinstance(d, dict)]
            above = (None if not isinstance(threshold, (int, float)) else
                     sum(isinstance(d.get("score"), (int, float)) and d["score"] >= threshold for d in dets))
            items.append({"figure": markup, "why": why, "why_text": fg.WHY.get(why, why),
                          "sequence": frame.get("sequence"), "frame": frame.get("frame"),
                          "detections": len(dets), "above": above,
                          "truth": None if frame.get("truth") is None else len(frame.get("truth") or [])})
        galleries.append({"name": run.name, "colour": run.colour, "frames": items,
                          "note": None if items else f"No selected frames for {run.name}: the results have no details.frames."})
    return galleries


def _timeline_counts(runs: list[fg.Run]) -> str | None:
    """"Showing n of m tracks" where the runner listed only some (it keeps every confirmed
    track and the longest-lived candidates)."""
    parts = []
    for run in runs:
        shown = total = 0
        for tl in run.details("timelines") or []:
            if isinstance(tl, dict):
                n = len(tl.get("tracks") or [])
                shown += n
                total += tl["tracks_total"] if isinstance(tl.get("tracks_total"), int) else n
        if total > shown:
            parts.append(f"{run.name}: {shown:,} of {total:,} tracks")
    if not parts:
        return None
    return ("Shown: every confirmed track and the longest-lived candidates (" + "; ".join(parts) + ").")


def _header(runs: list[dict], names: list[str]) -> dict:
    def one(key):
        values = []
        for r in runs:
            if r.get(key) not in values:
                values.append(r.get(key))
        return values

    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return {"datasets": [str(v) for v in one("dataset")], "frames": one("frames"), "sequences": one("sequences"),
            "hashes": [v for v in one("frames_hash") if v], "detectors": names, "generated": now,
            "created": [str(v) for v in one("created") if v]}


def render_report(results) -> str:
    """The report as one HTML string, from one results dict or a list of them."""
    import jinja2
    from markupsafe import Markup

    runs_data = check_results(results)
    names = _names(runs_data)
    colours = [fg.PALETTE[i % len(fg.PALETTE)] for i in range(len(runs_data))]
    runs = [fg.Run(n, c, r) for n, c, r in zip(names, colours, runs_data)]
    m = lambda s: None if s is None else Markup(s)  # noqa: E731  our own markup, alt texts escaped in figures
    sections = {
        "pr": _section(runs, "pr_curve", "precision-recall curve", m(fg.pr_curves(runs)), "precision"),
        "hist": _section(runs, "matches", "localisation errors", m(fg.error_histograms(runs))),
        "range": _section(runs, "matches", "errors against range",
                          m(fg.error_against(runs, "range_m", "range (m)", 1.0, "range"))),
        "faceyaw": _section(runs, "matches", "errors against face yaw",
                            m(fg.error_against(runs, "face_yaw_deg", "face yaw (°)", 10.0, "faceyaw"))),
        "timing": _section(runs, "timing_ms", "per-frame timings", m(fg.timing_boxes(runs))),
    }
    tl = [Markup(s) for s in fg.timelines(runs)]
    sections["timelines"] = _section(runs, "timelines", "tracking timelines", tl or None)
    sections["timelines"]["shown"] = _timeline_counts(runs)
    galleries = _frames(runs)
    for g in galleries:
        for item in g["frames"]:
            item["figure"] = m(item["figure"])
    env = jinja2.Environment(loader=jinja2.PackageLoader("pallet_bench.report", "templates"),
                             autoescape=True, trim_blocks=True, lstrip_blocks=True)
    env.filters["fmt_key"] = lambda run, key: fmt_plain(get(run, key))
    return env.get_template("report.html.j2").render(
        header=_header(runs_data, names), runs=runs, warnings=frame_checks(runs_data, names),
        summary=summary_table(runs_data, names, colours), sections=sections, galleries=galleries,
        per_sequence=per_sequence_table(runs_data, names), config=config_table(runs_data),
        failures=failure_examples(runs_data, names), schema=SCHEMA, counts=COUNTS, frame_colours={
            "scan": "#64748B", "truth": "#111827", "false": fg.FALSE, "candidate": fg.GREY})


def write_report(results, path) -> Path:
    """Render and write the report atomically (a temporary file, then rename); returns the path."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: is a folder, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    text = render_report(results)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot create folder {parent}: {exc.strerror}") from None
    tmp = parent / f".{path.name}.{os.getpid()}.tmp"
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return path
