"""The scenario matrix of issue 4: every scenario with every strategy, as one Markdown report with figures.

Each strategy runs the whole matrix as ONE vectorised fleet (one car per scenario,
:func:`gen.sim.simulate.fleet_of`): the plant steps every car at once and the C
controller steps every car in one batched call per task. The report is built in
memory ({relative path: bytes}) and written by the CLI all or nothing.

Strategies (section 1 and 4 of the paper):

* ``optimal``: the generated fixed-point C (or, for comparison, the float reference);
* ``standard``: the conventional AMT strategy, clutch torque close to the engine torque;
* ``manual``: phase 1 only, no partial reopening (Figure 4's dashed line).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gen.codegen.firmware import Firmware
from gen.config import Vehicle
from gen.sim.baselines import BASELINES
from gen.sim.simulate import (
    CONTROLLER_NAMES,
    CONTROLLERS,
    SCENARIOS,
    STRATEGIES,
    Controller,
    Scenario,
    SimResult,
    fleet_of,
    simulate,
)

__all__ = ["CONTROLLERS", "STRATEGIES"]  # defined with the scenarios, which the CLI's help lists cheaply

#: Metric columns of the report: (Metrics field, header, unit, scale, format).
COLUMNS: tuple[tuple[str, str, str, float, str], ...] = (
    ("slip_time", "slip time", "s", 1.0, "{:.3f}"),
    ("dissipated_energy", "energy", "kJ", 1e-3, "{:.2f}"),
    ("slip_rate_at_lock", "dy1/dt at lock", "rad/s^2", 1.0, "{:.0f}"),
    ("peak_jerk", "peak jerk", "m/s^3", 1.0, "{:.2f}"),
    ("oscillation", "y2 osc. p-p", "rad/s", 1.0, "{:.2f}"),
    ("shaft_oscillation", "shaft p-p", "N m", 1.0, "{:.1f}"),
    ("min_engine_speed", "min w_e", "rad/s", 1.0, "{:.1f}"),
    ("y1_rms", "RMS y1-y1*", "rad/s", 1.0, "{:.2f}"),
    ("t_sync_predicted", "sync predicted", "s", 1.0, "{:.3f}"),
    ("t_lock", "sync actual", "s", 1.0, "{:.3f}"),
    ("sync_error", "sync error", "ms", 1e3, "{:+.0f}"),
)


def strategy_names() -> str:
    """The valid strategy names, comma separated (for error messages)."""
    return ", ".join(STRATEGIES)


#: The optimal strategy with a given controller.strategy, whatever the vehicle file's: 'optimal-paper'.
OPTIMAL_WITH = "optimal-"


def other_strategy(veh: Vehicle) -> str:
    """The controller.strategy the vehicle file does not choose: 'paper' for 'tdc' and 'tdc' for 'paper'."""
    return "paper" if veh.controller.strategy == "tdc" else "tdc"


def report_strategies(veh: Vehicle) -> tuple[str, ...]:
    """The report's strategies: the three, then the optimal one with the other controller.strategy, so that
    the paper's controller and the TDC one stand side by side on the same scenarios."""
    return (*STRATEGIES, OPTIMAL_WITH + other_strategy(veh))


def strategy_label(veh: Vehicle, strategy: str) -> str:
    """How a table names a strategy: 'optimal (tdc)', 'optimal (paper)', 'standard'."""
    if strategy == "optimal":
        return f"optimal ({veh.controller.strategy})"
    if strategy.startswith(OPTIMAL_WITH):
        return f"optimal ({strategy.removeprefix(OPTIMAL_WITH)})"
    return strategy


