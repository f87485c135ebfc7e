"""Monte Carlo launches: cars drawn from a documented dispersion, every strategy on the same draw.

The dispersion (issue 4, what no paper table shows). Each quantity is drawn
independently and uniformly over its range, the same cars for every strategy:

=====================  =====================================================  ==================
quantity               range                                                  enters as
=====================  =====================================================  ==================
vehicle inertia J_v    empty (the file's mass, ``plant.mass``) to +400 kg:    ``extra_mass``
                       J_v = (m r^2 + I_w) / i^2
clutch friction        x 0.75 .. x 1.25 of the calibrated coefficient         ``friction_factor``
shaft stiffness k      x 0.85 .. x 1.15 of ``driveline.k``                   plant ``k``
torque estimate error  -10 % .. +10 % of the engine torque                    CAN ``torque_bias``
CAN delay tau_0        30 .. 50 ms (rounded to the plant step)                CAN ``delay``
pedal level            20 % .. 100 %, the standard press of every scenario    pedal profile
clutch wear w          0 (new facings) .. 0 here; a campaign spreads it       friction x
                       over the facing life, 0 .. 1                           (1 - wear_torque_loss w)
road slope             0 .. 0 here (rise over run); a campaign may spread it  scenario ``slope``
=====================  =====================================================  ==================

Clutch wear: as the facings wear thinner the diaphragm spring works further along its
characteristic, so the clamp load at a given actuator command falls; the torque the
clutch transmits per command falls with it, by ``wear_torque_loss`` (15 %) at the end of
the facing life (w = 1), linearly in between. It multiplies the production spread of the
friction coefficient. Every range is configurable (:class:`Dispersion`, the ``[dispersion]``
table of a campaign spec); the ranges above are the defaults, those of issue 4, and the
quantities are drawn in the order of the table, so the new ones leave the earlier draws as
they were.

The controller is generated for the vehicle's nominal CAN delay (``can.delay``,
40 ms): its predictor and its torque delay line assume it, while each car's bus
has its own delay. A car succeeds (counts in the yield) when it is locked at the
end of the run without having stalled; jerk and slip-time percentiles are over
the successful cars.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from gen.codegen.firmware import Firmware
from gen.config import Vehicle
from gen.sim.metrics import Metrics
from gen.sim.simulate import Fleet, Scenario, fleet_of, press, simulate

#: Percentiles reported [%].
PERCENTILES = (5, 50, 95)
#: Simulated time per launch [s] (a car not locked by then has failed).
DURATION = 6.0


@dataclass(frozen=True)
class Dispersion:
    """Uniform ranges (low, high) of the dispersed quantities; see the module docstring."""

    extra_mass: tuple[float, float] = (0.0, 400.0)  # [kg]
    friction_factor: tuple[float, float] = (0.75, 1.25)  # [1]
    stiffness_factor: tuple[float, float] = (0.85, 1.15)  # [1]
    torque_bias: tuple[float, float] = (-0.10, 0.10)  # [1]
    can_delay: tuple[float, float] = (0.030, 0.050)  # [s]
    pedal: tuple[float, float] = (0.20, 1.00)  # [1]
    clutch_wear: tuple[float, float] = (0.0, 0.0)  # [1] share of the facing life used
    slope: tuple[float, float] = (0.0, 0.0)  # [1] rise over run
    #: Loss of clutch torque per actuator command at the end of the facing life (w = 1) [1].
    wear_torque_loss: float = 0.15

    def ranges(self) -> dict[str, tuple[float, float]]:
        """Every dispersed quantity's (low, high), in the order they are drawn."""
        return {name: getattr(self, name) for name in DRAWN}

    def rows(self) -> list[tuple[str, str, str]]:
        """(quantity, range, unit) for documentation and reports."""
        return [
            ("extra mass (ballast)", f"{self.extra_mass[0]:g} .. {self.extra_mass[1]:g}", "kg"),
            ("clutch friction factor", f"{self.friction_factor[0]:g} .. {self.friction_factor[1]:g}", "1"),
            ("shaft stiffness factor", f"{self.stiffness_factor[0]:g} .. {self.stiffness_factor[1]:g}", "1"),
            ("engine torque estimate bias", f"{self.torque_bias[0]:+g} .. {self.torque_bias[1]:+g}", "1"),
            ("CAN delay", f"{1e3 * self.can_delay[0]:g} .. {1e3 * self.can_delay[1]:g}", "ms"),
            ("pedal level", f"{self.pedal[0]:g} .. {self.pedal[1]:g}", "1"),
            ("clutch wear (share of facing life)", f"{self.clutch_wear[0]:g} .. {self.clutch_wear[1]:g}", "1"),
            ("road slope (rise over run)", f"{self.slope[0]:g} .. {self.slope[1]:g}", "1"),
        ]


