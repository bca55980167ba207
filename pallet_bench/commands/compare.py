"""`pallet-bench compare`: several detectors on the very same frames, through the same
tracker configuration; a results JSON list and one report side by side.

Each detector is one independent job (pallet_bench.evaluation.runner.Job); `--jobs N`
runs them in N spawned processes, sequentially by default. Every job's frames_hash must
be equal (the same frames went into every detector), or the command fails. Timing stays
on one thread per job; running jobs in parallel on a busy machine makes them compete for
cores, so publish times from a sequential run.
"""
from __future__ import annotations

import sys

from ..errors import ConfigError, UserError
from .common import add_dataset
from .run import (Display, add_output_options, add_tracking_options, command_line, report_writer,
                  resolve_outputs, summary_table, tracker_overrides, write_outputs)


def add_parser(sub) -> None:
    p = sub.add_parser("compare", help="run several detectors on the same frames with the same tracker",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--detectors", metavar="A,B,C",
                   help="comma-separated detector names (default: all registered); NAME:KEY=VALUE[:KEY=VALUE] "
                        "runs a detector with those settings, e.g. frcnn,frcnn:config=paper (a value "
                        "cannot hold ':' or ','; use a TOML settings file through `run --config` for those)")
    add_dataset(p, required=False, default="sim:standard")
    add_tracking_options(p)
    add_output_options(p)
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="run N detectors in parallel processes (default 1)")
    p.set_defaults(func=main)


def detector_entry(entry: str) -> tuple[str, dict]:
    """`NAME` or `NAME:KEY=VALUE[:KEY=VALUE...]` -> (name, settings)."""
    name, *pairs = entry.split(":")
    settings = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--detectors entry '{entry}': expected NAME:KEY=VALUE[:KEY=VALUE], got '{pair}'")
        settings[key.strip()] = value.strip()
    return name.strip(), settings


def main(args) -> int:
    from ..evaluation.runner import Job, check_job, check_same_frames, registry_for, run_jobs, single_thread_env

    single_thread_env()
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: expected an integer >= 1")
    json_path, report_path = resolve_outputs(args)
    write_report = report_writer(report_path, explicit=bool(args.report))
    reg = registry_for(tuple(args.plugin))
    entries = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else reg.names()
    if not entries:
        raise ConfigError(f"--detectors '{args.detectors}': no detector name in it" if args.detectors
                          else "no detector is registered")
    if len(set(entries)) != len(entries):
        raise ConfigError(f"--detectors {args.detectors}: a detector is listed twice")
    command = command_line(args, ["detectors", "dataset", "seed", "track", "egomotion", "decision",
                                  "average-frames", "no-pallet", "json", "report", "jobs", "quiet"])
    jobs = [Job(detector=name, settings=settings, label=entry if settings else "", dataset=args.dataset,
                seed=args.seed, tracker=tracker_overrides(args), egomotion=args.egomotion or "auto",
                average_frames=args.average_frames, plugins=tuple(args.plugin), no_pallet=args.no_pallet,
                command=command)
            for entry in entries for name, settings in [detector_entry(entry)]]
    for job in jobs:   # every name and option checked before any work starts
        try:
            check_job(job, reg.get(job.detector))
        except ConfigError as exc:
            if not job.label:
                raise
            raise ConfigError(f"--detectors entry '{job.label}': {exc}") from None
    # Build every detector now, so a missing extra or missing weights shows before the
    # first long run; without --detectors, detectors that cannot be built are skipped.
    built = {}
    for job in list(jobs):
        try:
            built[job.name] = reg.get(job.detector).make(job.settings)
        except UserError as exc:
            if args.detectors:
                raise
            print(f"note: skipping {job.name}: {exc}", file=sys.stderr)
            jobs.remove(job)
    if not jobs:
        raise ConfigError("no registered detector can be built here")
    with Display(args.quiet) as display:
        results = run_jobs(jobs, workers=args.jobs, on_event=display, built=built if args.jobs <= 1 else None)
    check_same_frames(results)
    display.console.print(summary_table(results, display.console.width))
    print(f"{len(results)} detectors on the same {results[0]['frames']} frames (frames_hash {results[0]['frames_hash']})")
    write_outputs(results, results, json_path, write_report, report_path)
    return 0
