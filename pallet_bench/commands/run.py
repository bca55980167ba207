"""`pallet-bench run`: one detector on one dataset, through the shared tracker, to the
results JSON (docs/results.md), the HTML report and optionally the per-frame JSONL.

Defaults: no --dataset runs `sim:standard`; no --detector runs DEFAULT_DETECTOR; neither
--json nor --report writes reports/latest.json and reports/latest.html. --quiet silences
the progress bar and the per-track lines, not the choice of detector and ego-motion nor
the final table.
"""
from __future__ import annotations

import dataclasses
import shlex
import sys

from ..errors import ConfigError, UserError
from .common import DEFAULT_DATASET, add_dataset, add_detector_settings, check_distinct, check_writable, write_json

# The project's best detector on the default suite, by measurement: `pallet-bench compare
# --detectors lines,icp,frcnn --dataset sim:standard --egomotion odometry` (2026-12-14) gave
# AP 0.953 / 0.959 / 0.975, pallets confirmed 45 / 44 / 40 of 46 (none false), MOTA
# 0.900 / 0.828 / 0.775 and frame accuracy 95.0 / 93.9 / 94.2 % for lines / icp / frcnn:
# frcnn ranks faces best, lines tracks them best, at a sixth of frcnn's time. It needs no
# extra, so the default runs right after any install.
DEFAULT_DETECTOR = "lines"
DEFAULT_JSON = "reports/latest.json"
DEFAULT_REPORT = "reports/latest.html"


# -- options shared with `compare` ------------------------------------------------------

def add_tracking_options(p) -> None:
    p.add_argument("--track", action="append", default=[], metavar="KEY=VALUE",
                   help="a tracker setting (repeatable), e.g. --track window=8; see docs/tracking.md")
    p.add_argument("--egomotion", choices=["none", "kiss-icp", "odometry"], default=None,
                   help="ego-motion for tracking in a fixed frame (default: odometry when every "
                        "sequence has it, else none)")
    p.add_argument("--decision", choices=["paper", "sprt"], default=None,
                   help="the tracker's confirmation rule (default paper)")
    p.add_argument("--average-frames", type=int, default=1, metavar="K",
                   help="average every K scans into one before detection (the paper: 4); default 1")
    p.add_argument("--no-pallet", action="store_true",
                   help="the dataset is known to hold no pallet where its ground truth is unknown "
                        "(real negatives such as an office bag): every detection and confirmation is false")


def add_output_options(p) -> None:
    p.add_argument("--json", metavar="FILE", help="write the results JSON to FILE")
    p.add_argument("--report", metavar="FILE", help="write the HTML report to FILE")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no per-track lines")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="also load this importable plugin module (development, tests)")


def tracker_overrides(args) -> dict:
    out = {}
    for pair in args.track or []:
        if "=" not in pair:
            raise ConfigError(f"--track {pair}: expected key=value")
        k, v = pair.split("=", 1)
        out[k.strip()] = v.strip()
    if args.decision:
        out["decision"] = args.decision
    return out


def resolve_outputs(args) -> tuple[str | None, str | None]:
    """(json path, report path), checked writable before any work."""
    json_path, report_path = args.json, args.report
    if not json_path and not report_path:
        json_path, report_path = DEFAULT_JSON, DEFAULT_REPORT
    check_distinct({"--json": json_path, "--report": report_path, "--detections": getattr(args, "detections", None)},
                   args.dataset)
    for path, stream_ok in ((json_path, True), (report_path, False), (getattr(args, "detections", None), True)):
        if path:
            check_writable(path, stream_ok)
    return json_path, report_path


def report_writer(path: str | None, explicit: bool):
    """`write_report` when a report is wanted and the report module is there; a default
    report that cannot be written is skipped with a note, an asked-for one is an error."""
    if not path:
        return None
    try:
        from ..report import write_report
    except ImportError as exc:
        if explicit:
            raise UserError(f"--report {path}: the HTML report is not available in this build ({exc})") from None
        print(f"note: no HTML report (the report module is not available: {exc})", file=sys.stderr)
        return None
    return write_report


