"""The checks' subcommands (clutchgen check, fuzz, prove, dist, bench, docs): one CLI, make targets on it.

Bad input: one line on stderr naming the place and the expectation, exit status 2, nothing written.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.fwfixtures import Built

pytestmark = pytest.mark.cost(50)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]


def _run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLUTCHGEN, *args], cwd=cwd, capture_output=True, text=True, check=False)


@pytest.mark.parametrize("command", ["check", "emulate", "fuzz", "prove", "dist"])
def test_a_folder_that_is_no_firmware_is_one_line(tmp_path: Path, command: str) -> None:
    res = _run(command, str(tmp_path))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(tmp_path) in lines[0] and "interface.json" in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_fuzz_refuses_a_stale_firmware_before_building(tmp_path: Path, fw_default: Built) -> None:
    fw = tmp_path / "fw"
    shutil.copytree(fw_default.path, fw)
    src = fw / "clutch_stab.c"
    src.write_text(src.read_text() + "\n/* edited by hand */\n")
    out = tmp_path / "out"
    res = _run("fuzz", str(fw), "--out", str(out), "--time", "1")
    assert res.returncode == 2, res.stdout + res.stderr
    line, = res.stderr.strip().splitlines()
    assert "clutch_stab.c" in line and "firmware of this vehicle" in line
    assert not out.exists()


def test_check_json_states_the_targets_sizes_and_findings(fw_default: Built) -> None:
    res = _run("check", str(fw_default.path), "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert set(doc["targets"]) == {"cortex-m4", "cortex-m0"}
    for t in doc["targets"].values():
        # Both targets are ILP32 like the x86-64 host for these int16/int32 members (AAPCS = SysV here).
        assert t["sizeof"]["clutch_ctrl_t"] == fw_default.lib.clutch_sizeof_ctrl()
        assert t["ram"] == 0, "the library has no static RAM"
        assert t["worst_stack_path"]["chain"][0][0] == "clutch_ctrl_step"
        assert t["worst_stack_path"]["bytes"] == sum(b for _, b in t["worst_stack_path"]["chain"])
    assert all(f["covered"] for f in doc["cppcheck"]["findings"])
    assert doc["clang_analyze"] == []
    # the emulated launches: every figure per target, the outputs bit-exact with the host build
    emu = doc["emulation"]
    for target, budget in (("cortex-m4", 1000), ("cortex-m0", 2500)):
        e = emu[target]
        assert e["bit_exact"] and e["mismatches"] == 0 and e["budget"] == budget
        assert e["worst"] == max(p["worst"] for p in e["phases"].values()) <= budget
        assert set(e["phases"]) == set(fw_default.spec["phases"])
        assert all(c["worst"] <= e["worst"] for c in e["changes"].values())
        static = doc["targets"][target]["worst_stack_path"]["bytes"]
        assert 0 < e["stack_high_water"] <= e["static_worst_stack"] == static
    assert doc["vehicle"] == fw_default.spec["vehicle"]["name"]


def test_docs_rewrites_the_key_table_and_refuses_a_file_without_markers(tmp_path: Path) -> None:
    md = tmp_path / "keys.md"
    md.write_text("# Keys\n\n<!-- config-table:begin -->\nold\n<!-- config-table:end -->\n\nafter\n")
    res = _run("docs", str(md))
    assert res.returncode == 0, res.stderr
    text = md.read_text()
    assert "old" not in text and text.endswith("<!-- config-table:end -->\n\nafter\n")
    for section, key in (("driveline", "J_e"), ("controller", "period"), ("fixedpoint", "word_length")):
        assert f"| `[{section}]` | `{key}` |" in text, key
    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n")
    res = _run("docs", str(plain))
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and str(plain) in res.stderr
    assert plain.read_text() == "no markers\n"


def test_make_targets_call_the_cli() -> None:
    res = subprocess.run(["make", "-n", "fuzz", "prove", "bench", "check", "dist"], cwd=REPO, capture_output=True,
                         text=True, check=False)
    assert res.returncode == 0, res.stderr
    for command in ("clutchgen fuzz firmware", "clutchgen prove firmware", "clutchgen bench",
                    "clutchgen check firmware", "clutchgen dist firmware"):
        assert command in res.stdout, command
    assert "python -m gen." not in res.stdout


def test_no_library_module_is_a_script() -> None:
    """One entry point: no module of gen/ has a __main__ block or reads sys.argv, none raises SystemExit."""
    bad = []
    for p in sorted((REPO / "gen").rglob("*.py")):
        text = p.read_text()
        if "__name__ == \"__main__\"" in text or "sys.argv" in text or "SystemExit" in text:
            bad.append(str(p.relative_to(REPO)))
    assert bad == []