#: The dispersed quantities, in the order they are drawn (a draw's fields and a spec's keys).
DRAWN = ("extra_mass", "friction_factor", "stiffness_factor", "torque_bias", "can_delay", "pedal",
         "clutch_wear", "slope")


#: The dispersion of issue 4.
DISPERSION = Dispersion()


@dataclass(frozen=True)
class Draw:
    """The dispersed quantities of every car, arrays (n,), SI units / ratios."""

    seed: int
    extra_mass: np.ndarray
    friction_factor: np.ndarray
    stiffness_factor: np.ndarray
    torque_bias: np.ndarray
    can_delay: np.ndarray
    pedal: np.ndarray
    clutch_wear: np.ndarray
    slope: np.ndarray
    wear_torque_loss: float  # [1], see Dispersion

    @property
    def n(self) -> int:
        """Number of cars."""
        return int(self.pedal.shape[0])

    @property
    def clutch_friction(self) -> np.ndarray:
        """Real over calibrated clutch torque per command: production spread times wear [1]."""
        return self.friction_factor * (1.0 - self.wear_torque_loss * self.clutch_wear)


def draw(n: int, seed: int = 0, dispersion: Dispersion = DISPERSION, stream: tuple[int, ...] = ()) -> Draw:
    """``n`` cars, each quantity uniform over its range, in the order of :data:`DRAWN`.

    The generator is ``numpy.random.default_rng(SeedSequence(seed, spawn_key=stream))``; with
    no ``stream`` that is ``default_rng(seed)``. A campaign gives every chunk its own stream
    (variant, chunk index), so a chunk's cars depend on nothing else.
    """
    if n < 1:
        raise ValueError(f"expected at least one car, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=stream))
    values = {name: rng.uniform(lo, hi, n) for name, (lo, hi) in dispersion.ranges().items()}
    return Draw(seed, **values, wear_torque_loss=dispersion.wear_torque_loss)


def fleet_of_draw(veh: Vehicle, dr: Draw) -> Fleet:
    """The fleet of a draw: one car per draw row, all pressing the pedal as every scenario does."""
    friction = dr.clutch_friction
    scs = [Scenario(f"mc{i}", "Monte Carlo car", press(float(dr.pedal[i])), extra_mass=float(dr.extra_mass[i]),
                    friction_factor=float(friction[i]), torque_bias=float(dr.torque_bias[i]),
                    slope=float(dr.slope[i]), seed=dr.seed) for i in range(dr.n)]
    fleet = fleet_of(veh, scs)
    plant = replace(fleet.plant, k=veh.driveline.k * dr.stiffness_factor)
    can = replace(fleet.can, delay=dr.can_delay.copy())
    return Fleet(plant, can, fleet.pedal_times, fleet.pedal_values)


@dataclass(frozen=True)
class StrategyStats:
    """Summary of one strategy over the draw. Percentiles are over the successful cars."""

    strategy: str
    n: int
    succeeded: int
    stalled: int
    not_locked: int
    fallback: int
    wall_s: float
    slip_time_s: dict[str, float]
    peak_jerk_m_s3: dict[str, float]
    slip_rate_at_lock_rad_s2: dict[str, float]
    dissipated_energy_kj: dict[str, float]

    @property
    def yield_(self) -> float:
        """Share of cars locked up without stall [1]."""
        return self.succeeded / self.n


def percentiles(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"p{p}": float("nan") for p in PERCENTILES}
    return {f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES}


def stats(strategy: str, m: Metrics, wall: float, fallback_phase: int = 4) -> StrategyStats:
    """The yield and the percentiles of one strategy's metrics."""
    ok = m.success
    return StrategyStats(
        strategy=strategy, n=m.n_cars, succeeded=int(ok.sum()), stalled=int(m.stalled.sum()),
        not_locked=int((~m.locked & ~m.stalled).sum()), fallback=int((m.max_phase == fallback_phase).sum()),
        wall_s=wall,
        slip_time_s=percentiles(m.slip_time[ok]),
        peak_jerk_m_s3=percentiles(m.peak_jerk[ok]),
        slip_rate_at_lock_rad_s2=percentiles(m.slip_rate_at_lock[ok]),
        dissipated_energy_kj=percentiles(1e-3 * m.dissipated_energy[ok]),
    )


@dataclass(frozen=True)
class MonteCarlo:
    """A draw, each strategy's metrics on it and their summaries."""

    draw: Draw
    metrics: dict[str, Metrics]
    stats: dict[str, StrategyStats]
    dispersion: Dispersion
    duration: float = DURATION


def run(veh: Vehicle, n: int = 1000, seed: int = 0, *, strategies: Sequence[str] = ("optimal", "standard", "manual"),
        controller: str = "c", fw: Firmware | None = None, dispersion: Dispersion = DISPERSION,
        duration: float = DURATION, progress: Callable[[int], None] | None = None) -> MonteCarlo:
    """Draw ``n`` cars and launch them with each strategy, one vectorised fleet per strategy."""
    from gen.sim.report import make_controller

    dr = draw(n, seed, dispersion)
    fleet = fleet_of_draw(veh, dr)
    metrics: dict[str, Metrics] = {}
    summary: dict[str, StrategyStats] = {}
    for name in strategies:
        ctrl, fw = make_controller(veh, name, controller, fw)
        start = time.perf_counter()
        res = simulate(ctrl, veh, fleet, duration=duration)
        wall = time.perf_counter() - start
        metrics[name] = res.metrics
        summary[name] = stats(name, res.metrics, wall)
        if progress is not None:
            progress(1)
    return MonteCarlo(dr, metrics, summary, dispersion, duration)


def _p(d: dict[str, float], spec: str) -> str:
    return " / ".join("-" if not np.isfinite(v) else spec.format(v) for v in d.values())


def summary_table(mc: MonteCarlo) -> str:
    """A Markdown table: yield, failures and p5 / p50 / p95 per strategy."""
    pct = " / ".join(f"p{p}" for p in PERCENTILES)
    head = ["strategy", "yield", "stalled", "not locked", "fallback (phase 4)", f"slip time [s] {pct}",
            f"peak jerk [m/s^3] {pct}", f"dy1/dt at lock [rad/s^2] {pct}", f"energy [kJ] {pct}"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for s in mc.stats.values():
        lines.append("| " + " | ".join([
            s.strategy, f"{100 * s.yield_:.1f} % ({s.succeeded}/{s.n})", str(s.stalled), str(s.not_locked),
            str(s.fallback) if s.strategy == "optimal" else "-",
            _p(s.slip_time_s, "{:.2f}"), _p(s.peak_jerk_m_s3, "{:.1f}"), _p(s.slip_rate_at_lock_rad_s2, "{:.0f}"),
            _p(s.dissipated_energy_kj, "{:.2f}")]) + " |")
    return "\n".join(lines) + "\n"


def histogram_png(mc: MonteCarlo, veh: Vehicle) -> bytes:
    """Histograms of slip time, peak jerk and slip rate at lock-up of the successful cars, per strategy."""
    from gen.sim.figures import histograms

    samples = {name: {"slip_time": m.slip_time[m.success], "peak_jerk": m.peak_jerk[m.success],
                      "slip_rate_at_lock": m.slip_rate_at_lock[m.success]} for name, m in mc.metrics.items()}
    labels = {"slip_time": "slip time [s]", "peak_jerk": "peak jerk in the second after lock-up [m/s^3]",
              "slip_rate_at_lock": "slip derivative at lock-up dy1/dt [rad/s^2]"}
    return histograms(samples, labels, title=f"Monte Carlo: {mc.draw.n} cars, seed {mc.draw.seed} "
                      f"({veh.name}, SHA-256 {veh.sha256[:16]})")


def draws_csv(mc: MonteCarlo, veh: Vehicle) -> str:
    """One line per car: the drawn quantities and, per strategy, success, slip time and peak jerk; the vehicle."""
    dr = mc.draw
    cols = ["car", "extra_mass_kg", "friction_factor", "stiffness_factor", "torque_bias", "can_delay_s", "pedal"]
    for name in mc.metrics:
        cols += [f"{name}_ok", f"{name}_slip_time_s", f"{name}_peak_jerk_m_s3", f"{name}_max_phase"]
    cols += ["vehicle", "vehicle_sha256"]
    lines = [",".join(cols)]
    for i in range(dr.n):
        row = [str(i), f"{dr.extra_mass[i]:.3f}", f"{dr.friction_factor[i]:.5f}", f"{dr.stiffness_factor[i]:.5f}",
               f"{dr.torque_bias[i]:+.5f}", f"{dr.can_delay[i]:.5f}", f"{dr.pedal[i]:.5f}"]
        for m in mc.metrics.values():
            row += [str(int(m.success[i])), f"{m.slip_time[i]:.4f}", f"{m.peak_jerk[i]:.3f}", str(int(m.max_phase[i]))]
        row += [veh.name.replace(",", " "), veh.sha256]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def summary_json(mc: MonteCarlo, veh: Vehicle) -> str:
    """The vehicle, the summaries and the dispersion as JSON (sorted keys, stable)."""
    out: dict[str, Any] = {"vehicle": {"name": veh.name, "sha256": veh.sha256},
                           "n": mc.draw.n, "seed": mc.draw.seed, "duration_s": mc.duration,
                           "dispersion": asdict(mc.dispersion),
                           "strategies": {}}
    for name, s in mc.stats.items():
        d = asdict(s)
        d["yield"] = s.yield_
        out["strategies"][name] = d
    return json.dumps(out, indent=2, sort_keys=True, allow_nan=True) + "\n"


def output_files(mc: MonteCarlo, veh: Vehicle) -> dict[str, bytes]:
    """``montecarlo.md``, ``summary.json``, ``cars.csv`` and ``histograms.png``."""
    rows = "\n".join(f"| {q} | {r} | {u} |" for q, r, u in mc.dispersion.rows())
    md = (f"# Monte Carlo launches: {veh.name}\n\nVehicle file SHA-256 `{veh.sha256}`.\n\n"
          f"{mc.draw.n} cars, seed {mc.draw.seed}, each quantity uniform "
          f"over its range, the same cars for every strategy. The optimal controller is generated for the nominal "
          f"CAN delay of {1e3 * veh.can.delay:g} ms.\n\n| quantity | range | unit |\n| --- | --- | --- |\n{rows}\n\n"
          f"Yield: locked up without stall within {mc.duration:g} s. Percentiles over the successful cars.\n\n"
          f"{summary_table(mc)}\n![histograms](histograms.png)\n")
    return {"montecarlo.md": md.encode(), "summary.json": summary_json(mc, veh).encode(),
            "cars.csv": draws_csv(mc, veh).encode(), "histograms.png": histogram_png(mc, veh)}
