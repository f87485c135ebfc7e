"""The friction observer (gen.twins.friction.FrictionObserver) on an engine that is exactly its model.

The engine here is J_e omega' = Gamma_e - f a with a the command through the nominal
first-order lag, integrated exactly over each period (the same ZOH as the observer's, so
nothing but the unknown f and the initial speed separates the two), and each sample is
the true speed of the instant ``meas_steps`` periods before it arrives. The observer must
then find f and the current speed; a sample compared with the estimate of another
instant, or a correction not carried forward to the later estimates, leaves a bias.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from gen.config import Vehicle, load_vehicle
from gen.offline import friction as fr
from gen.offline.friction import friction_schedule
from gen.twins.friction import FrictionObserver, lock_ramp


@pytest.fixture(scope="module")
def veh() -> Vehicle:
    """The packaged reference car."""
    return load_vehicle()


@pytest.mark.parametrize("f_true", [0.8, 1.15])
def test_the_observer_recovers_a_model_exact_engine(veh: Vehicle, f_true: float) -> None:
    sched = friction_schedule(veh)
    obs = FrictionObserver(veh, sched)
    T, J_e, tau = veh.controller.period, veh.driveline.J_e, veh.plant.actuator_lag
    decay = math.exp(-T / tau)
    omega, a = 84.0, 0.0
    obs.reset(omega + 1.0)  # a speed estimate 1 rad/s off, f_hat = 1
    true_speed = []
    per_revolution = 15  # one sample every 75 ms, a revolution near idle
    for n in range(400):
        command, gamma_e = min(400.0 * n * T, 100.0), 110.0  # [N m]
        int_a = command * T + (a - command) * tau * (1.0 - decay)
        a = a * decay + command * (1.0 - decay)
        omega += (gamma_e * T - f_true * int_a) / J_e
        obs.propagate(command, gamma_e)
        true_speed.append(omega)
        if n % per_revolution == 0 and n >= sched.meas_steps:
            obs.sample(true_speed[-1 - sched.meas_steps])
    assert obs.m > 10
    assert obs.f == pytest.approx(f_true, abs=1e-3)
    assert obs.omega == pytest.approx(omega, abs=0.05)


def test_the_observer_is_the_batch_estimate_of_its_samples(veh: Vehicle) -> None:
    """With the filter's own gains for this very sample sequence, the observer's recursion must
    give the regularised least-squares estimate of [omega(t_0), f] from all the samples at once:
    the prior (the first sample's speed, which the reset takes, +- SPEED_PRIOR_SD, and
    f = 1 +- FRICTION_PRIOR_SD), the model
    omega(t_j) = omega(t_0) + Gamma_e (t_j - t_0) / J_e - f (S_j - S_0), S = int a dt / J_e, and
    the samples. Any slip in the history's indexing, the carry-forward or the actuator integral
    breaks the equality."""
    sched0 = friction_schedule(veh)
    T, J_e, tau = veh.controller.period, veh.driveline.J_e, veh.plant.actuator_lag
    D, decay, f_true, gamma_e, r = sched0.meas_steps, math.exp(-T / tau), 1.1, 110.0, 0.04
    # The plant, sampled: true speed and S at every period end.
    omega, a, S = 84.0, 0.0, 0.0
    speeds, S_of, commands = [], [], []
    for n in range(240):
        command = min(10.0 + 400.0 * n * T, 100.0)
        int_a = command * T + (a - command) * tau * (1.0 - decay)
        a = a * decay + command * (1.0 - decay)
        omega += (gamma_e * T - f_true * int_a) / J_e
        S += int_a / J_e
        speeds.append(omega)
        S_of.append(S)
        commands.append(command)
    arrivals = list(range(D, 240, 15))
    instants = [n - D for n in arrivals]  # the period each sample's value belongs to
    noise = [0.3 * math.sin(1.7 * j) for j in range(len(instants))]  # any deterministic noise
    samples = [speeds[i] + v for i, v in zip(instants, noise, strict=True)]
    # The filter's gains for these intervals (the first sample is the reset's, for the speed alone).
    events = [fr.FrictionEvent(b=S_of[i] - S_of[h], r=r, q=0.0) for h, i in itertools.pairwise(instants)]
    gains = fr.kalman_gains(events)[: fr.M_LAST + 1]
    sched = dataclasses.replace(sched0, k_w=tuple(g.k_w for g in gains), g_f=tuple(g.g_f for g in gains))
    obs = FrictionObserver(veh, sched)
    obs.reset(84.0)
    used = len(gains) + 1
    for n in range(arrivals[used - 1] + 1):
        obs.propagate(commands[n], gamma_e)
        if n in arrivals[:used]:
            obs.sample(samples[arrivals.index(n)])
    # Batch: unknowns [omega(t_0), f]; rows scaled by their standard deviations.
    t0, S0 = instants[0], S_of[instants[0]]
    rows = [[1.0 / fr.SPEED_PRIOR_SD, 0.0], [0.0, 1.0 / fr.FRICTION_PRIOR_SD]]
    rhs = [samples[0] / fr.SPEED_PRIOR_SD, 1.0 / fr.FRICTION_PRIOR_SD]
    for j in range(1, used):
        i = instants[j]
        rows.append([1.0 / math.sqrt(r), -(S_of[i] - S0) / math.sqrt(r)])
        rhs.append((samples[j] - gamma_e * (i - t0) * T / J_e) / math.sqrt(r))
    (w0, f), *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    now = arrivals[used - 1]
    assert obs.f == pytest.approx(f, abs=1e-9)
    assert obs.omega == pytest.approx(w0 + gamma_e * (now - t0) * T / J_e - f * (S_of[now] - S0), abs=1e-7)


@pytest.mark.parametrize(("slip", "slip_rate", "lock"), [
    (5.0, 0.0, 20.0), (5.0, -60.0, 20.0), (2.0, 15.0, 20.0), (0.5, -10.0, 20.0),
    # rising faster than the lock rate: no ramp reaches 20; the ramp closes, locking at sqrt(2 v^2 - a^2)
    (5.0, 30.0, math.sqrt(2 * 30.0**2 - 20.0**2)),
])
def test_the_gentle_ramp_locks_at_the_lock_rate(slip: float, slip_rate: float, lock: float) -> None:
    """Integrate J_s y'' = -ramp from (slip, slip_rate) until the slip reaches zero: the rate there
    must be -20 rad/s^2, whichever way the ramp goes (it opens the clutch when the slip already
    falls faster), or the closing compromise when no ramp can give 20."""
    J_s, h = 0.123, 1e-5
    ramp = lock_ramp(slip, slip_rate, J_s, 20.0)
    assert ramp > 0.0 or slip_rate < -20.0  # it opens only a slip falling faster than the lock rate
    y, v = slip, slip_rate
    while y > 0.0:
        v_next = v - ramp / J_s * h
        y += 0.5 * (v + v_next) * h
        v = v_next
    assert v == pytest.approx(-lock, abs=1e-2)
