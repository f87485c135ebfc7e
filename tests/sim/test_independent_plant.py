"""Tests of the independent plant (tests/helpers/independent_plant.py): physics against closed forms, then the
firmware in closed loop on it.

Hand derivation of the modes (all referred to the gearbox input, SI)
---------------------------------------------------------------------
Slipping: the clutch torque s friction_scale a does not depend on any speed, so it is an input and the
engine decouples; the disc, shaft and car, x = [w_g, w_v, theta], obey dx/dt = M_slip x + inputs with::

    M_slip = [[-beta/J_g,  beta/J_g, -k/J_g],
              [ beta/J_v, -beta/J_v,  k/J_v],
              [ 1,        -1,         0    ]]

One eigenvalue is 0 (rigid motion w_g = w_v, theta = 0); the relative coordinate theta obeys
theta'' = -(1/J_g + 1/J_v)(k theta + beta theta'), i.e. lambda^2 + (beta/J_t2) lambda + k/J_t2 = 0 with
J_t2 = J_g J_v / (J_g + J_v): omega_n = sqrt(k / J_t2) [rad/s], zeta = beta / (2 sqrt(k J_t2)) [1].

Locked: engine and disc are one inertia J_a = J_e + J_g, x = [w_c, w_v, theta], M_lock is M_slip with J_g
replaced by J_a, omega_n = sqrt(k / J_t3), zeta = beta / (2 sqrt(k J_t3)), J_t3 = J_a J_v / (J_a + J_v).

Reference car (J_v = (1175 0.29^2 + 3.2) / 14^2 = 0.5205 kg m^2): slipping 8.88 Hz, zeta 0.233;
locked 3.37 Hz, zeta 0.088 (the vehicle file's comment: 8.9 Hz / 0.23 and 3.4 Hz / 0.09).
The test takes the Jacobian of the plant's own right-hand side (finite differences of the code, not of
the formulas) and checks its oscillatory pair against both.

Momentum: the internal torques Gamma_c and T_s cancel in J_e dw_e/dt + J_g dw_g/dt + J_v dw_v/dt, which is
therefore Gamma_e on a flat road (as long as the no-roll-back hold is not acting); integrated,
J_e w_e + J_g w_g + J_v w_v - L(0) = integral Gamma_e dt, through lock-ups and break-aways too.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built
from helpers.independent_plant import (
    L_GE,
    L_WC,
    L_WV,
    S_GE,
    S_WE,
    S_WG,
    S_WV,
    Array,
    LaunchResult,
    PlantParams,
    StepController,
    locked_rhs,
    run_launch,
    slip_rhs,
)

from gen.codegen.layout import Phase
from gen.config import Vehicle, load_vehicle
from gen.sim.hil import CController

PEDALS = (0.2, 0.4, 0.6, 0.8, 1.0)


@pytest.fixture(scope="module")
def veh() -> Vehicle:
    """The packaged reference car."""
    return load_vehicle()


@pytest.fixture(scope="module")
def par(veh: Vehicle) -> PlantParams:
    """Its plant parameters (J_v from the [plant] formula)."""
    return PlantParams.from_vehicle(veh)


def jacobian(fun: Callable[[Array], Array], y0: Array, h: float = 1e-6) -> Array:
    """Central finite-difference Jacobian of fun(y) at y0."""
    n = y0.size
    J = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        J[:, i] = (fun(y0 + e) - fun(y0 - e)) / (2 * h)
    return J


def oscillatory_pair(M: Array) -> tuple[float, float]:
    """(natural frequency [Hz], damping ratio [1]) of the one complex pair of M's eigenvalues."""
    lam = np.linalg.eigvals(M)
    pair = lam[np.abs(lam.imag) > 1e-6]
    assert pair.size == 2, lam
    w_n = float(np.abs(pair[0]))
    return w_n / (2 * math.pi), float(-pair[0].real / w_n)


def hand_matrix(J_1: float, J_v: float, k: float, beta: float) -> Array:
    """M of the docstring for a driving inertia J_1 (J_g slipping, J_e + J_g locked) against J_v."""
    return np.array([[-beta / J_1, beta / J_1, -k / J_1],
                     [beta / J_v, -beta / J_v, k / J_v],
                     [1.0, -1.0, 0.0]])


