"""Closed-loop bounds from the physics (issue 15): the predictor's error and the lock-up's timing in the
nominal launches, each against a figure derived from the equations, the design and the CAN bus, never
from the quantity bounded.

One vectorised run of the five nominal launches with the generated C of the paper's strategy
(controller.strategy = "paper") is shared by the module: the bounds are derived for its observer and
predictor (the ramp lag of the unknown-input observer, the one-step prediction over tau_0) and for its
phase 3, which closes at controller.close_rate from t_s on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.fwfixtures import Built

from gen.codegen.layout import Phase
from gen.config import load_vehicle
from gen.sim.hil import CController
from gen.sim.simulate import NOMINAL_PEDALS, SCENARIOS, SimResult, fleet_of, simulate

pytestmark = pytest.mark.slow  # five closed-loop launches with the generated C

VEH = load_vehicle()
NOMINAL = [f"nominal_p{round(100 * lv)}" for lv in NOMINAL_PEDALS]


@pytest.fixture(scope="module")
def nominal(fw_paper: Built, fw_root) -> SimResult:  # type: ignore[no-untyped-def]
    ctrl = CController(fw_paper.path, fw_paper.spec, build_dir=fw_root / "build")
    return simulate(ctrl, VEH, fleet_of(VEH, [SCENARIOS[n] for n in NOMINAL]), record=True)


def _slipping_in(tr: dict[str, np.ndarray], phase: Phase) -> np.ndarray:
    return (tr["phase"] == phase) & (tr["locked"] < 0.5) & np.isfinite(tr["engine_speed_pred"])


def prediction_bound(tr: dict[str, np.ndarray], fw: Built, phase: Phase) -> tuple[float, dict[str, float]]:
    """The largest |omega_hat - omega_e| [rad/s] the physics allows in ``phase``, and its terms.

    omega_hat(t) = omega_obs + (tau_0 / J_e)(Gamma_e_bar - Gamma_c_hat), all taken tau_0 back, where the
    observer follows the CAN speed omega_bar. Against the true omega_e(t), with J_e omega_e' = Gamma_e -
    Gamma_c (equation (1), slipping):

    * staleness the predictor does not model: the ECU writes the speed once per crank revolution (up
      to 2 pi / omega_min old, omega_min the lowest engine speed of the window), broadcasts it every
      can.period (up to one period older), the task reads it up to one controller period after it
      arrived, and the output is the prediction of t + T (one period of lead):
      a_max (2 pi / omega_min + can.period + 2 T), with a_max = max |Gamma_e - Gamma_c| / J_e;
    * the Euler step over tau_0 assumes omega_e' constant: it is off by at most tau_0 times the
      range of omega_e' over the window, tau_0 (max - min)(Gamma_e - Gamma_c) / J_e;
    * the observer (double pole lambda, Theorem 1) lags a clutch torque ramping at u by 2 u / |lambda|
      in Gamma_c_hat (through the predictor gain: tau_0 / J_e times that) and by u / (J_e lambda^2) in
      omega_obs; u = the largest change of Gamma_c over one period, over T;
    * the formats: half an lsb of the CAN speed and of the torque estimate (times tau_0 / J_e), one
      internal speed lsb per rounding (observer, predictor: two) and half an lsb of the output.

    The torques and speeds are the plant's (the car's physics), over the phase and the time before it
    whose CAN data the observer still holds (tau_0, one revolution, a CAN period, two tasks and three
    observer time constants 1 / |lambda|).
    """
    d = fw.fw.design
    spec = fw.spec
    j_e, tau, t_can, t_task = VEH.driveline.J_e, VEH.can.delay, VEH.can.period, VEH.controller.period
    lam = abs(d.observer.lam)
    sel = _slipping_in(tr, phase)
    t = tr["t"]
    i0, i1 = int(np.argmax(sel)), len(t) - 1 - int(np.argmax(sel[::-1]))
    w_min_2 = float(np.min(tr["omega_e"][i0:i1 + 1]))
    start = t[i0] - tau - 2 * math.pi / w_min_2 - t_can - 2 * t_task - 3 / lam
    win = (t >= start) & (t <= t[i1])
    net = (tr["engine_torque"] - tr["clutch_torque"])[win]
    a_max = float(np.max(np.abs(net))) / j_e
    a_range = float(np.max(net) - np.min(net)) / j_e
    step = round(t_task / VEH.plant.step)
    u = float(np.max(np.abs(np.diff(tr["clutch_torque"][win][::step])))) / t_task
    w_min = float(np.min(tr["omega_e"][win]))
    sig = {s["name"]: s for s in spec["inputs"] + spec["outputs"]}
    lsb = (0.5 * sig["engine_speed_can"]["lsb"] + 0.5 * sig["engine_torque_can"]["lsb"] * tau / j_e
           + 2 * 2.0 ** -spec["fmt"]["speed"]["frac"] + 0.5 * sig["engine_speed_pred"]["lsb"])
    terms = {
        "staleness": a_max * (2 * math.pi / w_min + t_can + 2 * t_task),
        "euler": tau * a_range,
        "observer_torque": tau / j_e * 2 * u / lam,
        "observer_speed": u / (j_e * lam**2),
        "formats": lsb,
    }
    return sum(terms.values()), terms


@pytest.mark.parametrize("phase", [Phase.OPEN_LOOP, Phase.OPTIMAL])
def test_the_predicted_engine_speed_is_within_the_can_staleness_bound(nominal: SimResult, fw_paper: Built,
                                                                      phase: Phase) -> None:
    """|engine_speed_pred - omega_e| over phase 1 (the clutch ramping at launch.clutch_rate; the observer
    starts from the measurement with the clutch open) and over phase 2 while slipping, in every nominal
    launch, within :func:`prediction_bound` (the CAN staleness and the predictor's and observer's model
    errors)."""
    for i, name in enumerate(NOMINAL):
        tr = nominal.trace.car(i)
        sel = _slipping_in(tr, phase)
        assert sel.any(), name
        err = float(np.max(np.abs(tr["engine_speed_pred"] - tr["omega_e"])[sel]))
        bound, terms = prediction_bound(tr, fw_paper, phase)
        print(f"\n{name}, {phase.name}: max |omega_hat - omega_e| = {err:.2f} rad/s <= {bound:.2f} "
              + ", ".join(f"{k} {v:.2f}" for k, v in terms.items()))
        assert err <= bound, (name, err, terms)


def test_the_sync_error_is_what_the_tracking_error_allows(nominal: SimResult, fw_paper: Built) -> None:
    """t_lock - t_s within the window a tracking error E can move the lock-up to, in every nominal launch.

    E = max |y1 - y1*| over phase 2 while slipping (the tracking error the loop achieved; its budget is
    test_hil's tracking test), y1* the trajectory of the activation, t_s = t_0 + horizon its end.

    * Early: the clutch locks when y1 = y1* + e reaches 0, so only where y1*(t) <= |e| <= E: not before
      the last trajectory sample with y1* >= E (y1* falls to 0 at t_s with zero slope, so a small E
      can still move the lock-up far ahead: about the time y1* takes to fall from E to 0).
    * Late: at t_s the supervisor closes the clutch at controller.close_rate c (after the actuator's lag
      plant.actuator_lag, plus one task); from y1(t_s) <= E and y1'(t_s) <= s = |y1*'(end)| + E / T_cl
      (the stabiliser's first-order law e' = -e / T_cl), the rigid slip model J_s y1'' = -c with
      (J_s / J_e) Gamma_e = Gamma_cf at the equilibrium closes the slip within
      delta = J_s (s + sqrt(s^2 + 2 c E / J_s)) / c.
    """
    d = fw_paper.fw.design
    t_cl, close, t_task = VEH.stabiliser.time_constant, VEH.controller.close_rate, VEH.controller.period
    for i, name in enumerate(NOMINAL):
        tr, m = nominal.trace.car(i), nominal.metrics.car(i)
        assert m["locked"], name
        ref = (tr["phase"] == Phase.OPTIMAL) & np.isfinite(tr["y1_ref"])
        slipping = ref & (tr["locked"] < 0.5)
        e_max = float(np.max(np.abs(tr["slip"] - tr["y1_ref"])[slipping]))
        t_ref, y_ref = tr["t"][ref], tr["y1_ref"][ref]
        t_s = float(m["t_sync_predicted"])
        last_above = float(np.max(t_ref[y_ref >= e_max])) if np.any(y_ref >= e_max) else float(t_ref[0])
        early = t_s - last_above
        tail = t_ref >= t_s - 0.05
        slope_end = float(np.max(np.abs(np.diff(y_ref[tail])))) / t_task if tail.sum() > 1 else 0.0
        s = slope_end + e_max / t_cl
        late = d.J_s * (s + math.sqrt(s * s + 2 * close * e_max / d.J_s)) / close + VEH.plant.actuator_lag + t_task
        print(f"\n{name}: sync error {m['sync_error']:+.3f} s in [-{early:.3f}, +{late:.3f}] (E = {e_max:.2f} rad/s)")
        assert -early < m["sync_error"] <= late, (name, m["sync_error"], early, late, e_max)
