"""What the ECU team reads: firmware/README.md and clutch.a2l against interface.json and the C.

The README is parsed as markdown tables; the A2L by pya2ldb (the ASAM
MCD-2 MC parser behind pyA2L), whose own conversions (``int_to_physical``) and
layout reading (``fnc_np_shape``, ``fnc_np_order``) are compared with
interface.json and with the initialisers of clutch_tables.c.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.ecu_tools import markdown_table, need_module, numbers
from helpers.fwfixtures import Built, build_firmware

from gen.checks.ecu_report import EcuCheck

pytestmark = pytest.mark.cost(70)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
VARIANTS = {"full-16": {}, "separable-16": {"table_layout": "separable"}, "full-32": {"word_length": 32}}
ASAM_TYPE = {"int16_t": "SWORD", "int32_t": "SLONG", "uint8_t": "UBYTE", "uint16_t": "UWORD"}


@pytest.fixture(scope="module")
def variants(fw_root: Path, fw_default: Built) -> dict[str, Built]:
    return {name: (fw_default if not opts else build_firmware(fw_root, **opts)) for name, opts in VARIANTS.items()}


def _interface(b: Built) -> dict[str, Any]:
    return json.loads(b.fw.files["interface.json"])


def _readme(b: Built) -> str:
    return b.fw.files["README.md"].decode()


# --------------------------------------------------------------------------- README

@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_readme_signals_agree_with_interface_json(variants: dict[str, Built], variant: str) -> None:
    b = variants[variant]
    doc, readme = _interface(b), _readme(b)
    for heading, signals in (("### Inputs (`clutch_ctrl_in_t`)", doc["inputs"]),
                             ("### Outputs (`clutch_ctrl_out_t`)", doc["outputs"])):
        rows = {r["signal"]: r for r in markdown_table(readme, heading)}
        assert sorted(rows) == sorted(s["name"] for s in signals)
        for s in signals:
            r = rows[s["name"]]
            assert r["C type"] == s["ctype"]
            assert float(r["lsb"]) == s["lsb"] and float(r["offset"]) == s["offset"]
            assert numbers(r["raw min .. max"]) == [s["raw_min"], s["raw_max"]]
            assert numbers(r["physical min .. max"]) == [s["min"], s["max"]]
            assert r["unit"] == (s["unit"] or "-")
            assert r["meaning"] == s["doc"]
            # the scaling is consistent in itself: physical = raw * lsb + offset
            assert math.isclose(s["raw_min"] * s["lsb"] + s["offset"], s["min"])
            assert math.isclose(s["raw_max"] * s["lsb"] + s["offset"], s["max"])


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_readme_tables_axes_and_phases_agree_with_interface_json(variants: dict[str, Built], variant: str) -> None:
    b = variants[variant]
    doc, readme = _interface(b), _readme(b)
    tables = {r["table"]: r for r in markdown_table(readme, "### Optimal tables")}
    assert sorted(tables) == sorted(doc["tables"])
    for name, t in doc["tables"].items():
        r = tables[name]
        assert r["type"] == t["ctype"] and float(r["lsb"]) == t["lsb"] and int(r["bytes"]) == t["bytes"]
        assert [int(n) for n in r["shape"].split(" x ")] == t["shape"]
        assert [a.strip() for a in r["axes (C index order)"].split(",")] == t["axes"]
        assert r["unit"] == t["unit"]
        assert re.search(rf"extern const {t['ctype']} {r['C symbol']}\[", b.fw.files["clutch_tables.h"].decode())
    axes_heading = next(line for line in readme.splitlines() if line.startswith("Uniform axes"))
    axes = {r["axis"]: r for r in markdown_table(readme, axes_heading)}
    assert sorted(axes) == sorted(doc["axes"])
    for name, a in doc["axes"].items():
        r = axes[name]
        assert float(r["min"]) == a["min"] and float(r["max"]) == a["max"] and int(r["samples"]) == a["samples"]
        assert math.isclose(float(r["min"]) + (a["samples"] - 1) * float(r["step"]), a["max"])
    phases = {r["name"].split()[0]: int(r["value"]) for r in markdown_table(readme, "## Phases (output `phase`)")}
    assert phases == doc["phases"]
    header = b.fw.files["clutch_ctrl.h"].decode()
    for name, value in doc["phases"].items():
        assert re.search(rf"#define CLUTCH_PHASE_{name.upper()}\s+\(\(uint8_t\){value}U\)", header)
    assert f"every **{doc['period_s']} s**" in readme
    period_us = re.search(r"#define CLUTCH_CTRL_PERIOD_US\s+\((\d+)U\)", header)
    assert period_us is not None and f"`CLUTCH_CTRL_PERIOD_US` = {period_us.group(1)} us" in readme
    assert math.isclose(int(period_us.group(1)) * 1e-6, doc["period_s"])
    memory = {r["what"]: r["bytes"] for r in markdown_table(readme, "## Memory")}
    assert int(memory["optimal tables"]) == sum(t["bytes"] for t in doc["tables"].values())
    assert int(memory["calibration clutch_cal"]) == b.ffi.sizeof("clutch_cal_t")


def test_readme_lists_every_file_and_the_host_sizeof(fw_default: Built) -> None:
    readme = _readme(fw_default)
    listed = {r["file"] for r in markdown_table(readme, "## Files")}
    assert listed == {p.name for p in fw_default.path.iterdir() if p.is_file()}
    assert all(r["content"] for r in markdown_table(readme, "## Files"))
    size = re.search(r"one `clutch_ctrl_t` per controlled clutch \((\d+) bytes", readme)
    assert size is not None and int(size.group(1)) == fw_default.lib.clutch_sizeof_ctrl()
    for call in ("clutch_ctrl_init(&c)", "clutch_ctrl_step(&c, &in, &out)", "make firmware", "make dist"):
        assert call in readme


def test_firmware_doc_has_the_measured_figures() -> None:
    """docs/firmware-and-formats.md carries the ECU figures in its checks section (clutchgen check --readme)."""
    from gen.checks.ecu_report import MEASURED_DOC, README_BEGIN, README_END

    text = (Path(__file__).resolve().parents[2] / MEASURED_DOC).read_text()
    assert text.count(README_BEGIN) == 1 and text.count(README_END) == 1
    block = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    checked = text.split("## How the C is checked", 1)[1].split("\n## ", 1)[0]
    assert block in checked, "the measured block must sit in the section on how the C is checked"
    assert "### Measured on the ECU build" in block
    for what in ("Flash (.text + .rodata)", "sizeof", "Worst stack path", "Instructions of one", "MISRA"):
        assert what in block


@pytest.fixture(scope="module")
def committed_check(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> EcuCheck:
    """`clutchgen check` of the committed firmware/ (cross builds, MISRA, clang, emulation), made once."""
    from helpers.ecu_tools import need

    from gen.checks.ecu_report import check

    for tool in ("gcc", "arm-none-eabi-gcc", "cppcheck", "clang"):
        need(tool)
    need_module("unicorn", "unicorn")
    return check(REPO / "firmware", tmp_path_factory.mktemp("check"), fw_default.spec, fw_default.fw.vehicle)


@pytest.mark.slow
def test_firmware_doc_figures_are_regenerated_numbers(fw_default: Built, committed_check: EcuCheck,
                                                      tmp_path: Path) -> None:
    """Every number of docs/firmware-and-formats.md's measured block (sizes, frames, stack paths, instruction
    counts, findings, tool versions) equals the one a fresh measurement of the committed firmware/ gives; the
    prose around them may change, the figures may not go stale."""
    from helpers.ecu_tools import need

    from gen.checks.ecu_report import MEASURED_DOC, README_BEGIN, README_END, readme_block

    need("valgrind")
    text = (REPO / MEASURED_DOC).read_text()
    doc = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    fresh = readme_block(REPO / "firmware", tmp_path, fw_default.spec, fw_default.fw.vehicle, committed_check)
    fresh = fresh.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    pattern = r"-?\d+(?:\.\d+)*"
    assert re.findall(pattern, doc) == re.findall(pattern, fresh)


@pytest.mark.slow
def test_firmware_readme_figures_are_regenerated_numbers(committed_check: EcuCheck) -> None:
    """Every number of firmware/README.md's measured block (flash, RAM, stack path and painted stack,
    instructions per phase and phase change on both targets) equals a fresh `clutchgen check` of the
    committed firmware/, and the block is there: the package states the figures, not a promise of them."""
    from gen.checks.ecu_report import firmware_block
    from gen.codegen.handoff import TARGET_FIGURES_BEGIN, TARGET_FIGURES_END

    text = (REPO / "firmware" / "README.md").read_text()
    doc = text.split(TARGET_FIGURES_BEGIN, 1)[1].split(TARGET_FIGURES_END, 1)[0]
    assert "| instructions of one step, worst (target) |" in doc, "run clutchgen check firmware --readme " \
        "firmware/README.md"
    fresh = firmware_block(committed_check)
    fresh = fresh.split(TARGET_FIGURES_BEGIN, 1)[1].split(TARGET_FIGURES_END, 1)[0]
    pattern = r"-?\d+(?:\.\d+)*"
    assert re.findall(pattern, doc) == re.findall(pattern, fresh)


def test_readme_block_in_a_clutchgen_folder_keeps_its_manifest_true(tmp_path: Path) -> None:
    """Rewriting a README listed in a clutchgen manifest updates the manifest too: the folder stays
    clutchgen's (nothing foreign in it), so the next `clutchgen firmware --out` may replace it."""
    import hashlib

    from gen.checks.ecu_report import update_readme
    from gen.codegen.handoff import TARGET_FIGURES_BEGIN, TARGET_FIGURES_END
    from gen.output import foreign_entry, write_tree_atomic

    folder = tmp_path / "fw"
    readme = f"# Package\n\n{TARGET_FIGURES_BEGIN}\nnot yet\n{TARGET_FIGURES_END}\n\n## After\n"
    write_tree_atomic(folder, {"README.md": readme.encode(), "a.c": b"int a;\n"})
    block = f"{TARGET_FIGURES_BEGIN}\n| figure | 1 |\n{TARGET_FIGURES_END}\n"
    update_readme(folder / "README.md", block, TARGET_FIGURES_BEGIN, TARGET_FIGURES_END)
    new = (folder / "README.md").read_bytes()
    assert new.decode() == f"# Package\n\n{block}\n## After\n"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["files"]["README.md"] == hashlib.sha256(new).hexdigest()
    assert manifest["files"]["a.c"] == hashlib.sha256(b"int a;\n").hexdigest()
    assert foreign_entry(folder) is None
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "a.c", "manifest.json"]


