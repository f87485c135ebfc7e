"""The ``clutchgen`` command line: a thin facade over the pipeline stages and the checks.

The pipeline's subcommands are in :mod:`gen.cli.pipeline`, fmu and replay in
:mod:`gen.cli.interop`, the checks' (check,
fuzz, prove, dist, bench, docs) in :mod:`gen.cli.checks`. User errors (bad
vehicle file, failing grid point, unwritable output, missing tool) print one
line on stderr and exit with status 2; nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from gen.cli import checks, interop, pipeline
from gen.errors import SolveError, ToolError, ToolMissingError, UserError

EXIT_USER_ERROR = 2
#: Exit status of a check that ran and failed (a finding, an alarm, a tool's error).
EXIT_CHECK_FAILED = 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="clutchgen",
        description="Generate the fixed-point C of an observer-based optimal dry-clutch "
        "standing-start controller from a vehicle file.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    pipeline.register(sub)
    interop.register(sub)
    checks.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except (UserError, SolveError) as exc:
        print(exc.line(), file=sys.stderr)
        return EXIT_USER_ERROR
    except ToolMissingError as exc:
        print(f"clutchgen: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except ToolError as exc:
        print(f"clutchgen: error: {exc}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except OSError as exc:
        # A failing write (full disk, file size limit, permissions): the output
        # was being built in a temporary place and the previous one is intact.
        where = exc.filename or "output"
        print(f"clutchgen: error: {where}: cannot write ({exc.strerror or exc}); nothing changed", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("clutchgen: interrupted; nothing written", file=sys.stderr)
        return 130
