"""Host-in-the-loop launches: the generated C driving the simulated car (issue 4's tests).

One vectorised run per strategy over the whole scenario matrix (one car per
scenario) is shared by every test through a module fixture: the C controller
with the default strategy (``optimal``), the C with the paper's strategy
(``paper``), the standard and the manual baselines. The paper's C run records,
at every task, the quantised inputs the C saw, its outputs and its observer
state, so that the Python float controller can be replayed on exactly those
inputs and Theorem 1 checked against the run's own disturbances (both are the
paper's observer, which the TDC strategy rests in phases 1 and 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pytest
from helpers.fwfixtures import Built
from scipy.integrate import quad
from scipy.linalg import expm, solve_continuous_lyapunov

from gen.codegen.layout import Phase
from gen.config import load_vehicle
from gen.sim.baselines import ManualController, StandardController
from gen.sim.hil import INPUTS, CController
from gen.sim.simulate import NOMINAL_PEDALS, PRESS_END, PRESS_START, SCENARIOS, SimResult, fleet_of, simulate
from gen.twins.reference import ReferenceController

pytestmark = pytest.mark.slow  # the scenario matrix with every strategy, shared by the module

VEH = load_vehicle()
NAMES = list(SCENARIOS)
NOMINAL = [f"nominal_p{round(100 * lv)}" for lv in NOMINAL_PEDALS]
FLEET = fleet_of(VEH, [SCENARIOS[n] for n in NAMES])


class Recorder:
    """A CController that keeps, per task, its quantised inputs, its outputs and its observer state."""

    def __init__(self, ctrl: CController) -> None:
        self.ctrl = ctrl
        self.log: list[tuple[dict[str, np.ndarray], dict[str, np.ndarray], tuple[np.ndarray, np.ndarray]]] = []

    def reset(self, n_cars: int) -> None:
        self.ctrl.reset(n_cars)
        self.log = []

    def step(self, *args: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.ctrl.step(*args)
        self.log.append((dict(self.ctrl.inputs), dict(self.ctrl.outputs), self.ctrl.observer_state()))
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.ctrl, name)

    def series(self, car: int) -> dict[str, np.ndarray]:
        """Car ``car``'s per-task inputs (``in_*``), outputs (``out_*``) and observer state (``obs_*``)."""
        out: dict[str, np.ndarray] = {}
        for name in INPUTS:
            out[f"in_{name}"] = np.array([e[0][name][car] for e in self.log])
        for name in self.log[0][1]:
            out[f"out_{name}"] = np.array([e[1][name][car] for e in self.log])
        out["obs_omega_hat"] = np.array([e[2][0][car] for e in self.log])
        out["obs_gamma_c_hat"] = np.array([e[2][1][car] for e in self.log])
        return out


@dataclass
class Matrix:
    built: Built  # the default firmware
    optimal: SimResult  # its C controller
    paper_built: Built  # the firmware with controller.strategy = "paper"
    paper: SimResult  # its C controller, recorded in ``log``
    standard: SimResult
    manual: SimResult
    log: Recorder

    def car(self, strategy: str, name: str) -> dict[str, np.ndarray]:
        return getattr(self, strategy).trace.car(NAMES.index(name))

    def metrics(self, strategy: str, name: str) -> dict[str, Any]:
        return getattr(self, strategy).metrics.car(NAMES.index(name))


#: The C controller's two runs: the default strategy and the paper's.
C_RUNS = ("optimal", "paper")


@pytest.fixture(scope="module")
def matrix(fw_default: Built, fw_paper: Built, fw_root) -> Matrix:
    """Every scenario with the C controller under both strategies (the paper's recorded), the standard and the
    manual strategy: one fleet each."""
    assert fw_default.spec["design"]["strategy"] == VEH.controller.strategy
    opt = simulate(CController(fw_default.path, fw_default.spec, build_dir=fw_root / "build"), VEH, FLEET,
                   record=True)
    rec = Recorder(CController(fw_paper.path, fw_paper.spec, build_dir=fw_root / "build"))
    paper = simulate(rec, fw_paper.fw.vehicle, FLEET, record=True)
    std = simulate(StandardController(VEH), VEH, FLEET, record=True)
    man = simulate(ManualController(VEH), VEH, FLEET, record=True)
    return Matrix(fw_default, opt, fw_paper, paper, std, man, rec)


# --------------------------------------------------------------------------- outcomes


def test_every_scenario_locks_up_without_stall_through_the_optimal_phase(matrix: Matrix) -> None:
    """Section 3.4: phase 1, then the optimal phase 2, then locked (3), never stalled, in every scenario, with
    either strategy."""
    for run, name in ((r, n) for r in C_RUNS for n in NAMES):
        m, tr = matrix.metrics(run, name), matrix.car(run, name)
        phases = set(np.unique(tr["phase"]).astype(int))
        assert m["locked"] and not m["stalled"], (run, name)
        assert {Phase.IDLE, Phase.OPEN_LOOP, Phase.OPTIMAL, Phase.LOCKED} <= phases, (run, name, phases)
        assert tr["phase"][-1] == Phase.LOCKED, (run, name)
        assert m["min_engine_speed"] > VEH.plant.stall_speed, (run, name)
    # +400 kg (the paper's robustness test) among them:
    assert "ballast_400kg" in NAMES


