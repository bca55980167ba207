"""The `pallet-bench` command: a thin layer over the Python API.

Each subcommand is a module in `pallet_bench.commands` with ``add_parser(subparsers)``
and ``main(args) -> int``. This is the only place where errors become exit codes: a
`UserError` is one line on stderr and exit 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__
from .errors import UserError

COMMANDS = ["inspect", "simulate", "detectors", "run", "compare", "report", "train", "cv", "record", "live"]


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (and exit 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def one_line(exc: BaseException) -> str:
    """The message on one line: a third-party reason quoted in it may span several (a
    YAML parser's, for instance)."""
    return " ".join(part.strip() for part in str(exc).splitlines() if part.strip())


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pallet-bench", description=(
        "Detect, localise and track EUR pallets in 2D laser scans, and compare detectors "
        "on the same frames with the same tracker."))
    parser.add_argument("--version", action="version", version=f"pallet-bench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"pallet_bench.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pallet_bench.commands.{name}":
                continue  # that command is not part of this build
            raise
        module.add_parser(sub)
    return parser


class _Stdout:
    """`sys.stdout` that outlives its reader: when a write fails (`| head` closed the pipe,
    a full disk) the rest of the output goes to /dev/null and the command goes on, so the
    files it writes (results JSON, report, detections) are not lost with the terminal's
    copy. `failed` keeps the first error."""

    def __init__(self, stream):
        self._stream = stream
        self.failed: OSError | None = None

    def write(self, text):
        if self.failed is None:
            try:
                return self._stream.write(text)
            except OSError as exc:
                self._drop(exc)
        return len(text)

    def flush(self):
        if self.failed is None:
            try:
                self._stream.flush()
            except OSError as exc:
                self._drop(exc)

    def _drop(self, exc: OSError) -> None:
        self.failed = exc
        try:  # the interpreter's last flush at exit then writes to /dev/null, quietly
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError):
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _on_stdout(argv: list[str]) -> list[str]:
    """The options in `argv` whose value is stdout by name (`--json /dev/stdout`, also
    `--json=/dev/stdout`): their output went where the failed writes went."""
    from .evaluation.records import std_stream

    found = []
    for before, arg in zip([""] + argv, argv):
        option, eq, value = arg.partition("=")
        if eq and option.startswith("-") and std_stream(value) is sys.stdout:
            found.append(f"{option} {value}")
        elif before.startswith("-") and std_stream(arg) is sys.stdout:
            found.append(f"{before} {arg}")
    return found


def main(argv: list[str] | None = None) -> int:
    before = sys.stdout
    sys.stdout = _Stdout(before) if not isinstance(before, _Stdout) else before
    try:
        return _main(argv, sys.stdout)
    finally:
        sys.stdout = before


def _main(argv: list[str] | None, out: _Stdout) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        code = int(args.func(args) or 0)
        if out.failed is not None and not isinstance(out.failed, BrokenPipeError):
            lost = _on_stdout(sys.argv[1:] if argv is None else [str(a) for a in argv])
            what = (f"{', '.join(lost)} went there and is lost, the other files were written" if lost
                    else "the files it writes were written")
            print(f"pallet-bench {args.command}: error: cannot write to stdout ({one_line(out.failed)}); {what}",
                  file=sys.stderr)
            return 2
        return code
    except UserError as exc:
        print(f"pallet-bench {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"pallet-bench {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug of ours: one line, the traceback on request
        if os.environ.get("PALLET_BENCH_DEBUG"):
            raise
        print(f"pallet-bench {args.command}: internal error: {type(exc).__name__}: {one_line(exc)} "
              f"(set PALLET_BENCH_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
