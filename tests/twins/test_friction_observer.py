"""Issue 9's candidate (gen.twins.friction, float) on the independently written plant.

The facts asserted come from the plant and the CAN timing, not from the observer:

* the friction factor the observer ends a launch with is the plant's own
  (``friction_scale``, the real friction over the calibrated one), to the precision
  the samples carry: a sample's error is at most T_can / 2 |omega_e'| (its TDC lies
  somewhere in a CAN period), under 1 rad/s, and over a revolution late in phase 2 the
  clutch takes b = int a dt / J_e above 30 rad/s per unit f (a >= 60 N m for 75 ms),
  so f is known to about 1 / 30: 3 %;
* in phase 2 its engine speed estimate is, in RMS, within one sample's worst timing
  error of the true engine speed, and closer than the paper's tau_0 predictor;
* in phase 2 the torque the clutch transmits is the planned Gamma_c*(t) plus the
  stabiliser's correction: a first-order actuator lag left alone delays a falling ramp
  by tau_a, an error of tau_a |dGamma_c*/dt|, which the command's lead removes, and
  k_corr = 1 / f_hat scales the command to the plant's friction; so the RMS residual
  stays under that lag error.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers.independent_plant import LaunchResult, PlantParams, run_launch

from gen.codegen.layout import Phase
from gen.config import Vehicle, load_vehicle, with_overrides
from gen.sim.hil import PythonController, controller_for
from gen.twins.friction import FrictionController

pytestmark = [pytest.mark.slow, pytest.mark.cost(40)]

PEDAL = 0.6


@pytest.fixture(scope="module")
def veh() -> Vehicle:
    """The packaged reference car."""
    return load_vehicle()


def _launch(veh: Vehicle, strategy: str, friction: float) -> tuple[LaunchResult, PythonController]:
    """The float controller of ``strategy`` ('paper' or 'tdc') on the independent plant."""
    ctl, _ = controller_for(with_overrides(veh, "controller", strategy=strategy), "python")
    assert isinstance(ctl, PythonController)
    par = dataclasses.replace(PlantParams.from_vehicle(veh), friction_scale=friction)
    return run_launch(veh, ctl, PEDAL, par=par), ctl


def _phase2_speed_error(res: LaunchResult) -> tuple[float, float]:
    """(RMS of estimate - true engine speed over phase 2, T_can / 2 max |omega_e'| there) [rad/s]."""
    tk, s = res.tasks, res.samples
    t, phase = np.array(tk.t), np.array(tk.phase)
    in2 = phase == Phase.OPTIMAL
    w_e = np.interp(t[in2], s.array("t"), s.array("w_e"))
    err = np.array(tk.speed_pred)[in2] - w_e
    ts, ws = s.array("t"), s.array("w_e")
    keep = np.diff(ts) > 0
    accel = np.diff(ws)[keep] / np.diff(ts)[keep]
    mid = 0.5 * (ts[1:] + ts[:-1])[keep]
    window = (mid >= t[in2][0]) & (mid <= t[in2][-1])
    return float(np.sqrt(np.mean(err**2))), 0.005 * float(np.max(np.abs(accel[window])))


@pytest.mark.parametrize("friction", [0.8, 1.0, 1.2])
def test_the_friction_estimate_is_the_plants(veh: Vehicle, friction: float) -> None:
    """The estimate at lock-up (frozen from then on) against the plant's friction factor."""
    res, ctl = _launch(veh, "tdc", friction)
    assert res.t_lock is not None and not res.stalled
    car = ctl.cars[0]
    assert isinstance(car, FrictionController)
    assert car.friction.f == pytest.approx(friction, rel=0.03)
    assert car.friction.m >= 4  # it did learn from the samples, not from the prior


@pytest.mark.parametrize("friction", [0.8, 1.0])
def test_the_speed_estimate_is_within_a_samples_timing_error(veh: Vehicle, friction: float) -> None:
    """Phase 2's engine speed estimate, RMS against the true speed, for the candidate and the paper."""
    res, _ = _launch(veh, "tdc", friction)
    rms, timing = _phase2_speed_error(res)
    paper, _ = _launch(veh, "paper", friction)
    rms_paper, _ = _phase2_speed_error(paper)
    assert rms <= timing
    assert rms < rms_paper


@pytest.mark.parametrize("friction", [0.8, 1.0, 1.2])
def test_the_clutch_transmits_the_planned_torque(veh: Vehicle, friction: float) -> None:
    """Transmitted clutch torque against Gamma_c*(t) + f Gamma_stab over phase 2 (after the switch's
    transient), in RMS, against tau_a times the RMS rate of Gamma_c*."""
    res, ctl = _launch(veh, "tdc", friction)
    car = ctl.cars[0]
    assert isinstance(car, FrictionController) and car.state.cell is not None
    tk, s = res.tasks, res.samples
    period, tau_a = car.d.period, veh.plant.actuator_lag
    # The first phase-2 row is the switch period, still on the open loop's command: the row n runs
    # the table's period n - 1, and at its end the plan is traj(n).
    rows = [j for j, ph in enumerate(tk.phase) if ph == Phase.OPTIMAL]
    residual, rate = [], []
    for n, j in enumerate(rows[1:], start=1):
        now, _ = car.interp.traj(car.state.cell, n)  # the plan at the end of the period
        before, _ = car.interp.traj(car.state.cell, n - 1)
        stab = car.d.kp * (tk.speed_pred[j] - tk.gearbox_speed[j] - tk.slip_ref[j])
        transmitted = float(np.interp(tk.t[j] + period, s.array("t"), s.array("gamma_c")))
        residual.append(transmitted - (now + friction * stab))
        rate.append((now - before) / period)
    # Left out: the switch's own transient, three actuator lags and the stabiliser's time constant
    # (the offset it removes from the switch on goes through the lag uncompensated).
    skip = round((3 * tau_a + veh.stabiliser.time_constant) / period) - 1
    rms = float(np.sqrt(np.mean(np.square(residual[skip:]))))
    lag_error = tau_a * float(np.sqrt(np.mean(np.square(rate[skip:]))))
    assert rms < lag_error