def test_nominal_optimal_is_gentler_than_manual_and_quicker_than_standard(matrix: Matrix) -> None:
    """Section 1 and Figure 4. y1*(t) reaches zero with zero derivative, so the optimal strategy locks with a
    smaller |dy1/dt| than the manual driver, whose clutch torque stays above the engine torque until lock-up
    (dy1/dt = (Gamma_e - Gamma_c)/J_e - ... < 0), and with less jerk, which follows from the torque step at
    lock-up. The standard strategy keeps Gamma_c close to Gamma_e, so the slip closes only through the
    gearbox's acceleration: a longer slip than the optimal strategy's short open-loop phase."""
    for run, name in ((r, n) for r in C_RUNS for n in NOMINAL):
        opt, man, std = (matrix.metrics(s, name) for s in (run, "manual", "standard"))
        assert abs(opt["slip_rate_at_lock"]) < abs(man["slip_rate_at_lock"]), (run, name)
        assert opt["peak_jerk"] < man["peak_jerk"], (run, name)
        assert opt["slip_time"] < std["slip_time"], (run, name)


def test_predicted_and_actual_synchronisation_times(matrix: Matrix) -> None:
    """The prediction is the activation instant plus the horizon (the trajectory ends in x_eq at t_0 + 0.6 s);
    the activation instant t_0 is the task after the switch (the first task in phase 2 of the trace only
    makes the switch: its trajectory sample t = 0 is applied one period later); the sync error is lock-up
    minus the prediction."""
    period, horizon = VEH.controller.period, VEH.optimal.horizon
    for run, name in ((r, n) for r in C_RUNS for n in NAMES):
        m, tr = matrix.metrics(run, name), matrix.car(run, name)
        first = float(tr["t"][np.argmax(tr["phase"] == Phase.OPTIMAL)])
        assert m["t_activation"] == pytest.approx(first + period, abs=1e-9)
        # y1*(t) is reported from t_0 on, not in the switch period (whose slip_ref output is no reference).
        ref_from = float(tr["t"][np.argmax((tr["phase"] == Phase.OPTIMAL) & np.isfinite(tr["y1_ref"]))])
        assert ref_from == pytest.approx(m["t_activation"], abs=1e-9), (run, name)
        assert round(m["t_activation"] / period) * period == pytest.approx(m["t_activation"], abs=1e-9)
        assert m["t_sync_predicted"] == pytest.approx(m["t_activation"] + horizon, abs=1e-12)
        assert m["sync_error"] == pytest.approx(m["t_lock"] - m["t_sync_predicted"], abs=1e-12)
        # The slip cannot close before the optimal phase began: a lock-up in phase 1 would skip phase 2.
        assert m["t_lock"] > m["t_activation"], (run, name)


