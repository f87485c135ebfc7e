"""The pipeline's subcommands: tables, firmware, simulate, montecarlo, report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gen.cli.common import (
    add_common,
    check_destination,
    choice,
    progress,
    updater,
    vehicle,
    write_file,
    write_tree,
)
from gen.errors import UserError

#: Default simulated time of a Monte Carlo launch [s] (gen.sim.montecarlo.DURATION, kept here so that
#: building the parser imports nothing heavy).
DURATION_S = 6.0


def cmd_tables(args: argparse.Namespace) -> int:
    """Solve the grid and write tables.npz (and the PNG families with --plot)."""
    veh = vehicle(args)  # validate the input before the heavy imports below
    if args.out is None and args.plot is None:
        raise UserError("clutchgen tables", "--out", "expected --out FILE and/or --plot DIR")
    if args.out is not None:
        check_destination(Path(args.out), "--out", folder=False)
    if args.plot is not None:
        check_destination(Path(args.plot), "--plot", folder=True)

    from gen.offline.tables import plot_families, sweep, to_npz_bytes
    from gen.output import write_file_atomic, write_tree_atomic

    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with progress(points, "QP sweep", args.quiet) as bar:
        tab, stats = sweep(veh, progress=updater(bar))
    # Everything is computed before anything is written.
    npz = to_npz_bytes(tab) if args.out is not None else None
    pngs = plot_families(tab, Path(args.plot)) if args.plot is not None else None
    try:
        if npz is not None:
            write_file_atomic(Path(args.out), npz)
        if pngs is not None:
            write_tree_atomic(Path(args.plot), pngs)
    except OSError as exc:
        raise UserError(str(exc.filename or args.out or args.plot), "",
                        f"expected a writable place ({exc.strerror or exc})") from exc
    if not args.quiet:
        ne, nc, n = tab.shape
        print(f"{veh.name}: {points} QPs solved and verified in {stats.wall:.3f} s; "
              f"tables {ne} x {nc} x {n} = {ne * nc * n} samples each")
    return 0


def cmd_firmware(args: argparse.Namespace) -> int:
    """Generate the firmware package into --out, all or nothing."""
    from gen.codegen.firmware import apply_options, generate, summary
    from gen.output import write_tree_atomic

    veh = apply_options(vehicle(args), args.word_length, args.table_layout)
    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with progress(points, "QP sweep", args.quiet) as bar:
        fw = generate(veh, progress=updater(bar))
    write_tree_atomic(Path(args.out), fw.files)
    if not args.quiet:
        for line in summary(fw):
            print(line)
        print(f"wrote {len(fw.files)} files to {args.out}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """One standing start: print its metrics (table or JSON); --plot writes the paper's figures."""
    from gen.sim.report import CONTROLLERS, STRATEGIES
    from gen.sim.simulate import SCENARIOS

    choice(args.scenario, list(SCENARIOS), "simulate", "--scenario")
    choice(args.strategy, STRATEGIES, "simulate", "--strategy")
    choice(args.controller, CONTROLLERS, "simulate", "--controller")
    veh = vehicle(args)
    if args.plot is not None:
        check_destination(Path(args.plot), "--plot", folder=True)
    if args.mdf is not None:
        check_destination(Path(args.mdf), "--mdf", folder=False)

    from gen.sim.report import metrics_json, metrics_text, simulate_one

    if args.mdf is None:
        run = simulate_one(veh, args.scenario, args.strategy, args.controller, plot=args.plot is not None)
    else:
        from gen.interop.mdf import simulate_recorded

        run, log = simulate_recorded(veh, args.scenario, args.strategy, args.controller, plot=args.plot is not None)
    if args.plot is not None:
        write_tree(Path(args.plot), run.figures)
    if args.mdf is not None:
        write_file(Path(args.mdf), log, "--mdf")
    print(metrics_json(run) if args.json else metrics_text(run), end="")
    if args.plot is not None and not args.json and not args.quiet:
        print(f"wrote {len(run.figures)} figures to {args.plot}")
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """Launch --n cars drawn from the dispersion with every strategy; print the yields and percentiles."""
    from gen.sim.report import CONTROLLERS

    choice(args.controller, CONTROLLERS, "montecarlo", "--controller")
    if args.n < 1:
        raise UserError("clutchgen montecarlo", "--n", f"expected a number of cars >= 1, got {args.n}")
    if not 0.0 < args.duration < float("inf"):
        raise UserError("clutchgen montecarlo", "--duration", f"expected a finite time > 0 s, got {args.duration}")
    if not 0 <= args.seed < 2**63:
        raise UserError("clutchgen montecarlo", "--seed", f"expected an integer in 0 .. 2^63 - 1, got {args.seed}")
    veh = vehicle(args)
    if args.out is not None:
        check_destination(Path(args.out), "--out", folder=True)

    from gen.sim.montecarlo import output_files, run, summary_table

    with progress(3, f"{args.n} cars", args.quiet, unit="strategy") as bar:
        mc = run(veh, args.n, args.seed, controller=args.controller, duration=args.duration,
                 progress=updater(bar))
    if args.out is not None:
        write_tree(Path(args.out), output_files(mc, veh))
    if not args.quiet:
        print(f"{veh.name}: {args.n} cars, seed {args.seed}; wall time "
              + ", ".join(f"{s.strategy} {s.wall_s:.1f} s" for s in mc.stats.values()))
        print(summary_table(mc), end="")
        if args.out is not None:
            print(f"wrote {args.out}/montecarlo.md, summary.json, cars.csv, histograms.png")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """The whole scenario matrix for the three strategies: report.md and the figures, all or nothing."""
    from gen.sim.report import CONTROLLERS

    choice(args.controller, CONTROLLERS, "report", "--controller")
    veh = vehicle(args)
    out = Path(args.out)
    check_destination(out, "--out", folder=True)
    if args.mdf is not None:
        check_destination(Path(args.mdf), "--mdf", folder=True)

    from gen.sim.report import STRATEGIES, build_report, run_matrix
    from gen.sim.simulate import SCENARIOS

    logs: dict[str, bytes] = {}
    with progress(len(STRATEGIES) + len(SCENARIOS), "report", args.quiet, unit="step") as bar:
        if args.mdf is None:
            run = run_matrix(veh, controller=args.controller, progress=updater(bar))
        else:
            from gen.interop.mdf import matrix_logs

            run, logs = matrix_logs(veh, controller=args.controller, progress=updater(bar))
        files = build_report(run, progress=updater(bar))
    write_tree(out, files)
    if args.mdf is not None:
        write_tree(Path(args.mdf), logs)
    if not args.quiet:
        print(f"{veh.name}: {len(SCENARIOS)} scenarios x {len(STRATEGIES)} strategies (one fleet each, "
              + ", ".join(f"{k} {v:.2f} s" for k, v in run.walls.items()) + f"); wrote {len(files)} files "
              f"to {out} (report.md)")
    return 0


