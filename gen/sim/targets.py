"""The lock-up targets of issue 9, checked against measured launches (``clutchgen report`` and ``make bench``).

Each target compares one measured figure with its bound; a bound is either a
number or a multiple of the standard strategy's figure on the same scenario:

* every nominal launch (20 to 100 % pedal): |dy1/dt at lock| <= 20 rad/s^2,
  |sync error| <= 30 ms, RMS(y1 - y1*) over phase 2 <= 1.5 rad/s, peak jerk
  <= 0.3 x the standard strategy's, slip time <= 0.75 x the standard's;
* every other scenario of the matrix (robustness): a clean lock-up (locked, no
  stall, no fallback), |dy1/dt at lock| <= 40 rad/s^2, peak jerk <= the
  standard's;
* the Monte Carlo: yield 100 %, p95 of |dy1/dt at lock| <= 40 rad/s^2 and p95
  of the peak jerk <= 8 m/s^3, over the optimal strategy's successful cars.

A figure that is not a number (a launch that never locked) misses its target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gen.codegen.layout import Phase
from gen.config import SYNC_TOLERANCE

if TYPE_CHECKING:  # report.py renders these checks: no import cycle at run time
    from gen.sim.montecarlo import MonteCarlo
    from gen.sim.report import MatrixRun

#: Strategy held to the targets, and the one the relative bounds refer to.
STRATEGY, BASELINE = "optimal", "standard"
#: Scenario name prefix of the nominal launches.
NOMINAL = "nominal_"

#: Nominal launches: |dy1/dt at lock| [rad/s^2], |sync error| [s] (issue 9's 30 ms, which the TDC strategy's
#: flat lock-up is sized to absorb), RMS(y1 - y1*) [rad/s].
NOMINAL_SLIP_RATE, NOMINAL_SYNC, NOMINAL_RMS = 20.0, SYNC_TOLERANCE, 1.5
#: Nominal launches, as fractions of the standard strategy's: peak jerk, slip time [1].
NOMINAL_JERK_RATIO, NOMINAL_SLIP_TIME_RATIO = 0.3, 0.75
#: Robustness scenarios: |dy1/dt at lock| [rad/s^2]; peak jerk at most the standard's (ratio 1).
ROBUST_SLIP_RATE, ROBUST_JERK_RATIO = 40.0, 1.0
#: Monte Carlo: yield [1], p95 of |dy1/dt at lock| [rad/s^2], p95 of the peak jerk [m/s^3].
MC_YIELD, MC_SLIP_RATE_P95, MC_JERK_P95 = 1.0, 40.0, 8.0


@dataclass(frozen=True)
class Check:
    """One target: ``measured`` against ``bound`` (both in ``unit``); ``at_least`` for a lower bound."""

    where: str
    what: str
    measured: float
    bound: float
    unit: str
    at_least: bool = False

    @property
    def sign(self) -> str:
        """The bound's relation, ``>=`` or ``<=``."""
        return ">=" if self.at_least else "<="

    @property
    def met(self) -> bool:
        """Within the bound (a NaN never is)."""
        if not (math.isfinite(self.measured) and math.isfinite(self.bound)):
            return False
        return self.measured >= self.bound if self.at_least else self.measured <= self.bound

    def line(self) -> str:
        """``where  what  measured unit  target <= bound  MET/MISS``."""
        mark = "MET" if self.met else "MISS"
        return (f"  {self.where:<20} {self.what:<26} {self.measured:9.3g} {self.unit:<7} "
                f"target {self.sign} {self.bound:.3g}   {mark}")


def matrix_checks(run: MatrixRun, strategy: str = STRATEGY) -> list[Check]:
    """The nominal and robustness targets over the scenarios of ``run`` for ``strategy`` (an optimal one; the
    standard strategy must be in the run too)."""
    checks: list[Check] = []
    for sc in run.scenarios:
        m: dict[str, Any] = run.metrics(strategy, sc.name)
        base: dict[str, Any] = run.metrics(BASELINE, sc.name)
        rate = abs(float(m["slip_rate_at_lock"]))
        if sc.name.startswith(NOMINAL):
            checks += [
                Check(sc.name, "|dy1/dt at lock|", rate, NOMINAL_SLIP_RATE, "rad/s^2"),
                Check(sc.name, "|sync error|", 1e3 * abs(float(m["sync_error"])), 1e3 * NOMINAL_SYNC, "ms"),
                Check(sc.name, "RMS(y1 - y1*), phase 2", float(m["y1_rms"]), NOMINAL_RMS, "rad/s"),
                Check(sc.name, "peak jerk", float(m["peak_jerk"]),
                      NOMINAL_JERK_RATIO * float(base["peak_jerk"]), "m/s^3"),
                Check(sc.name, "slip time", float(m["slip_time"]),
                      NOMINAL_SLIP_TIME_RATIO * float(base["slip_time"]), "s"),
            ]
        else:
            clean = bool(m["locked"]) and not bool(m["stalled"]) and int(m["max_phase"]) < Phase.FALLBACK
            checks += [
                Check(sc.name, "clean lock-up", float(clean), 1.0, "1", at_least=True),
                Check(sc.name, "|dy1/dt at lock|", rate, ROBUST_SLIP_RATE, "rad/s^2"),
                Check(sc.name, "peak jerk", float(m["peak_jerk"]),
                      ROBUST_JERK_RATIO * float(base["peak_jerk"]), "m/s^3"),
            ]
    return checks


def montecarlo_checks(mc: MonteCarlo) -> list[Check]:
    """The Monte Carlo targets over the optimal strategy's cars (its summary's yield and percentiles)."""
    from gen.sim.montecarlo import percentiles

    m, st = mc.metrics[STRATEGY], mc.stats[STRATEGY]
    where = f"Monte Carlo, {st.n} cars"
    # The summary's slip-rate percentiles are of the signed rate; the target is on its size.
    rate_p95 = percentiles(np.abs(m.slip_rate_at_lock[m.success]))["p95"]
    return [
        Check(where, "yield", st.yield_, MC_YIELD, "1", at_least=True),
        Check(where, "p95 |dy1/dt at lock|", rate_p95, MC_SLIP_RATE_P95, "rad/s^2"),
        Check(where, "p95 peak jerk", st.peak_jerk_m_s3["p95"], MC_JERK_P95, "m/s^3"),
    ]


def lockup_checks(run: MatrixRun, mc: MonteCarlo | None = None) -> list[Check]:
    """Every target of the scenario matrix (needs the optimal and standard strategies), then the Monte Carlo's."""
    return matrix_checks(run) + ([] if mc is None else montecarlo_checks(mc))


def summary_line(checks: list[Check]) -> str:
    """How many targets are met."""
    met = sum(c.met for c in checks)
    return f"Lock-up targets of issue 9: {met} of {len(checks)} met"


def text_lines(checks: list[Check]) -> list[str]:
    """The summary line, then one line per check, as ``make bench`` prints them."""
    return [f"  {summary_line(checks)}", *[c.line() for c in checks]]


def markdown_table(checks: list[Check]) -> str:
    """The checks as one Markdown table: where, what, measured, target, met."""
    rows = ["| where | target | measured | bound | met |", "| --- | --- | --- | --- | --- |"]
    for c in checks:
        rows.append(f"| {c.where} | {c.what.replace('|', chr(92) + '|')} | {c.measured:.3g} {c.unit} | "
                    f"{c.sign} {c.bound:.3g} {c.unit} | {'yes' if c.met else 'no'} |")
    return "\n".join(rows) + "\n"
