"""``make bench`` (``clutchgen bench``): timings of the pipeline against their targets.

A benchmark, not a test: it prints, it never fails the build. It is a list of
sections, :data:`SECTIONS`, each a ``(name, callable)`` whose callable returns
the lines to print. Another stage adds its own with the :func:`section`
decorator::

    @section("simulator: 100 standing starts")
    def _simulator() -> list[str]:
        ...
        return [verdict("wall time", seconds, target_s=2.0)]

Targets are those of the issue, on the project's 2-core machine.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gen.config import Vehicle

#: The sections, in the order printed.
SECTIONS: list[tuple[str, Callable[[], list[str]]]] = []
#: Repetitions of each timed sweep; the median is compared with the target.
REPEATS = 5
#: Targets [s].
TARGET_SWEEP_S = 0.3
TARGET_SWEEP_1MS_S = 3.0
TARGET_FIRMWARE_S = 5.0


def section(name: str) -> Callable[[Callable[[], list[str]]], Callable[[], list[str]]]:
    """Register a section under ``name``, appended after the existing ones."""

    def register(fn: Callable[[], list[str]]) -> Callable[[], list[str]]:
        SECTIONS.append((name, fn))
        return fn

    return register


def verdict(label: str, seconds: float, target_s: float | None = None) -> str:
    """One line: a time [s], its target and PASS/MISS (or no target)."""
    if target_s is None:
        return f"  {label:<52} {seconds:9.3f} s"
    mark = "PASS" if seconds <= target_s else "MISS"
    return f"  {label:<52} {seconds:9.3f} s   target <= {target_s:g} s   {mark}"


def _timed_sweep(veh: Vehicle, rebuild: bool = False) -> tuple[float, list[float], list[float]]:
    """One sweep: (wall [s], Clarabel solve time per point [s], wall per point [s])."""
    from gen.offline.tables import sweep

    stamps: list[float] = []
    start = time.perf_counter()
    _, stats = sweep(veh, progress=lambda _n: stamps.append(time.perf_counter()), rebuild=rebuild)
    per_point = [b - a for a, b in zip([start, *stamps[:-1]], stamps, strict=True)]
    return stats.wall, [float(t) for t in stats.solve_times], per_point


def _sweep_lines(veh: Vehicle, target_s: float | None, rebuild: bool = False) -> list[str]:
    runs = [_timed_sweep(veh, rebuild) for _ in range(REPEATS)]
    walls = [r[0] for r in runs]
    solve = runs[-1][1]
    point = runs[-1][2]
    n = len(solve)
    what = "build + solve + verify" if rebuild else "solve + verify"
    first = "" if rebuild else " (the first includes the DPP compilation)"
    return [
        verdict(f"sweep wall time, median of {REPEATS}", statistics.median(walls), target_s),
        f"  {'runs (best ' + format(min(walls), '.3f') + ' s)':<52} " + ", ".join(f"{w:.3f}" for w in walls) + " s",
        f"  {'QPs':<52} {n:9d}",
        f"  {'Clarabel solve time per QP, mean / max':<52} {1e3 * statistics.fmean(solve):9.3f} / "
        f"{1e3 * max(solve):.3f} ms",
        f"  {f'wall time per point ({what}), mean / max':<52} {1e3 * statistics.fmean(point):9.3f} / "
        f"{1e3 * max(point):.3f} ms{first}",
    ]


@section("default grid, problem compiled once (DPP)")
def _default_compiled_once() -> list[str]:
    from gen.config import load_vehicle

    veh = load_vehicle(None)
    n = veh.optimal.N
    head = f"  {veh.grid.gamma_e0.samples} x {veh.grid.dgamma_c.samples} grid, N = {n}, dt = {veh.optimal.dt:g} s"
    return [head, *_sweep_lines(veh, TARGET_SWEEP_S)]


@section("default grid, problem rebuilt at every point")
def _default_rebuilt() -> list[str]:
    from gen.config import load_vehicle

    return [*_sweep_lines(load_vehicle(None), None, rebuild=True),
            "  (for comparison: what canonicalising once with cvxpy Parameters saves)"]


@section("default grid at dt = 1 ms (N = 600), compiled once")
def _default_1ms() -> list[str]:
    from gen.config import load_vehicle, with_overrides

    # This section times the sweep, not a firmware: N = 600 tables (169 KiB at 16 bits) would be refused by
    # the default 64 KiB flash budget before any solve, so the budget is raised to the plausible range's top.
    veh = with_overrides(load_vehicle(None), "fixedpoint", flash_budget=4096.0)
    veh = with_overrides(veh, "optimal", dt=0.001)
    return [f"  N = {veh.optimal.N}", *_sweep_lines(veh, TARGET_SWEEP_1MS_S)]


def _clutchgen() -> Path:
    """The console script next to this interpreter (the project's .venv/bin/clutchgen)."""
    here = Path(sys.executable).parent / "clutchgen"
    found = shutil.which("clutchgen")
    return here if here.exists() else Path(found or "clutchgen")


def has_subcommand(name: str) -> bool:
    """Whether ``clutchgen --help`` lists the subcommand ``name``."""
    proc = subprocess.run([str(_clutchgen()), "--help"], capture_output=True, text=True, check=False)
    return proc.returncode == 0 and any(line.split()[:1] == [name] for line in proc.stdout.splitlines())


@section("make firmware end to end (clutchgen firmware --out <tmpdir>)")
def _firmware() -> list[str]:
    if not has_subcommand("firmware"):
        return ["  skipped: `clutchgen firmware` does not exist yet"]
    with tempfile.TemporaryDirectory(prefix="clutchgen-bench-") as tmp:
        out = Path(tmp) / "firmware"
        start = time.perf_counter()
        proc = subprocess.run([str(_clutchgen()), "firmware", "--out", str(out)],
                              capture_output=True, text=True, check=False)
        wall = time.perf_counter() - start
    if proc.returncode != 0:
        return [f"  FAILED (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:] or ''}"]
    return [verdict("wall time, console script start to exit", wall, TARGET_FIRMWARE_S)]


def _on_reference_firmware(tools: tuple[str, ...], measure: Callable[[Path, Path, Any, Any], list[str]],
                           strategies: tuple[str, ...] | None = None) -> list[str]:
    """measure(firmware folder, work folder, spec, vehicle) on the reference vehicle's firmware, once for each
    controller.strategy of its calibration (or of ``strategies``), written to a temporary folder; a skip line
    when one of the tools is not installed."""
    from gen.codegen.firmware import generate
    from gen.codegen.friction_spec import STRATEGIES
    from gen.config import load_vehicle, with_overrides
    from gen.output import write_tree_atomic

    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        return [f"  skipped: {', '.join(missing)} not installed"]
    lines: list[str] = []
    for strategy in STRATEGIES if strategies is None else strategies:
        veh = with_overrides(load_vehicle(None), "controller", strategy=strategy)
        fw = generate(veh)
        with tempfile.TemporaryDirectory(prefix="clutchgen-bench-") as tmp:
            write_tree_atomic(Path(tmp) / "firmware", fw.files)
            lines += [f"  calibration with controller.strategy = {strategy!r}:",
                      *measure(Path(tmp) / "firmware", Path(tmp) / "work", fw.spec, veh)]
    return lines


@section("clutch_ctrl_step instructions per phase on the Cortex-M4 and M0 code (unicorn, issue 11)")
def _target_instructions() -> list[str]:
    from gen.checks import cost
    from gen.checks.emulate import emulate

    def measure(fw_dir: Path, work: Path, spec: Any, veh: Any) -> list[str]:
        lines = [f"  scripted standing starts at {cost.launches_text(cost.EMU_LAUNCHES)}, "
                 "replayed on the targets' objects"]
        for em in emulate(fw_dir, work, spec, veh).values():
            lines += em.lines()
        return lines

    return _on_reference_firmware(("gcc", "arm-none-eabi-gcc"), measure)


@section("clutch_ctrl_step instructions per phase (valgrind callgrind, x86 host build: a second opinion)")
def _step_instructions() -> list[str]:
    from gen.checks import cost
    from gen.codegen.toolchain import STRICT_FLAGS

    def measure(fw_dir: Path, work: Path, spec: Any, veh: Any) -> list[str]:
        steps = cost.callgrind_steps(fw_dir, work, spec, veh)
        return [f"  gcc {' '.join(STRICT_FLAGS)}, x86-64 instructions counted inside clutch_ctrl_step",
                f"  scripted standing starts at {cost.launches_text()} ({len(steps)} steps, one callgrind dump "
                "per call)", *cost.cost_lines(steps)]

    return _on_reference_firmware(("gcc", "valgrind"), measure)


#: Simulator targets [s] (issue 4): the whole report matrix, and 1000 Monte Carlo cars.
TARGET_MATRIX_S = 60.0
TARGET_MONTECARLO_S = 60.0


@section("simulator: host-in-the-loop launches with the generated C (issue 4)")
def _simulator() -> list[str]:
    from gen.config import load_vehicle
    from gen.sim import montecarlo
    from gen.sim.hil import controller_for
    from gen.sim.report import build_report, run_matrix
    from gen.sim.simulate import SCENARIOS, run_scenario
    from gen.sim.targets import lockup_checks, text_lines

    veh = load_vehicle(None)
    start = time.perf_counter()
    ctrl, fw = controller_for(veh)
    setup = time.perf_counter() - start
    walls = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        res = run_scenario(ctrl, veh, "nominal_p40")
        walls.append(time.perf_counter() - start)
    lines = [
        verdict("firmware generation + C build (cached) for the C controller", setup),
        verdict(f"one standing start, C controller, median of {REPEATS}", statistics.median(walls)),
        f"  {'  simulated':<52} {res.t_end:9.3f} s of launch ({res.t_end / veh.plant.step:.0f} plant steps, "
        f"{res.t_end / veh.controller.period:.0f} C steps)",
    ]
    start = time.perf_counter()
    run = run_matrix(veh, fw=fw)
    sim = time.perf_counter() - start
    start = time.perf_counter()
    files = build_report(run)
    figs = time.perf_counter() - start
    lines += [
        verdict(f"report matrix: {len(SCENARIOS)} scenarios x {len(run.results)} strategies, simulation", sim,
                TARGET_MATRIX_S),
        *[f"  {'  ' + name + ' (one fleet of ' + str(len(SCENARIOS)) + ' cars)':<52} {w:9.3f} s"
          for name, w in run.walls.items()],
        verdict(f"report figures ({len(files) - 1} PNGs) and Markdown", figs),
        verdict("report matrix, simulation + figures", sim + figs, TARGET_MATRIX_S),
    ]
    start = time.perf_counter()
    mc = montecarlo.run(veh, 1000, 0, fw=fw)
    total = time.perf_counter() - start
    for name, st in mc.stats.items():
        target = TARGET_MONTECARLO_S if name == "optimal" else None
        lines.append(verdict(f"1000-car Monte Carlo, {name} (yield {100 * st.yield_:.1f} %)", st.wall_s, target))
    lines.append(verdict("1000-car Monte Carlo, all three strategies", total, TARGET_MONTECARLO_S))
    checks = lockup_checks(run, mc)
    lines += ["", f"  controller.strategy = {veh.controller.strategy!r}", *text_lines(checks)]
    return lines


@section("issue 9: the other controller.strategy of the generated C (the default's is above), lock-up targets")
def _other_strategy() -> list[str]:
    from gen.config import load_vehicle, with_overrides
    from gen.sim import montecarlo
    from gen.sim.report import other_strategy, run_matrix
    from gen.sim.targets import lockup_checks, text_lines

    veh = load_vehicle(None)
    veh = with_overrides(veh, "controller", strategy=other_strategy(veh))
    start = time.perf_counter()
    run = run_matrix(veh, strategies=("optimal", "standard"))
    mc = montecarlo.run(veh, 1000, 0, strategies=("optimal",))
    wall = time.perf_counter() - start
    checks = lockup_checks(run, mc)
    return [f"  controller.strategy = {veh.controller.strategy!r}",
            verdict("report matrix and 1000-car Monte Carlo, C controller", wall), "", *text_lines(checks)]


#: The sign-off campaign of issue 14: 20 variants x 10^5 cars x 3 strategies [launches].
SIGN_OFF_LAUNCHES = 6_000_000
#: Cars per chunk of the timed Dask runs, and the two chunk sizes of the per-chunk fit.
BENCH_CHUNK_CARS = 50
FIT_CARS = (100, 1000)


@section("campaign: launches on Dask (issue 14)")
def _campaign() -> list[str]:
    import dataclasses

    from gen.campaign.chunks import chunk_table
    from gen.campaign.runner import jobs, run_campaign
    from gen.campaign.spec import CHUNK_CARS, EXAMPLE, parse_spec

    base = parse_spec(EXAMPLE, "example")
    one = dataclasses.replace(base, variants=base.variants[:1], chunk_cars=BENCH_CHUNK_CARS)
    job = jobs(one)[0]
    chunk_table(dataclasses.replace(job, cars=1, chunk_cars=1), 0)  # compile the C once in this process
    fit, cpu = [], []
    for n in FIT_CARS:
        start, cpu0 = time.perf_counter(), time.process_time()
        chunk_table(dataclasses.replace(job, cars=n, chunk_cars=n), 0)
        fit.append(time.perf_counter() - start)
        cpu.append(time.process_time() - cpu0)
    # The fit is on CPU time: on a shared machine the wall time measures the other users too.
    per_car = (cpu[1] - cpu[0]) / (FIT_CARS[1] - FIT_CARS[0])  # [s] per car, every strategy
    fixed = cpu[0] - per_car * FIT_CARS[0]  # [s] per chunk
    k = len(one.strategies)
    lines = [verdict(f"one chunk of {n} cars x {k} strategies: wall (CPU {c:.3f} s)", t)
             for n, t, c in zip(FIT_CARS, fit, cpu, strict=True)]
    lines += [f"  {'  fit CPU = a + b n: fixed part a per chunk':<52} {fixed:9.3f} s",
              f"  {'  marginal part b per launch':<52} {1e3 * per_car / k:9.3f} ms"]
    rates, cpu_rates, overheads = {}, {}, {}
    for workers in (1, 2):
        spec = one.with_cars(2 * workers * BENCH_CHUNK_CARS)
        with tempfile.TemporaryDirectory() as tmp:
            run = run_campaign(spec, Path(tmp) / "c", workers=workers, summarise=False)
        launches = spec.cars * k
        rates[workers] = launches / run.compute_s / workers
        cpu_rates[workers] = launches / sum(run.chunk_cpu_seconds)
        overhead = overheads[workers] = (run.compute_s * workers - sum(run.chunk_seconds)) / len(run.computed)
        lines += [verdict(f"{workers} worker(s): {len(run.computed)} chunks, {launches} launches", run.compute_s),
                  f"  {'  launches per second per core (wall)':<52} {rates[workers]:9.2f}",
                  f"  {'  launches per CPU second in the tasks':<52} {cpu_rates[workers]:9.2f}",
                  verdict("  Dask + Parquet overhead per chunk (beyond the task)", overhead),
                  verdict("  starting the LocalCluster", run.cluster_s)]
    eff = cpu_rates[2] / cpu_rates[1]  # what two workers cost each other (memory, caches), load aside
    lines += [f"  {'scaling efficiency 1 -> 2 workers, wall':<52} {100 * rates[2] / rates[1]:9.1f} %",
              f"  {'scaling efficiency 1 -> 2 workers, CPU':<52} {100 * eff:9.1f} %"]
    # The sign-off in chunks of the default size on dedicated cores: each costs the fitted CPU a + b n plus
    # the Dask overhead, and the chunks spread over every core of N machines at the measured efficiency.
    chunk = fixed + per_car * CHUNK_CARS + overheads[1]
    chunks = SIGN_OFF_LAUNCHES / (k * CHUNK_CARS)
    lines.append(f"  {f'one chunk of {CHUNK_CARS} cars x {k} (fit + overhead)':<52} {chunk:9.3f} s")
    for n in (1, 10, 50):
        hours = chunks * chunk / (2 * n * eff) / 3600
        lines.append(f"  {f'projection: 6e6 launches on {n} such 2-core machines':<52} {hours:9.2f} h")
    return lines


#: Simulated time of the FMU benchmark's launch [s] (issue 13).
FMU_LAUNCH_S = 4.0


@section(f"FMU: a {FMU_LAUNCH_S:g} s launch through the FMI 2.0 co-simulation FMU and the cffi controller (issue 13)")
def _fmu() -> list[str]:
    import json

    import numpy as np
    from fmpy import simulate_fmu

    from gen.config import load_vehicle
    from gen.interop.fmu import build_fmu
    from gen.interop.record import RecordingController
    from gen.sim.hil import controller_for
    from gen.sim.simulate import run_scenario

    veh = load_vehicle(None)
    ctrl, fw = controller_for(veh)
    start = time.perf_counter()
    data = build_fmu(fw.files)
    build = time.perf_counter() - start
    # The inputs of a closed-loop launch (pedal 40 %) as the C saw them, every controller period, replayed
    # open loop into both.
    rec = RecordingController(ctrl)
    run_scenario(rec, veh, "nominal_p40", duration=FMU_LAUNCH_S, stop_when_settled=False)
    names = [s["name"] for s in json.loads(fw.files["interface.json"])["inputs"]]
    inputs = {name: np.array([row[name][0] for row in rec.inputs]) for name in names}
    n, period = len(inputs[names[0]]), veh.controller.period
    signals = np.zeros(n, dtype=[("time", np.float64)] + [(name, np.float64) for name in names])
    signals["time"] = np.arange(n) * period
    for name in names:
        signals[name] = inputs[name]
    with tempfile.TemporaryDirectory(prefix="clutchgen-bench-") as tmp:
        path = Path(tmp) / "clutch_ctrl.fmu"
        path.write_bytes(data)
        fmu_walls = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            simulate_fmu(str(path), stop_time=n * period, output_interval=period, input=signals,
                         output=["clutch_torque_cmd", "phase"], fmi_type="CoSimulation")
            fmu_walls.append(time.perf_counter() - start)
    c_walls = []
    for _ in range(REPEATS):
        ctrl.reset(1)
        start = time.perf_counter()
        for k in range(n):
            ctrl.step(*(inputs[name][k : k + 1] for name in names))
        c_walls.append(time.perf_counter() - start)
    fmu_s, c_s = statistics.median(fmu_walls), statistics.median(c_walls)
    sim_s = n * period
    return [
        verdict("FMU build (render, gcc, zip)", build),
        f"  {n} controller periods ({sim_s:g} s of launch) on the inputs of a closed-loop nominal_p40 launch, "
        f"median of {REPEATS}",
        verdict(f"FMU, fmpy.simulate_fmu: {sim_s / fmu_s:.0f} x real time", fmu_s),
        verdict(f"cffi controller, CController.step: {sim_s / c_s:.0f} x real time", c_s),
    ]


#: Frama-C Eva over the reference firmware, one machdep [s].
TARGET_PROOF_S = 120.0


@section("Frama-C Eva from any state over the reference firmware (make prove), per machdep")
def _proof() -> list[str]:
    from gen.checks.prove import prove
    from gen.config import load_vehicle

    def measure(fw_dir: Path, work: Path, spec: Any, veh: Any) -> list[str]:
        lines = []
        for machdep in ("x86_64", "x86_32", "x86_16"):
            r = prove(fw_dir, work / machdep, machdep=machdep)
            state = "completed" if r.completed else "did not complete"
            lines.append(verdict(f"Eva, {machdep}: {state}, {len(r.alarms)} alarms", r.seconds, TARGET_PROOF_S))
        return lines

    # The reference vehicle's own calibration, the firmware `make prove` proves.
    return _on_reference_firmware(("frama-c",), measure, (load_vehicle(None).controller.strategy,))


@section("mutation (the last `make mutate`, from build/)")
def _mutation() -> list[str]:
    import json

    curated = Path("build") / "mutation.json"
    mutmut = Path("build") / "mutmut-score.json"  # written by tests/mutation/mutmut_score.py
    lines = []
    if curated.is_file():
        d = json.loads(curated.read_text())
        survivors = [k for k, (status, _) in d["results"].items() if status != "killed"]
        lines.append(f"  curated mutants killed: {d['killed']}/{d['total']}"
                     + (f" (not killed: {', '.join(survivors)})" if survivors else ""))
    else:
        lines.append("  curated mutants: not measured here (run make mutate)")
    if mutmut.is_file():
        s = json.loads(mutmut.read_text())
        lines.append(f"  mutmut (model, design, quantise): {s['killed']}/{s['tested']} killed, {s['score']:.1f} % "
                     f"({s['equivalent']} equivalent mutants excluded; target 90 %)"
                     + (f"; unexplained survivors: {', '.join(s['survivors'])}" if s["survivors"] else ""))
    else:
        lines.append("  mutmut: not measured here (run make mutate)")
    return lines


def run_all(say: Callable[[str], None]) -> int:
    """Run every section and pass its lines to say (``clutchgen bench`` prints them); returns 0."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    say(f"clutchgen bench: python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average {load}")
    say("(a busy machine inflates the times: compare the best run with the median)")
    for name, fn in SECTIONS:
        say(f"\n{name}")
        try:
            lines = fn()
        except Exception as exc:  # a broken section must not hide the others
            lines = [f"  ERROR: {type(exc).__name__}: {exc}"]
        for line in lines:
            say(line)
    return 0
