"""Stage 5b: the gain schedule of the TDC friction observer (issue 9), derived offline from the calibration.

The observer (float form in :mod:`gen.twins.friction`) estimates the current engine
speed omega_hat [rad/s] and the clutch friction factor f [1] from the signals the
gearbox unit has. The clutch transmits Gamma_c = f a, where a [N m] is the unit's
own command through the nominal actuator lag; the engine follows
J_e omega' = Gamma_e_bar - f a with Gamma_e_bar the CAN torque estimate.

The engine ECU writes its speed at top dead centre (TDC), once a revolution, and
broadcasts it every CAN period. A value that has changed is therefore the engine
speed of an instant somewhere in the CAN period before the broadcast that first
carried it, tau_0 earlier: on average tau_0 + T_can / 2 ago, uniformly within
+-T_can / 2. Each such sample updates [omega(t_j), f] like a Kalman filter on the
per-sample model

    omega(t_j) = omega(t_{j-1}) + int (Gamma_e_bar / J_e) dt - f b_j,   b_j = int_{t_{j-1}}^{t_j} a dt / J_e,

with the measurement omega_j = omega(t_j) + v_j. Its noise is the timing error times
the engine's acceleration, var v_j = (T_can^2 / 12) omega'(t_j)^2 + (speed lsb)^2 / 12;
the process noise on omega is the error of the held CAN torque over its period while
the engine torque rises through the engine lag; f has none (constant over a launch).

An online filter in fixed point would need a 2 x 2 covariance over eight decades and a
division by the innovation variance. Its gains depend on one thing, m, the number of
friction updates since the observer's reset, far more than on the launch: each new
interval outweighs the earlier ones, since b grows with the clutch torque while the
torque ramp's noise dies out. The schedule is that filter run here, offline, on the
nominal launch of every breakpoint of the ``[launch]`` tables (the rigid slipping
engine, the vehicle file's nominal ``[plant]`` lags and idle speed), and its gains are
the medians over the breakpoints for each m (each gain on its own), saturating at :data:`M_LAST`. The update
then needs one division, by the measured b:

    omega(t_j) += K_w[m] e,   f += -G[m] e / b,   e = omega_j - omega_hat(t_j),   G = -K_f b.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gen.config import Vehicle

#: Last entry of the schedule: update m >= M_LAST uses the gains of M_LAST [1].
M_LAST = 13
#: Commanded clutch torque under which f is held [N m]: at 5 N m one revolution near idle
#: (75 ms) changes the speed by 5 * 0.075 / J_e = 2.3 rad/s per unit f, about one sample's
#: timing error at the launch's engine acceleration, so the sample says nothing of f.
A_MIN = 5.0
#: Standard deviation of the friction factor before a launch [1]: the prior of the
#: filter the schedule is derived from. From 0.15 to 0.4 the nominal lock-ups move by
#: under 2 rad/s^2 (issue 9 measurements in docs/design-notes.md).
FRICTION_PRIOR_SD = 0.25
#: Standard deviation of the speed estimate at the observer's reset [rad/s]: at idle,
#: clutch open, the engine's acceleration is near zero and the TDC timing costs nothing.
SPEED_PRIOR_SD = 0.5
#: Resolution of the CAN engine speed [rad/s] (the interface's lsb is finer: a bound).
SPEED_LSB = 0.1
#: Slip rate the gentle close locks at [rad/s^2]: the no-lurch bound of issue 9.
LOCK_RATE = 20.0
#: Longest gentle close [s]: after it the clutch closes at close_rate whatever the estimate. From a
#: slip y at rest the gentle ramp takes 2 y / LOCK_RATE, so 1 s covers a residual slip of 10 rad/s
#: at t_s (the nominal launches leave at most 5.5); longer would only add heat.
GENTLE_MAX = 1.0
#: Integration step of the nominal launch [s].
NOMINAL_STEP = 1e-4
#: Longest nominal launch [s]: every breakpoint's ramp and switch lie well within it.
NOMINAL_DURATION = 1.5


@dataclass(frozen=True)
class FrictionEvent:
    """One TDC sample of the nominal launch, seen from the previous one.

    ``b``: int a dt / J_e over the interval [rad/s per unit f]; ``r``: measurement
    variance [(rad/s)^2]; ``q``: process variance of omega over the interval [(rad/s)^2].
    """

    b: float
    r: float
    q: float


@dataclass(frozen=True)
class FrictionSchedule:
    """The friction observer's constants.

    ``k_w`` and ``g_f`` [1] per update m = 0..M_LAST; ``meas_steps``: controller periods
    between a new value's arrival and its TDC instant; ``act_decay``: exp(-T / tau_a) of
    the nominal actuator lag [1]; ``act_lag`` tau_a [s]; ``f_min``, ``f_max`` [1]: the
    friction range, the inverse of the stabiliser's k_corr range.
    """

    k_w: tuple[float, ...]
    g_f: tuple[float, ...]
    meas_steps: int
    act_decay: float
    act_lag: float
    f_min: float
    f_max: float


def nominal_events(veh: Vehicle, engine_torque: float, clutch_target: float) -> list[FrictionEvent]:
    """The TDC samples of a nominal launch to ``clutch_target`` [N m] with ``engine_torque`` [N m].

    The engine starts at idle, its torque rises through the engine lag, the clutch command
    ramps at the launch rate through the actuator lag, and the slip is never closed
    (the rigid slipping engine). As in the observer, the first sample after the start only
    fixes the speed (its interval began before the observer's reset), and samples with
    a < A_MIN at their instant carry no friction information and restart the interval.
    Stops when the engine falls to the stall guard.
    """
    J_e = veh.driveline.J_e
    tau_a, tau_e = veh.plant.actuator_lag, veh.plant.engine_lag
    t_can = veh.can.period
    h = NOMINAL_STEP
    omega, crank, a, gamma_e = veh.plant.idle_speed, 0.0, 0.0, 0.0
    b = q_acc = 0.0
    first = True  # no sample since the reset yet
    out: list[FrictionEvent] = []
    for n in range(round(NOMINAL_DURATION / h)):
        t = n * h
        command = min(veh.launch.clutch_rate * t, clutch_target)
        a += (command - a) * h / tau_a
        gamma_e_rate = (engine_torque - gamma_e) / tau_e
        gamma_e += gamma_e_rate * h
        accel = (gamma_e - a) / J_e
        omega += accel * h
        b += a * h / J_e
        # The held CAN torque is on average half a period of its rise behind.
        q_acc += abs(gamma_e_rate) * (t_can / 2.0) / J_e * h
        revs = math.floor(crank / (2.0 * math.pi))
        crank += omega * h
        if math.floor(crank / (2.0 * math.pi)) > revs:
            if a >= A_MIN and not first:
                r = (t_can ** 2 / 12.0) * accel ** 2 + SPEED_LSB ** 2 / 12.0
                out.append(FrictionEvent(b=b, r=r, q=q_acc ** 2))
            b = q_acc = 0.0
            first = False
        if omega <= veh.controller.stall_guard:
            break
    return out


@dataclass(frozen=True)
class FrictionGains:
    """One update of the filter: ``k_w`` and ``g_f`` = -K_f b [1], and the standard deviation of
    f after it, ``f_sd`` [1]."""

    k_w: float
    g_f: float
    f_sd: float


def kalman_gains(events: list[FrictionEvent]) -> list[FrictionGains]:
    """The filter on [omega, f] over ``events``, from the priors above, one entry per event."""
    P = np.diag([SPEED_PRIOR_SD ** 2, FRICTION_PRIOR_SD ** 2])
    gains: list[FrictionGains] = []
    for ev in events:
        F = np.array([[1.0, -ev.b], [0.0, 1.0]])
        P = F @ P @ F.T + np.diag([ev.q, 0.0])
        K = P[:, 0] / (P[0, 0] + ev.r)
        P = P - np.outer(K, P[0, :])
        gains.append(FrictionGains(k_w=float(K[0]), g_f=float(-K[1] * ev.b), f_sd=math.sqrt(float(P[1, 1]))))
    return gains


def friction_schedule(veh: Vehicle) -> FrictionSchedule:
    """The gains per update m: medians over the launch breakpoints' nominal launches."""
    runs = [kalman_gains(nominal_events(veh, ge, gc)[: M_LAST + 1])
            for ge, gc in zip(veh.launch.engine_torque, veh.launch.clutch_torque, strict=True)]
    k_w: list[float] = []
    g_f: list[float] = []
    for m in range(M_LAST + 1):
        at_m = [run[m] for run in runs if len(run) > m]
        if at_m:
            k_w.append(float(np.median([g.k_w for g in at_m])))
            g_f.append(float(np.median([g.g_f for g in at_m])))
        else:  # no breakpoint has that many samples before the stall guard: hold the last gains
            k_w.append(k_w[-1])
            g_f.append(g_f[-1])
    T = veh.controller.period
    return FrictionSchedule(
        k_w=tuple(k_w), g_f=tuple(g_f),
        meas_steps=round((veh.can.delay + veh.can.period / 2.0) / T),
        act_decay=math.exp(-T / veh.plant.actuator_lag), act_lag=veh.plant.actuator_lag,
        f_min=1.0 / veh.stabiliser.k_corr_max, f_max=1.0 / veh.stabiliser.k_corr_min,
    )