def register(sub: Any) -> None:
    """Add the pipeline's subcommands to the subparsers sub."""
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
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (replaced as a whole)")
    p.add_argument("--word-length", type=int, choices=(16, 32), default=None,
                   help="table word length in bits (default: [fixedpoint] word_length, 16)")
    p.add_argument("--table-layout", choices=("full", "separable"), default=None,
                   help="full 3-D tables or separable shape functions (default: [fixedpoint] table_layout)")
    p.set_defaults(func=cmd_firmware)

    p = sub.add_parser("simulate", help="simulate one standing start and print its metrics",
                       description="Launch the simulated car (plant, CAN view) in one scenario with one strategy "
                       "and print the metrics of issue 4. The optimal strategy generates and compiles the "
                       "firmware of the vehicle (cached).")
    add_common(p)
    p.add_argument("--scenario", required=True, metavar="NAME", help="scenario name (see the README)")
    p.add_argument("--strategy", required=True, metavar="NAME", help="optimal, standard or manual")
    p.add_argument("--controller", default="c", metavar="KIND",
                   help="implementation of the optimal strategy: c (generated fixed point, default) or python")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", help="write the paper's Figures 1-5 of this scenario as PNGs here")
    p.add_argument("--mdf", metavar="FILE", help="write every signal of the launch as an ASAM MDF4 file (.mf4)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("montecarlo", help="launch dispersed cars with every strategy and report the yields",
                       description="Draw cars from the documented dispersion (mass, friction, stiffness, torque "
                       "estimate error, CAN delay, pedal) and launch the same draw with the optimal, standard "
                       "and manual strategies.")
    add_common(p)
    p.add_argument("--n", type=int, default=1000, help="number of cars (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    p.add_argument("--controller", default="c", metavar="KIND", help="c (default) or python")
    p.add_argument("--duration", type=float, default=DURATION_S, metavar="S",
                   help=f"simulated time per launch [s]; a car not locked by then has failed (default {DURATION_S:g})")
    p.add_argument("--out", metavar="DIR", help="write montecarlo.md, summary.json, cars.csv, histograms.png here")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("report", help="run the whole scenario matrix and write a Markdown report with figures",
                       description="Every scenario with the optimal, standard and manual strategies (one "
                       "vectorised fleet each), one Markdown table of the metrics and the paper's figures "
                       "per scenario, written into DIR all or nothing.")
    add_common(p)
    p.add_argument("--out", metavar="DIR", default="report", help="output folder (default: report)")
    p.add_argument("--controller", default="c", metavar="KIND", help="c (default) or python")
    p.add_argument("--mdf", metavar="DIR", help="also write every launch as <scenario>_<strategy>.mf4 (ASAM MDF4) here")
    p.set_defaults(func=cmd_report)