def make_controller(veh: Vehicle, strategy: str, controller: str = "c",
                    fw: Firmware | None = None) -> tuple[Controller, Firmware | None]:
    """A controller of ``strategy`` for the vehicle, and the firmware of the vehicle file (optimal only).

    ``optimal-paper`` / ``optimal-tdc`` is the optimal strategy of the vehicle with that
    controller.strategy (the same tables; the firmware returned stays the vehicle file's)."""
    from gen.sim.hil import controller_for

    if strategy == "optimal":
        return controller_for(veh, controller, fw)
    if strategy.startswith(OPTIMAL_WITH):
        from gen.codegen.firmware import generate
        from gen.config import with_overrides

        variant = with_overrides(veh, "controller", strategy=strategy.removeprefix(OPTIMAL_WITH))
        ctrl, _ = controller_for(variant, controller, generate(variant, tables=None if fw is None else fw.tables))
        return ctrl, fw
    if strategy in BASELINES:
        return BASELINES[strategy](veh), fw
    raise ValueError(f"unknown strategy {strategy!r}: expected one of {strategy_names()}")


@dataclass(frozen=True)
class MatrixRun:
    """Every strategy over the same scenarios: one :class:`SimResult` per strategy, car i = scenario i."""

    vehicle: Vehicle
    scenarios: tuple[Scenario, ...]
    results: dict[str, SimResult]
    walls: dict[str, float]
    firmware: Firmware | None
    controller: str

    def car(self, strategy: str, scenario: str) -> dict[str, np.ndarray]:
        """The recorded trace of one scenario under one strategy (1-D arrays, with ``t``)."""
        trace = self.results[strategy].trace
        if trace is None:
            raise ValueError("the matrix was run without recording traces")
        return trace.car(self.index(scenario))

    def index(self, scenario: str) -> int:
        """Car index of a scenario."""
        return [s.name for s in self.scenarios].index(scenario)

    def metrics(self, strategy: str, scenario: str) -> dict[str, Any]:
        """The metrics of one scenario under one strategy, as plain values."""
        return self.results[strategy].metrics.car(self.index(scenario))


def run_matrix(veh: Vehicle, scenarios: Sequence[Scenario] | None = None, *,
               strategies: Sequence[str] = STRATEGIES, controller: str = "c", record: bool = True,
               fw: Firmware | None = None, progress: Callable[[int], None] | None = None,
               duration: float | None = None) -> MatrixRun:
    """Run each strategy over every scenario as one vectorised fleet; ``progress(1)`` after each strategy."""
    scs = tuple(SCENARIOS.values()) if scenarios is None else tuple(scenarios)
    fleet = fleet_of(veh, scs)
    span = max(s.duration for s in scs) if duration is None else duration
    results: dict[str, SimResult] = {}
    walls: dict[str, float] = {}
    for name in strategies:
        ctrl, fw = make_controller(veh, name, controller, fw)
        start = time.perf_counter()
        results[name] = simulate(ctrl, veh, fleet, duration=span, record=record)
        walls[name] = time.perf_counter() - start
        if progress is not None:
            progress(1)
    return MatrixRun(veh, scs, results, walls, fw, controller)


def fmt_value(value: Any, scale: float, spec: str) -> str:
    """A metric for a table cell: '-' where it does not exist (NaN)."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return spec.format(value * scale)


def outcome(m: dict[str, Any]) -> str:
    """'locked', 'STALLED' or 'NOT LOCKED'."""
    if m["stalled"]:
        return "STALLED"
    return "locked" if m["locked"] else "NOT LOCKED"


def metrics_table(run: MatrixRun, scenarios: Sequence[str] | None = None,
                  columns: Sequence[tuple[str, str, str, float, str]] = COLUMNS) -> str:
    """One Markdown table: a row per scenario and strategy, a column per metric."""
    names = [s.name for s in run.scenarios] if scenarios is None else list(scenarios)
    head = ["scenario", "strategy", "outcome", "max phase", *[f"{h} [{u}]" for _, h, u, _, _ in columns]]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for sc in names:
        for strat in run.results:
            m = run.metrics(strat, sc)
            cells = [f"`{sc}`", strategy_label(run.vehicle, strat), outcome(m), str(m["max_phase"]),
                     *[fmt_value(m[f], k, spec) for f, _, _, k, spec in columns]]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def vehicle_label(veh: Vehicle) -> str:
    """How figures name the vehicle: its name and the first 16 hex digits of its file's SHA-256."""
    return f"{veh.name}, SHA-256 {veh.sha256[:16]}"