# --------------------------------------------------------------------------- tracking


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def test_phase_2_slip_follows_the_optimal_trajectory_within_the_disturbance_budget(matrix: Matrix) -> None:
    """RMS(y1 - y1*) over phase 2 while slipping, against a budget computed from the run's disturbances.

    The stabiliser is designed (section 3.1, direct synthesis) so that the tracking error obeys the
    first-order law J_s e' = -K_p (e + e_pred) + d with K_p = J_s / T_cl, where e_pred = omega_hat - omega_e
    is the predictor's error (the loop tracks the *predicted* slip) and d every torque the rigid slip model
    J_s y1' = (J_s / J_e) Gamma_e0 - Gamma_c does not foresee. For that law the L2 norm over phase 2 obeys
    (Minkowski, and |1 / (1 + s T_cl)| <= 1):

        RMS(e) <= RMS(|e(t0)| exp(-t / T_cl)) + RMS(e_pred) + (T_cl / J_s) RMS(d),

    with, from the recorded run:
      * e(t0): the slip error at activation: the activation is judged on the predicted slip against
        y10(Gamma_e, Gamma_c_hat - Gamma_cf), with the CAN speed up to one revolution plus a broadcast period
        old (at 76 rad/s that is 93 ms) and Gamma_c_hat the delayed estimate;
      * e_pred: the TDC-sampled, 40 ms late CAN speed through the one-step predictor;
      * d = (J_s / J_e)(Gamma_e - Gamma_e0)   (engine lag, idle governor: the engine torque is not Gamma_e0)
          - (Gamma_c - Gamma_c,cmd)            (actuator lag 20 ms, the friction against the command)
          + (J_s / J_g)(shaft - J_v Gamma_c / (J_g + J_v))   (the shaft's oscillation around its rigid share)
          + (1 - J_s / J_s,car) Gamma_c        (a car whose inertias are not the design's: ballast).
        Equation (1) slipping gives J_s y1' = (J_s / J_e) Gamma_e - J_s (1 / J_e + 1 / J_g) Gamma_c + (J_s / J_g)
        shaft; with the shaft at its rigid share the Gamma_c terms are (J_s / J_s,car) Gamma_c, where
        J_s,car = J_e (J_g + J_v) / (J_e + J_g + J_v) is the car's own and J_s the design's.
        The command's feed-forward is taken as Gamma_c* itself: its own error (k_corr Gamma_c*, ahead by the
        TDC strategy's lead, against Gamma_c*) is not in d, as the trace does not carry Gamma_c*.
    The real loop also has the observer's and the actuator's lags, which the first-order law leaves out;
    the budget holds with room to spare for them, and a broken loop (wrong sign, reference out of time)
    grows errors of the order of y10 (50 rad/s) which it would not hold.
    """
    d = matrix.built.fw.design
    task = round(VEH.controller.period / VEH.plant.step)
    p = FLEET.plant
    for run, (i, name) in ((r, c) for r in C_RUNS for c in enumerate(NAMES)):
        tr = matrix.car(run, name)
        # The phase-2 tasks that carry a trajectory sample (from t_0 on; the switch task carries none).
        idx = np.flatnonzero((tr["phase"] == Phase.OPTIMAL) & np.isfinite(tr["y1_ref"]))[::task]
        slipping = idx[tr["locked"][idx] < 0.5]
        e = (tr["slip"] - tr["y1_ref"])[slipping]
        e_pred = (tr["engine_speed_pred"] - tr["omega_e"])[slipping]
        t = tr["t"][slipping] - tr["t"][idx[0]]
        e0 = abs(float((tr["slip"] - tr["y1_ref"])[idx[0]]))
        ge0 = float(tr["engine_cmd"][idx[0]])
        j_e, j_g, j_v = float(p.J_e[i]), float(p.J_g[i]), float(p.J_v[i])
        j_s_car = j_e * (j_g + j_v) / (j_e + j_g + j_v)  # [kg m^2]
        dist = (d.J_s / j_e * (tr["engine_torque"] - ge0) - (tr["clutch_torque"] - tr["clutch_cmd"])
                + d.J_s / j_g * (tr["shaft_torque"] - j_v * tr["clutch_torque"] / (j_g + j_v))
                + (1.0 - d.J_s / j_s_car) * tr["clutch_torque"])[slipping]
        t_cl = VEH.stabiliser.time_constant
        budget = _rms(e0 * np.exp(-t / t_cl)) + _rms(e_pred) + t_cl / d.J_s * _rms(dist)
        assert _rms(e) <= budget, (run, name, _rms(e), budget)
        # The metric: RMS of y1 - y1* over every phase-2 task (the slip is 0 once locked).
        all_e = (tr["slip"] - tr["y1_ref"])[idx]
        assert matrix.metrics(run, name)["y1_rms"] == pytest.approx(_rms(all_e), rel=1e-9)


# --------------------------------------------------------------------------- C against Python


def _table_bound(b: Built, name: str, values: np.ndarray, stages: int) -> float:
    """Largest interpolation error of a table [its unit], as derived in tests/twins/test_firmware_c.py:
    half a table lsb, half an internal lsb per interpolation stage, and each axis position's error
    (rounding and the reciprocal's rounding) times the largest step along that axis."""
    c, ax = b.spec["consts"], b.spec["axes"]
    frac = b.spec["fmt"]["torque" if name == "gamma_c_opt" else "speed"]["frac"]
    ft = b.spec["fmt"]["torque"]["frac"]

    def pos(const: str, span: float, f_in: int) -> float:
        return (0.5 + 0.5 * span * 2.0**f_in / 2.0 ** c[f"{const}_SHIFT"]["value"]) / 2**15

    errs = [pos("GE_INV", ax["gamma_e0"]["max"] - ax["gamma_e0"]["min"], ft),
            pos("DG_INV", ax["dgamma_c"]["max"] - ax["dgamma_c"]["min"], ft),
            pos("T_STEP", b.fw.design.horizon_steps, 0)][: values.ndim]
    steps = [float(np.max(np.abs(np.diff(values, axis=a)))) for a in range(values.ndim)]
    return b.spec["tables"][name]["lsb"] / 2 + stages * 0.5 * 2.0**-frac + sum(
        s * e for s, e in zip(steps, errs, strict=True))


def _gain_error(b: Built, name: str, coef: float, f_in: int, f_out: int) -> float:
    """|stored gain - coef| in units of out per in (the constant's rounding to its shift)."""
    c = b.spec["consts"]
    return abs(c[name]["value"] * 2.0 ** -(f_out - f_in + c[f"{name}_SHIFT"]["value"]) - coef)


