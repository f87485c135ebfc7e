"""Ctrl-C at any moment: exit 130, "interrupted; nothing written", the previous output intact.

The signal is delivered where the test sees the run, never after a sleep: with
CLUTCHGEN_CHECKPOINTS=1 the CLI prints ``clutchgen: checkpoint NAME`` on stderr at start-up,
after reading the vehicle, before the DPP compilation (the first solve), before every other
solve, before rendering and before the outputs are moved into place; with CLUTCHGEN_HOLD=NAME
it waits at that checkpoint for the signal. Every run here competes with busy processes, one per
core, started by the test (the original failure was seen on a busy 2-core machine).

Why SIGINT once returned 0: Clarabel's ``DefaultSolver.update`` (cvxpy calls it at every
re-solve) runs scipy's ``has_canonical_format`` property from native code and drops the
exception raised there, so the KeyboardInterrupt raised by Python's handler vanished (measured
before the fix: 4 of 80 signals at random moments of a solve). The handler of gen.interrupt also
sets a flag that the next checkpoint honours; ``test_swallowed_interrupt_stops_at_the_next_checkpoint``
checks that mechanism with a swallowing ``except``, ``test_sigint_inside_running_solves`` the real
solver.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gen.interrupt import ENV_CHECKPOINTS, ENV_HOLD, POINTS
from gen.output import write_tree_atomic

pytestmark = pytest.mark.cost(80)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]
INTERRUPTED = "clutchgen: interrupted; nothing written"


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def load() -> Iterator[None]:
    """One CPU-bound process per core for the whole module, ended by their ids afterwards."""
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        yield
    finally:
        for p in burners:
            p.kill()
            p.wait()


def start(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([*CLUTCHGEN, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, **env})


def wait_for(proc: subprocess.Popen[str], marker: str, count: int = 1) -> list[str]:
    """Read stderr until ``marker`` has been printed ``count`` times; the lines read."""
    assert proc.stderr is not None
    seen: list[str] = []
    while sum(line == marker for line in seen) < count:
        line = proc.stderr.readline()
        assert line, f"the run ended before {marker!r}: {''.join(seen)}"
        seen.append(line.rstrip("\n"))
    return seen


def interrupt(proc: subprocess.Popen[str], seen: list[str]) -> str:
    """Send SIGINT now; the whole stderr once the run has ended."""
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=300)
    return "\n".join(seen) + "\n" + rest


def assert_interrupted(proc: subprocess.Popen[str], err: str) -> None:
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.rstrip().splitlines()[-1] == INTERRUPTED, err
    assert "Traceback" not in err, err


def previous_firmware(tmp_path: Path) -> Path:
    out = tmp_path / "firmware"
    write_tree_atomic(out, {"clutch_ctrl.c": b"/* the previous, good firmware */\n", "README.md": b"previous\n"})
    return out


@pytest.mark.parametrize("point", POINTS)
def test_firmware_sigint_at_each_checkpoint(point: str, tmp_path: Path, load: None) -> None:
    out = previous_firmware(tmp_path)
    before = snapshot(out)
    proc = start(["firmware", "--out", str(out), "--quiet"], {ENV_HOLD: point}, REPO)
    err = interrupt(proc, wait_for(proc, f"clutchgen: checkpoint {point}"))
    assert_interrupted(proc, err)
    assert snapshot(out) == before and leftovers(tmp_path) == []


def test_sigint_inside_running_solves(tmp_path: Path, load: None) -> None:
    """Not held: the signal lands inside the real solver calls of a slow vehicle (dt = 1 ms, N = 600)."""
    out = previous_firmware(tmp_path)
    before = snapshot(out)
    slow = tmp_path / "slow.toml"
    slow.write_text("[optimal]\ndt = 0.001\n[fixedpoint]\nflash_budget = 256.0\n")  # N = 600: 169 KiB
    for solves in (1, 4):
        proc = start(["firmware", "--vehicle", str(slow), "--out", str(out), "--quiet"], {ENV_CHECKPOINTS: "1"}, REPO)
        err = interrupt(proc, wait_for(proc, "clutchgen: checkpoint solve", solves))
        assert_interrupted(proc, err)
        assert snapshot(out) == before and leftovers(tmp_path) == []


def test_swallowed_interrupt_stops_at_the_next_checkpoint() -> None:
    """A library that drops the KeyboardInterrupt (as Clarabel's update did) cannot make the run go on."""
    code = (
        "import os, signal\n"
        "from gen.interrupt import checkpoint, install\n"
        "install()\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    for _ in range(10**6): pass\n"
        "except KeyboardInterrupt:\n"
        "    print('swallowed')\n"
        "try:\n"
        "    checkpoint('solve')\n"
        "    print('went on')\n"
        "except KeyboardInterrupt:\n"
        "    print('stopped')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=False)
    assert res.stdout.split() == ["swallowed", "stopped"], res.stdout + res.stderr


def test_tables_sigint_leaves_both_outputs(tmp_path: Path, load: None) -> None:
    """--out and --plot together, interrupted at the DPP compilation: neither previous output is touched."""
    import numpy as np

    npz_path, png = tmp_path / "t.npz", tmp_path / "png"
    np.savez(npz_path, meta_clutchgen=np.array("0.1.0"))  # what gen.output takes for a previous clutchgen .npz
    write_tree_atomic(png, {"y1_opt.png": b"previous"})
    npz, pngs = npz_path.read_bytes(), snapshot(png)
    proc = start(["tables", "--out", str(npz_path), "--plot", str(png), "--quiet"], {ENV_HOLD: "compile"}, REPO)
    assert_interrupted(proc, interrupt(proc, wait_for(proc, "clutchgen: checkpoint compile")))
    assert npz_path.read_bytes() == npz and snapshot(png) == pngs and leftovers(tmp_path) == []


@pytest.mark.parametrize(("command", "point"), [
    (["simulate", "--scenario", "nominal_p40", "--strategy", "optimal", "--plot", "{out}"], "compile"),
    (["montecarlo", "--n", "2", "--out", "{out}"], "vehicle"),
    (["report", "--out", "{out}"], "vehicle"),
])
def test_every_command_answers_sigint(command: list[str], point: str, tmp_path: Path, load: None) -> None:
    out = tmp_path / "out"
    write_tree_atomic(out, {"previous.md": b"previous\n"})
    before = snapshot(out)
    proc = start([c.replace("{out}", str(out)) for c in command] + ["--quiet"], {ENV_HOLD: point}, tmp_path)
    assert_interrupted(proc, interrupt(proc, wait_for(proc, f"clutchgen: checkpoint {point}")))
    assert snapshot(out) == before and leftovers(tmp_path) == []
