"""The hand-off as the ECU team links it: the README's integration example on the Cortex-M4, against the A2L.

The example is taken from firmware/README.md as printed, compiled with the firmware by
arm-none-eabi-gcc (the target's strict flags, newlib's nosys specs) into an ELF, and the
ELF's symbol table (pyelftools) is compared with clutch.a2l as pya2ldb reads it: every
SYMBOL_LINK names a symbol of the ELF, and the symbol's size covers the object's record
layout (or data type) at the linked offset. The bytes the ELF holds there are the
calibration's values, and CLUTCH_CAL_SECTION moves the calibration to the section asked for.
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from helpers.armlink import elf_bytes, elf_symbols, link, readme_example
from helpers.ecu_tools import need, need_module
from helpers.fwfixtures import Built

from gen.codegen import layout

pytestmark = pytest.mark.slow  # a Cortex-M4 link and an A2L import

#: Bytes of each ASAM data type.
ASAM_BYTES = {"SBYTE": 1, "UBYTE": 1, "SWORD": 2, "UWORD": 2, "SLONG": 4, "ULONG": 4}
#: struct format letter of each ASAM data type (little endian, as the Cortex-M4 build).
ASAM_STRUCT = {"UBYTE": "B", "SWORD": "h", "UWORD": "H", "SLONG": "i", "ULONG": "I"}


@pytest.fixture(scope="module")
def a2l_links(fw_default: Built) -> dict[str, tuple[str, int, int, str]]:
    """{A2L object: (symbol, offset, bytes it spans, data type)} of every object with a SYMBOL_LINK."""
    pya2l = need_module("pya2l", "pya2ldb")
    from pya2l.api import inspect

    session = pya2l.import_a2l(str(fw_default.path / "clutch.a2l"), in_memory=True, progress_bar=False,
                               loglevel="ERROR")
    links: dict[str, tuple[str, int, int, str]] = {}
    for row in session.query(inspect.model.Characteristic).all():
        c = inspect.Characteristic(session, row.name)
        links[c.name] = (c.symbolLink.symbolLink, c.symbolLink.offset, c.fnc_allocated_memory, c.fnc_asam_dtype)
    for row in session.query(inspect.model.AxisPts).all():
        a = inspect.AxisPts(session, row.name)
        dtype = a.depositAttr.axes["x"]["axis_pts"].data_type
        links[a.name] = (a.symbolLink.symbolLink, a.symbolLink.offset, a.axis_allocated_memory, dtype)
    for row in session.query(inspect.model.Measurement).all():
        m = inspect.Measurement(session, row.name)
        links[m.name] = (m.symbolLink.symbolLink, m.symbolLink.offset, ASAM_BYTES[m.datatype], m.datatype)
    return links


@pytest.fixture(scope="module")
def linked(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    need("arm-none-eabi-gcc")
    example = readme_example(fw_default.fw.files["README.md"].decode())
    return link(fw_default.path, example, tmp_path_factory.mktemp("a2l-link"))


def test_every_symbol_link_resolves_and_covers_its_record(linked: Path,
                                                          a2l_links: dict[str, tuple[str, int, int, str]]) -> None:
    symbols = elf_symbols(linked)
    assert len(a2l_links) > 20
    for name, (symbol, offset, nbytes, _) in a2l_links.items():
        assert symbol in symbols, f"{name}: SYMBOL_LINK {symbol} is not in the linked ELF"
        s = symbols[symbol]
        assert s["type"] == "STT_OBJECT", (name, s)
        assert offset >= 0 and nbytes > 0 and offset + nbytes <= s["size"], (name, offset, nbytes, s["size"])
    # the measured structs are variables (RAM), the calibration read-only data by default
    for symbol in ("clutch_ctrl_in", "clutch_ctrl_out"):
        assert symbols[symbol]["section"] in (".bss", ".data"), symbols[symbol]
    assert symbols[layout.CAL_GLOBAL]["section"] == ".rodata"


def test_linked_calibration_bytes_are_the_compiled_values(linked: Path, fw_default: Built,
                                                          a2l_links: dict[str, tuple[str, int, int, str]]) -> None:
    """Read at symbol + offset from the ELF, each calibration member is the value of the host build
    (the same C, another compiler and ABI): the A2L's offsets hold on the target."""
    symbols = elf_symbols(linked)
    base = symbols[layout.CAL_GLOBAL]["value"]
    cal = fw_default.lib.clutch_cal
    for m in layout.CAL_MEMBERS:
        symbol, offset, nbytes, dtype = a2l_links[f"{layout.CAL_GLOBAL}.{m.name}"]
        assert symbol == layout.CAL_GLOBAL
        raw = elf_bytes(linked, base + offset, nbytes)
        n = nbytes // ASAM_BYTES[dtype]
        got = list(struct.unpack(f"<{n}{ASAM_STRUCT[dtype]}", raw))
        want = list(getattr(cal, m.name)) if m.length is not None else [getattr(cal, m.name)]
        assert got == want, m.name


def test_section_macro_places_the_calibration(fw_default: Built, tmp_path: Path) -> None:
    need("arm-none-eabi-gcc")
    example = readme_example(fw_default.fw.files["README.md"].decode())
    elf = link(fw_default.path, example, tmp_path,
               ("-DCLUTCH_CAL_SECTION=__attribute__((section(\".caldata\")))",))
    symbols = elf_symbols(elf)
    assert symbols[layout.CAL_GLOBAL]["section"] == ".caldata"
    assert symbols[layout.CAL_GLOBAL]["size"] == fw_default.ffi.sizeof(layout.CAL_STRUCT)