def _observer_bound(b: Built, innovation: np.ndarray) -> np.ndarray:
    """Bound on |observer_C - observer_float| [rad/s, N m] for identical inputs (tests/twins/test_firmware_c.py):
    per period one rounding of each state (one lsb, the update's two products) and the coefficients'
    quantisation times the innovation (its largest value plus 1 rad/s, 1 N m for the error itself, which
    the bound, far below that, confirms), propagated by sum_j |(I - M)^j|."""
    d = b.fw.design
    M = d.observer.M
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    dM = np.array([[_gain_error(b, "OBS_M11", M[0, 0], fs, fs), _gain_error(b, "OBS_M12", M[0, 1], ft, fs)],
                   [_gain_error(b, "OBS_M21", M[1, 0], fs, ft), _gain_error(b, "OBS_M22", M[1, 1], ft, ft)]])
    local = np.array([2.0**-fs, 2.0**-ft]) + dM @ (innovation + 1.0)
    gain, P, Phi = np.zeros((2, 2)), np.eye(2), np.eye(2) - M
    for _ in range(5000):
        gain += np.abs(P)
        P = P @ Phi
    return gain @ local


def command_bound(b: Built, phase: int, y1_err: float, obs: np.ndarray, est: float) -> float:
    """Largest |C - float| clutch torque command [N m] for identical inputs, from the formats.

    Every command is rounded to the output lsb (2^-7 N m: half of it). Phase 1 and 3 move the command by a
    quantised rate towards a quantised target: the internal (Q21) error stays under a few internal lsb, far
    below the output's. Phase 2, Gamma_c = k_corr Gamma_c*(t) + K_p (y1_hat - y1*):
      k_corr (<= k_corr_max) times Gamma_c*'s interpolation error,
      Gamma_c* (<= its table maximum) times k_corr's error: the bit-by-bit quotient truncates (< 2^-14), and
      its inputs differ by the observer's Gamma_c_hat error (relative to Gamma_c_hat at activation, ``est``),
      the interpolation cell's offset error (Gamma_c_hat's) times the table's largest slope per N m of dGamma_c,
      K_p times (y1*'s interpolation error + the predicted speed's error: the observer's omega_hat error,
      tau_0/J_e times its Gamma_c_hat error, the predictor gain's rounding times |Gamma_e - Gamma_c_hat|
      (<= 2 x 250 N m) and half a speed lsb), the K_p constant's rounding times |y1_hat - y1*| (``y1_err``),
      and two internal roundings.
    """
    out_lsb = next(s for s in b.spec["outputs"] if s["name"] == "clutch_torque_cmd")["lsb"]
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    base = out_lsb / 2 + 8 * 2.0**-ft
    if phase != Phase.OPTIMAL:
        return base
    d, tab = b.fw.design, b.fw.tables
    e_gc = _table_bound(b, "gamma_c_opt", tab.gamma_c_opt, 3)
    e_y1 = _table_bound(b, "y1_opt", tab.y1_opt, 3)
    slope_dg = float(np.max(np.abs(np.diff(tab.gamma_c_opt, axis=1)))) / float(tab.dgamma_c[1] - tab.dgamma_c[0])
    gc_max = float(np.max(tab.gamma_c_opt))
    d_k = 2.0**-14 + d.k_corr_max * obs[1] / est
    e_pred = obs[0] + d.pred_gain * obs[1] + _gain_error(b, "PRED_GAIN", d.pred_gain, ft, fs) * 500.0 + 0.5 * 2.0**-fs
    return (base + d.k_corr_max * (e_gc + slope_dg * obs[1]) + gc_max * d_k
            + d.kp * (e_y1 + e_pred) + _gain_error(b, "STAB_KP", d.kp, fs, ft) * y1_err + 2 * 2.0**-ft)


