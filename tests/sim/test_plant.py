"""Physics of the launch plant (gen/sim/plant.py): conservation laws, dry friction, stall, vectorisation."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from gen.config import load_vehicle
from gen.sim import plant as pl
from gen.sim.baselines import ManualController
from gen.sim.simulate import SCENARIOS, Fleet, fleet_of, run_scenario, simulate

pytestmark = pytest.mark.cost(100)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
DT = VEH.plant.step


def run_plant(p: pl.PlantParams, s: pl.PlantState, duration: float,
              commands: Callable[[float, pl.PlantState], tuple[float, float]],
              ) -> tuple[pl.PlantState, list[pl.PlantState], list[pl.StepInfo]]:
    """Step the bare plant under commands(t, state) -> (clutch [N m], engine [N m]) for duration [s]."""
    states, infos = [s], []
    for k in range(round(duration / DT)):
        cc, ec = commands(k * DT, s)
        s, info = pl.step(s, p, np.full(p.n_cars, cc), np.full(p.n_cars, ec), DT)
        states.append(s)
        infos.append(info)
    return s, states, infos


def locked_cruise(p: pl.PlantParams, speed: float, engine: float, actuator: float) -> pl.PlantState:
    """A car rolling locked at ``speed`` [rad/s], shaft in its quasi-static twist for ``engine`` [N m]."""
    s = pl.initial_state(p)
    s.x[pl.W_E] = s.x[pl.W_G] = s.x[pl.W_V] = speed
    s.x[pl.GE] = engine
    s.x[pl.GC] = actuator
    s.x[pl.THETA] = p.J_v * engine / (p.k * (p.J_eg + p.J_v))
    s.locked[:] = True
    return s


def test_reference_inertia_is_the_formula_for_the_reference_mass():
    """The file's J_v is (m r^2 + I_w) / i^2 for 1175 kg within its two-digit rounding."""
    pv = VEH.plant
    j_v = float(pl.vehicle_inertia(pv.mass, pv.wheel_radius, pv.wheel_inertia, pv.ratio))
    assert j_v == pytest.approx(VEH.driveline.J_v, abs=0.005)
    ballast = pl.plant_params(VEH, 1, extra_mass=400.0)
    assert ballast.J_v[0] == pytest.approx(j_v + 400.0 * pv.wheel_radius**2 / pv.ratio**2, rel=1e-12)
    assert pl.plant_params(VEH).J_v[0] == VEH.driveline.J_v


def test_grade_torque_of_a_5_percent_slope():
    """m g r sin(atan 0.05) / i: 1175 kg on 5 % is 575 N at the wheel, 11.9 N m at the gearbox input."""
    load = pl.plant_params(VEH, 1, slope=0.05).load_torque[0]
    force = 1175.0 * pl.GRAVITY * 0.05 / np.sqrt(1.0 + 0.05**2)
    assert load == pytest.approx(force * 0.29 / 14.0, rel=1e-12)


# --------------------------------------------------------------------------- energy


def _trapezoid(f: np.ndarray, dt: float) -> float:
    return float(dt * (f.sum() - 0.5 * (f[0] + f[-1])))


def _with_error(f: np.ndarray, dt: float) -> tuple[float, float]:
    """Trapezoid integral of samples f and its error estimate (Richardson, step dt against 2 dt)."""
    n = (len(f) - 1) // 2 * 2 + 1
    fine, coarse = _trapezoid(f[:n], dt), _trapezoid(f[:n:2], 2 * dt)
    return fine, abs(fine - coarse) / 3.0


