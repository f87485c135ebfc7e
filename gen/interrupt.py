"""Ctrl-C at any moment: a SIGINT handler that remembers, and the checkpoints where a run honours it.

Why a plain ``except KeyboardInterrupt`` was not enough: Python's default handler raises
KeyboardInterrupt in whatever Python code runs next, and that code may be called from a native
library that drops the exception. Clarabel 0.11's ``DefaultSolver.update`` (which cvxpy calls at
every re-solve of a DPP problem) reads scipy's ``has_canonical_format`` property and discards the
error it gets, so a SIGINT handled there vanished and ``clutchgen firmware`` finished and exited 0
(measured: 4 of 80 signals sent at random moments of a solve were lost). The handler installed by
:func:`install` raises KeyboardInterrupt as before *and* sets a flag; every :func:`checkpoint`
raises again while the flag is set, so a swallowed interrupt stops the run at the next checkpoint
(one per grid point of the sweep, and one before anything is written).

:func:`committing` brackets the few renames that put outputs in place: SIGINT is blocked during
them, so outputs are either all the previous ones or all the new ones; a signal arriving after
that is reported, not acted on (the output is already complete).

For tests, two environment variables make the run observable:

* ``CLUTCHGEN_CHECKPOINTS=1``: every checkpoint prints ``clutchgen: checkpoint NAME`` on stderr;
* ``CLUTCHGEN_HOLD=NAME``: the run stops at the first checkpoint NAME after printing it and waits
  for a signal, so a test can deliver SIGINT exactly there.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

#: Environment variables read by :func:`checkpoint` (for tests).
ENV_CHECKPOINTS = "CLUTCHGEN_CHECKPOINTS"
ENV_HOLD = "CLUTCHGEN_HOLD"

#: Longest wait of a held checkpoint between two looks at the interrupt flag [s].
HOLD_POLL_S = 0.05
#: Checkpoint names, in the order a firmware run passes them.
POINTS: tuple[str, ...] = ("start", "vehicle", "compile", "solve", "render", "write")


class _State:
    installed = False
    interrupted = False  # a SIGINT arrived and has not been answered by the CLI
    committed = False  # the outputs are in place: a late SIGINT is only reported
    held = False  # the one hold of CLUTCHGEN_HOLD has happened


def _handler(signum: int, frame: FrameType | None) -> None:
    _State.interrupted = True
    if not _State.committed:
        raise KeyboardInterrupt


def install() -> None:
    """Install the remembering SIGINT handler (main thread only; call once per process)."""
    signal.signal(signal.SIGINT, _handler)
    _State.installed = True
    _State.interrupted = _State.committed = _State.held = False


def interrupted() -> bool:
    """Whether a SIGINT arrived since :func:`install`."""
    return _State.interrupted


def committed() -> bool:
    """Whether the outputs of this run have been put in place."""
    return _State.committed


def checkpoint(name: str) -> None:
    """A point where the run honours an interrupt that a library may have swallowed."""
    if os.environ.get(ENV_CHECKPOINTS) == "1" or os.environ.get(ENV_HOLD) == name:
        print(f"clutchgen: checkpoint {name}", file=sys.stderr, flush=True)
    if _State.interrupted and not _State.committed:
        raise KeyboardInterrupt
    if _State.installed and not _State.held and os.environ.get(ENV_HOLD) == name:
        _State.held = True
        # Not signal.pause(): a SIGINT landing between the test of the flag and the pause would be
        # lost (the run then waited for ever, seen once in 15 runs). A short sleep ends on the signal
        # (the handler raises out of it), and at the latest after its timeout the flag is seen.
        while not _State.interrupted:
            time.sleep(HOLD_POLL_S)


@contextmanager
def committing() -> Iterator[None]:
    """Block SIGINT while outputs are moved into place; afterwards the run counts as committed.

    Raises KeyboardInterrupt before the first rename when an interrupt is pending. If the body
    fails, the run is not committed and a SIGINT that arrived meanwhile is raised as usual.
    """
    checkpoint("write")
    blocked = _State.installed
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
        _State.committed = _State.installed
    finally:
        if blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