def test_c_and_python_controllers_agree_within_the_format_bound_on_the_same_inputs(matrix: Matrix) -> None:
    """Open-loop replay: the float reference is fed, task by task, the exact (quantised) inputs the C saw
    in the closed-loop run, and its clutch torque command compared with the C's within ``command_bound``.

    A discrete decision taken on a quantity within its threshold's quantisation may fall one task apart
    (e.g. the pedal crossing pedal_on exactly at a task: the C compares with the Q15 threshold); from such a
    task on the two runs are different launches, so the comparison stops there, and the test checks that
    the first differing phase is such a tie. Every other scenario is compared through its whole phase 2.
    The C is the paper strategy's, which the float reference (gen/twins/reference.py) implements."""
    b = matrix.paper_built
    d = b.fw.design
    pedal_lsb = 2.0**-15
    for i, name in enumerate(NAMES):
        s = matrix.log.series(i)
        speed_held, torque_held = fresh_values(s, "in_engine_speed_can"), fresh_values(s, "in_engine_torque_can")
        ref = ReferenceController(b.fw.vehicle, b.fw.tables, d)
        n = len(s["in_pedal"])
        worst = 0.0
        est_at_activation = math.nan
        innov = np.zeros(2)
        float_obs = []
        tie = None
        for k in range(n):
            gamma_e_bar = torque_held[k - d.delay_steps] if k >= d.delay_steps else 0.0
            innov = np.maximum(innov, [abs(speed_held[k] - ref.state.obs.omega_hat),
                                       abs(gamma_e_bar - ref.state.obs.gamma_c_hat)])
            o = ref.step(*(float(s[f"in_{x}"][k]) for x in INPUTS))
            float_obs.append((ref.state.obs.omega_hat, ref.state.obs.gamma_c_hat))
            if o["phase"] != s["out_phase"][k]:
                tie = k
                break
            if o["phase"] == Phase.OPTIMAL and math.isnan(est_at_activation):
                est_at_activation = float(o["clutch_torque_est"])
        obs_err = _observer_bound(b, innov)
        m = len(float_obs) - (tie is not None)
        fo = np.array(float_obs[:m])
        assert np.all(np.abs(fo[:, 0] - s["obs_omega_hat"][:m]) <= obs_err[0]), name
        assert np.all(np.abs(fo[:, 1] - s["obs_gamma_c_hat"][:m]) <= obs_err[1]), name
        # Second pass for the commands, now that the observer bound is known.
        ref = ReferenceController(b.fw.vehicle, b.fw.tables, d)
        carried = 0.0
        for k in range(m):
            o = ref.step(*(float(s[f"in_{x}"][k]) for x in INPUTS))
            y1_err = abs(o["engine_speed_pred"] - s["in_gearbox_speed"][k] - o["slip_ref"])
            bound = command_bound(b, int(o["phase"]), y1_err, obs_err, est_at_activation)
            if o["phase"] == Phase.OPTIMAL:
                carried = bound
            elif o["phase"] == Phase.LOCKED:
                # Phase 3 closes from phase 2's last command: its error is carried until the clamp is reached.
                bound += carried
            diff = abs(o["clutch_torque_cmd"] - s["out_clutch_torque_cmd"][k])
            worst = max(worst, diff / bound)
            assert diff <= bound, (name, k, int(o["phase"]), diff, bound)
        # The pedal ramp of every scenario passes pedal_on at t_c = PRESS_START + (PRESS_END - PRESS_START)
        # pedal_on / level; only where t_c falls on a task instant can the quantised comparison tie.
        level = float(SCENARIOS[name].pedal_at(PRESS_END))
        t_c = PRESS_START + (PRESS_END - PRESS_START) * d.pedal_on / level
        on_task = abs(t_c / d.period - round(t_c / d.period)) < 1e-6
        assert tie is None or on_task, (name, tie)
        if tie is None:
            # The switch period, then one period per trajectory sample over the horizon.
            assert np.count_nonzero(s["out_phase"] == Phase.OPTIMAL) == d.horizon_steps + 1, name
        else:
            # The only decisions the inputs can tie: the launch (pedal against pedal_on) or a phase switch
            # on the slip; here the launch, with the pedal within one Q15 lsb of the threshold.
            assert s["out_phase"][tie - 1] == Phase.IDLE, (name, tie)
            assert abs(s["in_pedal"][tie] - d.pedal_on) <= pedal_lsb, (name, s["in_pedal"][tie])


def fresh_values(s: dict[str, np.ndarray], name: str) -> np.ndarray:
    """An engine input as the controller uses it: taken in the periods where the frame's alive counter moved
    (and at the first), held in between (a lost frame's torque may reach the simulated gearbox unit before
    the counter, which travels with the speed)."""
    x, cnt = s[name], s["in_engine_frame_counter"]
    take = np.concatenate([[True], cnt[1:] != cnt[:-1]])
    return cast(np.ndarray, x[np.maximum.accumulate(np.where(take, np.arange(len(x)), 0))])


# --------------------------------------------------------------------------- Theorem 1