def closed_form(J_1: float, J_v: float, k: float, beta: float) -> tuple[float, float]:
    """(omega_n / 2 pi [Hz], zeta [1]) of the two-inertia shaft."""
    J_s = J_1 * J_v / (J_1 + J_v)
    return math.sqrt(k / J_s) / (2 * math.pi), beta / (2 * math.sqrt(k * J_s))


# --------------------------------------------------------------------------- (a) physics


def test_slipping_mode(par: PlantParams) -> None:
    # Engine above idle and under the rev limiter, car rolling: no governor, no hold, no saturation.
    y0 = np.array([150.0, 60.0, 59.0, 0.6, 50.0, 40.0, 1.0, 0.0])
    J = jacobian(lambda y: slip_rhs(par, y, 1.0, 45.0, 55.0), y0)
    f, zeta = oscillatory_pair(J)
    f_hand, zeta_hand = oscillatory_pair(hand_matrix(par.J_g, par.J_v, par.k, par.beta))
    f_cf, zeta_cf = closed_form(par.J_g, par.J_v, par.k, par.beta)
    assert f == pytest.approx(f_hand, rel=1e-6) and f == pytest.approx(f_cf, rel=1e-6)
    assert zeta == pytest.approx(zeta_hand, rel=1e-6) and zeta == pytest.approx(zeta_cf, rel=1e-6)
    assert round(f, 1) == 8.9 and round(zeta, 2) == 0.23
    # The other eigenvalues: the two lags and four zeros (engine speed, rigid motion, crank, impulse).
    lam = np.sort_complex(np.linalg.eigvals(J)[np.abs(np.linalg.eigvals(J).imag) <= 1e-6].real)
    assert lam[0] == pytest.approx(-1 / par.actuator_lag, rel=1e-6)
    assert lam[1] == pytest.approx(-1 / par.engine_lag, rel=1e-6)
    assert np.allclose(lam[2:], 0.0, atol=1e-6)


def test_locked_mode(par: PlantParams) -> None:
    y0 = np.array([150.0, 149.0, 0.6, 50.0, 120.0, 1.0, 0.0])
    J = jacobian(lambda y: locked_rhs(par, y, 150.0, 55.0), y0)
    f, zeta = oscillatory_pair(J)
    J_a = par.J_e + par.J_g
    f_hand, zeta_hand = oscillatory_pair(hand_matrix(J_a, par.J_v, par.k, par.beta))
    f_cf, zeta_cf = closed_form(J_a, par.J_v, par.k, par.beta)
    assert f == pytest.approx(f_hand, rel=1e-6) and f == pytest.approx(f_cf, rel=1e-6)
    assert zeta == pytest.approx(zeta_hand, rel=1e-6) and zeta == pytest.approx(zeta_cf, rel=1e-6)
    assert round(f, 1) == 3.4 and round(zeta, 2) == 0.09


def test_vehicle_inertia_from_plant_section(par: PlantParams) -> None:
    """(1175 kg 0.29^2 m^2 + 3.2 kg m^2) / 14^2 = 102.02 / 196 kg m^2, by hand."""
    assert par.J_v == pytest.approx(102.0175 / 196.0, rel=1e-12)


def test_pointwise_momentum_balance(par: PlantParams) -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        w = rng.uniform(1, 300, 3)
        th, ge, a = rng.uniform(-1, 1), rng.uniform(0, 200), rng.uniform(0, 250)
        for s in (1.0, -1.0):
            y = np.array([w[0], w[1], w[2], th, ge, a, 0.0, 0.0])
            d = slip_rhs(par, y, s, 100.0, 50.0)
            assert par.J_e * d[S_WE] + par.J_g * d[S_WG] + par.J_v * d[S_WV] == pytest.approx(y[S_GE], rel=1e-12)
        y = np.array([w[0], w[2], th, ge, a, 0.0, 0.0])
        d = locked_rhs(par, y, 100.0, 50.0)
        assert (par.J_e + par.J_g) * d[L_WC] + par.J_v * d[L_WV] == pytest.approx(y[L_GE], rel=1e-12)


