"""`pallet-bench report RESULTS.json [--out REPORT.html]`: the HTML report from a results
JSON alone (one `run --json` dict or a `compare --json` list)."""
from __future__ import annotations

from pathlib import Path

from .common import check_distinct, check_writable


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="build the HTML report from a results JSON (run --json / compare --json)")
    p.add_argument("results", metavar="RESULTS.json", help="a results file written by `run --json` or `compare --json`")
    p.add_argument("--out", metavar="REPORT.html",
                   help="where to write the report (default: RESULTS with the suffix .html)")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..report import load_results, write_report

    results = load_results(args.results)
    out = args.out or Path(args.results).with_suffix(".html")
    check_distinct({"RESULTS.json": args.results, "--out": out})
    out = check_writable(out)
    path = write_report(results, out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {len(results)} detector{'s' if len(results) > 1 else ''})")
    return 0
