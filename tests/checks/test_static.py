"""Static analysis of the generated C: cppcheck's MISRA C 2012 addon and clang's analyser.

The checkers are first shown to work on small files with known defects (a
MISRA violation, a null dereference, an out-of-bounds read), so that a silent
tool (a missing addon, a checker that did not run) cannot pass for clean code.
Then every finding on the generated sources must be covered by a row of
firmware/DEVIATIONS.md, and every row must cover a finding.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from helpers.ecu_tools import need
from helpers.fwfixtures import Built, build_firmware

from gen.checks import static
from gen.checks.static import Finding, clang_analyze, cppcheck_misra, parse_deviations, unexplained
from gen.checks.tools import misra_addon
from gen.codegen.toolchain import run as real_run

pytestmark = [pytest.mark.slow, pytest.mark.cost(80)]  # cppcheck MISRA and clang --analyze over every variant

VARIANTS = {"full-16": {}, "separable-16": {"table_layout": "separable"}, "full-32": {"word_length": 32}}


@pytest.fixture(scope="module")
def variants(fw_root: Path, fw_default: Built) -> dict[str, Built]:
    return {name: (fw_default if not opts else build_firmware(fw_root, **opts)) for name, opts in VARIANTS.items()}


@pytest.fixture(scope="module")
def misra(variants: dict[str, Built]) -> dict[str, list[Finding]]:
    cppcheck = need("cppcheck")
    assert misra_addon() is not None, "cppcheck's misra.py addon is not installed"
    return {name: cppcheck_misra(b.path, cppcheck)[1] for name, b in variants.items()}


CANARY = """#include <stdint.h>
int32_t canary(int32_t x);
int32_t canary(int32_t x)
{
    int16_t narrow;
    narrow = x;
    if (x > 0) {
        return 1;
    }
    return (int32_t)narrow;
}
"""


def test_misra_addon_reports_known_violations(tmp_path: Path) -> None:
    cppcheck = need("cppcheck")
    (tmp_path / "canary.c").write_text(CANARY)
    _, findings = cppcheck_misra(tmp_path, cppcheck)
    rules = {f.rule for f in findings}
    assert {"10.3", "15.5"} <= rules, findings  # narrowing assignment; two exits
    assert sorted(p.name for p in tmp_path.iterdir()) == ["canary.c"]  # the addon's .dump files went elsewhere
    assert {f.file for f in findings} == {"canary.c"}  # and the findings name the folder's file


def test_misra_only_reads_the_firmware_folder(fw_default: Built, monkeypatch: pytest.MonkeyPatch) -> None:
    """What `clutchgen check` analyses is the user's folder, which it only reads: cppcheck (the real one) is
    started outside it and given no path inside it, since its addon writes .dump and .ctu-info files beside
    every source it is given (and removes some of them when done, so a listing afterwards cannot tell)."""
    cppcheck = need("cppcheck")
    folder = fw_default.path.resolve()
    calls: list[tuple[list[str], Path]] = []

    def spy(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
        calls.append(([str(c) for c in cmd], Path(cwd).resolve()))
        return real_run(cmd, cwd=cwd)

    monkeypatch.setattr(static, "run", spy)
    before = sorted(p.name for p in folder.iterdir())
    _, findings = cppcheck_misra(folder, cppcheck)
    assert before == sorted(fw_default.fw.files) == sorted(p.name for p in folder.iterdir())
    (cmd, cwd), = calls
    assert not cwd.is_relative_to(folder), cwd
    inside = [a for a in cmd[1:] if Path(a).is_absolute() and Path(a).resolve().is_relative_to(folder)]
    assert inside == [], inside
    assert sum(a.endswith(".c") for a in cmd) == len(list(folder.glob("*.c")))  # every source still analysed
    assert {f.file for f in findings} <= set(fw_default.fw.files)  # findings name the folder's files


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_misra_finding_is_a_listed_deviation(misra: dict[str, list[Finding]],
                                                   variants: dict[str, Built], variant: str) -> None:
    deviations = parse_deviations(variants[variant].fw.files["DEVIATIONS.md"].decode())
    assert deviations, "DEVIATIONS.md lists no deviation"
    bad = unexplained(misra[variant], deviations)
    assert not bad, "findings not covered by DEVIATIONS.md:\n" + "\n".join(
        f"  {f.file}:{f.line}:{f.column} {f.id} '{f.symbol}' {f.message}" for f in bad)


def test_every_deviation_is_needed_and_has_a_reason(misra: dict[str, list[Finding]], fw_default: Built) -> None:
    deviations = parse_deviations(fw_default.fw.files["DEVIATIONS.md"].decode())
    for d in deviations:
        assert re.fullmatch(r"\d+\.\d+", d.rule), d.rule
        assert d.category in ("Advisory", "Required"), f"rule {d.rule}: a {d.category} rule cannot be deviated"
        assert len(d.reason.split()) >= 20, f"rule {d.rule}: the reason is too short to be one"
        assert any(d.covers(f) for f in misra["full-16"]), f"deviation {d.rule} covers no finding: remove it"
        assert all(not any(ch in p for ch in " |") for p in d.files + d.symbols)


def test_only_the_cppcheck_and_misra_ids_appear(misra: dict[str, list[Finding]]) -> None:
    """A finding that is not a rule id (an addon crash, an unparsed line) is never taken for clean code."""
    for findings in misra.values():
        assert not [f for f in findings if f.id in ("unparsed", "internalError", "syntaxError")
                    or f.id.startswith(("misra-config", "misra-c2012-0"))], findings


NULL_DEREF = """#include <stddef.h>
int first(const int *p);
int first(const int *p) { const int *q = NULL; if (p == NULL) { return *q; } return p[0]; }
int past(int i);
int past(int i) { static const int t[4] = { 1, 2, 3, 4 }; int r = 0; if (i == 4) { r = t[i]; } return r; }
"""


def test_clang_analyzer_reports_known_defects(tmp_path: Path) -> None:
    clang = need("clang")
    (tmp_path / "defects.c").write_text(NULL_DEREF)
    diags = clang_analyze(tmp_path, clang)
    text = "\n".join(diags)
    assert "null pointer" in text.lower(), diags
    assert "out of bound" in text.lower(), diags  # the alpha.security.ArrayBoundV2 checker ran


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_clang_analyzer_is_clean(variants: dict[str, Built], variant: str) -> None:
    clang = need("clang")
    diags = clang_analyze(variants[variant].path, clang)
    assert diags == [], "\n".join(diags)
