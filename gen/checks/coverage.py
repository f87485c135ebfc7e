"""Source coverage of the generated C by a corpus: clang's coverage build of the harness and llvm-cov."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from gen.checks.tools import need
from gen.codegen.toolchain import c_files, checked, run

#: llvm-profdata and llvm-cov, unversioned or as Debian names them.
LLVM_PROFDATA = ("llvm-profdata", "llvm-profdata-14")
LLVM_COV = ("llvm-cov", "llvm-cov-14")


def source_coverage(exe: Path, paths: Sequence[Path], out: Path, fw_dir: Path,
                    more: Sequence[tuple[Path, Sequence[Path]]] = ()) -> dict[str, dict[str, float]]:
    """Line/function/region coverage of the generated .c files by the coverage build over paths.

    ``more`` adds (coverage build, paths) runs of other builds of the same sources (another calibration,
    clutch_cal.c differing in its data only): their profiles merge with exe's, function by function.
    """
    profdata_tool = need(*LLVM_PROFDATA)
    cov_tool = need(*LLVM_COV)
    raws = []
    for i, (x, p) in enumerate([(exe, paths), *more]):
        raw = out / f"cov{i}.profraw"
        run([x, *p], env=dict(os.environ, LLVM_PROFILE_FILE=str(raw)))
        raws.append(str(raw))
    prof = out / "cov.profdata"
    checked([profdata_tool, "merge", "-sparse", *raws, "-o", str(prof)])
    res = checked([cov_tool, "export", "-summary-only", f"-instr-profile={prof}", str(exe),
                *map(str, c_files(fw_dir))])
    doc = json.loads(res.stdout)
    cov: dict[str, dict[str, float]] = {}
    for f in doc["data"][0]["files"]:
        name = Path(f["filename"]).name
        if Path(f["filename"]).resolve().parent == Path(fw_dir).resolve():
            s = f["summary"]
            cov[name] = {k: s[k]["percent"] for k in ("lines", "functions", "regions", "branches")}
    return cov


def coverage_report(exe: Path, paths: Sequence[Path], out: Path, fw_dir: Path) -> str:
    """llvm-cov's text report of uncovered lines of the generated sources (for humans)."""
    cov_tool = need(*LLVM_COV)
    res = checked([cov_tool, "report", f"-instr-profile={out / 'cov.profdata'}", str(exe),
                *map(str, c_files(fw_dir))])
    return res.stdout