def error_system(j_e: float, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F, B1 (on [Gamma_e_tilde, u]) and B2 (on eps) of the observer's error w = [omega_e, Gamma_c] - estimate:
    w' = F w + B1 [Gamma_e_tilde, u] + B2 eps, with k1 = -2 lambda, k2 = J_e lambda^2 (gen/offline/design.py)."""
    k1, k2 = -2.0 * lam, j_e * lam * lam
    F = np.array([[-k1, -1.0 / j_e], [k2, 0.0]])
    return F, np.array([[-1.0 / j_e, 0.0], [0.0, 1.0]]), np.array([[-k1], [k2]])


def l1_gain(F: np.ndarray, B: np.ndarray, lam: float) -> float:
    """int_0^inf ||exp(F t) B||_2 dt: by Young's inequality an L2 (and L-inf) gain of the map B input -> w."""
    def f(t: float) -> float:
        return float(np.linalg.norm(expm(F * t) @ B, 2))

    tail = 60.0 / abs(lam)  # exp(lambda t) (1 + |lambda| t)^... is below 1e-20 of its peak there
    val, err = quad(f, 0.0, tail, limit=400, epsabs=1e-12, epsrel=1e-10)
    return val + err


def test_paper_simplified_bound_does_not_hold_for_the_double_pole() -> None:
    """The paper's Theorem 2 needs A - KC diagonalisable; a double pole is a Jordan block. Counterexample:
    a constant torque estimate error g leaves, in steady state, F w = -B1 [g, 0], i.e. w = [0, -g]: the clutch
    torque estimate absorbs the whole error (the observer cannot tell G(Gamma_e) from Gamma_c). Then
    ||w||_L2 -> |g| sqrt(T) while gamma_1 ||Gamma_e_tilde||_L2 = |g| sqrt(T) / (J_e |lambda|), with
    1 / (J_e |lambda|) = 0.22 for the reference car: the simplified bound fails; the L1 gain holds."""
    d = VEH.driveline
    from gen.offline.design import design_observer

    ob = design_observer(VEH)
    F, B1, _ = error_system(d.J_e, ob.lam)
    assert np.allclose(-np.linalg.solve(F, B1 @ [1.0, 0.0]), [0.0, -1.0])
    T, dt = 2.0, 1e-4
    Phi = expm(F * dt)
    Gam = np.linalg.solve(F, (Phi - np.eye(2))) @ B1 @ [1.0, 0.0]  # exact ZOH of a unit torque error
    w, sq = np.zeros(2), 0.0
    for _ in range(round(T / dt)):
        w = Phi @ w + Gam
        sq += float(w @ w) * dt
    lhs = math.sqrt(sq)
    assert lhs > ob.gamma1 * math.sqrt(T)  # the paper's gamma_1 ||[1, 0]||_L2 with w(0) = 0, beta = 0
    assert lhs <= l1_gain(F, B1, ob.lam) * math.sqrt(T)


@dataclass
class ObserverRun:
    """Per plant step on the delayed axis: time s [s], error w (n, 2), G~ [N m], eps [rad/s], u [N m/s];
    the rounding jumps (s, ||r_k||) of the C's updates; the plant step dt [s]."""

    s: np.ndarray
    w: np.ndarray
    g_tilde: np.ndarray
    eps: np.ndarray
    u: np.ndarray
    jumps: list[tuple[float, float]]
    dt: float

    def l2_check(self, start: float, use_u_max: bool, g1: float, g2: float, P: np.ndarray) -> tuple[float, float]:
        """(||w||_L2, its bound) over [start, end], w(start) being the window's initial error."""
        sel = self.s >= start - 1e-12
        w0 = self.w[sel][0]
        r = sum(v for t, v in self.jumps if t >= start - 1e-12)
        beta = math.sqrt(float(w0 @ P @ w0)) + r * math.sqrt(float(np.max(np.linalg.eigvalsh(P))))
        u = self.u[sel]
        sq_u = float(np.max(np.abs(u)) ** 2 * u.size if use_u_max else np.sum(u**2)) * self.dt
        inputs = math.sqrt(float(np.sum(self.g_tilde[sel] ** 2)) * self.dt + sq_u)
        bound = g1 * inputs + g2 * math.sqrt(float(np.sum(self.eps[sel] ** 2)) * self.dt) + beta
        return math.sqrt(float(np.sum(self.w[sel] ** 2)) * self.dt), bound


def test_theorem_1_observer_error_within_the_l2_bound_of_the_run_disturbances(matrix: Matrix) -> None:
    """||w||_L2 <= g1 ||[Gamma_e_tilde, u_max]||_L2 + g2 ||eps||_L2 + beta on the run of every scenario.

    w = [omega_e(t - tau_0) - omega_hat, Gamma_c(t - tau_0) - Gamma_c_hat]: the C's observer state after the
    task at t estimates the engine at t - tau_0 (section 3.3). The C's update is the exact ZOH of the
    continuous observer with the measurements held over the period, x+ = m + exp(F T)(x - m), so between
    tasks the estimate is m + exp(F s)(x - m), and the error obeys exactly w' = F w + B1 [G~, u] + B2 eps with
      eps = omega_bar - omega_e (the held, TDC-sampled, delayed CAN speed against the truth),
      G~ = Gamma_e_bar - Gamma_e (the held, aligned, biased torque estimate against the engine's torque),
      u = dGamma_c/dt = friction_scale (Gamma_c,cmd - actuator) / lag, the transmitted torque's rate,
    up to the fixed-point rounding of each update (jumps r_k between the segments).
    The paper's simplified gains assume a diagonalisable A - KC and do not bound a double pole (see the test
    above); the gains used are the L1 norms of the impulse responses, g = int ||exp(F t) B|| dt, which bound
    the L2 gain (Young), beta = sqrt(w0' P w0) with F'P + PF = -I (the free response's exact L2 norm), plus
    sum_k ||r_k|| sqrt(lambda_max(P)) for the rounding jumps. u is replaced by u_max = max |u| over the window,
    as in the paper. The window runs from the first task to the first lock-up, where the transmitted torque
    jumps to the holding torque (u has a Dirac). L2 norms are Riemann sums on the 0.5 ms plant grid, for the
    error and the disturbances alike; 2 % is allowed for that quadrature.
    """
    b = matrix.paper_built  # the paper's observer runs in every phase of its strategy
    d = b.fw.design
    lam = d.observer.lam
    j_e = VEH.driveline.J_e
    F, B1, B2 = error_system(j_e, lam)
    assert np.allclose(F, d.observer.F)
    g1, g2 = l1_gain(F, B1, lam), l1_gain(F, B2, lam)
    P = solve_continuous_lyapunov(F.T, -np.eye(2))
    dt, T = VEH.plant.step, d.period
    sub = round(T / dt)
    lag_steps = round(d.tau0 / dt)
    p = FLEET.plant
    within = [expm(F * (q * dt)) for q in range(sub)]
    over = expm(F * T)
    for i, name in enumerate(NAMES):
        tr = matrix.car("paper", name)
        s = matrix.log.series(i)
        t_lock = matrix.metrics("paper", name)["t_lock"]
        torque_in = fresh_values(s, "in_engine_torque_can")
        speed_in = fresh_values(s, "in_engine_speed_can")
        fs, lag = float(p.friction_scale[i]), float(p.actuator_lag[i])
        x_prev = np.zeros(2)  # clutch_ctrl_init: omega_hat = 0, Gamma_c_hat = 0
        rows: list[tuple[float, np.ndarray, float, float, float]] = []  # (s, w, G~, eps, u) per plant step
        jumps: list[tuple[float, float]] = []  # (s, ||r_k||) per update
        for k in range(len(s["in_pedal"])):
            m = np.array([speed_in[k],
                          torque_in[k - d.delay_steps] if k >= d.delay_steps else 0.0])
            # The interval [s_k - T, s_k], s_k = t_k - tau_0, as plant-step indices (negative: before the start,
            # when the car stood at idle with no torque, the state of the first sample).
            j0 = k * sub - lag_steps - sub
            if (j0 + sub) * dt > t_lock:
                break
            if k == 0 or (s["out_phase"][k - 1] == 0 and s["out_clutch_torque_cmd"][k - 1] == 0.0):
                # Idle with the clutch open: the C restarts its observer from the measurement and Gamma_c = 0.
                x_prev = np.array([m[0], 0.0])
            for q in range(sub):
                j = max(j0 + q, 0)
                w = np.array([tr["omega_e"][j], tr["clutch_torque"][j]]) - (m + within[q] @ (x_prev - m))
                u = fs * (tr["clutch_cmd"][j] - tr["clutch_actuator"][j]) / lag if j0 + q >= 0 else 0.0
                rows.append(((j0 + q) * dt, w, m[1] - tr["engine_torque"][j], m[0] - tr["omega_e"][j], u))
            x_c = np.array([s["obs_omega_hat"][k], s["obs_gamma_c_hat"][k]])
            jumps.append(((j0 + sub) * dt, float(np.linalg.norm(x_c - (m + over @ (x_prev - m))))))
            x_prev = x_c
        times = np.array([r[0] for r in rows])
        w_all = np.array([r[1] for r in rows])
        g_all, e_all, u_all = (np.array([r[c] for r in rows]) for c in (2, 3, 4))

        # From the first task, as the theorem states it (u_max), and, sharper, from the pedal press on with
        # ||u||_L2 (Young's inequality holds for the actual u as well): the disturbances dominate there.
        run = ObserverRun(times, w_all, g_all, e_all, u_all, jumps, dt)
        lhs, bound = run.l2_check(float(times[0]), True, g1, g2, P)
        assert lhs <= 1.02 * bound, (name, "from the first task", lhs, bound)
        lhs, bound = run.l2_check(PRESS_START, False, g1, g2, P)
        assert lhs <= 1.02 * bound, (name, "from the pedal press", lhs, bound)
        # Young's inequality is loose for inputs that are not the worst case (ramps and steps rather than the
        # sign pattern of the impulse response): the bound stands about 15 times above the error here, not more
        # than 30 (a bound another order of magnitude away would say little).
        assert lhs > bound / 30.0, name
        assert sum(v for _, v in jumps) < 1e-2  # the C is the exact ZOH up to rounding (Q19 / Q21 per update)


# --------------------------------------------------------------------------- energy


def test_closed_loop_energy_balance_with_the_c_controller(matrix: Matrix) -> None:
    """Engine work = kinetic + shaft potential + clutch, damping, slope and hill-holder losses, for every
    scenario launched by the C. The commands are held over whole plant steps (the task period is 10 steps), so
    RK4's local error (|lambda| dt)^5 / 120 ~ 1e-10 relative (gen/sim/plant.py) applies as in tests/sim/test_plant.py:
    the residual of the plant's integrals must stay below 1e-6 of the engine's work."""
    for res in (matrix.optimal, matrix.paper):
        e = res.energy
        work = e.engine_work
        assert np.all(work > 0.0)
        assert np.all(np.abs(e.residual) <= 1e-6 * work), e.residual / work
        assert np.all(e.clutch_loss > 0.0) and np.all(e.damping_loss >= 0.0)
        # The dissipation metric is the clutch's friction work of the budget.
        assert np.allclose(res.metrics.dissipated_energy, e.clutch_loss, rtol=1e-12)


# --------------------------------------------------------------------------- the documented figures


def _doc_section(title: str) -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "simulation.md").read_text()
    return text.split(title, 1)[1].split("\n## ", 1)[0]


