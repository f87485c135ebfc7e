"""Static analysis of the generated C: cppcheck with its MISRA C 2012 addon, the deviations, clang --analyze."""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from gen.checks.tools import ADDON_DIRS, ToolMissingError, misra_addon
from gen.codegen.toolchain import CPPCHECK_PLATFORM, c_sources, checked, run
from gen.errors import ToolError

#: clang static analyser checkers enabled besides its default set.
CLANG_EXTRA_CHECKERS = (
    "alpha.security.ArrayBoundV2", "alpha.core.Conversion", "alpha.core.PointerArithm", "alpha.core.SizeofPtr",
    "alpha.core.BoolAssignment", "alpha.unix.cstring.OutOfBounds", "alpha.security.ReturnPtrRange",
)


@dataclass(frozen=True)
class Finding:
    """One static-analysis report."""

    file: str
    line: int
    column: int
    severity: str
    id: str
    message: str
    symbol: str = ""

    @property
    def rule(self) -> str:
        """'misra-c2012-10.8' -> '10.8'; other ids unchanged."""
        return self.id.removeprefix("misra-c2012-")


def _identifier_at(lines: list[str], line: int, column: int) -> str:
    """The identifier a finding points at (the macro name of a `#define` line, at column 0)."""
    if not 1 <= line <= len(lines):
        return ""
    text = lines[line - 1]
    if m := re.match(r"\s*#\s*define\s+(\w+)", text):
        if column <= 1 or text.find(m.group(1)) <= column:
            return m.group(1)
    m = re.compile(r"[A-Za-z_]\w*").match(text, max(column - 1, 0))
    return m.group(0) if m else ""


def cppcheck_misra(fw_dir: Path, cppcheck: str = "cppcheck") -> tuple[str, list[Finding]]:
    """cppcheck with the MISRA C 2012 addon over the sources: (version, findings).

    Every finding counts: the addon's (misra-c2012-*) and cppcheck's own
    warning, portability and performance checks. Only the information message
    that the system headers are not analysed is suppressed (they are the
    toolchain's, not ours). No inline suppressions are honoured.

    The addon writes its .dump and .ctu-info files beside each source: it runs on a
    private copy of the folder's C files, so that the folder itself is only read.
    """
    if misra_addon() is None:
        raise ToolMissingError("cppcheck's MISRA addon misra.py not found in " + ", ".join(ADDON_DIRS))
    fw_dir = Path(fw_dir).resolve()
    with tempfile.TemporaryDirectory(prefix="clutchgen-misra-") as tmp:
        work = Path(tmp)
        for src in sorted([*fw_dir.glob("*.c"), *fw_dir.glob("*.h")]):
            shutil.copyfile(src, work / src.name)
        srcs = [str(work / p.name) for p in c_sources(fw_dir)]
        cmd = [cppcheck, "--addon=misra", "--std=c99", f"--platform={CPPCHECK_PLATFORM}",
               "--enable=warning,portability,performance", "--quiet", "--suppress=missingIncludeSystem",
               "--template={file}\t{line}\t{column}\t{severity}\t{id}\t{message}", "-I", str(work), *srcs]
        res = run(cmd, cwd=work)
        if res.returncode != 0:
            raise ToolError(f"cppcheck failed ({res.returncode}):\n{res.stderr}")
        findings = _findings(res.stderr)
    version = checked([cppcheck, "--version"]).stdout.strip()
    return version, findings


def _findings(stderr: str) -> list[Finding]:
    """cppcheck's tab-separated template lines as findings (a line of another form: an 'unparsed' error)."""
    cache: dict[str, list[str]] = {}
    findings = []
    for line in stderr.splitlines():
        parts = line.split("\t")
        if len(parts) != 6:
            if line.strip():
                findings.append(Finding("", 0, 0, "error", "unparsed", line))
            continue
        path = Path(parts[0])
        if path.name not in cache:
            cache[path.name] = path.read_text().splitlines() if path.is_file() else []
        ln, col = int(parts[1] or 0), int(parts[2] or 0)
        findings.append(Finding(path.name, ln, col, parts[3], parts[4], parts[5],
                                _identifier_at(cache[path.name], ln, col)))
    return findings


@dataclass(frozen=True)
class Deviation:
    """A documented deviation: a rule, the files and identifiers it covers, and why."""

    rule: str
    category: str
    files: tuple[str, ...]
    symbols: tuple[str, ...]
    reason: str

    def covers(self, f: Finding) -> bool:
        return (f.rule == self.rule and any(fnmatch.fnmatchcase(f.file, p) for p in self.files)
                and any(fnmatch.fnmatchcase(f.symbol, p) for p in self.symbols))


def parse_deviations(markdown: str) -> list[Deviation]:
    """The deviations table of DEVIATIONS.md (between ``<!-- deviations:begin/end -->``)."""
    m = re.search(r"<!-- deviations:begin -->(.*?)<!-- deviations:end -->", markdown, re.S)
    if m is None:
        raise ValueError("DEVIATIONS.md has no deviations table")
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in m.group(1).strip().splitlines() if line.strip().startswith("|")]
    out = []
    for row in rows[2:]:
        rule, category, files, symbols, reason = row[:5]
        split = [s.strip().strip("`") for s in files.split(",")], [s.strip().strip("`") for s in symbols.split(",")]
        out.append(Deviation(rule.strip("`"), category, tuple(split[0]), tuple(split[1]), reason))
    return out


def unexplained(findings: Iterable[Finding], deviations: Sequence[Deviation]) -> list[Finding]:
    """The findings no deviation covers."""
    return [f for f in findings if not any(d.covers(f) for d in deviations)]


def clang_analyze(fw_dir: Path, clang: str = "clang", files: Sequence[Path] | None = None) -> list[str]:
    """clang --analyze (default checkers plus :data:`CLANG_EXTRA_CHECKERS`): its diagnostics, one per line."""
    fw_dir = Path(fw_dir).resolve()
    diags: list[str] = []
    for src in files if files is not None else c_sources(fw_dir):
        cmd = [clang, "--analyze", "-std=c99", "-I", str(fw_dir), "--analyzer-output", "text",
               "-Xclang", "-analyzer-checker=" + ",".join(CLANG_EXTRA_CHECKERS), "-o", os.devnull, str(src)]
        res = run(cmd, cwd=fw_dir)
        if res.returncode != 0:
            diags.append(f"{Path(src).name}: clang exited with {res.returncode}: {res.stderr.strip()}")
        diags += [line for line in res.stderr.splitlines() if re.search(r"\b(warning|error):", line)]
    return diags

