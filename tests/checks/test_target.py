"""Target build: the generated C cross-compiled for Cortex-M4 and Cortex-M0, and what the objects say.

Every fact is read back from the objects with binutils (sections, symbols,
instructions), from gcc's own -fstack-usage and -fcallgraph-info output, or
from probes the target compiler evaluates (sizeof, offsetof); the README and
interface.json are then checked against those facts.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest
from helpers.ecu_tools import markdown_table, need, numbers
from helpers.fwfixtures import Built

from gen.checks.stack import STEP, worst_stack_path
from gen.checks.target import PROBED_STRUCTS, TargetBuild, allowed_symbol_table, cross_compile, forbidden
from gen.codegen.toolchain import TARGETS, strict_target_flags

pytestmark = pytest.mark.slow  # cross builds for Cortex-M4 and Cortex-M0

TARGETS = sorted(TARGETS)


@pytest.fixture(scope="module")
def builds(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> dict[str, TargetBuild]:
    need("arm-none-eabi-gcc")
    root = tmp_path_factory.mktemp("ecu-target")
    return {t: cross_compile(fw_default.path, root / t, t) for t in TARGETS}


def test_flags_are_the_strict_warning_set_and_one_optimisation_level() -> None:
    from gen.codegen.toolchain import STRICT_WARNINGS

    for target in TARGETS:
        flags = strict_target_flags(target)
        assert flags[:len(STRICT_WARNINGS)] == STRICT_WARNINGS and "-Werror" in flags
        assert len([f for f in flags if f.startswith("-O")]) == 1, flags  # the host's -O2 is not added twice
        assert {f"-mcpu={target}", "-mthumb", "-mfloat-abi=soft", "-O2", "-ffunction-sections"} <= set(flags)


@pytest.mark.parametrize("target", TARGETS)
def test_every_source_cross_compiles_warning_free(builds: dict[str, TargetBuild], fw_default: Built,
                                                  target: str) -> None:
    b = builds[target]
    assert sorted(b.objects) == sorted(p.name for p in fw_default.path.glob("*.c"))
    noisy = {name: o.diagnostics for name, o in b.objects.items() if o.diagnostics.strip()}
    assert not noisy, f"{target}: compiler output under {' '.join(b.flags)}: {noisy}"


@pytest.mark.parametrize("target", TARGETS)
def test_no_float_division_heap_or_stdio_symbol(builds: dict[str, TargetBuild], target: str) -> None:
    b = builds[target]
    externals = b.referenced_externals()
    assert not forbidden(externals), f"{target} references {forbidden(externals)}"
    every_undefined = {s for o in b.objects.values() for s in o.undefined}
    assert not [s for s in every_undefined if re.search(r"div|mod", s) and s.startswith("__")]
    assert not [s for s in every_undefined if s.startswith(("__aeabi_f", "__aeabi_d", "__aeabi_i2", "__aeabi_l2"))]


@pytest.mark.parametrize("target", TARGETS)
def test_division_instructions_only_where_the_core_has_them(builds: dict[str, TargetBuild], target: str) -> None:
    """ARMv7-M has UDIV and SDIV, ARMv6-M neither (ARM v6-M ARM: no divide). The C divides only unsigned, in
    cf_udiv_sat: UDIV on the M4 (the friction step and the supervisor's divisions), no divide instruction on the
    M0 (its loop); no SDIV and no VFP instruction anywhere."""
    b = builds[target]
    seen: set[str] = set()
    for name in b.objects:
        obj = b.out_dir / f"{Path(name).stem}.o"
        text = subprocess.run(["arm-none-eabi-objdump", "-d", str(obj)], capture_output=True, text=True,
                              check=True).stdout
        mnemonics = {line.split("\t")[2].split()[0] for line in text.splitlines() if line.count("\t") >= 2}
        assert "sdiv" not in mnemonics, f"{target} {name}: a signed division"
        assert not [m for m in mnemonics if m.startswith("v")], f"{target} {name}: floating-point instruction"
        if "udiv" in mnemonics:
            seen.add(name)
    assert seen == ({"clutch_ctrl.c", "clutch_friction.c"} if target == "cortex-m4" else set()), seen


@pytest.mark.parametrize("target", TARGETS)
def test_library_symbols_are_those_the_readme_lists(builds: dict[str, TargetBuild], fw_default: Built,
                                                    target: str) -> None:
    """Referenced externals are allowed by firmware/README.md, and what it says is referenced is."""
    table = allowed_symbol_table(fw_default.fw.files["README.md"].decode())
    referenced = builds[target].referenced_externals()
    allowed = {s for s, col in table.items() if col[target] in ("yes", "permitted")}
    claimed = {s for s, col in table.items() if col[target] == "yes"}
    assert referenced <= allowed, f"{target}: not in the README's table: {sorted(referenced - allowed)}"
    assert claimed <= referenced, f"{target}: the README says these are referenced, they are not: " \
                                  f"{sorted(claimed - referenced)}"
    assert not forbidden(allowed), "the README allows a forbidden symbol"


@pytest.mark.parametrize("target", TARGETS)
def test_sizes_and_no_static_ram(builds: dict[str, TargetBuild], fw_default: Built, target: str) -> None:
    b = builds[target]
    doc = json.loads(fw_default.fw.files["interface.json"])
    assert all(o.ram == 0 for o in b.objects.values()), {n: o.ram for n, o in b.objects.items()}
    assert b.objects["clutch_tables.c"].rodata == sum(t["bytes"] for t in doc["tables"].values())
    assert b.objects["clutch_tables.c"].text == 0
    # the calibration: data only, the one const global, as large as the target's clutch_cal_t
    assert b.objects["clutch_cal.c"].text == 0
    assert b.objects["clutch_cal.c"].rodata == b.sizeof["clutch_cal_t"]
    for name, o in b.objects.items():
        if name not in ("clutch_tables.c", "clutch_cal.c"):
            assert o.text > 0, name
    assert b.flash == sum(o.text + o.rodata for o in b.objects.values())


@pytest.mark.parametrize("target", TARGETS)
def test_struct_sizes_and_offsets_match_the_readme(builds: dict[str, TargetBuild], fw_default: Built,
                                                   target: str) -> None:
    b = builds[target]
    readme = fw_default.fw.files["README.md"].decode()
    m = re.search(r"one `clutch_ctrl_t` per controlled clutch \((\d+) bytes", readme)
    assert m is not None and int(m.group(1)) == b.sizeof["clutch_ctrl_t"]
    mem = {r["what"]: r["bytes"] for r in markdown_table(readme, "## Memory")}
    assert int(mem["`clutch_ctrl_t` per instance".replace("`", "")]) == b.sizeof["clutch_ctrl_t"]
    assert numbers(mem["clutch_ctrl_in_t, clutch_ctrl_out_t"]) == [b.sizeof["clutch_ctrl_in_t"],
                                                                   b.sizeof["clutch_ctrl_out_t"]]
    for heading, struct in (("### Inputs (clutch_ctrl_in_t)", "clutch_ctrl_in_t"),
                            ("### Outputs (clutch_ctrl_out_t)", "clutch_ctrl_out_t")):
        rows = markdown_table(readme.replace("`", ""), heading)
        for r in rows:
            assert int(r["offset in struct"]) == b.probed[f"offsetof({struct}, {r['signal']})"], r["signal"]
    # and so do the SYMBOL_LINK offsets of clutch.a2l's MEASUREMENTs and of the calibration's objects
    a2l = fw_default.fw.files["clutch.a2l"].decode()
    links = re.findall(r"/begin (?:MEASUREMENT|CHARACTERISTIC|AXIS_PTS) (\w+)\.(\w+) .*?SYMBOL_LINK \"(\w+)\" (\d+)",
                       a2l, re.S)
    assert len(links) == len(b.probed) - len(PROBED_STRUCTS)
    for instance, member, symbol, offset in links:
        assert instance == symbol
        assert int(offset) == b.probed[f"offsetof({instance}_t, {member})"], member
    # the host build (cffi) agrees with the target
    assert fw_default.lib.clutch_sizeof_ctrl() == b.sizeof["clutch_ctrl_t"]


@pytest.mark.parametrize("target", TARGETS)
def test_every_frame_is_static_and_the_call_graph_has_no_recursion(builds: dict[str, TargetBuild],
                                                                    target: str) -> None:
    b = builds[target]
    assert b.stack, "no -fstack-usage output"
    assert {f.qualifier for f in b.stack} == {"static"}, [f for f in b.stack if f.qualifier != "static"]
    # the .su figures and the call graph's agree, function by function
    su = {(f.location, f.name): f.bytes for f in b.stack}
    ci = {(f.location, f.name): f.bytes for f in b.graph.frames.values()}
    assert su == ci
    assert STEP in b.graph.frames and "clutch_ctrl_init" in b.graph.frames
    # gcc's call graph files and the objects' branch relocations agree on every call gcc lists
    for node, callees in b.graph.ci_edges.items():
        assert callees <= b.graph.reloc_edges.get(node, set()), node
    # every node the step reaches is compiled here or is a library helper of the README's table
    assert b.graph.external <= b.referenced_externals() | set(b.graph.frames)
    # library helpers are leaves whose frames the disassembly gives
    assert all(v is not None for v in b.helper_frames.values()), b.helper_frames
    path = worst_stack_path(b)
    assert path.chain[0][0] == STEP
    assert path.bytes == sum(n for _, n in path.chain)
    # no path is deeper: check every simple path by brute force on this small graph
    def deepest(node: str, seen: tuple[str, ...]) -> int:
        own = b.graph.frames[node].bytes if node in b.graph.frames else b.helper_frames[node] or 0
        return own + max((deepest(c, (*seen, node)) for c in b.graph.callees(node) if c not in seen), default=0)
    assert deepest(STEP, ()) == path.bytes


def test_cortex_m0_multiplies_64_bit_through_libgcc_only(builds: dict[str, TargetBuild]) -> None:
    """ARMv6-M: the 64-bit products go to __aeabi_lmul, whose frame is read from libgcc; the M4 has none."""
    m0, m4 = builds["cortex-m0"], builds["cortex-m4"]
    assert "__aeabi_lmul" in m0.referenced_externals()
    assert "__aeabi_lmul" not in m4.referenced_externals()
    assert m0.helper_frames["__aeabi_lmul"] is not None and m0.helper_frames["__aeabi_lmul"] > 0
