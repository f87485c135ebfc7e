"""The ``clutchgen`` command line: a thin facade over the pipeline stages.

User errors (bad vehicle file, failing grid point, unwritable output) print one
line on stderr and exit with status 2; nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

from gen.errors import SolveError, ToolError, UserError
from gen.interrupt import checkpoint, committed, install, interrupted

EXIT_USER_ERROR = 2
#: Exit status after Ctrl-C (128 + SIGINT), what a shell reports for a process the signal ended.
EXIT_INTERRUPTED = 130
#: Default simulated time of a Monte Carlo launch [s] (gen.sim.montecarlo.DURATION, kept here so that
#: building the parser imports nothing heavy).
DURATION_S = 6.0


def _progress(total: int, desc: str, quiet: bool, unit: str = "pt") -> AbstractContextManager[Any]:
    """A tqdm bar on a terminal; nothing when quiet or when stdout is not a TTY."""
    if quiet or not sys.stdout.isatty():
        return nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False)


def _updater(bar: Any) -> Callable[[int], None] | None:
    return None if bar is None else bar.update


def _vehicle(args: argparse.Namespace, sections: str = "all") -> Any:
    """The vehicle file, validated in the sections the command reads ("all", "firmware" or "tables")."""
    from gen import config

    used = {"all": config.ALL_SECTIONS, "firmware": config.FIRMWARE_SECTIONS, "tables": config.TABLES_SECTIONS}
    veh = config.load_vehicle(args.vehicle, used[sections])
    checkpoint("vehicle")
    for note in veh.notes:  # what was derived rather than read (one car, one source)
        _say(args, f"{veh.name}: {note}")
    return veh


def _targets(args: argparse.Namespace, *specs: tuple[str, str, bool]) -> list[Any]:
    """The outputs named on the command line ((attribute, option, folder) each), checked before any work."""
    from gen.output import Target, check_targets

    targets = [Target(Path(getattr(args, attr)), option, folder) for attr, option, folder in specs
               if getattr(args, attr) is not None]
    check_targets(targets, args.force)
    return targets


def _commit(args: argparse.Namespace, outputs: list[tuple[Any, bytes | dict[str, bytes]]]) -> None:
    """Write every output of the command at once (gen.output.commit)."""
    from gen.output import commit

    try:
        commit(outputs, args.force)
    except OSError as exc:
        # Name the user's place, not the hidden staging file beside it (.NAME.xxxx.tmp).
        failed = str(exc.filename or "")
        t = next((t for t, _ in outputs if f"/.{t.path.name}." in f"/{failed}"), outputs[0][0])
        raise UserError(str(t.path), t.option, f"cannot write ({exc.strerror or exc}); nothing changed "
                        "(expected a writable place with room for the output)") from exc


def _say(args: argparse.Namespace, text: str) -> None:
    """Print unless --quiet."""
    if not args.quiet:
        print(text, end="" if text.endswith("\n") else "\n")


def cmd_tables(args: argparse.Namespace) -> int:
    """Solve the grid and write tables.npz (and the PNG families with --plot)."""
    if args.out is None and args.plot is None:
        raise UserError("clutchgen tables", "--out", "expected --out FILE and/or --plot DIR")
    veh = _vehicle(args, "tables")  # validate the input before the heavy imports below
    targets = _targets(args, ("out", "--out", False), ("plot", "--plot", True))

    from gen.offline.tables import plot_families, sweep, to_npz_bytes
    from gen.output import with_manifest

    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with _progress(points, "QP sweep", args.quiet) as bar:
        tab, stats = sweep(veh, progress=_updater(bar))
    # Everything is computed before anything is written, and then all of it at once.
    contents: list[bytes | dict[str, bytes]] = []
    for t in targets:
        if t.folder:
            contents.append(with_manifest(plot_families(tab, t.path), (veh.name, veh.sha256)))
        else:
            contents.append(to_npz_bytes(tab))
    _commit(args, list(zip(targets, contents, strict=True)))
    ne, nc, n = tab.shape
    _say(args, f"{veh.name}: {points} QPs solved and verified in {stats.wall:.3f} s; "
         f"tables {ne} x {nc} x {n} = {ne * nc * n} samples each")
    return 0


def cmd_firmware(args: argparse.Namespace) -> int:
    """Generate the firmware package into --out, all or nothing."""
    veh = _vehicle(args, "firmware")
    targets = _targets(args, ("out", "--out", True))

    from gen.codegen.firmware import apply_options, generate, summary

    veh = apply_options(veh, args.word_length, args.table_layout)
    points = veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples
    with _progress(points, "QP sweep", args.quiet) as bar:
        fw = generate(veh, progress=_updater(bar))
    _commit(args, [(targets[0], fw.files)])
    if not args.quiet:
        for line in summary(fw):
            print(line)
        print(f"wrote {len(fw.files)} files to {args.out}")
    return 0


def _choice(value: str, valid: Sequence[str], what: str, option: str) -> str:
    """``value`` if it is one of ``valid``, else a one-line UserError listing them."""
    if value not in valid:
        raise UserError(f"clutchgen {what}", option, f"unknown value {value!r}: expected one of {', '.join(valid)}")
    return value


def cmd_simulate(args: argparse.Namespace) -> int:
    """One standing start: print its metrics (table or JSON); --plot writes the paper's figures."""
    from gen.sim.simulate import CONTROLLERS, SCENARIOS, STRATEGIES

    _choice(args.scenario, list(SCENARIOS), "simulate", "--scenario")
    _choice(args.strategy, STRATEGIES, "simulate", "--strategy")
    _choice(args.controller, CONTROLLERS, "simulate", "--controller")
    veh = _vehicle(args)
    targets = _targets(args, ("plot", "--plot", True), ("mdf", "--mdf", False))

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
        _commit(args, outputs)
    else:
        checkpoint("write")
    _say(args, text)
    if args.plot is not None and not args.json:
        _say(args, f"wrote {len(run.figures)} figures to {args.plot}")
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """Launch --n cars drawn from the dispersion with every strategy; print the yields and percentiles."""
    from gen.sim.simulate import CONTROLLERS

    _choice(args.controller, CONTROLLERS, "montecarlo", "--controller")
    if args.n < 1:
        raise UserError("clutchgen montecarlo", "--n", f"expected a number of cars >= 1, got {args.n}")
    if not 0.0 < args.duration < float("inf"):
        raise UserError("clutchgen montecarlo", "--duration", f"expected a finite time > 0 s, got {args.duration}")
    if not 0 <= args.seed < 2**63:
        raise UserError("clutchgen montecarlo", "--seed", f"expected an integer in 0 .. 2^63 - 1, got {args.seed}")
    veh = _vehicle(args)
    targets = _targets(args, ("out", "--out", True))

    from gen.output import with_manifest
    from gen.sim.montecarlo import output_files, run, summary_table

    with _progress(3, f"{args.n} cars", args.quiet, unit="strategy") as bar:
        mc = run(veh, args.n, args.seed, controller=args.controller, duration=args.duration,
                 progress=_updater(bar))
    if targets:
        _commit(args, [(targets[0], with_manifest(output_files(mc, veh), (veh.name, veh.sha256)))])
    else:
        checkpoint("write")
    _say(args, f"{veh.name} (SHA-256 {veh.sha256[:12]}): {args.n} cars, seed {args.seed}; wall time "
         + ", ".join(f"{s.strategy} {s.wall_s:.1f} s" for s in mc.stats.values()))
    _say(args, summary_table(mc))
    if args.out is not None:
        _say(args, f"wrote {args.out}/montecarlo.md, summary.json, cars.csv, histograms.png")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """The whole scenario matrix for the three strategies: report.md and the figures, all or nothing."""
    from gen.sim.simulate import CONTROLLERS

    _choice(args.controller, CONTROLLERS, "report", "--controller")
    veh = _vehicle(args)
    targets = _targets(args, ("out", "--out", True), ("mdf", "--mdf", True))

    from gen.output import with_manifest
    from gen.sim.report import STRATEGIES, build_report, run_matrix
    from gen.sim.simulate import SCENARIOS

    logs: dict[str, bytes] = {}
    with _progress(len(STRATEGIES) + len(SCENARIOS), "report", args.quiet, unit="step") as bar:
        if args.mdf is None:
            run = run_matrix(veh, controller=args.controller, progress=_updater(bar))
        else:
            from gen.interop.mdf import matrix_logs

            run, logs = matrix_logs(veh, controller=args.controller, progress=_updater(bar))
        files = with_manifest(build_report(run, progress=_updater(bar)), (veh.name, veh.sha256))
    contents = {"--out": files, "--mdf": with_manifest(logs, (veh.name, veh.sha256))}
    _commit(args, [(t, contents[t.option]) for t in targets])
    _say(args, f"{veh.name}: {len(SCENARIOS)} scenarios x {len(STRATEGIES)} strategies (one fleet each, "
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


def cmd_fmu(args: argparse.Namespace) -> int:
    """Generate the firmware and pack it as an FMI 2.0 co-simulation FMU (sources and a linux64 binary)."""
    veh = _vehicle(args, "firmware")
    targets = _targets(args, ("out", "--out", False))

    from gen.codegen.firmware import generate
    from gen.interop.fmu import build_fmu

    data = build_fmu(generate(veh).files)
    _commit(args, [(targets[0], data)])
    _say(args, f"{veh.name}: wrote the FMI 2.0 co-simulation FMU {args.out} ({len(data)} bytes)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Feed a recorded launch's controller inputs through the generated C; write its outputs and figures."""
    veh = _vehicle(args, "firmware")
    targets = _targets(args, ("out", "--out", True))

    from gen.interop.replay import check_log, replay_files
    from gen.output import with_manifest

    check_log(args.log)  # a file that is no log fails before the QP sweep

    from gen.codegen.firmware import generate

    r, files = replay_files(args.log, veh, generate(veh).files, args.map)
    _commit(args, [(targets[0], with_manifest(files, (veh.name, veh.sha256)))])
    same = [k for k in r.recorded if bool((r.outputs[k] == r.recorded[k]).all())]
    _say(args, f"{veh.name}: replayed {len(r.t)} controller periods of {args.log}; outputs equal to the recording: "
         f"{len(same)} of {len(r.recorded)} recorded; wrote {len(files)} files to {args.out} (replay.md)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="clutchgen",
        description="Generate the fixed-point C of an observer-based optimal dry-clutch "
        "standing-start controller from a vehicle file.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")

    def common(p: argparse.ArgumentParser, writes: bool = True) -> None:
        p.add_argument("--vehicle", metavar="FILE", default=None,
                       help="vehicle TOML file (default: the packaged reference vehicle)")
        p.add_argument("--quiet", action="store_true", help="print nothing but errors")
        if writes:
            p.add_argument("--force", action="store_true",
                           help="replace output places even when they hold files clutchgen did not write")

    from gen.sim.simulate import CONTROLLERS, SCENARIOS, STRATEGIES

    scenarios = ", ".join(SCENARIOS)
    strategies = ", ".join(STRATEGIES)

    p = sub.add_parser("tables", help="solve the offline QPs over the grid and write the optimal tables",
                       description="Solve the finite-horizon QP of section 2.2 at every grid point with "
                       "cvxpy + Clarabel, verify each solution, and write the tables in SI units.")
    common(p)
    p.add_argument("--out", metavar="FILE", help="write the tables to this .npz file")
    p.add_argument("--plot", metavar="DIR", help="write PNGs of the y1*(t) and Gamma_c*(t) families here")
    p.set_defaults(func=cmd_tables)

    p = sub.add_parser("firmware", help="generate the fixed-point C package for a vehicle",
                       description="Solve the tables, quantise them and render the fixed-point C blocks "
                       "(observer, predictor, interpolator, stabiliser, supervisor), interface.json, "
                       "the range tables, the ECU README, the A2L file, DEVIATIONS.md and the manifest into DIR, "
                       "replacing it only when complete. Prints the observer's lambda, k1, k2 and the tables' "
                       "formats, errors and sizes.")
    common(p)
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
    common(p)
    p.add_argument("--scenario", required=True, metavar="NAME", help=f"one of {scenarios}")
    p.add_argument("--strategy", required=True, metavar="NAME", help=f"one of {strategies}")
    p.add_argument("--controller", default="c", metavar="KIND",
                   help=f"implementation of the optimal strategy: {' or '.join(CONTROLLERS)} "
                   "(c: the generated fixed point, default; python: the float reference)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", help="write the paper's Figures 1-5 of this scenario as PNGs here")
    p.add_argument("--mdf", metavar="FILE", help="write every signal of the launch as an ASAM MDF4 file (.mf4)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("montecarlo", help="launch dispersed cars with every strategy and report the yields",
                       description="Draw cars from the documented dispersion (mass, friction, stiffness, torque "
                       f"estimate error, CAN delay, pedal) and launch the same draw with each strategy "
                       f"({strategies}).")
    common(p)
    p.add_argument("--n", type=int, default=1000, help="number of cars (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    p.add_argument("--controller", default="c", metavar="KIND", help="c (default) or python")
    p.add_argument("--duration", type=float, default=DURATION_S, metavar="S",
                   help=f"simulated time per launch [s]; a car not locked by then has failed (default {DURATION_S:g})")
    p.add_argument("--out", metavar="DIR", help="write montecarlo.md, summary.json, cars.csv, histograms.png here")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("report", help="run the whole scenario matrix and write a Markdown report with figures",
                       description=f"Every scenario ({scenarios}) with every strategy ({strategies}; one "
                       "vectorised fleet each), one Markdown table of the metrics and the paper's figures "
                       "per scenario, written into DIR all or nothing.")
    common(p)
    p.add_argument("--out", metavar="DIR", default="report", help="output folder (default: report)")
    p.add_argument("--controller", default="c", metavar="KIND", help="c (default) or python")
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

    p = sub.add_parser("fmu", help="pack the generated C as an FMI 2.0 co-simulation FMU",
                       description="Generate the firmware of the vehicle and wrap it, unchanged, in an FMI 2.0 "
                       "co-simulation FMU: every interface.json input and output as a variable in physical units, "
                       "the controller period as the only communication step, the sources and a linux64 binary "
                       "inside (docs/interop.md).")
    common(p)
    p.add_argument("--out", metavar="FILE", required=True, help="the .fmu file to write (e.g. clutch_ctrl.fmu)")
    p.set_defaults(func=cmd_fmu)

    p = sub.add_parser("replay", help="replay a recorded launch (ASAM MDF4) through the generated C",
                       description="Read the controller inputs of LOG.mf4 (channel names as the A2L's, or mapped "
                       "by --map), resample them to the controller period by zero-order hold, run them through "
                       "the vehicle's generated C and write replay.mf4, replay.md and figures comparing the "
                       "outputs with the recorded ones into DIR (docs/interop.md).")
    p.add_argument("log", metavar="LOG.mf4", help="the recorded launch")
    common(p)
    p.add_argument("--map", metavar="MAP.toml", default=None,
                   help="[channels] signal = \"log channel name\" for the channels named otherwise")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (replaced as a whole)")
    p.set_defaults(func=cmd_replay)

    return parser


def _version() -> str:
    from gen.output import clutchgen_version

    return clutchgen_version()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    install()  # first: Ctrl-C from here on is answered with exit 130, see gen.interrupt
    try:
        checkpoint("start")
        args = build_parser().parse_args(argv)
        status = int(args.func(args))
        if interrupted():  # a Ctrl-C that a library swallowed after the last checkpoint, or a late one
            raise KeyboardInterrupt
        return status
    except (UserError, SolveError, ToolError) as exc:
        print(exc.line(), file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as exc:
        # A failing write (full disk, file size limit, permissions): the output
        # was being built in a temporary place and the previous one is intact.
        where = exc.filename or "output"
        print(f"clutchgen: error: {where}: cannot write ({exc.strerror or exc}); nothing changed", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        if committed():
            print("clutchgen: interrupted after the outputs were complete and written", file=sys.stderr)
        else:
            print("clutchgen: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