def figures_of(run: MatrixRun, scenario: str, prefix: str = "", optimal: str = "optimal") -> dict[str, bytes]:
    """The paper's five figures for one scenario, of the optimal strategy run ``optimal`` (``optimal`` or an
    ``optimal-<controller.strategy>`` variant; needs the standard and manual strategies recorded too)."""
    from gen.sim.figures import paper_figures

    label = strategy_label(run.vehicle, optimal)
    return paper_figures(run.car(optimal, scenario), run.car("standard", scenario), run.car("manual", scenario),
                         title=f"\n({scenario}, {label}; {vehicle_label(run.vehicle)})", prefix=prefix)


def optimal_runs(run: MatrixRun) -> list[str]:
    """The optimal strategy's runs of a matrix: the vehicle's own first, then the other controller.strategy."""
    return [s for s in run.results if s == "optimal" or s.startswith(OPTIMAL_WITH)]


def build_report(run: MatrixRun, progress: Callable[[int], None] | None = None) -> dict[str, bytes]:
    """``report.md`` and ``figures/<scenario>/fig*.png`` for every scenario, in memory; the other
    controller.strategy's figures (when it ran) in ``figures/<scenario>/optimal-<strategy>/``."""
    files: dict[str, bytes] = {}
    figs: dict[str, dict[str, list[str]]] = {}
    for sc in run.scenarios:
        figs[sc.name] = {}
        for opt in optimal_runs(run):
            sub = "" if opt == "optimal" else f"{opt}/"
            made = figures_of(run, sc.name, prefix=f"figures/{sc.name}/{sub}", optimal=opt)
            files.update(made)
            figs[sc.name][strategy_label(run.vehicle, opt)] = sorted(made)
        if progress is not None:
            progress(1)
    files["report.md"] = report_markdown(run, figs).encode()
    return files


def report_markdown(run: MatrixRun, figs: dict[str, dict[str, list[str]]]) -> str:
    """The Markdown text of the report, linking the figure files ``figs`` {scenario: {strategy label: [paths]}}."""
    veh = run.vehicle
    lines = [f"# Standing-start scenario matrix: {veh.name}", ""]
    lines.append(f"Vehicle file SHA-256 `{veh.sha256}`; plant step {veh.plant.step * 1e3:g} ms, controller "
                 f"period {veh.controller.period * 1e3:g} ms, CAN delay {veh.can.delay * 1e3:g} ms, "
                 f"optimal horizon {veh.optimal.horizon:g} s. The optimal strategy runs the "
                 f"{CONTROLLER_NAMES[run.controller]}.")
    if run.firmware is not None:
        d = run.firmware.design
        lines.append(f"Observer double pole lambda = {d.observer.lam:.2f} rad/s (k1 = {d.observer.k1:.1f} 1/s, "
                     f"k2 = {d.observer.k2:.1f} N m/rad); stabiliser K_p = {d.kp:.3f} N m per rad/s.")
    # No wall time here: the same vehicle gives the same report, byte for byte (the CLI prints the times).
    lines += ["", "Each strategy ran the whole matrix as one vectorised fleet (one car per scenario).", ""]
    lines += ["## Scenarios", "", "| scenario | description |", "| --- | --- |"]
    lines += [f"| `{s.name}` | {s.description} |" for s in run.scenarios]
    lines += ["", "## Metrics", "",
              "Slip time from the first transmitted torque to lock-up; energy = integral of Gamma_c y1; "
              "dy1/dt at the plant step where the slip reaches zero; peak jerk, y2 = omega_g - omega_v and "
              "shaft torque peak-to-peak in the second after lock-up; RMS of y1 - y1*(t) over phase 2; "
              "predicted synchronisation = activation + horizon, its error = actual lock-up - predicted "
              "(the paper measured 36.9 s against 37 s predicted, -100 ms).", "",
              metrics_table(run), *_targets_section(run), "## Figures", ""]
    for sc in run.scenarios:
        lines += [f"### `{sc.name}`: {sc.description}", ""]
        for label, paths in figs.get(sc.name, {}).items():
            lines += [f"#### {label}", ""]
            lines += [f"![{p.rsplit('/', 1)[-1]}]({p})" for p in paths]
            lines.append("")
    return "\n".join(lines)