def test_measured_block_writer_replaces_or_appends(tmp_path: Path) -> None:
    """update_readme swaps the block between the markers and keeps the rest; without markers it appends."""
    from gen.checks.ecu_report import README_BEGIN, README_END, update_readme

    block = f"{README_BEGIN}\n\nnew figures\n\n{README_END}\n"
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Doc\n\n## How\n\n{README_BEGIN}\nold figures\n{README_END}\n\n## After\n")
    update_readme(doc, block)
    assert doc.read_text() == f"# Doc\n\n## How\n\n{block}\n## After\n"
    update_readme(doc, block)
    assert doc.read_text() == f"# Doc\n\n## How\n\n{block}\n## After\n", "a second run changes nothing"
    bare = tmp_path / "bare.md"
    bare.write_text("# Bare\n\ntext\n")
    update_readme(bare, block)
    assert bare.read_text() == f"# Bare\n\ntext\n\n{block}"


# --------------------------------------------------------------------------- A2L

@pytest.fixture(scope="module")
def a2l(variants: dict[str, Built], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    pya2l = need_module("pya2l", "pya2ldb")
    sessions = {}
    for name, b in variants.items():
        sessions[name] = pya2l.import_a2l(str(b.path / "clutch.a2l"), in_memory=True, progress_bar=False,
                                          loglevel="ERROR")
    return sessions


@pytest.mark.slow
def test_a2l_parses_without_error(variants: dict[str, Built], capfd: pytest.CaptureFixture[str]) -> None:
    """pya2ldb logs (it does not raise) syntax errors: its C++ parser writes them to the console."""
    pya2l = need_module("pya2l", "pya2ldb")

    for b in variants.values():
        pya2l.import_a2l(str(b.path / "clutch.a2l"), in_memory=True, progress_bar=False, loglevel="ERROR")
    out, err = capfd.readouterr()
    assert not re.search(r"\[(error|warning|critical)\]", out + err, re.I), out + err


def _axis_of(axis_descr: Any, axes: dict[str, Any]) -> str:
    """The interface axis an AXIS_DESCR describes, found by its values (pya2l's conversion), not its name."""
    n = axis_descr.maxAxisPoints
    lo = float(axis_descr.compuMethod.int_to_physical(0))
    hi = float(axis_descr.compuMethod.int_to_physical(n - 1))
    found = [k for k, a in axes.items()
             if a["samples"] == n and math.isclose(lo, a["min"], abs_tol=1e-12) and math.isclose(hi, a["max"])]
    assert len(found) == 1, (n, lo, hi)
    return found[0]


def _c_initialiser(tables_c: str, c_name: str) -> list[int]:
    """The integers of a table's initialiser in clutch_tables.c, in memory order."""
    m = re.search(rf"const \w+ {c_name}(?:\[\d+\])+ = (\{{.*?\}});", tables_c, re.S)
    assert m is not None, c_name
    return [int(x) for x in re.findall(r"-?\d+", m.group(1))]


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a2l_characteristics_agree_with_interface_json(a2l: dict[str, Any], variants: dict[str, Built],
                                                       variant: str) -> None:
    from pya2l.api import inspect

    b, session = variants[variant], a2l[variant]
    doc = _interface(b)
    assert inspect.get_asap2_version(session) >= (1, 60), "CUBOID needs ASAP2 1.6 or later"
    # the optimal tables; the calibration's members (clutch_cal.*) are tests/codegen/test_calibration.py's
    chars = {c.displayIdentifier: c for c in (inspect.Characteristic(session, row.name)
                                              for row in session.query(inspect.model.Characteristic).all()
                                              if not row.name.startswith("clutch_cal."))}
    assert sorted(chars) == sorted(doc["tables"])
    tables_c = b.fw.files["clutch_tables.c"].decode()
    for name, t in doc["tables"].items():
        c = chars[name]
        real_axes = [a for a in t["axes"] if a != "one"]
        assert c.type == {0: "VALUE", 1: "CURVE", 2: "MAP", 3: "CUBOID"}[len(real_axes)]
        if len(t["shape"]) == 3:
            assert c.type == "CUBOID"
        if len(t["shape"]) == 2:
            assert c.type == "MAP"
        assert c.fnc_asam_dtype == ASAM_TYPE[t["ctype"]]
        # scaling through the library's own conversion
        cm = c.compuMethod
        assert float(cm.int_to_physical(0)) == 0.0
        assert float(cm.int_to_physical(1)) == t["lsb"] and float(cm.int_to_physical(-1000)) == -1000 * t["lsb"]
        assert cm.unit == t["unit"]
        # dimensions: each axis identified by its values, in the C index order
        assert [_axis_of(a, doc["axes"]) for a in c.axisDescriptions] == real_axes
        for a in c.axisDescriptions:
            assert a.attribute == "FIX_AXIS"
            assert (a.fixAxisParDist.offset, a.fixAxisParDist.distance, a.fixAxisParDist.numberapo) == \
                (0, 1, a.maxAxisPoints)
        assert c.fnc_allocated_memory == t["bytes"]
        assert c.symbolLink.symbolLink == f"CLUTCH_{name.upper()}" and c.symbolLink.offset == 0
        # memory order: the C initialiser read the way the A2L says is the table in C index order
        flat = np.array(_c_initialiser(tables_c, c.symbolLink.symbolLink))
        raw = np.array(b.spec["tables"][name]["raw"])
        if c.type != "VALUE":
            assert c.fnc_np_shape == tuple(s for s, a in zip(t["shape"], t["axes"], strict=True) if a != "one")
            view = flat.reshape(c.fnc_np_shape, order=c.fnc_np_order)
            assert np.array_equal(view, raw.reshape(c.fnc_np_shape))
        else:
            assert flat.tolist() == raw.ravel().tolist()


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a2l_measurements_agree_with_interface_json(a2l: dict[str, Any], variants: dict[str, Built],
                                                    variant: str) -> None:
    from pya2l.api import inspect

    b, session = variants[variant], a2l[variant]
    doc = _interface(b)
    meas = {m.displayIdentifier: m for m in (inspect.Measurement(session, row.name)
                                             for row in session.query(inspect.model.Measurement).all())}
    signals = doc["inputs"] + doc["outputs"]
    assert sorted(meas) == sorted(s["name"] for s in signals)
    for s in signals:
        m = meas[s["name"]]
        assert m.datatype == ASAM_TYPE[s["ctype"]]
        assert float(m.lowerLimit) == s["min"] and float(m.upperLimit) == s["max"]
        struct = "clutch_ctrl_in" if s in doc["inputs"] else "clutch_ctrl_out"
        assert m.symbolLink.symbolLink == struct and m.name == f"{struct}.{s['name']}"
        if s["name"] == "phase":
            assert m.compuMethod.conversionType == "TAB_VERB"
            for pname, value in doc["phases"].items():
                assert m.compuMethod.int_to_physical(value) == pname
            continue
        cm = m.compuMethod
        assert float(cm.int_to_physical(s["raw_min"])) == s["min"]
        assert float(cm.int_to_physical(s["raw_max"])) == s["max"]
        assert float(cm.int_to_physical(1)) - float(cm.int_to_physical(0)) == s["lsb"]
        assert float(cm.int_to_physical(0)) == s["offset"]
        assert cm.unit == s["unit"]
    # the member offsets are those of the host build (the target's are checked in test_ecu_target.py)
    ffi = b.ffi
    for s in signals:
        struct = "clutch_ctrl_in_t" if s in doc["inputs"] else "clutch_ctrl_out_t"
        assert meas[s["name"]].symbolLink.offset == ffi.offsetof(struct, s["name"])
