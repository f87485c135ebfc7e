"""Frama-C's Eva on the generated C: ``clutch_ctrl_step`` and every block analysed from arbitrary state and inputs.

The entry point is ``templates/harness/prove_main.c``; :func:`prove` runs Eva
and returns the unproven properties, :func:`justified_alarms` reads the
justifications in ``DEVIATIONS.md``, :func:`prove_all` makes the runs of
`clutchgen prove`.
"""

from __future__ import annotations

import csv
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from gen.checks.harness import HARNESS_DIR, write_limits
from gen.checks.tools import need
from gen.codegen.toolchain import c_sources, run

#: Kernel warnings Eva turns into alarms: signed and unsigned overflow, shifts of negative
#: values, narrowing conversions that change the value, invalid pointers.
EVA_WARN = ["-warn-signed-overflow", "-warn-unsigned-overflow", "-warn-left-shift-negative",
            "-warn-right-shift-negative", "-warn-signed-downcast", "-warn-unsigned-downcast",
            "-warn-pointer-downcast", "-warn-invalid-pointer", "-warn-invalid-bool"]
#: Eva's precision: about a second here, and ample for zero alarms (precision 8 takes 4 s).
EVA_PRECISION = ["-eva-precision", "5"]


@dataclass
class Alarm:
    """One property Eva could not prove (an alarm, or an unproven assertion)."""

    file: str
    line: int
    function: str
    kind: str
    status: str
    property: str

    def key(self) -> tuple[str, str, str, str]:
        """What a justification names: file, function, kind and the property (no line number)."""
        return (self.file, self.function, self.kind, " ".join(self.property.split()))

    def __str__(self) -> str:
        return f"{self.file}:{self.line} {self.function}: {self.kind} ({self.status}): {self.property}"


@dataclass
class EvaResult:
    """An Eva run: unproven properties, counts from the summary and the report, runtime."""

    returncode: int
    seconds: float
    alarms: list[Alarm]
    summary_alarms: int | None
    statuses: dict[str, dict[str, int]]  # property kind -> status -> count (generated sources and entry)
    functions: str
    statements: str
    completed: bool
    log: str
    command: list[str]
    rte: bool = False

    @property
    def checked(self) -> int:
        """Properties of the analysed sources with a status (run-time errors, preconditions, assertions)."""
        return sum(sum(v.values()) for v in self.statuses.values())

    def summary(self) -> str:
        st = ", ".join(f"{kind} {'/'.join(f'{n} {s.lower()}' for s, n in sorted(v.items()))}"
                       for kind, v in sorted(self.statuses.items()))
        # With -rte, Eva's summary counts the RTE plug-in's assertions among its alarms: not shown.
        head = (f"{self.checked} properties checked" if self.rte else f"{self.summary_alarms} alarms")
        return (f"Eva: {head}, {len(self.alarms)} unproven; {self.functions}; {self.statements}; "
                f"{self.seconds:.1f} s" + (f"\n  statuses: {st}" if st else ""))


def eva_command(fw_dir: Path, out: Path, rte: bool = False, machdep: str = "x86_64") -> list[str]:
    """The frama-c command line of the proof for the firmware in fw_dir.

    With rte, the RTE plug-in first writes an explicit assertion for every possible
    run-time error (so that the report counts every check), which Eva then proves. machdep
    sets the sizes of the C types (x86_32 has the ILP32 model of the Cortex-M targets); that run
    also takes the Cortex-M0's division loop (CF_DIVIDE_LOOP), the others the C division.
    """
    fw_dir = Path(fw_dir).resolve()
    out = Path(out).resolve()
    inc = write_limits(fw_dir, out / "include")
    m0_loop = " -DCF_DIVIDE_LOOP" if machdep == "x86_32" else ""
    return [need("frama-c"), "-machdep", machdep, "-pp-annot",
            f"-cpp-extra-args=-I{fw_dir} -I{inc}{m0_loop}",
            str(HARNESS_DIR / "prove_main.c"), *map(str, c_sources(fw_dir)),
            *EVA_WARN, *(["-rte", "-then"] if rte else []), "-eva", *EVA_PRECISION, "-eva-no-show-progress",
            "-then", "-report-csv", str(out / "eva-all.csv"),
            "-then", "-report-csv", str(out / "eva.csv"), "-report-no-proven"]


def _csv_rows(text: str) -> list[list[str]]:
    rows = list(csv.reader(text.splitlines(), delimiter="\t"))
    return [r for r in rows[1:] if len(r) >= 7]


