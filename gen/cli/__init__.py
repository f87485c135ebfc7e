"""The ``clutchgen`` command line: a thin facade over the pipeline stages and the checks.

The pipeline's subcommands are in :mod:`gen.cli.pipeline`, fmu and replay in
:mod:`gen.cli.interop`, the checks' (check, fuzz, prove, dist, bench, docs) in
:mod:`gen.cli.checks`; what they share in :mod:`gen.cli.common`. User errors
(bad vehicle file, failing grid point, unwritable output, missing tool) print
one line on stderr and exit with status 2; nothing is written. A check that ran
and failed exits with status 1; Ctrl-C with 130 (:mod:`gen.interrupt`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from gen.cli import checks, interop, pipeline
from gen.errors import SolveError, ToolError, UserError
from gen.interrupt import checkpoint, committed, install, interrupted

EXIT_USER_ERROR = 2
#: Exit status after Ctrl-C (128 + SIGINT), what a shell reports for a process the signal ended.
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="clutchgen",
        description="Generate the fixed-point C of an observer-based optimal dry-clutch "
        "standing-start controller from a vehicle file.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    pipeline.register(sub)
    interop.register(sub)
    checks.register(sub)
    return parser


def _version() -> str:
    from gen.output import clutchgen_version

    return clutchgen_version()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    install()  # first: Ctrl-C from here on is answered with exit 130, see gen.interrupt
    try:
        checkpoint("start")
        args = build_parser().parse_args(argv)
        status = int(args.func(args))
        if interrupted():  # a Ctrl-C that a library swallowed after the last checkpoint, or a late one
            raise KeyboardInterrupt
        return status
    except (UserError, SolveError) as exc:
        print(exc.line(), file=sys.stderr)
        return EXIT_USER_ERROR
    except ToolError as exc:  # ToolMissingError too: status 2
        print(exc.line(), file=sys.stderr)
        return exc.status
    except OSError as exc:
        # A failing write (full disk, file size limit, permissions): the output
        # was being built in a temporary place and the previous one is intact.
        where = exc.filename or "output"
        print(f"clutchgen: error: {where}: cannot write ({exc.strerror or exc}); nothing changed", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        if committed():
            print("clutchgen: interrupted after the outputs were complete and written", file=sys.stderr)
        else:
            print("clutchgen: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
