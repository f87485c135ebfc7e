"""Execution cost: the instructions of every clutch_ctrl_step over scripted standing starts (callgrind).

The driver runs a rigid-driveline plant with lags, an idle governor and the
CAN delay around the host build of the C, one launch per pedal position, each
re-armed by clutch_ctrl_init; callgrind counts only inside clutch_ctrl_step
and dumps after every call, so each count is one call's.
"""

from __future__ import annotations

import itertools

import pytest
from helpers.ecu_tools import need
from helpers.fwfixtures import Built

from gen.checks.cost import DEFAULT_LAUNCHES, StepCost, callgrind_steps, worst_per_phase

pytestmark = pytest.mark.slow  # callgrind over scripted launches

#: The issue's budget for one step [instructions].
BUDGET = 1000


@pytest.fixture(scope="module")
def steps(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> list[StepCost]:
    need("gcc")
    need("valgrind")
    work = tmp_path_factory.mktemp("callgrind")
    return callgrind_steps(fw_default.path, work, fw_default.spec, fw_default.fw.vehicle)


def test_every_launch_runs_idle_open_loop_optimal_locked(steps: list[StepCost], fw_default: Built) -> None:
    phases = fw_default.spec["phases"]
    launches = sorted({s.launch for s in steps})
    assert len(launches) == len(DEFAULT_LAUNCHES)
    for launch, (_, friction) in zip(launches, DEFAULT_LAUNCHES, strict=True):
        # A clutch as strong as calibrated goes through the optimal phase; the weak one through the fallback.
        middle = phases["optimal"] if friction == 1.0 else phases["fallback"]
        expected = [phases["idle"], phases["open_loop"], middle, phases["locked"]]
        seq = [s.phase_out for s in steps if s.launch == launch]
        assert [p for p, _ in itertools.groupby(seq)] == expected, f"launch {launch}: {seq}"
        if friction != 1.0:
            continue
        optimal = sum(1 for p in seq if p == phases["optimal"])
        # The switch period, then one period per trajectory sample: the horizon.
        assert optimal == fw_default.spec["design"]["horizon_steps"] + 1, "the optimal phase lasts the horizon"
        # phase_in is the phase the previous step left
        ins = [s.phase_in for s in steps if s.launch == launch]
        assert ins == [phases["idle"], *seq[:-1]]


def test_counts_are_one_call_each(steps: list[StepCost]) -> None:
    assert all(s.instructions > 0 for s in steps)
    # the idle steps before each launch see the same inputs and state: the same count, call by call
    idle = {launch: [s.instructions for s in steps if s.launch == launch and s.phase_in == s.phase_out == 0]
            for launch in {s.launch for s in steps}}
    first = next(iter(idle.values()))
    assert all(v == first for v in idle.values())


def test_every_step_within_budget(steps: list[StepCost]) -> None:
    """Every step, the phase changes included, is within the budget.

    The switch to the optimal phase (cell, y10, the bit-by-bit k_corr search) and the first
    trajectory sample fall in two consecutive periods, so that no step carries both.
    """
    over = [s for s in steps if s.instructions > BUDGET]
    assert not over, over[:5]
    worst = worst_per_phase(steps)
    assert set(worst) >= {0, 1, 2, 3, 4}
    transitions = [s for s in steps if s.phase_in != s.phase_out]
    assert len(transitions) == 3 * len(DEFAULT_LAUNCHES)
