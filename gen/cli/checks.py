"""The checks' subcommands: check, fuzz, prove, dist, bench and docs.

Each parses its options and prints; the work is in :mod:`gen.checks` and
:mod:`gen.bench`, imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from gen.errors import UserError


def _say(line: str) -> None:
    print(line, flush=True)


def _firmware_dir(path: str) -> Path:
    fw_dir = Path(path)
    if not (fw_dir / "interface.json").is_file():
        raise UserError(str(fw_dir), "", "expected a firmware folder written by `clutchgen firmware` "
                        "(with interface.json)")
    return fw_dir.resolve()


def cmd_check(args: argparse.Namespace) -> int:
    """Cross builds, stack, MISRA, clang --analyze and the emulated cost of a folder; --readme rewrites a block."""
    from gen.checks.ecu_report import check, firmware_block, readme_block, update_readme
    from gen.checks.harness import spec_for
    from gen.codegen.handoff import TARGET_FIGURES_BEGIN, TARGET_FIGURES_END
    from gen.config import load_vehicle

    fw_dir = _firmware_dir(args.dir)
    spec = spec_for(fw_dir, args.vehicle)
    veh = load_vehicle(args.vehicle)
    if args.readme is not None:
        readme = Path(args.readme)
        if not readme.is_file():
            raise UserError(str(readme), "--readme", "expected an existing Markdown file")
        with tempfile.TemporaryDirectory(prefix="clutchgen-check-") as tmp:
            if TARGET_FIGURES_BEGIN in readme.read_text():  # a firmware package's README.md
                update_readme(readme, firmware_block(check(fw_dir, Path(tmp), spec, veh)),
                              TARGET_FIGURES_BEGIN, TARGET_FIGURES_END)
            else:
                update_readme(readme, readme_block(fw_dir, Path(tmp), spec, veh))
        _say(f"updated {readme}")
        return 0
    with tempfile.TemporaryDirectory(prefix="clutchgen-check-") as tmp:
        ecu = check(fw_dir, Path(tmp), spec, veh)
    if args.json:
        _say(json.dumps(ecu.as_json(), indent=1))
    else:
        for line in ecu.lines():
            _say(line)
    bad = ecu.failures()
    for line in bad:
        print(f"clutchgen check: {line}", file=sys.stderr)
    return 1 if bad else 0


def _work_target(args: argparse.Namespace) -> Any:
    """The --out work folder of fuzz and prove, as a gen.output target (claimed before any work)."""
    from gen.output import Target

    return Target(Path(args.out), "--out", folder=True)


def _final(text: str, work: Path, out: Path) -> str:
    """``text`` with the staging folder's path replaced by the place it is swapped into."""
    return text.replace(str(work.resolve()), str(out.resolve()))


def cmd_emulate(args: argparse.Namespace) -> int:
    """Only the emulated launches on both targets: instructions per step per phase and the painted stack."""
    from gen.checks.emulate import emulate
    from gen.checks.harness import spec_for
    from gen.config import load_vehicle

    fw_dir = _firmware_dir(args.dir)
    spec = spec_for(fw_dir, args.vehicle)
    with tempfile.TemporaryDirectory(prefix="clutchgen-emulate-") as tmp:
        ems = emulate(fw_dir, Path(tmp), spec, load_vehicle(args.vehicle))
    if args.json:
        _say(json.dumps({t: em.as_json() for t, em in ems.items()}, indent=1))
    else:
        for em in ems.values():
            for line in em.lines():
                _say(line)
    bad = [f"{t}: {'outputs differ from the host build' if em.mismatches else ''}"
           f"{'; ' if em.mismatches and em.worst > em.budget else ''}"
           f"{f'worst step {em.worst} instructions, over {em.budget}' if em.worst > em.budget else ''}"
           for t, em in ems.items() if em.mismatches or em.worst > em.budget]
    for line in bad:
        print(f"clutchgen emulate: {line}", file=sys.stderr)
    return 1 if bad else 0


