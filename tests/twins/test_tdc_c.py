"""The TDC strategy (controller.strategy = 'tdc') in C: bit for bit with its integer twin, in closed loop.

The firmware whose calibration selects the TDC strategy drives the simulated car over every
scenario of the matrix while the integer twin (gen.twins.twin.Twin) is stepped on the exact raw
inputs the C received: every output and the whole state must be the same integers at every task.
Then the float form (gen.twins.friction.FrictionController) is fed the same inputs and must keep
the friction observer's estimates within the bounds the formats set, until the two runs take a
discrete decision a period apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built
from helpers.lockstep import run_both, scripted_launch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.sim.hil import INPUTS, CController
from gen.sim.simulate import SCENARIOS, fleet_of, simulate
from gen.twins.friction import FrictionController
from gen.twins.state import Ctrl, from_c
from gen.twins.twin import Twin

pytestmark = [pytest.mark.slow, pytest.mark.cost(60)]

NAMES = list(SCENARIOS)


class Lockstep:
    """A CController whose every car is shadowed by the integer twin on the raw inputs the C received.

    ``log[i]`` keeps car i's raw inputs per task; ``mismatches`` the first differences found."""

    def __init__(self, ctrl: CController, twin: Twin) -> None:
        self.ctrl, self.twin = ctrl, twin
        self.states: list[Ctrl] = []
        self.log: list[list[dict[str, int]]] = []
        self.mismatches: list[str] = []
        self.gentle_periods: list[int] = []

    def reset(self, n_cars: int) -> None:
        self.ctrl.reset(n_cars)
        self.states = [self.twin.ctrl_init() for _ in range(n_cars)]
        self.log = [[] for _ in range(n_cars)]
        self.mismatches = []
        self.gentle_periods = [0] * n_cars

    def abort(self, cars: np.ndarray | None = None) -> None:
        self.ctrl.abort(cars)
        for i, s in enumerate(self.states):
            if cars is None or bool(cars[i]):
                self.twin.ctrl_abort(s)

    def step(self, *args: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.ctrl.step(*args)
        names = self.ctrl.out_view.dtype.names or ()
        for i, s in enumerate(self.states):
            x = {name: int(self.ctrl.in_view[name][i]) for name in INPUTS}
            self.log[i].append(x)
            got = self.twin.ctrl_step(s, x)
            want = {name: int(self.ctrl.out_view[name][i]) for name in names}
            c_state = from_c(layout.CTRL, self.ctrl.c[i])
            if (got != want or c_state != s) and len(self.mismatches) < 5:
                self.mismatches.append(f"car {i} task {len(self.log[i]) - 1}: C {want} twin {got}")
            self.gentle_periods[i] = s.gentle_k
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.ctrl, name)


@pytest.fixture(scope="module")
def matrix(fw_tdc: Built, fw_root: Any) -> tuple[Lockstep, Any]:
    """Every scenario of the matrix with the TDC firmware, the twin in lockstep."""
    veh = fw_tdc.fw.vehicle
    run = Lockstep(CController(fw_tdc.path, fw_tdc.spec, build_dir=fw_root / "build"), fw_tdc.twin)
    res = simulate(run, veh, fleet_of(veh, [SCENARIOS[n] for n in NAMES]), record=True)
    return run, res


def test_the_tdc_strategy_is_bit_exact_with_its_twin_in_closed_loop(matrix: tuple[Lockstep, Any]) -> None:
    run, res = matrix
    assert not run.mismatches, "\n".join(run.mismatches)
    # The TDC path did run: every launch went through phase 2, and the gentle close ran in some (it is
    # skipped where the slip at the horizon is already under GENTLE_SLIP).
    for i, name in enumerate(NAMES):
        phases = set(res.trace.car(i)["phase"].astype(int))
        assert {Phase.OPEN_LOOP, Phase.OPTIMAL, Phase.LOCKED} <= phases, name
    assert any(n > 0 for n in run.gentle_periods)


STEP_INPUT = st.fixed_dictionaries({"pedal": st.integers(-(2**15), 2**15 - 1),
                                    "engine_speed_can": st.integers(-(2**15), 2**15 - 1),
                                    "engine_torque_can": st.integers(-(2**15), 2**15 - 1),
                                    "gearbox_speed": st.integers(-(2**15), 2**15 - 1),
                                    "engine_frame_counter": st.integers(0, 255)})


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=st.lists(st.tuples(STEP_INPUT, st.integers(1, 80)), min_size=1, max_size=12))
def test_the_tdc_strategy_is_bit_exact_over_random_held_inputs(fw_tdc: Built,
                                                               seq: list[tuple[dict[str, int], int]]) -> None:
    run_both(fw_tdc, [x for x, n in seq for _ in range(n)])


def test_the_tdc_strategy_is_bit_exact_over_a_scripted_launch(fw_tdc: Built) -> None:
    outs, _ = run_both(fw_tdc, scripted_launch(fw_tdc))
    assert {0, 1, 2, 3} <= {o["phase"] for o in outs}


def test_the_float_form_follows_the_c_within_the_formats(fw_tdc: Built, matrix: tuple[Lockstep, Any]) -> None:
    """The float candidate fed each car's raw inputs: its f_hat and omega_hat stay within the bounds of
    test_friction_c.py's derivation (the truncated update's dead zone 2^-14 / G[M_LAST] and its effect
    over a sample interval) of the C's, over phases 1 and 2, until a phase differs (a decision taken a
    period apart on a quantity at its threshold). A launch whose start ties (the quantised pedal within
    one lsb of pedal_on, which the C compares in Q15) is a different launch from its first task and is
    left out; every other one is compared through phase 2."""
    run, _ = matrix
    b = fw_tdc
    d, sig = b.fw.design, {s["name"]: s for s in b.spec["inputs"]}
    fr = b.spec["friction"]
    f_bound = 2.0**-14 / (fr["g_f"][-1] / 2**15)
    # A sample interval at most a revolution at the stall guard, at the clamp torque.
    interval = 2 * np.pi / d.stall_guard * d.clamp_torque / d.J_e
    w_bound = f_bound * interval / (fr["k_w"][-1] / 2**15)
    fs = b.spec["fmt"]["speed"]["frac"]
    whole = 0
    for i, name in enumerate(NAMES):
        ref = FrictionController(b.fw.vehicle, b.fw.tables, d)
        c = b.ffi.new("clutch_ctrl_t *")
        b.lib.clutch_ctrl_init(c)
        inp, out = b.ffi.new("clutch_ctrl_in_t *"), b.ffi.new("clutch_ctrl_out_t *")
        last, tie = Phase.IDLE, False
        for x in run.log[i]:
            for k, v in x.items():
                setattr(inp, k, v)
            b.lib.clutch_ctrl_step(c, inp, out)
            o = ref.step(*(x[n] * sig[n]["lsb"] for n in INPUTS))
            if o["phase"] != out.phase:
                tie = last == Phase.IDLE and abs(x["pedal"] * sig["pedal"]["lsb"] - d.pedal_on) <= sig["pedal"]["lsb"]
                assert tie or last == Phase.LOCKED, (name, last, int(out.phase), int(o["phase"]))
                break
            if out.phase in (Phase.OPEN_LOOP, Phase.OPTIMAL):
                assert abs(c.fric.f_hat / 2**14 - ref.friction.f) <= f_bound, name
                assert abs(c.fric.omega_hat / 2**fs - ref.friction.omega) <= w_bound, name
            last = Phase(out.phase)
        whole += not tie
    assert whole >= len(NAMES) // 2