def command_line(args, names: list[str]) -> str:
    """The command line, rebuilt from the parsed options (the same in-process and out)."""
    parts = ["pallet-bench", args.command]
    dest = {"set": "settings"}
    for name in names:
        v = getattr(args, dest.get(name, name.replace("-", "_")), None)
        if v in (None, False, [], ""):
            continue
        flag = f"--{name}"
        if v is True:
            parts.append(flag)
        elif isinstance(v, list):
            for item in v:
                parts += [flag, str(item)]
        else:
            parts += [flag, str(v)]
    return shlex.join(parts)


# -- display -----------------------------------------------------------------------------

def fmt(v, nd=3, pct=False) -> str:
    if v is None:
        return "–"
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    return f"{100 * v:.1f}%" if pct else f"{v:.{nd}f}"


def summary_table(results: list[dict], width: int = 160):
    """The headline figures, one row per detector (fits 80 columns): AP, precision, recall,
    F1, frame accuracy, median position / yaw error, pallets confirmed (or confirmed
    tracks), false confirmations, MOTA, median ms per frame (detector + ego-motion +
    tracker). Narrower than 100 columns, the cells lose their padding."""
    from rich import box
    from rich.table import Table

    from ..evaluation.results import label

    t = Table(title="pallet-bench results", title_justify="left", box=box.SIMPLE_HEAD,
              padding=(0, 1) if width >= 100 else (0, 0), pad_edge=False)
    # "conf": pallets confirmed / pallets present where the truth has pallets (a second track
    # on a pallet, or one on a pallet's back face, is not one more), else confirmed tracks
    cols = ["detector", "AP", "P", "R", "F1", "acc", "pos m", "yaw °", "conf", "false", "MOTA", "ms"]
    for c in cols:
        t.add_column(c, justify="left" if c == "detector" else "right", no_wrap=True)
    for r in results:
        d, c, lo, tr, ti = (r.get(k) or {} for k in ("detection", "classification", "localisation", "tracking", "timing"))
        name = label(r) + (f" ({r['failures']} failed)" if r.get("failures") else "")
        t.add_row(name, fmt(d.get("ap")), fmt(d.get("precision")), fmt(d.get("recall")), fmt(d.get("f1")),
                  fmt(c.get("accuracy"), pct=True), fmt(lo.get("position_median_m")), fmt(lo.get("yaw_median_deg"), 1),
                  _confirmed(tr), fmt(tr.get("false_confirmations")), fmt(tr.get("mota")),
                  fmt(ti.get("total_ms_median"), 1))
    return t


def _confirmed(tracking: dict) -> str:
    """`confirmed_true/pallets` where the truth has pallets, else the confirmed tracks."""
    true, pallets = tracking.get("confirmed_true"), tracking.get("pallets")
    if isinstance(true, int) and isinstance(pallets, int) and pallets:
        return f"{true}/{pallets}"
    return fmt(tracking.get("confirmed_tracks"))


class Display:
    """Progress bars (one per detector, frames/s) and printed events; a no-op bar when
    quiet or not on a terminal, so the run loop never branches on it."""

    def __init__(self, quiet: bool = False):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
        from rich.text import Text

        class Rate(ProgressColumn):
            def render(self, task):
                speed = task.finished_speed or task.speed
                return Text("   – frames/s" if speed is None else f"{speed:6.0f} frames/s")

        self.console = Console()
        if not self.console.is_terminal:   # a pipe or file: room for the whole table
            self.console = Console(width=160)
        self.quiet = quiet
        self.progress = Progress(TextColumn("{task.description:<10}"), BarColumn(), MofNCompleteColumn(), Rate(),
                                 TimeRemainingColumn(), console=self.console,
                                 disable=quiet or not self.console.is_terminal, transient=False)
        self.tasks: dict[str, int] = {}
        self.egomotion_said = False

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def say(self, text: str) -> None:
        """A line unless --quiet (confirmed tracks)."""
        if not self.quiet:
            self.note(text)

    def note(self, text: str) -> None:
        """A line even with --quiet (which detector and ego-motion ran)."""
        self.progress.console.print(text, highlight=False, markup=False, soft_wrap=True)

    def __call__(self, kind: str, data: dict) -> None:
        name = data.get("detector", "?")
        if kind == "start":
            self.tasks[name] = self.progress.add_task(name, total=data["frames"])
            if not self.egomotion_said:
                self.note(f"egomotion: {data['egomotion']} ({data['egomotion_reason']})")
                self.egomotion_said = True
        elif kind == "advance" and name in self.tasks:
            self.progress.advance(self.tasks[name], data["n"])
        elif kind == "confirmed":
            yaw = "–" if data["yaw"] is None else f"{__import__('math').degrees(data['yaw']):.1f}°"
            self.say(f"[{name}] confirmed  {data['sequence']}  t={data['stamp']:.3f}s  id {data['id']}  "
                     f"x={data['x']:.2f} y={data['y']:.2f} yaw={yaw}")


