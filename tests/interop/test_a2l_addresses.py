"""clutchgen a2l-addresses: clutch.a2l's addresses filled from a Cortex-M4 ELF of the integration example.

The addresses are checked against pyelftools' reading of the same ELF (another reader of the
ELF format) plus the offsets pya2ldb reads from the A2L's SYMBOL_LINKs; the rest of the A2L
must be byte for byte the generated one.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.armlink import elf_symbols, link, readme_example
from helpers.ecu_tools import need, need_module
from helpers.fwfixtures import Built

pytestmark = pytest.mark.slow  # a Cortex-M4 link and an A2L import

REPO = Path(__file__).resolve().parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gen.cli", *args], capture_output=True, text=True, check=False,
                          env={**os.environ, "PYTHONPATH": str(REPO)})


@pytest.fixture(scope="module")
def elf(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    need("arm-none-eabi-gcc")
    return link(fw_default.path, readme_example(fw_default.fw.files["README.md"].decode()),
                tmp_path_factory.mktemp("a2l-addresses"))


def test_addresses_are_symbol_plus_offset(fw_default: Built, elf: Path, tmp_path: Path) -> None:
    pya2l = need_module("pya2l", "pya2ldb")
    from pya2l.api import inspect

    out = tmp_path / "clutch_ecu.a2l"
    res = _cli("a2l-addresses", str(fw_default.path / "clutch.a2l"), str(elf), "--out", str(out))
    assert res.returncode == 0, res.stderr
    session = pya2l.import_a2l(str(out), in_memory=True, progress_bar=False, loglevel="ERROR")
    symbols = elf_symbols(elf)
    seen = 0
    for model, cls in ((inspect.model.Characteristic, inspect.Characteristic),
                       (inspect.model.AxisPts, inspect.AxisPts), (inspect.model.Measurement, inspect.Measurement)):
        for row in session.query(model).all():
            obj = cls(session, row.name)
            want = symbols[obj.symbolLink.symbolLink]["value"] + obj.symbolLink.offset
            got = obj.ecuAddress if model is inspect.model.Measurement else obj.address
            assert got == want != 0, (row.name, got, want)
            seen += 1
    assert seen == len(re.findall(r"^\s+SYMBOL_LINK \"", out.read_text(), re.M))
    assert f"{seen} addresses" in res.stdout
    # nothing but the addresses changed
    original = (fw_default.path / "clutch.a2l").read_text()
    strip = re.compile(r"0x[0-9A-Fa-f]+")
    assert strip.sub("0x", out.read_text()) == strip.sub("0x", original)


def test_missing_symbol_is_one_line_and_writes_nothing(fw_default: Built, tmp_path: Path) -> None:
    need("arm-none-eabi-gcc")
    bare = tmp_path / "bare"
    elf = link(fw_default.path, "void clutch_task_init(void) {}\nvoid clutch_task_x(void) {}\n", bare)
    out = tmp_path / "out.a2l"
    res = _cli("a2l-addresses", str(fw_default.path / "clutch.a2l"), str(elf), "--out", str(out))
    assert res.returncode == 2 and not out.exists()
    assert len(res.stderr.strip().splitlines()) == 1 and "clutch_ctrl_in" in res.stderr, res.stderr
    not_elf = _cli("a2l-addresses", str(fw_default.path / "clutch.a2l"), str(fw_default.path / "README.md"),
                   "--out", str(out))
    assert not_elf.returncode == 2 and "expected an ELF file" in not_elf.stderr and not out.exists()
    # a stripped ELF has no symbol table to fill the addresses from
    stripped = tmp_path / "stripped.elf"
    subprocess.run(["arm-none-eabi-strip", "-o", str(stripped), str(elf)], check=True)
    no_tab = _cli("a2l-addresses", str(fw_default.path / "clutch.a2l"), str(stripped), "--out", str(out))
    assert no_tab.returncode == 2 and not out.exists()
    assert len(no_tab.stderr.strip().splitlines()) == 1 and "no symbol table" in no_tab.stderr, no_tab.stderr
