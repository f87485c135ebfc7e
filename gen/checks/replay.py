"""A harness trace re-run through the integer twin: C == twin call by call, from whatever state the fuzzer made.

The trace build of the harness (``-DCLUTCH_FUZZ_TRACE`` with ``replay_main.c``)
writes every call and its results; the state records list the members of
``clutch_ctrl_t`` in memory order (``CLUTCH_FIELDS_clutch_ctrl_t`` of the
harness header), read back with :func:`gen.twins.twin.unflatten`.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from gen.checks.ranges import ProbedTwin, RangeProbe
from gen.codegen import layout
from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import array_lengths, run
from gen.twins.friction_twin import Friction
from gen.twins.state import Cell, Ctrl, Delay, Observer, flatten, unflatten
from gen.twins.twin import Twin


@dataclass
class ReplayResult:
    """A trace replayed through the twin."""

    steps: int = 0
    block_calls: int = 0
    state_checks: int = 0
    inputs: int = 0
    mismatches: list[str] = field(default_factory=list)


_M64 = 2**64 - 1


def state_digest(s: Ctrl) -> int:
    """Twin of state_digest in fuzz_clutch.c: FNV-1a style over the state's members in memory order."""
    h = 14695981039346656037
    for v in flatten(s):
        h = ((h ^ (v & _M64)) * 1099511628211) & _M64
    return h


def replay_trace(lines: Iterator[str], tw: Twin, *, max_steps: int | None = None,
                 max_steps_per_input: int | None = None, max_mismatches: int = 20) -> ReplayResult:
    """Re-run a harness trace through the twin, comparing every result with the C's.

    max_steps bounds the controller steps replayed in all; max_steps_per_input
    replays only the beginning of each fuzz input (the rest of it is skipped).
    """
    res = ReplayResult()
    lengths = array_lengths(tw.spec)
    ins = [s["name"] for s in tw.spec["inputs"]]
    outs = [s["name"] for s in tw.spec["outputs"]]
    s: Ctrl | None = None
    in_input = 0
    skipping = False

    def bad(where: int, msg: str) -> None:
        if len(res.mismatches) < max_mismatches:
            res.mismatches.append(f"trace line {where}: {msg}")

    for where, line in enumerate(lines, 1):
        tag, _, rest = line.rstrip("\n").partition(" ")
        if skipping and tag != "N":
            continue
        if tag == "X":
            if max_steps is not None and res.steps >= max_steps:
                break
            if max_steps_per_input is not None and in_input >= max_steps_per_input:
                skipping = True
                continue
            in_input += 1
            a, _, b = rest.partition(" : ")
            b, _, digest = b.partition(" # ")
            x = dict(zip(ins, map(int, a.split()), strict=True))
            want = dict(zip(outs, map(int, b.split()), strict=True))
            if s is None:
                bad(where, "step before any state")
                continue
            got = tw.ctrl_step(s, x)
            res.steps += 1
            if got != want:
                bad(where, f"step {x}: C {want} != twin {got}")
            elif int(digest) != state_digest(s):
                bad(where, f"step {x}: the state after it differs between C and twin (twin {s})")
        elif tag == "P":
            res.state_checks += 1
            c = unflatten(Ctrl, list(map(int, rest.split())), lengths)
            if s != c:
                bad(where, f"state after an operation: C {c} != twin {s}")
                s = c
        elif tag == "S":
            s = unflatten(Ctrl, list(map(int, rest.split())), lengths)
        elif tag == "I":
            s = tw.ctrl_init()
        elif tag == "A":
            if s is not None:
                tw.ctrl_abort(s)
        elif tag == "N":
            res.inputs += 1
            s = None
            in_input = 0
            skipping = False
        elif tag.startswith("B"):
            res.block_calls += 1
            a, _, b = rest.partition(" : ")
            args, want_r = list(map(int, a.split())), list(map(int, b.split()))
            got_r = _block(tw, tag, args, lengths)
            if got_r != want_r:
                bad(where, f"{tag} {args}: C {want_r} != twin {got_r}")
        elif tag:
            bad(where, f"unknown trace record {tag!r}")
    return res


def _block(tw: Twin, tag: str, a: list[int], lengths: dict[str, int]) -> list[int]:
    if tag == "BF":
        fr = unflatten(Friction, a[4:], lengths)
        op, x, y, z = a[0], a[1], a[2], a[3]
        if op == 0:
            tw.fr.reset(fr, x)
        elif op == 1:
            tw.fr.propagate(fr, x, y)
        elif op == 2:
            tw.fr.sample(fr, x)
        elif op == 3:
            tw.fr.skip(fr)
        else:  # clutch_friction_propagate_sample: the two calls in one
            tw.fr.propagate(fr, x, y)
            tw.fr.sample(fr, z)
        return flatten(fr)
    if tag == "BC":
        return flatten(tw.interp_cell(a[0], a[1]))
    if tag == "BT":
        n = len(layout.CELL.fields)
        cell = unflatten(Cell, a[:n], {})
        return [tw.interp_y10(cell), *tw.interp_traj(cell, a[n])]
    if tag == "BO":
        o = Observer(a[0], a[1])
        tw.observer_step(o, a[2], a[3])
        return [o.omega_hat, o.gamma_c_hat]
    if tag == "BD":
        n = len(a) - 2
        d = Delay(a[1:1 + n], a[0])
        old = tw.delay_push(d, a[-1])
        return [old, d.head, *d.line]
    if tag == "BP":
        return [tw.predict(Observer(a[0], a[1]), a[2])]
    if tag == "BS":
        return [tw.stab(a[0], a[1])]
    raise ValueError(f"unknown block record {tag}")


def trace_corpus(exe: Path, paths: Sequence[Path], trace: Path) -> subprocess.CompletedProcess[str]:
    """Run the trace build over corpus files/folders, writing the trace file."""
    env = dict(os.environ, UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1", ASAN_OPTIONS="detect_leaks=1")
    return run([exe, "-t", trace, *paths], env=env)


def observe_ranges(spec: Spec, trace: Path, *, max_steps: int | None = None,
                   max_steps_per_input: int | None = None) -> tuple[ReplayResult, RangeProbe]:
    """Replay a trace through the probed twin: C == twin, and the observed range of every intermediate."""
    probe = RangeProbe.of(spec)
    tw = ProbedTwin(spec, probe)
    with tw.probing(), open(trace) as f:
        res = replay_trace(f, tw, max_steps=max_steps, max_steps_per_input=max_steps_per_input)
    return res, probe