def cmd_fuzz(args: argparse.Namespace) -> int:
    """libFuzzer under ASan + UBSan, then the corpus through the twin with the declared ranges, then coverage."""
    from gen.checks.fuzz import campaign
    from gen.workfolder import work_folder

    fw_dir = _firmware_dir(args.dir)
    target = _work_target(args)
    with work_folder(target, args.force, keep=True) as work:  # the corpus grows run after run
        res = campaign(fw_dir, work, args.vehicle, seconds=args.time, runs=args.runs,
                       min_steps=args.min_steps, seed=args.seed, replay_steps=args.replay_steps, say=_say)
    if res.log:
        print(_final(res.log, work, target.path), file=sys.stderr)
    for line in res.failures:
        print(f"clutchgen fuzz: {_final(line, work, target.path)}", file=sys.stderr)
    return 1 if res.failures else 0


def cmd_prove(args: argparse.Namespace) -> int:
    """Frama-C Eva from arbitrary state and inputs, in the four configurations of PROVE_RUNS."""
    from gen.checks.prove import prove_all
    from gen.workfolder import work_folder

    fw_dir = _firmware_dir(args.dir)
    target = _work_target(args)
    with work_folder(target, args.force) as work:
        runs = prove_all(fw_dir, work)
    status, total = 0, 0
    for run in runs:
        r = run.result
        _say(f"== Eva, {run.label}:\n{_final(' '.join(r.command), work, target.path)}")
        _say(r.summary())
        for a in r.alarms:
            _say(f"  {'justified' if a not in run.unjustified else 'ALARM'}: {a}")
        if not r.completed:
            print(_final(r.log[-4000:], work, target.path), file=sys.stderr)
            print("clutchgen prove: the analysis did not complete", file=sys.stderr)
            status = 1
        total += len(run.unjustified)
    _say(f"alarms not justified in DEVIATIONS.md: {total}")
    return 1 if total else status


def cmd_dist(args: argparse.Namespace) -> int:
    """The firmware folder as a reproducible tarball with SHA256SUMS, and its .sha256 beside it."""
    import hashlib

    from gen.checks.dist import checksum_path, make_dist

    path = make_dist(_firmware_dir(args.dir), Path(args.out), args.force)
    _say(f"{path}  sha256 {hashlib.sha256(path.read_bytes()).hexdigest()} (in {checksum_path(path).name})")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """Every speed and cost target of the pipeline, with PASS/MISS (a benchmark: it never fails)."""
    from gen.bench import run_all

    return run_all(_say)


