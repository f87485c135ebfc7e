"""One description of the data (gen/codegen/layout.py): the C headers, the compiled structs, the twin and the
phases all follow it.

The facts checked come from outside the layout: the generated headers read back as C text, the member
offsets the C compiler gave (through cffi's API-mode build of the firmware), and the numbering of the
paper's phases (idle, open loop, optimal, locked, in that order, then the fallback).
"""

from __future__ import annotations

import dataclasses
import json
import random
import re
from pathlib import Path
from typing import Any

import pytest
from helpers.fwfixtures import Built

from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.codegen.toolchain import array_lengths, cdef, struct_layout
from gen.twins.state import TWIN_OF, Ctrl, flatten, from_c, unflatten

REPO = Path(__file__).resolve().parents[2]


def _members(header: str, struct: str) -> list[tuple[str, str, str | None]]:
    """(C type, name, array length) of each member of a typedef struct in C text, comments removed."""
    text = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    m = re.search(r"typedef struct \{([^}]*)\}\s*" + struct + r"\s*;", text)
    assert m is not None, f"{struct} not declared"
    out = []
    for decl in m.group(1).split(";"):
        if decl.strip():
            d = re.fullmatch(r"\s*(\w+)\s+(\w+)\s*(?:\[\s*(\w+)\s*\])?\s*", decl)
            assert d is not None, decl
            out.append((d.group(1), d.group(2), d.group(3)))
    return out


@pytest.mark.parametrize("struct", layout.STRUCTS, ids=lambda s: s.name)
def test_headers_declare_the_layout(fw_default: Built, struct: layout.Struct) -> None:
    header = fw_default.fw.files[struct.header].decode()
    assert _members(header, struct.name) == [(f.ctype, f.name, f.length) for f in struct.fields]


def test_in_out_structs_are_the_interface_signals(fw_default: Built) -> None:
    header = fw_default.fw.files["clutch_ctrl.h"].decode()
    for name, signals in ((layout.IN_STRUCT, layout.INPUTS), (layout.OUT_STRUCT, layout.OUTPUTS)):
        assert _members(header, name) == [(s.ctype, s.name, None) for s in signals]
    doc = json.loads(fw_default.fw.files["interface.json"])
    assert [s["name"] for s in doc["inputs"]] == [s.name for s in layout.INPUTS]
    assert [s["name"] for s in doc["outputs"]] == [s.name for s in layout.OUTPUTS]


@pytest.mark.parametrize("struct", layout.STRUCTS, ids=lambda s: s.name)
def test_twin_structs_have_the_layout_fields(struct: layout.Struct) -> None:
    assert [f.name for f in dataclasses.fields(TWIN_OF[struct.name])] == [f.name for f in struct.fields]


def _c_leaves(ffi: Any, ctype: Any, base: int = 0, prefix: str = "") -> list[tuple[int, str, Any, int]]:
    """(offset, path, scalar type, array length) of every integer member, by the compiler's offsets."""
    out = []
    for name, f in ctype.fields:
        t = f.type
        if t.kind == "struct":
            out += _c_leaves(ffi, t, base + f.offset, f"{prefix}{name}.")
        elif t.kind == "array":
            out.append((base + f.offset, prefix + name, t.item, t.length))
        else:
            out.append((base + f.offset, prefix + name, t, 1))
    return sorted(out, key=lambda x: x[0])


def test_flatten_is_the_memory_order_of_the_compiled_struct(fw_default: Built) -> None:
    """Arbitrary bytes in a C clutch_ctrl_t: the twin's flatten() lists exactly the values read at the
    compiler's member offsets, in increasing offset, and unflatten() inverts it."""
    ffi = fw_default.ffi
    leaves = _c_leaves(ffi, ffi.typeof("clutch_ctrl_t"))
    assert [p for _, p, _, _ in leaves] == [leaf.path for leaf in layout.leaves(layout.CTRL)]
    rng = random.Random(12)
    for _ in range(20):
        c = ffi.new("clutch_ctrl_t *")
        ffi.buffer(c)[:] = bytes(rng.randrange(256) for _ in range(ffi.sizeof("clutch_ctrl_t")))
        raw = bytes(ffi.buffer(c))
        expect = []
        for off, _, t, n in leaves:
            size = ffi.sizeof(t)
            for i in range(n):
                chunk = raw[off + i * size: off + (i + 1) * size]
                expect.append(int.from_bytes(chunk, "little", signed=t.cname.startswith("int")))
        s = from_c(layout.CTRL, c[0])
        assert flatten(s) == expect
        assert unflatten(Ctrl, expect, array_lengths(fw_default.spec)) == s


def test_cdef_sizes_agree_with_the_compiled_structs(fw_default: Built) -> None:
    """The ABI-mode layout (the delay length given) and the API-mode build (left to the compiler) agree."""
    lengths = array_lengths(fw_default.spec)
    mem = struct_layout(lengths)
    for name, v in mem.items():
        assert v["sizeof"] == fw_default.ffi.sizeof(name)
    assert "[...]" in cdef() and f"[{max(fw_default.spec['design']['delay_steps'], 1)}]" in cdef(lengths)


def test_phases_are_the_papers_order_then_the_fallback_and_the_abort(fw_default: Built) -> None:
    assert [p.key for p in sorted(Phase)] == ["idle", "open_loop", "optimal", "locked", "fallback", "aborted"]
    assert [int(p) for p in sorted(Phase)] == [0, 1, 2, 3, 4, 5]
    doc = json.loads(fw_default.fw.files["interface.json"])
    assert doc["phases"] == {p.key: int(p) for p in Phase}
    header = fw_default.fw.files["clutch_ctrl.h"].decode()
    defined = dict(re.findall(r"#define CLUTCH_PHASE_(\w+) \(\(uint8_t\)(\d+)U\)", header))
    assert defined == {p.name: str(int(p)) for p in Phase}


def test_phase_numbers_are_defined_once() -> None:
    """No Python module but gen/codegen/layout.py gives a phase its number."""
    pattern = re.compile(r"^\s*PHASE_\w+\s*(?:,\s*PHASE_\w+\s*)*=\s*\d", re.M)
    found = [str(p.relative_to(REPO)) for p in sorted((REPO / "gen").rglob("*.py")) if pattern.search(p.read_text())]
    literal = re.compile(r"[\"']open_loop[\"']\s*:\s*1\b")
    found += [str(p.relative_to(REPO)) for p in sorted((REPO / "gen").rglob("*.py")) if literal.search(p.read_text())]
    assert found == []