def test_the_documented_nominal_table_is_the_runs(matrix: Matrix) -> None:
    """docs/simulation.md's "Measured" table of the nominal launches, number by number, regenerated from this
    run of the C controller (the default strategy, then the paper's) and the two baselines (rounded as the
    table prints them: 2, 0 and 1 decimals)."""
    import re

    rows = {}
    for line in _doc_section("## Measured (reference vehicle, C controller)").splitlines():
        m = re.match(r"\|\s*(\d+) %\s*\|(.*)\|\s*$", line)
        if m:
            rows[int(m.group(1))] = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", m.group(2))]
    assert sorted(rows) == [round(100 * lv) for lv in NOMINAL_PEDALS]
    strategies = ("optimal", "paper", "standard", "manual")
    for pct, got in rows.items():
        ms = [matrix.metrics(s, f"nominal_p{pct}") for s in strategies]
        want = ([float(f"{m['slip_time']:.2f}") for m in ms] + [float(f"{m['slip_rate_at_lock']:.0f}") for m in ms]
                + [float(f"{m['peak_jerk']:.1f}") for m in ms])
        assert got == pytest.approx(want, abs=1e-9), (pct, got, want)


def _span(values: list[float], spec: str) -> tuple[float, float]:
    return float(spec.format(min(values))), float(spec.format(max(values)))