def cmd_docs(args: argparse.Namespace) -> int:
    """Rewrite the configuration-key table between the config-table markers of each Markdown file."""
    from gen.config import README_TABLE_BEGIN, with_schema_table
    from gen.output import write_file_atomic

    texts = {}
    for name in args.files:
        path = Path(name)
        if not path.is_file():
            raise UserError(name, "", "expected an existing Markdown file")
        try:
            texts[path] = with_schema_table(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise UserError(name, "", f"expected the {README_TABLE_BEGIN.strip()} ... end markers") from exc
    for path, text in texts.items():
        write_file_atomic(path, text.encode("utf-8"))
        _say(f"updated {path}")
    return 0


def register(sub: Any) -> None:
    """Add the checks' subcommands to the subparsers sub."""
    def fw(p: argparse.ArgumentParser) -> None:
        p.add_argument("dir", metavar="DIR", nargs="?", default="firmware",
                       help="firmware folder written by `clutchgen firmware` (default: firmware)")

    p = sub.add_parser("check", help="cross-compile, analyse and emulate a firmware folder (sizes, stack, MISRA, "
                       "clang, instructions per step on the Cortex-M4 and M0)",
                       description="Cross-compile DIR for the Cortex-M4 and M0 and report sections, symbols, "
                       "stack frames and the worst stack path, cppcheck's MISRA C 2012 findings against "
                       "DEVIATIONS.md and clang --analyze, then run both targets' code in unicorn over scripted "
                       "standing starts: instructions per step per phase and phase change, the painted stack, "
                       "the outputs against the host build. Exit status 1 when a finding has no deviation, a "
                       "forbidden symbol is referenced, clang reports anything, an emulated output differs from "
                       "the host's or a step is over its target's budget.")
    fw(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--readme", metavar="FILE", default=None,
                   help="instead, rewrite the measured block of this Markdown file with DIR's figures: "
                   "DIR/README.md's target figures, or the block of docs/firmware-and-formats.md (with the x86 "
                   "instruction counts)")
    p.add_argument("--vehicle", metavar="FILE", default=None,
                   help="vehicle of DIR (default: the reference); its plant drives the scripted launches")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("emulate", help="instructions per step and stack of the Cortex-M4 and M0 code, in unicorn",
                       description="Only the emulated part of `clutchgen check`: DIR's cross-compiled code run "
                       "in unicorn over scripted standing starts. Exit status 1 when an output differs from the "
                       "host build's or a step is over its target's budget (M4 1000, M0 2500 instructions).")
    fw(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--vehicle", metavar="FILE", default=None, help="vehicle of DIR (default: the reference)")
    p.set_defaults(func=cmd_emulate)

    p = sub.add_parser("fuzz", help="libFuzzer under ASan + UBSan, then the corpus through the twin",
                       description="Fuzz the generated C of DIR in rounds until --min-steps controller steps, "
                       "replay the corpus through the integer twin (C == twin, declared ranges held) and "
                       "report source coverage.")
    fw(p)
    p.add_argument("--vehicle", metavar="FILE", default=None, help="vehicle of DIR (default: the reference)")
    p.add_argument("--out", default="build/fuzz", metavar="DIR",
                   help="work folder (default: build/fuzz): absent, empty or a previous output of fuzz")
    p.add_argument("--force", action="store_true", help="replace --out even when it holds files clutchgen "
                   "did not write")
    p.add_argument("--time", type=int, default=60, help="seconds per libFuzzer round")
    p.add_argument("--runs", type=int, default=None, help="inputs per libFuzzer round")
    p.add_argument("--min-steps", type=int, default=1_000_000, help="rounds until this many controller steps")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--replay-steps", type=int, default=2_000_000, help="controller steps replayed in the twin")
    p.set_defaults(func=cmd_fuzz)

    p = sub.add_parser("prove", help="Frama-C Eva from arbitrary state and inputs",
                       description="Run Eva on DIR (LP64, with RTE assertions, ILP32, 16-bit int); exit status 1 "
                       "for an alarm without a justification in DEVIATIONS.md.")
    fw(p)
    p.add_argument("--out", default="build/prove", metavar="DIR",
                   help="work folder (default: build/prove): absent, empty or a previous output of prove")
    p.add_argument("--force", action="store_true", help="replace --out even when it holds files clutchgen "
                   "did not write")
    p.set_defaults(func=cmd_prove)

    p = sub.add_parser("dist", help="pack a firmware folder as a reproducible tarball with SHA256SUMS")
    fw(p)
    p.add_argument("--out", default="dist", metavar="DIR", help="output folder (default: dist)")
    p.add_argument("--force", action="store_true", help="replace the tarball even when a file of its name was "
                   "not written by clutchgen")
    p.set_defaults(func=cmd_dist)

    p = sub.add_parser("bench", help="time every stage against its target and print PASS/MISS")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("docs", help="rewrite the configuration-key table of Markdown files",
                       description="Replace the text between the config-table markers of each FILE with the "
                       "table of every vehicle key (gen.config's schema).")
    p.add_argument("files", metavar="FILE", nargs="+", help="Markdown file with the config-table markers")
    p.set_defaults(func=cmd_docs)
