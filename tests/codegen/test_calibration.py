"""The calibration: clutch_cal_t in the compiled C, in the A2L (read by pya2ldb) and against the vehicle file.

Facts from outside the generator: the member offsets and types are the C compiler's (the
cffi API-mode build of the firmware), the values are the compiled global ``clutch_cal``
converted by pya2ldb's own COMPU_METHOD reading, and they are compared with the vehicle
file's SI values (rates per second, the stabiliser gain J_s / T_cl from the inertias).
"""

from __future__ import annotations

import math
import re
from typing import Any

import pytest
from helpers.ecu_tools import need_module
from helpers.fwfixtures import Built

from gen.codegen import layout

ASAM_TYPE = {"int16_t": "SWORD", "int32_t": "SLONG", "uint16_t": "UWORD", "uint8_t": "UBYTE"}


def _vehicle_values(b: Built) -> dict[str, float | list[float]]:
    """The SI value the vehicle file gives each member (per second for the rates)."""
    v = b.fw.vehicle
    c, st, dl = v.controller, v.stabiliser, v.driveline
    j_s = dl.J_e * (dl.J_g + dl.J_v) / (dl.J_e + dl.J_g + dl.J_v)
    return {
        "launch_pedal": list(v.launch.pedal), "launch_engine": list(v.launch.engine_torque),
        "launch_clutch": list(v.launch.clutch_torque), "pedal_on": c.pedal_on, "clutch_step": v.launch.clutch_rate,
        "close_step": c.close_rate, "fallback_step": c.fallback_rate, "clamp_torque": c.clamp_torque,
        "lock_slip": c.lock_slip, "stall_guard": c.stall_guard, "stall_margin": c.stall_margin,
        "fallback_ratio": c.fallback_ratio, "kcorr_min": st.k_corr_min, "kcorr_max": st.k_corr_max,
        "stab_kp": j_s / st.time_constant, "stab_limit": st.limit, "open_loop_timeout": c.open_loop_timeout,
        "can_timeout": v.can.timeout, "abort_step": c.abort_rate,
        # The strategy as clutch_cal.h documents it: 0 the paper's controller, 1 the TDC one.
        "strategy": {"paper": 0, "tdc": 1}[c.strategy],
    }


@pytest.fixture(scope="module")
def a2l_objects(fw_default: Built) -> dict[str, Any]:
    """{name: pya2l Characteristic or AxisPts} of the reference firmware's clutch.a2l."""
    pya2l = need_module("pya2l", "pya2ldb")
    from pya2l.api import inspect

    session = pya2l.import_a2l(str(fw_default.path / "clutch.a2l"), in_memory=True, progress_bar=False,
                               loglevel="ERROR")
    out: dict[str, Any] = {row.name: inspect.Characteristic(session, row.name)
                           for row in session.query(inspect.model.Characteristic).all()}
    out.update({row.name: inspect.AxisPts(session, row.name) for row in session.query(inspect.model.AxisPts).all()})
    return out


def test_every_member_is_read_from_the_global_and_not_defined_as_a_macro(fw_default: Built) -> None:
    files = fw_default.fw.files
    ctrl = files["clutch_ctrl.c"].decode() + files["clutch_stab.c"].decode()
    for m in layout.CAL_MEMBERS:
        assert f"clutch_cal.{m.name}" in ctrl, m.name
        if m.length is None:
            assert not re.search(rf"#define {m.const}\b", ctrl), m.const
    assert "LAUNCH_ENGINE" not in ctrl and "LAUNCH_PEDAL" not in ctrl
    cal_c = files["clutch_cal.c"].decode()
    assert re.search(r"#ifndef CLUTCH_CAL_SECTION\s+(/\*\*.*?\*/\s+)?#define CLUTCH_CAL_SECTION\s+#endif", cal_c, re.S)
    assert "CLUTCH_CAL_SECTION const clutch_cal_t clutch_cal = {" in cal_c


def test_compiled_values_are_the_vehicle_files(fw_default: Built, a2l_objects: dict[str, Any]) -> None:
    """The compiled global through the A2L's conversion gives back the vehicle file, within one lsb."""
    cal = fw_default.lib.clutch_cal
    expect = _vehicle_values(fw_default)
    assert sorted(expect) == sorted(m.name for m in layout.CAL_MEMBERS)
    for m in layout.CAL_MEMBERS:
        obj = a2l_objects[f"clutch_cal.{m.name}"]
        raw = getattr(cal, m.name)
        raws = list(raw) if m.length is not None else [raw]
        lsb = float(obj.compuMethod.int_to_physical(1)) - float(obj.compuMethod.int_to_physical(0))
        phys = [float(obj.compuMethod.int_to_physical(r)) for r in raws]
        want = expect[m.name] if isinstance(expect[m.name], list) else [expect[m.name]]
        assert len(phys) == len(want), m.name
        for p, w in zip(phys, want, strict=True):
            # the full pedal is the interface's largest pedal, one lsb short of 1
            assert abs(p - float(w)) <= lsb * (1.0 + 1e-9), (m.name, p, w, lsb)
        # the value lies inside the A2L's limits
        assert all(obj.lowerLimit - 1e-12 <= p <= obj.upperLimit + 1e-12 for p in phys), m.name