@pytest.mark.parametrize("scenario", ["nominal_p60", "slope_5pct"])
def test_energy_balance_from_the_recorded_traces(scenario):
    """Engine work = kinetic + shaft potential energy + clutch, damping, slope and brake losses.

    Each power is integrated from the recorded samples by the trapezoidal rule, whose
    error (order dt^2) is estimated by Richardson against the rule at 2 dt; the balance
    must close within three times the summed estimates plus the lock-up merge
    (J_t1 y1^2 / 2 with |y1| <= |dy1/dt| dt, under 1e-4 J).
    """
    res = run_scenario(ManualController(VEH), VEH, scenario, record=True)
    tr, p = res.trace.car(0), res.final
    prm = pl.plant_params(VEH, 1, slope=SCENARIOS[scenario].slope)
    j_e, j_g, j_v, k, beta = (float(getattr(prm, a)[0]) for a in ("J_e", "J_g", "J_v", "k", "beta"))
    load = float(prm.load_torque[0])
    w_e, w_g, w_v, th = tr["omega_e"], tr["omega_g"], tr["omega_v"], tr["theta"]
    powers = {
        "engine": tr["engine_torque"] * w_e,
        "clutch": tr["clutch_torque"] * (w_e - w_g),
        "damping": beta * (w_g - w_v) ** 2,
        "load": load * w_v,
    }
    n = (len(w_e) - 1) // 2 * 2 + 1
    integ = {name: _with_error(pw, DT) for name, pw in powers.items()}
    kinetic = 0.5 * (j_e * w_e**2 + j_g * w_g**2 + j_v * w_v**2)
    stored = kinetic[n - 1] - kinetic[0] + 0.5 * k * (th[n - 1] ** 2 - th[0] ** 2)
    brake = float(res.energy.brake_loss[0])
    residual = integ["engine"][0] - (stored + integ["clutch"][0] + integ["damping"][0] + integ["load"][0])
    tolerance = 3.0 * sum(err for _, err in integ.values()) + brake + 1e-4
    assert res.metrics.locked[0] and not p.stalled[0]
    assert abs(residual) <= tolerance, (residual, tolerance)
    assert tolerance < 1e-4 * integ["engine"][0]  # the test is sharp: well under 0.01 % of the engine's work


def test_energy_balance_of_the_integrator_is_fourth_order():
    """The plant's own integrals (RK4 with the state) balance to RK4 accuracy, and converge as dt^4.

    The stiffest mode (slipping shaft, |lambda| = 56 1/s; actuator lag 50 1/s) gives
    |lambda| dt = 0.028 at 0.5 ms: a per-step relative error of (|lambda| dt)^5 / 120 = 1.4e-10,
    at most 1e-6 over a few thousand steps. Halving dt must shrink the residual by
    about 2^4 (at least 8, allowing for the steps with mode changes); the
    comparison is 1 ms against 0.5 ms, as at 0.25 ms the residual meets the rounding floor (~1e-9 J).
    """
    def residual(step: float) -> tuple[float, float]:
        veh = _with_step(step)
        res = run_scenario(ManualController(veh), veh, "nominal_p60", duration=1.2, stop_when_settled=False)
        return float(res.energy.residual[0]), float(res.energy.engine_work[0])

    coarse, _ = residual(2 * DT)
    fine, work = residual(DT)
    assert abs(fine) <= 1e-6 * work
    assert abs(fine) * 8.0 <= abs(coarse)


def _with_step(step: float):
    """The reference car with another plant step. A vehicle file may not ask for more than 0.5 ms (the
    host-in-the-loop issue's bound); the convergence check needs 1 ms too, so the section is replaced directly."""
    from dataclasses import replace

    return replace(VEH, plant=replace(VEH.plant, step=step))


def test_momentum_balance():
    """d/dt (J_e omega_e + J_g omega_g + J_v omega_v) = Gamma_e - Gamma_load: the clutch and shaft are internal."""
    res = run_scenario(ManualController(VEH), VEH, "nominal_p40", record=True)
    tr = res.trace.car(0)
    prm = pl.plant_params(VEH)
    mom = prm.J_e[0] * tr["omega_e"] + prm.J_g[0] * tr["omega_g"] + prm.J_v[0] * tr["omega_v"]
    impulse, err = _with_error(tr["engine_torque"], DT)
    n = (len(mom) - 1) // 2 * 2 + 1
    assert mom[n - 1] - mom[0] == pytest.approx(impulse, abs=3 * err + 1e-9)


# --------------------------------------------------------------------------- friction