def parse_eva(log: str, unproven_csv: str, all_csv: str = ""
              ) -> tuple[list[Alarm], int | None, dict[str, dict[str, int]], str, str]:
    """Unproven properties from Eva's CSV report, statuses of the rest, and the counts of its summary."""
    alarms = [Alarm(Path(r[1]).name, int(r[2] or 0), r[3], r[4], r[5], r[6])
              for r in _csv_rows(unproven_csv) if r[0] != "FRAMAC_SHARE/libc"]
    statuses: dict[str, dict[str, int]] = {}
    for r in _csv_rows(all_csv):
        if r[0] != "FRAMAC_SHARE/libc":
            kind = re.sub(r" of \w+$", "", r[4])
            statuses.setdefault(kind, {}).setdefault(r[5], 0)
            statuses[kind][r[5]] += 1
    m = re.search(r"(\d+) alarms? generated by the analysis", log)
    n = int(m.group(1)) if m else None
    fn = re.search(r"(\d+ functions analyzed \(out of \d+\)[^\n]*)", log)
    st = re.search(r"(\d+ statements reached \(out of \d+\)[^\n]*)", log)
    return alarms, n, statuses, fn.group(1) if fn else "?", st.group(1) if st else "?"


def prove(fw_dir: Path, out: Path, rte: bool = False, machdep: str = "x86_64") -> EvaResult:
    """Run Eva on the firmware in fw_dir from prove_main.c; out receives the CSV reports."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for name in ("eva.csv", "eva-all.csv"):
        (out / name).unlink(missing_ok=True)
    cmd = eva_command(fw_dir, out, rte, machdep)
    t0 = time.monotonic()
    res = run(cmd, cwd=out)
    seconds = time.monotonic() - t0
    log = res.stdout + res.stderr
    unproven = (out / "eva.csv").read_text() if (out / "eva.csv").exists() else ""
    everything = (out / "eva-all.csv").read_text() if (out / "eva-all.csv").exists() else ""
    alarms, n, statuses, fns, stmts = parse_eva(log, unproven, everything)
    completed = (res.returncode == 0 and "Values at end of function main" in log
                 and "User Error" not in log and bool(unproven))
    return EvaResult(res.returncode, seconds, alarms, n, statuses, fns, stmts, completed, log, cmd, rte)


#: The delimited section of DEVIATIONS.md that holds the Eva justifications.
EVA_SECTION = "## Frama-C Eva"
JUSTIFIED = re.compile(r"^\s*[-*]\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|\s*(.+?)\s*$")


def justified_alarms(deviations_md: str) -> dict[tuple[str, str, str, str], str]:
    """The justified alarms of the Eva section: {(file, function, kind, property): justification}.

    Each is one list item: - `file` | `function` | `kind` | `property` | why it cannot happen.
    """
    out: dict[tuple[str, str, str, str], str] = {}
    lines = deviations_md.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == EVA_SECTION)
    except StopIteration:
        return out
    for line in lines[start + 1:]:
        if line.startswith("## "):
            break
        m = JUSTIFIED.match(line)
        if m:
            out[(m.group(1), m.group(2), m.group(3), " ".join(m.group(4).split()))] = m.group(5)
    return out


def unjustified(alarms: Sequence[Alarm], deviations_md: str) -> list[Alarm]:
    """Alarms without a justification in DEVIATIONS.md."""
    just = justified_alarms(deviations_md)
    return [a for a in alarms if a.key() not in just]



#: The runs of `clutchgen prove`: (machdep, rte, what it shows).
PROVE_RUNS = (("x86_64", False, "the proof (LP64 host)"),
              ("x86_64", True, "with an RTE assertion for every check"),
              ("x86_32", False, "ILP32, the type sizes of the Cortex-M targets, with the M0's division loop"),
              ("x86_16", False, "16-bit int: no dependence on the width of int"))


@dataclass
class ProveRun:
    """One run of :data:`PROVE_RUNS`: what it shows, its result, and its alarms without a justification."""

    label: str
    result: EvaResult
    unjustified: list[Alarm]


def prove_all(fw_dir: Path, out: Path) -> list[ProveRun]:
    """Every run of :data:`PROVE_RUNS` on the firmware in fw_dir, each into its own folder of out."""
    fw_dir = Path(fw_dir).resolve()
    dev = fw_dir / "DEVIATIONS.md"
    text = dev.read_text() if dev.exists() else ""
    runs = []
    for machdep, rte, label in PROVE_RUNS:
        r = prove(fw_dir, Path(out) / f"{machdep}{'-rte' if rte else ''}", rte, machdep)
        runs.append(ProveRun(label, r, unjustified(r.alarms, text)))
    return runs