def scripted_commands(t: float) -> tuple[float, float]:
    """(clutch, engine) commands [N m] at t [s]: engine request 60 N m from 0.1 s; clutch up to 55 N m at
    400 N m/s (lock-up), down to 20 N m at 1.9 s (break-away), up to 150 N m from 2.2 s (lock-up again)."""
    engine = 60.0 if t >= 0.1 else 0.0
    clutch = min(55.0, max(0.0, 400.0 * (t - 0.1))) if t < 1.9 else (20.0 if t < 2.2 else 150.0)
    return clutch, engine


class Scripted:
    """A stand-in controller giving scripted_commands once per controller period [s]; records what it is given."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.outputs: dict[str, Array] = {}
        self.t = 0.0
        self.seen: list[tuple[float, float, float, float, float]] = []

    def reset(self, n_cars: int) -> None:
        self.t = 0.0
        self.seen = []

    def step(self, pedal: Array, engine_speed_can: Array, engine_torque_can: Array, gearbox_speed: Array,
             engine_frame_counter: Array) -> tuple[Array, Array, Array]:
        t = self.t
        self.seen.append((t, float(engine_speed_can[0]), float(engine_torque_can[0]), float(gearbox_speed[0]),
                          float(engine_frame_counter[0])))
        clutch, engine = scripted_commands(t)
        z = np.zeros(1)
        self.outputs = {"engine_torque_request_active": z + 1, "engine_speed_pred": z, "clutch_torque_est": z,
                        "slip_ref": z}
        self.t += self.period
        return z + clutch, z + engine, z + Phase.OPEN_LOOP


@pytest.fixture(scope="module")
def scripted(veh: Vehicle) -> tuple[LaunchResult, Scripted]:
    ctl = Scripted(veh.controller.period)
    res = run_launch(veh, ctl, 0.5, t_min=2.7, after_lock=0.0, t_max=2.7)
    return res, ctl


def test_stick_slip_and_momentum_over_a_launch(par: PlantParams,
                                               scripted: tuple[LaunchResult, Scripted]) -> None:
    res, _ = scripted
    s = res.samples
    # Locked at about 1.6 s, broke away after 1.9 s, locked again after 2.2 s.
    assert len(res.locks) == 2 and len(res.breakaways) == 1 and not res.stalled
    assert 1.0 < res.locks[0].t < 1.9 < res.breakaways[0] < 2.2 < res.locks[1].t
    assert all(lk.dy1_dt < 0 for lk in res.locks)  # the slip closes from above
    locked = np.array(s.locked)
    gc, act = s.array("gamma_c"), s.array("actuator")
    cap = par.static_ratio * par.friction_scale * act
    assert np.all(np.abs(gc[locked]) <= cap[locked] + 1e-6)  # stuck: within the static capacity
    assert np.allclose(np.abs(gc[~locked]), par.friction_scale * act[~locked], atol=1e-12)  # slipping: dynamic
    i_break = int(np.flatnonzero(np.isclose(s.array("t"), res.breakaways[0]) & locked)[-1])
    assert abs(gc[i_break]) == pytest.approx(cap[i_break], abs=1e-5)  # break-away exactly at the capacity
    assert not any(s.held)
    L = par.J_e * s.array("w_e") + par.J_g * s.array("w_g") + par.J_v * s.array("w_v")
    err = L - L[0] - s.array("impulse")
    # 1e-6: three orders above the solver's rtol 1e-9, accumulated over the launch's restarts.
    assert np.max(np.abs(err)) < 1e-6 * np.max(np.abs(L))
    # The slip never changes sign without a lock (no reversal in this script).
    y1 = s.array("w_e") - s.array("w_g")
    assert np.all(y1 >= -1e-6)


def test_can_frames(veh: Vehicle, par: PlantParams, scripted: tuple[LaunchResult, Scripted]) -> None:
    """Speed register written at top dead centres (found here by integrating w_e), 10 ms frames, 40 ms late."""
    res, ctl = scripted
    s = res.samples
    t, w_e = s.array("t"), s.array("w_e")
    phi = np.concatenate([[0.0], np.cumsum(0.5 * (w_e[1:] + w_e[:-1]) * np.diff(t))])  # crank angle [rad]
    n_tdc = int(phi[-1] // (2 * math.pi))
    t_tdc = np.interp(2 * math.pi * np.arange(n_tdc + 1), phi, t)
    w_tdc = np.interp(t_tdc, t, w_e)
    period, delay = veh.can.period, veh.can.delay
    w_g_all, g_e = s.array("w_g"), s.array("gamma_e")
    for t_task, speed, torque, w_g, counter in ctl.seen:
        j = math.floor((t_task - delay) / period + 1e-6)  # newest frame received
        if j < 0:
            assert (speed, torque, counter) == (par.idle_speed, 0.0, 0)
            continue
        t_b = j * period
        i = int(np.searchsorted(t_tdc, t_b + 1e-9)) - 1  # last top dead centre at or before the broadcast
        # 2e-3 rad/s: the trapezoid crank angle on 0.25 ms samples errs by about 1e-4 rad over the launch, a
        # TDC instant by that over w_e (~2 us), a speed by w_e' (< 300 rad/s^2) times it: 5e-4 rad/s.
        assert speed == pytest.approx(w_tdc[i], abs=2e-3)
        assert counter == (j + 1) % 16
        assert torque == pytest.approx(np.interp(t_b + delay - veh.can.torque_delay, t, g_e), abs=1e-6)
        assert w_g == pytest.approx(np.interp(t_task, t, w_g_all), abs=1e-9)


def test_an_engine_without_request_under_a_closing_clutch_stalls_at_the_stall_speed(veh: Vehicle,
                                                                                  par: PlantParams) -> None:
    """Clutch commanded to 150 N m at once, no engine request. The disc catches the engine within tens of ms;
    the engine's momentum shared with the car at rest is J_e 84 / (J_e + J_g + J_v) = 19 rad/s, far under the
    50 rad/s stall speed, and the governor (at most 4 (84 - 50) = 136 N m) cannot make that up within the
    locked shuffle's quarter period (74 ms at 3.4 Hz). So the engine stalls, and the launch ends at the
    located instant, at the stall speed."""

    class Slam(Scripted):
        def step(self, pedal: Array, engine_speed_can: Array, engine_torque_can: Array, gearbox_speed: Array,
                 engine_frame_counter: Array) -> tuple[Array, Array, Array]:
            super().step(pedal, engine_speed_can, engine_torque_can, gearbox_speed, engine_frame_counter)
            z = np.zeros(1)
            return z + 150.0, z, z + Phase.OPEN_LOOP

    res = run_launch(veh, Slam(veh.controller.period), 0.0, t_max=2.0)
    assert res.stalled and res.t_end < 2.0
    assert res.samples.w_e[-1] == pytest.approx(par.stall_speed, abs=1e-6)


@pytest.mark.slow
def test_the_project_plant_integrates_the_same_motion(veh: Vehicle) -> None:
    """gen/sim/plant.py under the same held commands, up to this plant's first lock-up, with no controller in
    the loop. The project's plant takes the file's driveline.J_v for an unballasted car (this one the [plant]
    formula, 0.1 % apart), so this plant is run again with that J_v. Both then integrate the same equations:
    DOP853 at rtol 1e-9, and RK4 at plant.step = 0.5 ms, whose error is fourth order in the step
    (tests/sim/test_plant.py): relative errors near 1e-9 on speeds of 100 rad/s. Allowed 1e-6 rad/s and 1e-7 rad
    at every task before the lock-up."""
    from dataclasses import replace

    from gen.sim import plant as pl

    par_file = replace(PlantParams.from_vehicle(veh), J_v=veh.driveline.J_v)
    ours = run_launch(veh, Scripted(veh.controller.period), 0.5, t_min=2.7, after_lock=0.0, t_max=2.7, par=par_file)
    p = pl.plant_params(veh)
    state = pl.initial_state(p)
    dt, period = float(veh.plant.step), veh.controller.period
    steps_per_task = round(period / dt)
    t_s, smp = ours.samples.array("t"), ours.samples
    k = 0
    while (k + steps_per_task) * dt < ours.locks[0].t:
        clutch, engine = scripted_commands(k * dt)
        for _ in range(steps_per_task):
            state, _info = pl.step(state, p, np.array([clutch]), np.array([engine]), dt)
        k += steps_per_task
        t = k * dt
        for name, row, tol in (("w_e", pl.W_E, 1e-6), ("w_g", pl.W_G, 1e-6), ("w_v", pl.W_V, 1e-6),
                               ("theta", pl.THETA, 1e-7)):
            assert float(np.interp(t, t_s, smp.array(name))) == pytest.approx(state.x[row, 0], abs=tol), (name, t)
    assert k * dt > 1.0  # the comparison covered the launch up to its lock-up


# --------------------------------------------------------------------------- (b) closed loop


@pytest.fixture(scope="module")
def firmware(fw_default: Built, fw_root: Path) -> StepController:
    """The reference car's firmware C (the session's build, equal to the committed firmware/; the default
    strategy)."""
    return CController(fw_default.path, fw_default.spec, build_dir=fw_root / "build")


@pytest.fixture(scope="module")
def launches(veh: Vehicle, firmware: StepController) -> dict[float, LaunchResult]:
    """The C launched on this plant at each pedal of PEDALS, once for the module."""
    return {p: run_launch(veh, firmware, p) for p in PEDALS}


@pytest.fixture(scope="module")
def firmware_paper(fw_paper: Built, fw_root: Path) -> StepController:
    """The reference car's firmware with the paper's strategy as its calibration (controller.strategy)."""
    return CController(fw_paper.path, fw_paper.spec, build_dir=fw_root / "build")


@pytest.fixture(scope="module")
def launches_paper(veh: Vehicle, firmware_paper: StepController) -> dict[float, LaunchResult]:
    """The paper strategy's C launched on this plant at each pedal of PEDALS."""
    return {p: run_launch(veh, firmware_paper, p) for p in PEDALS}


