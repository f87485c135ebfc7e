"""The standing mutation check (``make mutate``): plant each curated bug, run the tests meant to catch it.

Every mutant of ``mutants.toml`` is one plausible, one-line bug (sometimes the
same bug in the C template and in the integer twin, so that the bit-exact
tests cannot see it). For each: a scratch copy of the repository's tracked
files gets the edit, the firmware is regenerated there when the mutant says
so, and the mutant's tests run against that copy (``PYTHONPATH`` points at
it; ``gen.templates`` is linked in so the copy's templates render). A test
run that fails kills the mutant; one that passes lets it survive. An edit
whose anchor is no longer found exactly once is reported as stale, not run.

    python tests/mutation/run.py [--only ID ...] [--json FILE]

Prints one line per mutant, the score and the survivors; exit 1 if any
mutant survived or is stale.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LIST = Path(__file__).resolve().parent / "mutants.toml"


@dataclass(frozen=True)
class Edit:
    file: str
    old: str
    new: str


@dataclass(frozen=True)
class Mutant:
    id: str
    why: str
    edits: tuple[Edit, ...]
    tests: tuple[str, ...]
    regenerate: bool


def load(path: Path = LIST) -> list[Mutant]:
    """The curated mutants, in file order."""
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    out = []
    for m in doc["mutant"]:
        edits = tuple(Edit(e["file"], e["old"], e["new"]) for e in m["edit"])
        out.append(Mutant(m["id"], m["why"], edits, tuple(m["tests"]), bool(m.get("regenerate", False))))
    ids = [m.id for m in out]
    if len(set(ids)) != len(ids):
        raise ValueError("mutants.toml: duplicate id")
    return out


def stale(m: Mutant, root: Path = REPO) -> list[str]:
    """The edits of m whose anchor is not found exactly once (the code moved on: update the list)."""
    bad = []
    for e in m.edits:
        text = (root / e.file).read_text(encoding="utf-8")
        if text.count(e.old) != 1:
            bad.append(f"{e.file}: anchor found {text.count(e.old)} times")
    return bad


def scratch_copy(dst: Path) -> None:
    """The tracked files of the repository (as in the work tree) into dst, with gen/templates linked."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    for name in files.decode().split("\0"):
        if not name or not (REPO / name).is_file():
            continue
        (dst / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, dst / name)
    (dst / "gen" / "templates").symlink_to(dst / "templates", target_is_directory=True)
    # the tests that run the console script find it where make put it; it imports gen from PYTHONPATH
    (dst / ".venv").symlink_to(REPO / ".venv", target_is_directory=True)


def _env(root: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(root), CI=os.environ.get("CI", "true"))
    env.pop("PYTEST_ADDOPTS", None)
    return env


def run_one(m: Mutant, root: Path) -> tuple[str, str]:
    """("killed" | "survived" | "error", detail) for one mutant applied to the scratch copy at root."""
    originals = {e.file: (root / e.file).read_text(encoding="utf-8") for e in m.edits}
    try:
        for e in m.edits:
            p = root / e.file
            p.write_text(p.read_text(encoding="utf-8").replace(e.old, e.new), encoding="utf-8")
        if m.regenerate:
            gen = subprocess.run([sys.executable, "-c", "import sys; from gen.cli import main; "
                                  "sys.exit(main(['firmware', '--out', 'firmware']))"],
                                 cwd=root, env=_env(root), capture_output=True, text=True, check=False)
            if gen.returncode != 0:
                return "killed", "the generator itself refuses it: " + (gen.stderr.strip().splitlines() or ["?"])[-1]
        res = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                              "-m", "", *m.tests], cwd=root, env=_env(root), capture_output=True, text=True,
                             check=False)
        if res.returncode == 1:
            failed = [ln for ln in res.stdout.splitlines() if ln.startswith("FAILED")]
            return "killed", failed[0] if failed else "tests failed"
        if res.returncode == 0:
            return "survived", "all its tests pass"
        return "error", f"pytest exit {res.returncode}: {res.stdout.strip().splitlines()[-1:]}"
    finally:
        for f, text in originals.items():
            (root / f).write_text(text, encoding="utf-8")
        if m.regenerate:
            shutil.rmtree(root / "firmware")
            shutil.copytree(REPO / "firmware", root / "firmware")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="make mutate", description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="mutant ids to run (default: all)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    mutants = [m for m in load() if args.only is None or m.id in args.only]
    results: dict[str, tuple[str, str]] = {}
    with tempfile.TemporaryDirectory(prefix="clutchgen-mutate-") as tmp:
        root = Path(tmp)
        scratch_copy(root)
        for m in mutants:
            bad = stale(m, root)
            results[m.id] = ("stale", "; ".join(bad)) if bad else run_one(m, root)
            print(f"{results[m.id][0]:9s} {m.id}: {results[m.id][1]}", flush=True)
    killed = sum(1 for s, _ in results.values() if s == "killed")
    survivors = [k for k, (s, _) in results.items() if s != "killed"]
    print(f"mutation score: {killed}/{len(results)} curated mutants killed"
          f" ({100.0 * killed / max(len(results), 1):.0f} %)")
    if survivors:
        print("not killed: " + ", ".join(survivors))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"killed": killed, "total": len(results),
                                         "results": {k: list(v) for k, v in results.items()}}, indent=2) + "\n")
    return 0 if not survivors else 1


if __name__ == "__main__":
    sys.exit(main())
