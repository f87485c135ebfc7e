"""The friction observer's gain schedule (gen.offline.friction) against derivations from outside it.

* The update the observer applies (omega += K_w e, f -= G e / b, written out here on
  the per-sample model) must give the batch estimate: with no process noise, the Kalman filter's estimate after n
  samples is the regularised least-squares (MAP) estimate of [omega_0, f] from the
  priors and all n samples at once, computed here by numpy's lstsq.
* Noiseless samples make the filter deadbeat: after the second sample the friction
  is known (G = 1, no variance left).
* The nominal launch's samples come once a revolution, so an interval's b is bounded
  by the clutch target over the longest revolution.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gen.config import Vehicle, load_vehicle
from gen.offline import friction as fr


@pytest.fixture(scope="module")
def veh() -> Vehicle:
    """The packaged reference car."""
    return load_vehicle()


def test_the_recursive_update_equals_the_batch_estimate(veh: Vehicle) -> None:
    """Apply the schedule's gains to synthetic samples and compare with weighted least squares."""
    events = [dataclasses.replace(ev, q=0.0) for ev in fr.nominal_events(veh, 70.0, 90.0)]
    gains = fr.kalman_gains(events)
    rng = np.random.default_rng(7)
    w0_true, f_true = 84.0 + rng.normal(0.0, fr.SPEED_PRIOR_SD), 1.0 + rng.normal(0.0, fr.FRICTION_PRIOR_SD)
    B = np.cumsum([ev.b for ev in events])
    meas = w0_true - f_true * B + rng.normal(0.0, np.sqrt([ev.r for ev in events]))
    # The observer's recursion: predict with f_hat, update with the scheduled gains.
    w, f = 84.0, 1.0
    for ev, g, y in zip(events, gains, meas, strict=True):
        w -= f * ev.b
        e = y - w
        w, f = w + g.k_w * e, f - g.g_f * e / ev.b
    # Batch MAP: rows for the two priors and every sample, each divided by its standard deviation.
    rows = [[1.0 / fr.SPEED_PRIOR_SD, 0.0], [0.0, 1.0 / fr.FRICTION_PRIOR_SD]]
    rhs = [84.0 / fr.SPEED_PRIOR_SD, 1.0 / fr.FRICTION_PRIOR_SD]
    for ev, b_cum, y in zip(events, B, meas, strict=True):
        sd = math.sqrt(ev.r)
        rows.append([1.0 / sd, -b_cum / sd])
        rhs.append(y / sd)
    (w0_map, f_map), *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    assert f == pytest.approx(f_map, abs=1e-9)
    assert w == pytest.approx(w0_map - f_map * B[-1], abs=1e-7)
    # And the filter's own variance is the inverse information of the batch problem.
    info = np.array(rows).T @ np.array(rows)
    assert gains[-1].f_sd == pytest.approx(math.sqrt(np.linalg.inv(info)[1, 1]), rel=1e-9)


def test_noiseless_samples_make_the_filter_deadbeat() -> None:
    """With r = q = 0 one sample fixes the speed and the second the friction."""
    events = [fr.FrictionEvent(b=b, r=0.0, q=0.0) for b in (4.0, 15.0, 30.0)]
    gains = fr.kalman_gains(events)
    # The first sample's friction gain is the share of its variance that f explains.
    share = (4.0 * fr.FRICTION_PRIOR_SD) ** 2 / (fr.SPEED_PRIOR_SD ** 2 + (4.0 * fr.FRICTION_PRIOR_SD) ** 2)
    assert gains[0].g_f == pytest.approx(share)
    assert gains[1].g_f == pytest.approx(1.0)
    assert gains[1].f_sd == pytest.approx(0.0, abs=1e-6)  # sqrt of a variance rounded near 1e-18


def test_nominal_samples_come_once_a_revolution(veh: Vehicle) -> None:
    """Samples come at top dead centre, so an interval lasts one revolution, at most 2 pi over the
    stall guard (where the nominal launch ends), and b = int a dt / J_e is bounded by the clutch
    target over that time."""
    events = fr.nominal_events(veh, 115.0, 125.0)
    assert len(events) > fr.M_LAST  # the full pedal's launch fills the schedule
    # A revolution near idle lasts 2 pi / 84 = 75 ms; at a = 125 N m that is at most 125 * 0.075 / J_e.
    assert max(ev.b for ev in events) <= 125.0 * (2 * math.pi / veh.controller.stall_guard) / veh.driveline.J_e
    assert all(ev.r > 0.0 and ev.q >= 0.0 for ev in events)


def test_the_schedule(veh: Vehicle) -> None:
    """The reference car's figures: the friction range is the inverse of k_corr's [0.5, 2]; a new
    value's TDC lies 40 ms + 10 ms / 2 back, 9 periods of 5 ms; the 20 ms actuator lag decays by
    exp(-1/4) per period."""
    s = fr.friction_schedule(veh)
    assert len(s.k_w) == len(s.g_f) == fr.M_LAST + 1
    assert all(0.0 < k <= 1.0 for k in s.k_w) and all(0.0 < g <= 1.0 for g in s.g_f)
    # With no process noise on f, late samples weigh less and less.
    assert s.g_f[-1] < s.g_f[0] / 4
    assert (s.f_min, s.f_max) == (0.5, 2.0)
    assert s.meas_steps == 9
    assert s.act_decay == pytest.approx(math.exp(-0.25))