def test_locked_clutch_holds_then_breaks_away_when_capacity_drops():
    """Locked with capacity to spare: the slip stays exactly 0. Opening the actuator: it breaks
    away at the step where the static capacity falls under the hold torque, and then slips
    forward (the engine torque exceeds what the clutch passes)."""
    p = pl.plant_params(VEH)
    s0 = locked_cruise(p, speed=150.0, engine=50.0, actuator=120.0)
    s, states, _ = run_plant(p, s0, 0.4, lambda t, s: (120.0, 50.0))
    slips = np.array([st.slip[0] for st in states])
    assert np.all(slips == 0.0) and s.locked[0]
    assert s.omega_e[0] > 150.0  # the locked car accelerates

    s, states, infos = run_plant(p, s, 0.3, lambda t, s: (10.0, 50.0))
    k = next(i for i, info in enumerate(infos) if info.unlocked_now[0])
    before, after = states[k], states[k + 1]
    for st, holds in ((before, True), (after, False)):
        w = st.x[pl.W_G]
        shaft = p.k * st.x[pl.THETA] + p.beta * (w - st.x[pl.W_V])
        need = pl.hold_torque(st.x, p, shaft)[0]
        assert (abs(need) <= pl.static_capacity(st.x, p)[0]) == holds
    assert not s.locked[0]
    assert slips[-1] == 0.0 and s.slip[0] > 1.0


def test_slip_crossing_zero_locks_with_a_momentum_conserving_merge():
    """A slipping clutch with enough capacity locks when the slip crosses zero."""
    p = pl.plant_params(VEH)
    s0 = locked_cruise(p, speed=100.0, engine=40.0, actuator=60.0)
    s0.locked[:] = False
    s0.x[pl.W_E] = 103.0  # 3 rad/s of slip, closing under 60 N m against 40 N m
    s, _, infos = run_plant(p, s0, 0.2, lambda t, s: (60.0, 40.0))
    events = [i for i, info in enumerate(infos) if info.locked_now[0]]
    assert len(events) == 1 and s.locked[0] and s.slip[0] == 0.0
    assert infos[events[0]].slip_rate[0] < 0.0


def test_open_clutch_keeps_the_car_still_and_the_engine_at_idle():
    """No clutch torque, no request: nothing drives the car, and the idle governor's equilibrium is idle."""
    p = pl.plant_params(VEH, 2, slope=[0.0, 0.05])
    s, _, _ = run_plant(p, pl.initial_state(p), 2.0, lambda t, s: (0.0, 0.0))
    assert np.all(s.omega_v == 0.0) and np.all(s.omega_g == 0.0) and np.all(s.x[pl.THETA] == 0.0)
    assert np.allclose(s.omega_e, VEH.plant.idle_speed, rtol=0, atol=1e-12)
    assert not s.stalled.any()


def test_free_driveline_coasts_down_conserving_momentum():
    """Clutch open, car rolling with a twisted shaft: J_g omega_g + J_v omega_v is conserved and the
    shaft oscillation (8.9 Hz, damping ratio 0.23) dies out to a common speed."""
    p = pl.plant_params(VEH)
    s0 = pl.initial_state(p)
    s0.x[pl.W_G] = s0.x[pl.W_V] = 50.0
    s0.x[pl.THETA] = 0.5
    mom0 = p.J_g * 50.0 + p.J_v * 50.0
    s, _, _ = run_plant(p, s0, 1.0, lambda t, s: (0.0, 0.0))
    assert (p.J_g * s.omega_g + p.J_v * s.omega_v)[0] == pytest.approx(mom0[0], rel=1e-12)
    assert abs(s.x[pl.THETA][0]) < 1e-3 and abs((s.omega_g - s.omega_v)[0]) < 1e-2


def test_hill_holder_stops_rolling_back():
    """On 5 % with a clutch too weak for the load the car is held at rest, never rolls back."""
    p = pl.plant_params(VEH, 1, slope=0.05)
    s, states, _ = run_plant(p, pl.initial_state(p), 0.5, lambda t, s: (5.0, 20.0))
    assert min(st.omega_v[0] for st in states) == 0.0
    assert s.omega_v[0] == 0.0 and s.omega_g[0] >= 0.0


# --------------------------------------------------------------------------- stall


