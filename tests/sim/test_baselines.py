"""The baseline strategies (gen/sim/baselines.py) in the simulator: what section 1 of the paper says they do."""

from __future__ import annotations

import numpy as np
import pytest

from gen.codegen.layout import Phase
from gen.config import load_vehicle
from gen.sim.baselines import BASELINES, ManualController, StandardController
from gen.sim.simulate import (
    NOMINAL_PEDALS,
    SCENARIOS,
    fleet_of,
    run_scenario,
    simulate,
)

pytestmark = pytest.mark.cost(50)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
D = VEH.driveline
NOMINAL = [f"nominal_p{round(100 * lv)}" for lv in NOMINAL_PEDALS]


@pytest.fixture(scope="module")
def nominal() -> dict[str, object]:
    """Both baselines over the five nominal pedal levels, one vectorised run each."""
    fleet = fleet_of(VEH, [SCENARIOS[n] for n in NOMINAL])
    return {name: simulate(make(VEH), VEH, fleet).metrics for name, make in BASELINES.items()}


def test_launch_tables_interpolate_over_the_pedal_and_clamp_at_the_ends():
    c = ManualController(VEH)
    pedal = np.array([0.0, 0.1, 0.2, 0.85, 1.0])
    p, e, k = VEH.launch.pedal, VEH.launch.engine_torque, VEH.launch.clutch_torque

    def by_hand(y: list[float]) -> list[float]:
        # Held below the first breakpoint, linear between the 1st/2nd and 4th/5th, held at the last.
        mid = [y[0] + (y[1] - y[0]) * (0.2 - p[0]) / (p[1] - p[0]),
               y[3] + (y[4] - y[3]) * (0.85 - p[3]) / (p[4] - p[3])]
        return [y[0], y[0], mid[0], mid[1], y[4]]

    assert p[0] == 0.1 and p[1] > 0.2 and p[3] < 0.85 < p[4] == 1.0
    assert np.allclose(c.engine_torque(pedal), by_hand(e))
    assert np.allclose(c.clutch_target(pedal), by_hand(k))
    assert np.allclose(StandardController(VEH).clutch_target(pedal), c.engine_torque(pedal))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BASELINES))
def test_phases_go_idle_open_loop_locked(name):
    ctrl = BASELINES[name](VEH)
    res = run_scenario(ctrl, VEH, "nominal_p40", record=True, stop_when_settled=False, duration=4.0)
    tr = res.trace.car(0)
    phase = tr["phase"]
    assert phase[0] == Phase.IDLE and phase[-1] == Phase.LOCKED
    assert np.all(np.diff(phase) >= 0) and set(np.unique(phase)) == {Phase.IDLE, Phase.OPEN_LOOP, Phase.LOCKED}
    first = np.argmax(phase == Phase.OPEN_LOOP)
    assert tr["pedal"][first] >= VEH.controller.pedal_on > tr["pedal"][first - 1]
    # The clutch command moves at most its calibrated rate in phase 1 (standard: the comfort
    # calibration, manual: the launch tables') and closes at close_rate to the clamp in phase 3.
    rate = VEH.standard.clutch_rate if name == "standard" else VEH.launch.clutch_rate
    cmd = tr["clutch_cmd"][phase == Phase.OPEN_LOOP]
    assert np.max(np.abs(np.diff(cmd))) <= rate * VEH.controller.period + 1e-9
    closing = tr["clutch_cmd"][phase == Phase.LOCKED]
    assert np.max(np.diff(closing)) <= VEH.controller.close_rate * VEH.controller.period + 1e-9
    assert closing[-1] == VEH.controller.clamp_torque


@pytest.mark.slow
def test_standard_slips_longer_than_manual_but_locks_up_more_gently(nominal):
    """Section 1: the standard strategy is smooth at the price of a longer slip; the manual driver
    (no reopening, Figure 4's dashed line) is quick and ends with a steeper slip and more jerk."""
    std, man = nominal["standard"], nominal["manual"]
    for m in (std, man):
        assert np.all(m.locked & ~m.stalled) and np.all(m.max_phase == Phase.LOCKED) and np.all(m.window_complete)
    assert np.all(std.slip_time > 1.1 * man.slip_time)
    assert np.all(np.abs(man.slip_rate_at_lock) > np.abs(std.slip_rate_at_lock))
    assert np.all(man.peak_jerk > std.peak_jerk)
    assert np.all(man.dissipated_energy < std.dissipated_energy)