def _clean_launch(veh: Vehicle, par: PlantParams, res: LaunchResult, pedal: float) -> None:
    detail = (f"pedal {pedal}: lock {res.t_lock}, phases {res.phases}, min w_e {res.min_engine_speed:.2f} rad/s, "
              f"stalled {res.stalled}")
    assert not res.stalled, detail
    assert res.t_lock is not None and res.t_lock <= 3.0, detail
    assert res.phases == (Phase.IDLE, Phase.OPEN_LOOP, Phase.OPTIMAL, Phase.LOCKED), detail
    assert res.t_phase3 is not None and res.t_phase3 <= 3.0, detail
    assert res.min_engine_speed > veh.controller.stall_guard, detail
    # The launch ends locked (no break-away left it slipping) and obeys the momentum balance.
    assert res.samples.locked[-1], detail
    assert len(res.locks) == 1 and not res.breakaways and not res.slip_reversals, detail  # one clean lock-up
    s = res.samples
    assert not any(s.held)
    L = par.J_e * s.array("w_e") + par.J_g * s.array("w_g") + par.J_v * s.array("w_v")
    assert np.max(np.abs(L - L[0] - s.array("impulse"))) < 1e-6 * np.max(np.abs(L))


@pytest.mark.slow
@pytest.mark.parametrize("pedal", PEDALS)
def test_closed_loop_launch(veh: Vehicle, par: PlantParams, launches: dict[float, LaunchResult],
                            pedal: float) -> None:
    _clean_launch(veh, par, launches[pedal], pedal)