# -- the command -------------------------------------------------------------------------

def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run one detector on a dataset through the tracker; results JSON + report",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--detector", metavar="NAME",
                   help=f"a registered detector (default {DEFAULT_DETECTOR})")
    add_dataset(p, required=False, default=DEFAULT_DATASET)
    add_detector_settings(p)
    add_tracking_options(p)
    add_output_options(p)
    p.add_argument("--detections", metavar="FILE.jsonl", help="write every frame's detections and tracks (JSONL)")
    p.set_defaults(func=main)


def write_outputs(results: list[dict], json_data, json_path, write_report, report_path) -> None:
    """Warn about detectors that raised, then write the results JSON and the report (run, compare)."""
    for r in results:
        if r["failures"]:
            ex = r["failure_examples"][0]
            print(f"warning: {r['detector']} raised on {r['failures']} frame(s), e.g. {ex['sequence']} {ex['error']}",
                  file=sys.stderr)
    if json_path:
        write_json(json_path, json_data)
        print(f"results: {json_path}")
    if write_report:
        write_report(results, report_path)
        print(f"report:  {report_path}")


def choose_detector(reg, name: str | None, settings: dict, say):
    """(name, spec, built detector): the asked one, or the default (and say which)."""
    if not name:
        name = DEFAULT_DETECTOR
        say(f"detector: {name} (the default)")
    spec = reg.get(name)
    return name, spec, spec.make(settings)


def main(args) -> int:
    from ..evaluation.runner import Job, check_options, registry_for, run_job, single_thread_env

    single_thread_env()   # before torch or BLAS-heavy plugins are imported (see runner)
    from ..detection import parse_settings

    json_path, report_path = resolve_outputs(args)
    write_report = report_writer(report_path, explicit=bool(args.report))
    settings = parse_settings(args.settings, args.config)
    job = Job(detector=args.detector or DEFAULT_DETECTOR, dataset=args.dataset, seed=args.seed,
              settings=settings, tracker=tracker_overrides(args), egomotion=args.egomotion or "auto",
              average_frames=args.average_frames, plugins=tuple(args.plugin), detections_path=args.detections,
              no_pallet=args.no_pallet,
              command=command_line(args, ["detector", "dataset", "seed", "set", "config", "track", "egomotion",
                                          "decision", "average-frames", "no-pallet", "json", "report",
                                          "detections", "quiet"]))
    check_options(job)
    reg = registry_for(job.plugins)
    with Display(args.quiet) as display:
        name, spec, detector = choose_detector(reg, args.detector, settings, display.note)
        job = dataclasses.replace(job, detector=name)
        try:
            result = run_job(job, spec=spec, detector=detector, on_event=display)
        except KeyboardInterrupt:   # the JSONL is line-buffered: its finished frames are kept
            if args.detections:
                print(f"detections of the finished frames: {args.detections}", file=sys.stderr)
            raise
    display.console.print(summary_table([result], display.console.width))
    write_outputs([result], result, json_path, write_report, report_path)
    if args.detections:
        print(f"detections: {args.detections}")
    return 0