@pytest.mark.slow
def test_standard_keeps_the_engine_flat_so_the_slip_closes_at_the_gearbox_acceleration(nominal):
    """With Gamma_c = Gamma_e the engine does not accelerate; with the shaft quasi-static the
    gearbox and car accelerate at Gamma_e / (J_g + J_v): that is -dy1/dt at lock-up."""
    gamma_e = np.interp(NOMINAL_PEDALS, VEH.launch.pedal, VEH.launch.engine_torque)
    expected = -gamma_e / (D.J_g + D.J_v)
    assert np.allclose(nominal["standard"].slip_rate_at_lock, expected, rtol=0.05)


def test_manual_drags_the_engine_down_into_synchronisation_without_reopening():
    """Section 1: the manual driver holds Gamma_c above the engine torque request until lock-up,
    so the engine speed is pulled under idle, where the idle governor makes up the difference
    (engine torque above the request); the clutch command never decreases before lock-up
    (no partial reopening)."""
    res = run_scenario(ManualController(VEH), VEH, "nominal_p40", record=True)
    tr, m = res.trace.car(0), res.metrics.car(0)
    before = tr["t"] < m["t_lock"]
    last = before & (tr["t"] > m["t_lock"] - 0.1)
    assert np.all(tr["clutch_torque"][last] > tr["engine_cmd"][last])
    assert np.all(tr["omega_e"][last] < VEH.plant.idle_speed)
    assert np.all(tr["engine_torque"][last] > tr["engine_cmd"][last])
    assert np.all(np.diff(tr["clutch_cmd"][before]) >= 0.0)


def test_manual_lock_up_slope_is_that_of_the_held_phase_1_torques():
    """Just before lock-up dy1/dt = (Gamma_e - Gamma_c) / J_e - Gamma_c / (J_g + J_v) with the
    quasi-static shaft, the transmitted clutch torque and the engine torque (governor included)."""
    res = run_scenario(ManualController(VEH), VEH, "nominal_p40", record=True)
    tr, m = res.trace.car(0), res.metrics.car(0)
    k = int(np.searchsorted(tr["t"], m["t_lock"])) - 1
    g_e, g_c = tr["engine_torque"][k], tr["clutch_torque"][k]
    expected = (g_e - g_c) / D.J_e - g_c / (D.J_g + D.J_v)
    assert m["slip_rate_at_lock"] == pytest.approx(expected, rel=0.1)


@pytest.mark.slow
def test_standard_needs_the_calibrated_friction():
    """20 % less friction: the clutch passes 0.8 Gamma_e, hardly above the lurch-free
    (J_g + J_v) / J_total = 0.77 Gamma_e, so the slip closes at only
    Gamma_e (0.2 / J_e - 0.8 / (J_g + J_v)) = -13.9 rad/s^2 at 60 N m, and the car is still
    slipping at 3 s. The manual driver's larger clutch torque locks up well before."""
    fleet = fleet_of(VEH, [SCENARIOS["friction_minus20"]])
    res = simulate(StandardController(VEH), VEH, fleet, duration=3.0, record=True)
    tr = res.trace.car(0)
    gamma_e = float(np.interp(0.4, VEH.launch.pedal, VEH.launch.engine_torque))
    expected = gamma_e * (0.2 / D.J_e - 0.8 / (D.J_g + D.J_v))
    late = tr["t"] > 2.0
    rate = np.polyfit(tr["t"][late], tr["slip"][late], 1)[0]
    assert rate == pytest.approx(expected, rel=0.1)
    assert not res.metrics.locked[0] and tr["slip"][-1] > 0.0
    manual = run_scenario(ManualController(VEH), VEH, "friction_minus20").metrics
    assert manual.locked[0] and manual.t_lock[0] < 2.0


def test_manual_locks_up_without_stall_in_every_scenario():
    names = list(SCENARIOS)
    res = simulate(ManualController(VEH), VEH, fleet_of(VEH, [SCENARIOS[n] for n in names]))
    m = res.metrics
    failed = [n for n, ok in zip(names, m.locked & ~m.stalled & (m.max_phase == Phase.LOCKED), strict=True)
              if not ok]
    assert not failed
    assert np.all(m.min_engine_speed > VEH.plant.stall_speed)


class SlamShut:
    """A test controller that closes the clutch fully at once with no engine torque request."""

    def reset(self, n_cars: int) -> None:
        self.n = n_cars

    def step(self, pedal, engine_speed_can, engine_torque_can, gearbox_speed, engine_frame_counter):
        return np.full(self.n, 250.0), np.zeros(self.n), np.full(self.n, Phase.LOCKED)


def test_slamming_the_clutch_at_idle_is_reported_as_a_stall():
    res = run_scenario(SlamShut(), VEH, "nominal_p40")
    m = res.metrics.car(0)
    assert m["stalled"]
    assert m["min_engine_speed"] < VEH.plant.stall_speed
    assert res.t_end < 1.0  # the run stops once every car has stalled
    assert not res.metrics.success[0]