def test_slamming_the_clutch_shut_at_idle_stalls_the_engine():
    """The engine's momentum at idle, J_e 84 rad/s, shared with J_g + J_v, is under the stall speed."""
    p = pl.plant_params(VEH)
    s, states, infos = run_plant(p, pl.initial_state(p), 0.5, lambda t, s: (250.0, 0.0))
    assert s.stalled[0]
    k = next(i for i, info in enumerate(infos) if info.stalled_now[0])
    assert states[k + 1].omega_e[0] < VEH.plant.stall_speed <= states[k].omega_e[0]
    assert np.array_equal(states[-1].x, states[k + 1].x)  # frozen from then on
    common = p.J_e[0] * VEH.plant.idle_speed / (p.J_eg + p.J_v)[0]
    assert common < VEH.plant.stall_speed


def test_a_gentle_clutch_at_idle_is_carried_by_the_governor():
    """10 N m of clutch at idle: the governor settles at idle - 10 / idle_gain, far above stall."""
    p = pl.plant_params(VEH, 1, slope=0.05)  # held by the hill holder, so the load is steady
    s, _, _ = run_plant(p, pl.initial_state(p), 1.5, lambda t, s: (10.0, 0.0))
    assert not s.stalled[0]
    expected = VEH.plant.idle_speed - 10.0 / VEH.plant.idle_gain
    assert s.omega_e[0] == pytest.approx(expected, abs=0.5)


def test_an_unloaded_engine_is_held_by_the_rev_limiter_within_what_the_interface_carries():
    """Clutch open: J_e domega_e/dt = Gamma_e, and the governor's target request - rev_limit_gain (omega_e -
    rev_limit) is no longer positive from omega_e = rev_limit + request / rev_limit_gain on. With no drag in
    the model (Gamma_e >= 0) the engine comes to rest where its torque has lagged down to 0: at that speed or
    a little above (the engine lag's overshoot), never beyond the largest speed the controller's interface
    carries, controller.speed_max, which the vehicle file check guarantees above the settling speed."""
    pl_v = VEH.plant
    requests = np.array([20.0, 100.0, pl_v.engine_max_torque])
    p = pl.plant_params(VEH, len(requests))
    s = pl.initial_state(p)
    s.x[pl.W_E] = pl_v.rev_limit - 10.0  # just under the limiter, the engine already pulling its request
    s.x[pl.GE] = requests
    peak = s.omega_e.copy()
    for _ in range(round(1.5 / DT)):
        s, _ = pl.step(s, p, np.zeros(3), requests, DT)
        peak = np.maximum(peak, s.omega_e)
    settle = pl_v.rev_limit + requests / pl_v.rev_limit_gain
    assert np.all(s.x[pl.GE] <= 1e-3 * requests)  # the torque is gone
    assert np.all(s.omega_e >= settle - 1e-3) and np.all(s.omega_e >= peak - 1e-3)  # at rest, not falling
    assert np.all(peak < VEH.controller.speed_max)
    assert not s.stalled.any()


# --------------------------------------------------------------------------- vectorisation


@pytest.mark.slow
def test_vectorised_cars_match_single_car_runs():
    """Car i of a dispersed fleet gives the same launch as car i alone (elementwise arithmetic)."""
    scen = [SCENARIOS["nominal_p20"], SCENARIOS["ballast_400kg"], SCENARIOS["friction_plus20"],
            SCENARIOS["slope_5pct"], SCENARIOS["pedal_change_phase1"]]
    fleet = fleet_of(VEH, scen)
    fleet = Fleet(pl.plant_params(VEH, len(scen), extra_mass=fleet.plant.mass - VEH.plant.mass,
                                  slope=[0.0, 0.0, 0.0, 0.05, 0.0], friction_factor=[1, 1, 1.2, 1, 1],
                                  k=[60.0, 51.0, 69.0, 60.0, 55.0]),
                  replace(fleet.can, delay=np.array([0.030, 0.040, 0.050, 0.035, 0.045])),
                  fleet.pedal_times, fleet.pedal_values)
    kw = {"duration": 1.5, "stop_when_settled": False}
    many = simulate(ManualController(VEH), VEH, fleet, **kw)
    for i in range(len(scen)):
        one = simulate(ManualController(VEH), VEH, fleet.car(i), **kw)
        assert np.allclose(many.final.x[:, i], one.final.x[:, 0], rtol=1e-12, atol=1e-12)
        a, b = many.metrics.car(i), one.metrics.car(0)
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-12, nan_ok=True), key