def _targets_section(run: MatrixRun) -> list[str]:
    """Issue 9's lock-up targets for the matrix's scenarios, for each optimal strategy run (none without the
    optimal and standard strategies)."""
    from gen.sim.targets import BASELINE, STRATEGY, markdown_table, matrix_checks, summary_line

    if not {STRATEGY, BASELINE} <= set(run.results):
        return []
    lines = ["## Lock-up targets", "",
             f"The targets of issue 9 on these scenarios (the Monte Carlo's are printed by `make bench`); a "
             f"relative bound is a multiple of the {BASELINE} strategy's figure.", ""]
    for strat in optimal_runs(run):
        checks = matrix_checks(run, strat)
        lines += [f"### {strategy_label(run.vehicle, strat)}", "", f"{summary_line(checks)}.", "",
                  markdown_table(checks)]
    return lines


#: Every metric of one run with its unit, in the order printed by ``clutchgen simulate``.
METRIC_UNITS: dict[str, str] = {
    "locked": "-", "stalled": "-", "max_phase": "-", "lockups": "-",
    "t_engage": "s", "t_lock": "s", "slip_time": "s", "dissipated_energy": "J",
    "slip_rate_at_lock": "rad/s^2", "peak_jerk": "m/s^3", "oscillation": "rad/s", "shaft_oscillation": "N m",
    "window_complete": "-", "min_engine_speed": "rad/s", "y1_rms": "rad/s", "t_activation": "s",
    "t_sync_predicted": "s", "sync_error": "s",
}


@dataclass(frozen=True)
class SingleRun:
    """One scenario under one strategy (``metrics``), and the figures when asked for."""

    scenario: Scenario
    strategy: str
    controller: str
    metrics: dict[str, Any]
    wall_s: float
    figures: dict[str, bytes]
    vehicle: Vehicle


def simulate_one(veh: Vehicle, scenario: str, strategy: str, controller: str = "c",
                 plot: bool = False) -> SingleRun:
    """Run one scenario with one strategy; with ``plot`` also the paper's five figures of the scenario.

    The figures show the optimal strategy against the standard one (Figure 1) and the
    no-reopening (manual) slip (Figure 4), so ``plot`` runs all three strategies on the
    scenario, the optimal one with ``controller``, whichever ``strategy`` was asked for.
    """
    sc = SCENARIOS[scenario]
    strategies = STRATEGIES if plot else (strategy,)
    run = run_matrix(veh, [sc], strategies=strategies, controller=controller, record=plot)
    figs = figures_of(run, sc.name) if plot else {}
    return SingleRun(sc, strategy, controller, run.metrics(strategy, sc.name), run.walls[strategy], figs, veh)


def metrics_text(r: SingleRun) -> str:
    """The metrics of one run as an aligned two-column table with units."""
    lines = [f"vehicle {r.vehicle.name} (SHA-256 {r.vehicle.sha256})",
             f"scenario {r.scenario.name} ({r.scenario.description}), strategy {r.strategy}"
             + (f", controller {r.controller}" if r.strategy == "optimal" else "")
             + f": {outcome(r.metrics)}; simulated in {r.wall_s:.2f} s"]
    for name, unit in METRIC_UNITS.items():
        v = r.metrics[name]
        if isinstance(v, bool):
            text = "yes" if v else "no"
        elif isinstance(v, int):
            text = str(v)
        else:
            text = "-" if not np.isfinite(v) else f"{v:.4g}"
        lines.append(f"  {name:<20} {text:>12} {unit if unit != '-' else ''}".rstrip())
    return "\n".join(lines) + "\n"


def metrics_json(r: SingleRun) -> str:
    """The metrics of one run as JSON; a metric that does not exist (NaN) is null."""
    import json

    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not np.isfinite(v) else v

    out = {"vehicle": {"name": r.vehicle.name, "sha256": r.vehicle.sha256},
           "scenario": r.scenario.name, "strategy": r.strategy,
           "controller": r.controller if r.strategy == "optimal" else None,
           "units": METRIC_UNITS, "metrics": {k: clean(r.metrics[k]) for k in METRIC_UNITS}}
    return json.dumps(out, indent=2) + "\n"