@pytest.mark.slow
@pytest.mark.parametrize("pedal", PEDALS)
def test_closed_loop_launch_of_the_paper_strategy(veh: Vehicle, par: PlantParams,
                                                  launches_paper: dict[float, LaunchResult], pedal: float) -> None:
    """The paper's strategy (its observer and predictor read the TDC-sampled, delayed CAN speed this plant's
    own CAN model makes) launches cleanly on a plant the project's controller was not developed on."""
    _clean_launch(veh, par, launches_paper[pedal], pedal)


# --------------------------------------------------------------------------- (c) the project's plant against it


def _plants_agree(veh: Vehicle, ours: list[LaunchResult], firmware: StepController) -> Any:
    from gen.sim.simulate import SCENARIOS, fleet_of, simulate

    assert isinstance(firmware, CController)  # the same compiled C drives the project's plant
    theirs = simulate(firmware, veh, fleet_of(veh, [SCENARIOS[f"nominal_p{round(100 * p)}"] for p in PEDALS]),
                      duration=3.0).metrics
    period = veh.controller.period
    for i, r in enumerate(ours):
        assert r.t_lock is not None and r.t_activation is not None
        detail = f"pedal {r.pedal}"
        assert abs(r.t_activation - float(theirs.t_activation[i])) <= period + 1e-9, detail
        assert abs(r.t_lock - float(theirs.t_lock[i])) <= 2 * period, detail
        assert abs(r.min_engine_speed - float(theirs.min_engine_speed[i])) <= 0.1, detail
    return theirs


