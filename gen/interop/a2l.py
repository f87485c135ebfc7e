"""``clutchgen a2l-addresses``: the generated clutch.a2l with its addresses filled from the ECU's linked ELF.

clutch.a2l leaves every address 0x0 (only the ECU's link knows them) and gives each
object a ``SYMBOL_LINK "symbol" offset``. This module reads the symbol table of an ELF
(:func:`gen.codegen.toolchain.elf_symbols`, pyelftools) and writes, for every CHARACTERISTIC,
AXIS_PTS and MEASUREMENT, the address symbol + offset into the object's address field
(the ``ECU_ADDRESS`` of a MEASUREMENT). It edits only those fields: every other byte of
the A2L is kept. A SYMBOL_LINK whose symbol the ELF does not define, or whose offset
lies beyond the symbol's size, is a UserError naming the ELF and the symbol.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from gen.codegen import toolchain
from gen.errors import UserError

#: The objects of an A2L whose address the SYMBOL_LINK gives.
_BLOCK = re.compile(r"(/begin (CHARACTERISTIC|AXIS_PTS|MEASUREMENT)\s.*?/end \2)", re.S)
_LINK = re.compile(r'SYMBOL_LINK\s+"([^"]+)"\s+(\d+)')
#: The address field: after the name and the quoted long identifier (and a CHARACTERISTIC's type).
_HEAD = {
    "CHARACTERISTIC": re.compile(r'(/begin CHARACTERISTIC\s+\S+\s+"[^"]*"\s+\S+\s+)(0x[0-9A-Fa-f]+)'),
    "AXIS_PTS": re.compile(r'(/begin AXIS_PTS\s+\S+\s+"[^"]*"\s+)(0x[0-9A-Fa-f]+)'),
    "MEASUREMENT": re.compile(r"(ECU_ADDRESS\s+)(0x[0-9A-Fa-f]+)"),
}


@dataclass(frozen=True)
class Symbol:
    """A defined symbol of an ELF: its address (st_value) and size (st_size) [bytes]."""

    address: int
    size: int


def elf_symbols(data: bytes, where: str) -> dict[str, Symbol]:
    """{name: Symbol} of every defined, named symbol of the ELF's .symtab; UserError if data is no ELF."""
    if data[:4] != b"\x7fELF":
        raise UserError(where, "", "expected an ELF file (the ECU's linked executable)")
    try:
        table = toolchain.elf_symbols(data)
    except ValueError as exc:
        raise UserError(where, "", f"expected a well-formed ELF file with a symbol table ({exc})") from exc
    return {name: Symbol(address, size) for name, (address, size) in table.items()}


def fill_addresses(a2l: str, symbols: dict[str, Symbol], where: str) -> tuple[str, int]:
    """a2l with the address of every object with a SYMBOL_LINK set to symbol + offset, and how many."""
    count = 0

    def fill(m: re.Match[str]) -> str:
        nonlocal count
        block, kind = m.group(1), m.group(2)
        link = _LINK.search(block)
        if link is None:
            return block
        name, offset = link.group(1), int(link.group(2))
        sym = symbols.get(name)
        if sym is None:
            raise UserError(where, name, "expected the ELF to define the A2L's SYMBOL_LINK symbol (link the "
                            "integration example's globals, or rename the SYMBOL_LINKs to yours)")
        if sym.size and offset >= sym.size:
            raise UserError(where, name, f"expected offset {offset} inside the symbol's {sym.size} bytes")
        count += 1
        return _HEAD[kind].sub(lambda h: f"{h.group(1)}0x{sym.address + offset:X}", block, count=1)

    return _BLOCK.sub(fill, a2l), count
