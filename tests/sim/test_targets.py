"""Issue 9's lock-up targets (gen.sim.targets): the bounds are the issue's, each check is the metric it names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gen.config import load_vehicle
from gen.sim import montecarlo, targets
from gen.sim.report import run_matrix
from gen.sim.simulate import SCENARIOS
from gen.sim.targets import Check, lockup_checks, montecarlo_checks

pytestmark = pytest.mark.cost(35)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
#: The nominal launches and three robustness scenarios: every kind of check, in one short matrix.
NAMES = ("nominal_p20", "nominal_p40", "nominal_p60", "nominal_p80", "nominal_p100",
         "ballast_400kg", "frames_lost_100ms", "pedal_change_phase2")


def test_the_bounds_are_the_issues() -> None:
    """Issue 9, "Targets": every nominal launch |dy1/dt at lock| <= 20 rad/s^2, |sync error| <= 30 ms,
    RMS <= 1.5 rad/s, peak jerk <= 0.3 x and slip time <= 0.75 x the standard strategy's; robustness
    |dy1/dt| <= 40 rad/s^2 and jerk never above the standard's; Monte Carlo yield 100 %, p95 of |dy1/dt|
    <= 40 rad/s^2, p95 peak jerk <= 8 m/s^3."""
    assert (targets.NOMINAL_SLIP_RATE, targets.NOMINAL_SYNC, targets.NOMINAL_RMS) == (20.0, 0.030, 1.5)
    assert (targets.NOMINAL_JERK_RATIO, targets.NOMINAL_SLIP_TIME_RATIO) == (0.3, 0.75)
    assert (targets.ROBUST_SLIP_RATE, targets.ROBUST_JERK_RATIO) == (40.0, 1.0)
    assert (targets.MC_YIELD, targets.MC_SLIP_RATE_P95, targets.MC_JERK_P95) == (1.0, 40.0, 8.0)


def test_a_figure_that_is_not_a_number_misses_and_bounds_are_inclusive() -> None:
    assert not Check("x", "y", math.nan, 1.0, "s").met
    assert not Check("x", "y", 1.0, math.nan, "s").met
    assert Check("x", "y", 1.0, 1.0, "s").met and not Check("x", "y", 1.0 + 1e-12, 1.0, "s").met
    assert Check("x", "y", 1.0, 1.0, "1", at_least=True).met and not Check("x", "y", 0.99, 1.0, "1", at_least=True).met


@pytest.mark.slow
def test_each_check_is_the_metric_it_names_against_its_bound() -> None:
    run = run_matrix(VEH, [SCENARIOS[n] for n in NAMES], strategies=("optimal", "standard"), record=False)
    checks = lockup_checks(run)
    got = {(c.where, c.what): c for c in checks}
    expected: dict[tuple[str, str], tuple[float, float, bool]] = {}
    for name in NAMES:
        m, s = run.metrics("optimal", name), run.metrics("standard", name)
        rate = abs(m["slip_rate_at_lock"])
        if name.startswith("nominal_"):
            expected[(name, "|dy1/dt at lock|")] = (rate, 20.0, False)
            expected[(name, "|sync error|")] = (abs(m["sync_error"]) * 1000.0, 30.0, False)
            expected[(name, "RMS(y1 - y1*), phase 2")] = (m["y1_rms"], 1.5, False)
            expected[(name, "peak jerk")] = (m["peak_jerk"], 0.3 * s["peak_jerk"], False)
            expected[(name, "slip time")] = (m["slip_time"], 0.75 * s["slip_time"], False)
        else:
            clean = m["locked"] and not m["stalled"] and m["max_phase"] <= 3
            expected[(name, "clean lock-up")] = (float(clean), 1.0, True)
            expected[(name, "|dy1/dt at lock|")] = (rate, 40.0, False)
            expected[(name, "peak jerk")] = (m["peak_jerk"], s["peak_jerk"], False)
    assert set(got) == set(expected) and len(checks) == len(expected)
    for key, (measured, bound, at_least) in expected.items():
        c = got[key]
        assert (c.measured, c.bound, c.at_least) == pytest.approx((measured, bound, at_least), rel=1e-12), key
        assert c.met == (measured >= bound if at_least else measured <= bound), key
    # The relative bounds follow the baseline: a standard strategy twice as rough allows twice the jerk.
    assert got[("nominal_p60", "peak jerk")].bound == pytest.approx(
        0.3 * run.metrics("standard", "nominal_p60")["peak_jerk"], rel=1e-12)


@pytest.mark.slow
def test_the_monte_carlo_checks_are_percentiles_over_the_successful_cars() -> None:
    mc = montecarlo.run(VEH, 8, 3, strategies=("optimal",))
    checks = {c.what: c for c in montecarlo_checks(mc)}
    assert len(checks) == 3 and all(c.where == "Monte Carlo, 8 cars" for c in checks.values())
    m = mc.metrics["optimal"]
    ok = m.success
    assert checks["yield"].measured == pytest.approx(ok.sum() / 8) and checks["yield"].at_least
    rates = np.abs(m.slip_rate_at_lock[ok])
    assert checks["p95 |dy1/dt at lock|"].measured == pytest.approx(float(np.percentile(rates, 95)), rel=1e-12)
    assert checks["p95 peak jerk"].measured == pytest.approx(float(np.percentile(m.peak_jerk[ok], 95)), rel=1e-12)
    assert (checks["p95 |dy1/dt at lock|"].bound, checks["p95 peak jerk"].bound) == (40.0, 8.0)