@pytest.mark.slow
def test_the_project_plant_agrees_with_the_independent_one_in_closed_loop(
        veh: Vehicle, launches: dict[float, LaunchResult], firmware: StepController) -> None:
    """gen/sim/plant.py and can.py (RK4 at plant.step, events on its grid) against this plant (adaptive, events
    located), both driving the same C at the five nominal pedals.

    The two integrate the same equations far below every input lsb, so the C sees the same raw inputs at almost
    every task and takes its decisions (the switch to phase 2, the end of the horizon) at the same task: the
    activations must coincide to one controller period. The lock-up then differs by what an occasional
    one-lsb input difference does to the phase-2 commands, plus the project's lock-up interpolation within a
    plant step: allowed two controller periods. The lowest engine speed of a launch (from the open-loop
    phase, where the controller is a table) must agree to 0.1 rad/s, the CAN speed's lsb order. The table of
    both plants in docs/simulation.md must be these runs.
    """
    ours = [launches[p] for p in PEDALS]
    _the_documented_table_is(ours, _plants_agree(veh, ours, firmware))


@pytest.mark.slow
def test_the_plants_agree_under_the_paper_strategy(veh: Vehicle, launches_paper: dict[float, LaunchResult],
                                                   firmware_paper: StepController) -> None:
    """The same agreement with the paper strategy's C: its observer takes the TDC speeds of each plant's own
    CAN model, which agree far below the CAN lsb."""
    ours = [launches_paper[p] for p in PEDALS]
    theirs = _plants_agree(veh, ours, firmware_paper)
    print("\nthe paper's strategy, independent plant / project plant: dy1/dt at lock [rad/s^2] "
          + ", ".join(f"{round(100 * r.pedal)} %: {r.dy1_dt_lock:.1f} / {float(theirs.slip_rate_at_lock[i]):.1f}"
                      for i, r in enumerate(ours) if r.dy1_dt_lock is not None))


def _the_documented_table_is(ours: list[LaunchResult], theirs: Any) -> None:
    """docs/simulation.md's table of the two plants, number by number at the precision it prints."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "simulation.md").read_text()
    section = text.split("## On a plant written by someone else", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\|\s*(\d+) %\s*\|(.*)\|\s*$", line)
        if m:
            rows[int(m.group(1))] = [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d+)?", m.group(2))]
    assert sorted(rows) == [round(100 * p) for p in PEDALS]
    for i, r in enumerate(ours):
        assert r.t_lock is not None and r.dy1_dt_lock is not None and r.predicted_sync is not None
        assert r.peak_jerk_after_lock is not None
        want = [float(f"{theirs.t_lock[i]:.3f}"), float(f"{r.t_lock:.3f}"),
                float(f"{theirs.slip_rate_at_lock[i]:.1f}"), float(f"{r.dy1_dt_lock:.1f}"),
                float(f"{1e3 * theirs.sync_error[i]:.0f}"), float(f"{1e3 * (r.t_lock - r.predicted_sync):.0f}"),
                float(f"{theirs.peak_jerk[i]:.2f}"), float(f"{r.peak_jerk_after_lock:.2f}")]
        assert rows[round(100 * r.pedal)] == pytest.approx(want, abs=1e-9), (r.pedal, want)
