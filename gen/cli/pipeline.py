"""The pipeline's subcommands: tables, firmware, simulate, montecarlo, report and campaign."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from gen.cli.common import add_common, choice, commit_outputs, output_targets, progress, say, updater, vehicle
from gen.errors import UserError
from gen.interrupt import checkpoint

#: Default simulated time of a Monte Carlo launch [s] (gen.sim.montecarlo.DURATION, kept here so that
#: building the parser imports nothing heavy).
DURATION_S = 6.0


def cmd_tables(args: argparse.Namespace) -> int:
    """Solve the grid and write tables.npz (and the PNG families with --plot)."""
    if args.out is None and args.plot is None:
        raise UserError("clutchgen tables", "--out", "expected --out FILE and/or --plot DIR")
    veh = vehicle(args, "tables")  # validate the input before the heavy imports below
    targets = output_targets(args, ("out", "--out", False), ("plot", "--plot", True))

    from gen.offline.tables import plot_families, sweep, to_npz_bytes
    from gen.output import with_manifest

    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with progress(points, "QP sweep", args.quiet) as bar:
        tab, stats = sweep(veh, progress=updater(bar))
    # Everything is computed before anything is written, and then all of it at once.
    contents: list[bytes | dict[str, bytes]] = []
    for t in targets:
        if t.folder:
            contents.append(with_manifest(plot_families(tab, t.path), (veh.name, veh.sha256)))
        else:
            contents.append(to_npz_bytes(tab))
    commit_outputs(args, list(zip(targets, contents, strict=True)))
    ne, nc, n = tab.shape
    say(args, f"{veh.name}: {points} QPs solved and verified in {stats.wall:.3f} s; "
         f"tables {ne} x {nc} x {n} = {ne * nc * n} samples each")
    return 0


def cmd_firmware(args: argparse.Namespace) -> int:
    """Generate the firmware package into --out, all or nothing."""
    veh = vehicle(args, "firmware")
    targets = output_targets(args, ("out", "--out", True))

    from gen.codegen.firmware import apply_options, generate, summary

    veh = apply_options(veh, args.word_length, args.table_layout)
    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with progress(points, "QP sweep", args.quiet) as bar:
        fw = generate(veh, progress=updater(bar))
    commit_outputs(args, [(targets[0], fw.files)])
    if not args.quiet:
        for line in summary(fw):
            print(line)
        print(f"wrote {len(fw.files)} files to {args.out}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """One standing start: print its metrics (table or JSON); --plot writes the paper's figures."""
    from gen.sim.simulate import CONTROLLERS, SCENARIOS, STRATEGIES

    choice(args.scenario, list(SCENARIOS), "simulate", "--scenario")
    choice(args.strategy, STRATEGIES, "simulate", "--strategy")
    choice(args.controller, CONTROLLERS, "simulate", "--controller")
    veh = vehicle(args)
    targets = output_targets(args, ("plot", "--plot", True), ("mdf", "--mdf", False))

    from gen.output import with_manifest
    from gen.sim.report import metrics_json, metrics_text, simulate_one

    if args.mdf is None:
        run = simulate_one(veh, args.scenario, args.strategy, args.controller, plot=args.plot is not None)
        log = b""
    else:
        from gen.interop.mdf import simulate_recorded

        run, log = simulate_recorded(veh, args.scenario, args.strategy, args.controller, plot=args.plot is not None)
    text = metrics_json(run) if args.json else metrics_text(run)
    outputs: list[tuple[Any, bytes | dict[str, bytes]]] = []
    for t in targets:
        outputs.append((t, with_manifest(run.figures, (veh.name, veh.sha256)) if t.folder else log))
    if outputs:
        commit_outputs(args, outputs)
    else:
        checkpoint("write")
    say(args, text)
    if args.plot is not None and not args.json:
        say(args, f"wrote {len(run.figures)} figures to {args.plot}")
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """Launch --n cars drawn from the dispersion with every strategy; print the yields and percentiles."""
    from gen.sim.simulate import CONTROLLERS

    choice(args.controller, CONTROLLERS, "montecarlo", "--controller")
    if args.n < 1:
        raise UserError("clutchgen montecarlo", "--n", f"expected a number of cars >= 1, got {args.n}")
    if not 0.0 < args.duration < float("inf"):
        raise UserError("clutchgen montecarlo", "--duration", f"expected a finite time > 0 s, got {args.duration}")
    if not 0 <= args.seed < 2**63:
        raise UserError("clutchgen montecarlo", "--seed", f"expected an integer in 0 .. 2^63 - 1, got {args.seed}")
    veh = vehicle(args)
    targets = output_targets(args, ("out", "--out", True))

    from gen.output import with_manifest
    from gen.sim.montecarlo import output_files, run, summary_table

    with progress(3, f"{args.n} cars", args.quiet, unit="strategy") as bar:
        mc = run(veh, args.n, args.seed, controller=args.controller, duration=args.duration,
                 progress=updater(bar))
    if targets:
        commit_outputs(args, [(targets[0], with_manifest(output_files(mc, veh), (veh.name, veh.sha256)))])
    else:
        checkpoint("write")
    say(args, f"{veh.name} (SHA-256 {veh.sha256[:12]}): {args.n} cars, seed {args.seed}; wall time "
         + ", ".join(f"{s.strategy} {s.wall_s:.1f} s" for s in mc.stats.values()))
    say(args, summary_table(mc))
    if args.out is not None:
        say(args, f"wrote {args.out}/montecarlo.md, summary.json, cars.csv, histograms.png")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """The whole scenario matrix for the three strategies: report.md and the figures, all or nothing."""
    from gen.sim.simulate import CONTROLLERS

    choice(args.controller, CONTROLLERS, "report", "--controller")
    veh = vehicle(args)
    targets = output_targets(args, ("out", "--out", True), ("mdf", "--mdf", True))

    from gen.output import with_manifest
    from gen.sim.report import build_report, report_strategies, run_matrix
    from gen.sim.simulate import SCENARIOS

    logs: dict[str, bytes] = {}
    strategies = report_strategies(veh)
    with progress(len(strategies) + len(SCENARIOS), "report", args.quiet, unit="step") as bar:
        if args.mdf is None:
            run = run_matrix(veh, strategies=strategies, controller=args.controller, progress=updater(bar))
        else:
            from gen.interop.mdf import matrix_logs

            run, logs = matrix_logs(veh, controller=args.controller, progress=updater(bar), strategies=strategies)
        files = with_manifest(build_report(run, progress=updater(bar)), (veh.name, veh.sha256))
    contents = {"--out": files, "--mdf": with_manifest(logs, (veh.name, veh.sha256))}
    commit_outputs(args, [(t, contents[t.option]) for t in targets])
    say(args, f"{veh.name}: {len(SCENARIOS)} scenarios x {len(strategies)} strategies (one fleet each, "
         + ", ".join(f"{k} {v:.2f} s" for k, v in run.walls.items()) + f"); wrote {len(files)} files "
         f"to {args.out} (report.md)")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run (or resume) a robustness campaign on Dask into --out; --example prints a small spec."""
    if args.example:
        from gen.campaign.spec import EXAMPLE

        print(EXAMPLE, end="")
        return 0
    if args.spec is None or args.out is None:
        raise UserError("clutchgen campaign", "SPEC", "expected SPEC.toml and --out DIR (or --example)")
    from gen.campaign.spec import load_spec

    spec = load_spec(args.spec)
    if args.cars is not None:
        spec = spec.with_cars(args.cars)
    from gen.campaign.runner import run_campaign

    bar: Any = None

    def start(total: int, done: int) -> None:
        nonlocal bar
        if not args.quiet and sys.stdout.isatty():
            from tqdm import tqdm

            bar = tqdm(total=total, initial=done, desc="campaign", unit="chunk", leave=False)

    try:
        run = run_campaign(spec, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                           resume=args.resume, on_start=start, progress=lambda n: bar.update(n) if bar else None)
    except KeyboardInterrupt:
        print(f"clutchgen: interrupted; the finished chunks are in {args.out}: continue with --resume",
              file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        cars = sum(min(spec.chunk_cars, spec.cars - i * spec.chunk_cars) for _, i in run.computed)
        print(f"{len(spec.variants)} variants x {spec.cars} cars x {len(spec.strategies)} strategies: "
              f"{len(run.computed)} chunks computed ({cars * len(spec.strategies)} launches), "
              f"{len(run.skipped)} already done, "
              f"on {run.workers} workers in {run.wall_s:.1f} s; wrote {args.out}/summary/summary.md")
    return 0


def register(sub: Any) -> None:
    """Add the pipeline's subcommands to the subparsers sub."""
    from gen.sim.simulate import CONTROLLER_HELP, CONTROLLERS, SCENARIOS, STRATEGIES

    scenarios = ", ".join(SCENARIOS)
    strategies = ", ".join(STRATEGIES)

    p = sub.add_parser("tables", help="solve the offline QPs over the grid and write the optimal tables",
                       description="Solve the finite-horizon QP of section 2.2 at every grid point with "
                       "cvxpy + Clarabel, verify each solution, and write the tables in SI units.")
    add_common(p)
    p.add_argument("--out", metavar="FILE", help="write the tables to this .npz file")
    p.add_argument("--plot", metavar="DIR", help="write PNGs of the y1*(t) and Gamma_c*(t) families here")
    p.set_defaults(func=cmd_tables)

    p = sub.add_parser("firmware", help="generate the fixed-point C package for a vehicle",
                       description="Solve the tables, quantise them and render the fixed-point C blocks "
                       "(observer, predictor, interpolator, stabiliser, supervisor), interface.json, "
                       "the range tables, the ECU README, the A2L file, DEVIATIONS.md and the manifest into DIR, "
                       "replacing it only when complete. Prints the observer's lambda, k1, k2 and the tables' "
                       "formats, errors and sizes.")
    add_common(p)
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output folder: absent, empty or a previous clutchgen output (replaced as a whole)")
    p.add_argument("--word-length", type=int, choices=(16, 32), default=None,
                   help="table word length in bits (default: [fixedpoint] word_length, 16)")
    p.add_argument("--table-layout", choices=("full", "separable"), default=None,
                   help="full 3-D tables or separable shape functions (default: [fixedpoint] table_layout)")
    p.set_defaults(func=cmd_firmware)

    p = sub.add_parser("simulate", help="simulate one standing start and print its metrics",
                       description="Launch the simulated car (plant, CAN view) in one scenario with one strategy "
                       "and print its metrics: slip time, dissipated energy, slip rate at lock, jerk, "
                       "oscillations, predicted and actual synchronisation. The optimal strategy generates and "
                       "compiles the firmware of the vehicle (cached). "
                       f"Scenarios: {scenarios}. Strategies: {strategies}.")
    add_common(p)
    p.add_argument("--scenario", required=True, metavar="NAME", help=f"one of {scenarios}")
    p.add_argument("--strategy", required=True, metavar="NAME", help=f"one of {strategies}")
    p.add_argument("--controller", default="c", metavar="KIND",
                   help=f"implementation of the optimal strategy: {', '.join(CONTROLLERS)} ({CONTROLLER_HELP})")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", help="write the paper's Figures 1-5 of this scenario as PNGs here")
    p.add_argument("--mdf", metavar="FILE", help="write every signal of the launch as an ASAM MDF4 file (.mf4)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("montecarlo", help="launch dispersed cars with every strategy and report the yields",
                       description="Draw cars from the documented dispersion (mass, friction, stiffness, torque "
                       f"estimate error, CAN delay, pedal) and launch the same draw with each strategy "
                       f"({strategies}).")
    add_common(p)
    p.add_argument("--n", type=int, default=1000, help="number of cars (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    p.add_argument("--controller", default="c", metavar="KIND", help=CONTROLLER_HELP)
    p.add_argument("--duration", type=float, default=DURATION_S, metavar="S",
                   help=f"simulated time per launch [s]; a car not locked by then has failed (default {DURATION_S:g})")
    p.add_argument("--out", metavar="DIR", help="write montecarlo.md, summary.json, cars.csv, histograms.png here")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("report", help="run the whole scenario matrix and write a Markdown report with figures",
                       description=f"Every scenario ({scenarios}) with every strategy ({strategies}; one "
                       "vectorised fleet each), one Markdown table of the metrics and the paper's figures "
                       "per scenario, written into DIR all or nothing.")
    add_common(p)
    p.add_argument("--out", metavar="DIR", default="report", help="output folder (default: report)")
    p.add_argument("--controller", default="c", metavar="KIND", help=CONTROLLER_HELP)
    p.add_argument("--mdf", metavar="DIR", help="also write every launch as <scenario>_<strategy>.mf4 (ASAM MDF4) here")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("campaign", help="robustness campaign: vehicle variants x dispersed launches on Dask",
                       description="Launch every variant's cars drawn from the spec's dispersion with each strategy, "
                       "in chunks on dask.distributed (a local cluster by default), one Parquet partition per "
                       "finished chunk in DIR/data, then DIR/summary (yields, percentiles, worst cars, plots). "
                       "The results do not depend on the cluster.")
    p.add_argument("spec", nargs="?", metavar="SPEC.toml", help="campaign file (see --example)")
    p.add_argument("--out", metavar="DIR", help="campaign folder (new, empty, or this campaign's with --resume)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="address of a running Dask scheduler (tcp://host:8786), or 'synchronous' for no cluster "
                   "(default: a local cluster)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="workers of the local cluster (default: one per core)")
    p.add_argument("--resume", action="store_true", help="continue the campaign in DIR, skipping finished chunks")
    p.add_argument("--cars", type=int, default=None, metavar="N", help="cars per variant (overrides the spec)")
    p.add_argument("--example", action="store_true", help="print a small documented SPEC (two variants) and exit")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=cmd_campaign)