def test_a2l_symbol_links_are_the_compiled_layout(fw_default: Built, a2l_objects: dict[str, Any]) -> None:
    """SYMBOL_LINK clutch_cal + the member's offset as the C compiler lays the struct out; the record
    layout's data type and size are the member's."""
    ffi = fw_default.ffi
    fields = dict(ffi.typeof("clutch_cal_t").fields)
    for m in layout.CAL_MEMBERS:
        obj = a2l_objects[f"clutch_cal.{m.name}"]
        assert obj.symbolLink.symbolLink == "clutch_cal"
        assert obj.symbolLink.offset == ffi.offsetof("clutch_cal_t", m.name), m.name
        member = fields[m.name].type
        item = member.item if member.kind == "array" else member
        assert obj.fnc_asam_dtype == ASAM_TYPE[item.cname], m.name
        size = ffi.sizeof(member)
        if m.name == "launch_pedal":
            assert obj.axis_allocated_memory == size and obj.maxAxisPoints == member.length
            assert obj.monotony == "STRICT_INCREASE"
        else:
            assert obj.fnc_allocated_memory == size, m.name
            assert obj.type == ("CURVE" if m.axis else "VALUE")
            if m.axis:
                (ax,) = obj.axisDescriptions
                assert ax.attribute == "COM_AXIS" and ax.axisPtsRef.name == f"clutch_cal.{m.axis}"
                assert ax.maxAxisPoints == member.length
    assert ffi.sizeof("clutch_cal_t") >= max(ffi.offsetof("clutch_cal_t", m.name) for m in layout.CAL_MEMBERS)


def test_limits_keep_the_range_table(fw_default: Built, a2l_objects: dict[str, Any]) -> None:
    """The limits the ranges depend on: k_corr below 4 (16-bit Q14 search), Gamma_stab within
    torque_max, the stabiliser's time constant no shorter than one period, the fallback ratio in 0..1,
    and each gain's largest product within the 2^62 of cf_shr_rnd."""
    v = fw_default.fw.vehicle
    lim = {n: (o.lowerLimit, o.upperLimit) for n, o in a2l_objects.items() if n.startswith("clutch_cal.")}
    assert lim["clutch_cal.kcorr_max"][1] < 4.0 and lim["clutch_cal.kcorr_min"][0] >= 0.0
    assert lim["clutch_cal.stab_limit"][1] <= v.controller.torque_max
    assert lim["clutch_cal.fallback_ratio"] == (0.0, 1.0)
    dl = v.driveline
    j_s = dl.J_e * (dl.J_g + dl.J_v) / (dl.J_e + dl.J_g + dl.J_v)
    assert math.isclose(lim["clutch_cal.stab_kp"][1], j_s / v.controller.period, rel_tol=1e-6)
    assert lim["clutch_cal.pedal_on"][0] > 0.0 and lim["clutch_cal.open_loop_timeout"][0] > 0.0
    rows = {r["name"]: r for r in fw_default.spec["ranges"]}
    for gain, limit in (("stab_kp", "clutch_cal.stab_kp"), ("fallback_ratio", "clutch_cal.fallback_ratio")):
        shift = fw_default.spec["consts"][f"{gain.upper()}_SHIFT"]["value"]
        top = a2l_objects[limit].compuMethod.physical_to_int(lim[limit][1])
        assert rows[f"{gain}_product"]["max_raw"] >= int(top) * 1  # the row covers the largest calibration
        assert rows[f"{gain}_product"]["max_raw"] + 2 ** (shift - 1) <= 2**62


def test_twin_follows_a_recalibration(fw_default: Built) -> None:
    """A calibration inside the limits, given to the twin, moves its behaviour as the C's would: the
    launch threshold and the engine request follow the new values (Fraction-free: integer facts)."""
    import copy

    from gen.twins.twin import Twin

    spec = copy.deepcopy(fw_default.spec)
    entries = {e["name"]: e for e in spec["cal"]}
    entries["launch_engine"]["values"] = [entries["launch_engine"]["raw_max"] // 2] * len(
        entries["launch_engine"]["values"])
    twin = Twin(spec)
    pedal = entries["launch_pedal"]["values"][1] + 5
    assert twin.launch_lookup(pedal, "engine") == entries["launch_engine"]["raw_max"] // 2
    # a linear table between two breakpoints gives the exact Q15 weight of the long division
    entries["launch_engine"]["values"] = [0, 1 << 15] + [1 << 15] * (len(entries["launch_engine"]["values"]) - 2)
    twin = Twin(spec)
    p0, p1 = entries["launch_pedal"]["values"][:2]
    for p in (p0, p0 + 1, (p0 + p1) // 2, p1 - 1):
        assert twin.launch_lookup(p, "engine") == ((p - p0) << 15) // (p1 - p0)


def test_readme_calibration_table_is_the_compiled_global(fw_default: Built, a2l_objects: dict[str, Any]) -> None:
    """firmware/README.md's Calibration table: one row per member, its values the compiled global's through the
    A2L's conversion (6 significant digits), its limits the A2L's."""
    from helpers.ecu_tools import markdown_table, numbers

    rows = {r["member"]: r for r in markdown_table(fw_default.fw.files["README.md"].decode(), "## Calibration")}
    assert sorted(rows) == sorted(m.name for m in layout.CAL_MEMBERS)
    cal = fw_default.lib.clutch_cal
    for m in layout.CAL_MEMBERS:
        obj = a2l_objects[f"clutch_cal.{m.name}"]
        raw = getattr(cal, m.name)
        raws = list(raw) if m.length is not None else [raw]
        want = [float(obj.compuMethod.int_to_physical(r)) for r in raws]
        assert numbers(rows[m.name]["value"]) == pytest.approx(want, rel=1e-5, abs=1e-9), m.name
        assert numbers(rows[m.name]["limits"]) == pytest.approx([obj.lowerLimit, obj.upperLimit], rel=1e-5), m.name