def test_the_documented_matrix_ranges_are_the_runs(matrix: Matrix) -> None:
    """The ranges docs/simulation.md states over the matrix (energy, y2 oscillation, lowest engine speed, RMS of
    y1 - y1* in phase 2, how early and late the lock-up comes), for the default strategy and then the paper's,
    regenerated from this run and compared as numbers at the precision the text prints them."""
    import re

    section = " ".join(_doc_section("## Measured (reference vehicle, C controller)").split())
    default_text = section.split("The default strategy over the matrix", 1)[1].split("With the paper's strategy", 1)
    texts = {"optimal": default_text[0], "paper": default_text[1]}
    std = [matrix.metrics("standard", n) for n in NAMES if matrix.metrics("standard", n)["locked"]]
    man = [matrix.metrics("manual", n) for n in NAMES]

    def one_decimal_or_int(v: float) -> str:
        return "{:.0f}" if v >= 10 else "{:.1f}"

    def doc_span(values: list[float]) -> tuple[float, float]:
        lo, hi = min(values), max(values)
        return float(one_decimal_or_int(lo).format(lo)), float(one_decimal_or_int(hi).format(hi))

    for run, text in texts.items():
        def span_of(pattern: str, text: str = text, run: str = run) -> tuple[float, float]:
            m = re.search(pattern, text)
            assert m is not None, (run, pattern)
            return float(m.group(1)), float(m.group(2))

        opt = [matrix.metrics(run, n) for n in NAMES]
        lowest = min(range(len(NAMES)), key=lambda i: opt[i]["min_engine_speed"])
        m = re.search(r"lowest engine speed (\d+(?:\.\d+)?) rad/s \(`(\w+)`\)", text)
        assert m is not None, run
        early = [-1e3 * m["sync_error"] for m in opt if m["sync_error"] < 0]
        late = [1e3 * m["sync_error"] for m in opt if m["sync_error"] >= 0]
        checks = [
            ("energy", span_of(r"energy (\d+(?:\.\d+)?)-(\d+(?:\.\d+)?) kJ"),
             doc_span([m["dissipated_energy"] / 1e3 for m in opt])),
            ("y2", span_of(r"oscillation (?:after lock-up )?(\d+(?:\.\d+)?)-(\d+(?:\.\d+)?) rad/s"),
             doc_span([m["oscillation"] for m in opt])),
            ("lowest engine speed", (float(m.group(1)), m.group(2)),
             (float(f"{opt[lowest]['min_engine_speed']:.1f}"), NAMES[lowest])),
            ("RMS", span_of(r"in phase 2 (\d+(?:\.\d+)?)-(\d+(?:\.\d+)?) rad/s"),
             doc_span([m["y1_rms"] for m in opt])),
            ("early", span_of(r"lock-up (\d+) to (\d+) ms before"), _span(early, "{:.0f}")),
            ("late", span_of(r"(\d+) to (\d+) ms after it"), _span(late, "{:.0f}")),
        ]
        if run == "optimal":
            checks += [
                ("standard energy", span_of(r"\(standard (\d+(?:\.\d+)?)-(\d+(?:\.\d+)?) kJ\)"),
                 doc_span([m["dissipated_energy"] / 1e3 for m in std])),
                ("manual y2", span_of(r"\(manual (\d+(?:\.\d+)?)-(\d+(?:\.\d+)?)\)"),
                 doc_span([m["oscillation"] for m in man])),
            ]
        wrong = [c for c in checks if c[1] != c[2]]
        assert not wrong, (run, wrong)
