"""Stage 6: the one serialisable description of the generated system.

:func:`build_spec` turns the float design (:mod:`gen.offline.design`) and the quantised
tables (:mod:`gen.codegen.quantise`) into a plain dict of integers and strings: the
interface signals, the internal formats, every C constant with its value and
meaning, the tables, and the value range of every intermediate. The C
templates, ``interface.json``, the integer twin (:mod:`gen.twins.twin`), the range
tables and the ECU README all read this one dict, so they cannot disagree.

Internal formats: every speed is int32_t with FS fractional bits and every
torque int32_t with FT, chosen so that four times the interface's largest
speed (torque) fits: that bounds every sum formed in the blocks (innovations,
slips, tracking errors), which the range table then records one by one.

A constant gain ``out = coef * in`` between formats Q f_in and Q f_out is
stored as an int32_t ``c = round(coef 2^(f_out - f_in + s))`` with the largest
shift s for which c fits int32_t and c times the largest input fits in 62
bits; the C computes ``cf_shr_rnd(in * c, s)``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gen.codegen import layout
from gen.codegen.calibration import KCORR_TOP, cal_entries, kp_max
from gen.codegen.fixedpoint import CTYPES, Fmt, RangeTable, frac_bits, q
from gen.codegen.friction_spec import FRICTION_FRAC, STRATEGIES, friction_consts, tdc_consts
from gen.codegen.layout import INPUTS, OUTPUTS, Phase, phases
from gen.codegen.quantise import QuantisedTables
from gen.codegen.spectypes import Const, LaunchTables, Signal, Spec, Table
from gen.config import Vehicle
from gen.errors import UserError
from gen.offline.design import ControllerDesign
from gen.offline.model import gamma_cf

#: Q15 weights and pedal, Q14 friction correction.
WEIGHT_FRAC = 15
#: Fraction bits of a corner weight of the bilinear over (Gamma_e0, dGamma_c): one fewer than the axis weights',
#: so that four weights times four int16_t samples sum within int32 (4 2^14 2^15 = 2^31).
CORNER_FRAC = WEIGHT_FRAC - 1
KCORR_FRAC = 14
#: The controller's k counts periods in a uint16_t.
MAX_CTRL_STEPS = 60_000
#: The engine frames' alive counter has 4 bits (0..15), as the AUTOSAR E2E profiles' counters.
CAN_COUNTER_MASK = 0x0F


@dataclass
class ConstTable:
    """C constants: name -> {value, ctype, doc}, in the order defined."""

    items: dict[str, Const] = field(default_factory=dict)

    def add(self, name: str, value: int, ctype: str, doc: str) -> int:
        """Define a constant; its value must fit its type."""
        lo, hi = CTYPES[ctype]
        if not lo <= value <= hi:
            raise OverflowError(f"constant {name} = {value} does not fit {ctype}")
        if name in self.items and self.items[name]["value"] != value:
            raise ValueError(f"constant {name} defined twice with different values")
        self.items[name] = {"value": int(value), "ctype": ctype, "doc": doc}
        return int(value)

    def shift(self, name: str, value: int, doc: str) -> int:
        """A shift amount (uint32_t), valid for cf_shr_rnd."""
        if not 1 <= value <= 62:
            raise OverflowError(f"shift {name} = {value} outside 1..62")
        return self.add(name, value, "uint32_t", doc)


@dataclass
class Builder:
    """Accumulates constants and ranges while the blocks are described."""

    consts: ConstTable = field(default_factory=ConstTable)
    ranges: RangeTable = field(default_factory=RangeTable)

    def gain(self, block: str, name: str, coef: float, f_in: int, f_out: int,
             in_max: int, unit: str, doc: str, coef_max: float | None = None) -> tuple[int, int]:
        """A constant gain between formats; records c, s and the product's range.

        With coef_max (a calibratable gain, 0 <= coef <= coef_max), the shift is the one that
        represents coef_max and the ranges hold for every c in 0 .. round(coef_max 2^s):
        any calibration inside the limits keeps them.
        """
        if not math.isfinite(coef):
            raise OverflowError(f"constant {name} = {coef:g}: {doc} is not a finite number")
        top = coef if coef_max is None else coef_max
        s_best, c_best = 1, 0
        for s in range(62, 0, -1):
            c = q(top, f_out - f_in + s)
            if abs(c) <= CTYPES["int32_t"][1] and abs(c) * in_max + 2 ** (s - 1) <= 2**62:
                s_best, c_best = s, c
                break
        else:
            raise OverflowError(f"constant {name} = {top:.9g}: no shift represents the gain in {block}")
        c_lo, c_hi = (c_best, c_best) if coef_max is None else (0, c_best)
        c_best = q(coef, f_out - f_in + s_best)
        per = "" if unit == "1" else f" {unit}"  # a ratio has no unit to print
        self.consts.add(name, c_best, "int32_t", f"{doc} = {coef:.9g}{per} as c / 2^s")
        self.consts.shift(f"{name}_SHIFT", s_best, f"binary point of {name}")
        self.ranges.product(block, f"{name.lower()}_product", (-in_max, in_max), (c_lo, c_hi),
                            f_out + s_best, unit, f"{doc}: input times c, before the shift by {s_best}")
        out = -(-(max(abs(c_lo), abs(c_hi)) * in_max) >> s_best)  # ceil
        self.ranges.add(block, f"{name.lower()}_out", "int64_t", f_out, unit, -out - 1, out + 1,
                        f"{doc}, after the rounding shift")
        return c_best, s_best


def _signal(name: str, ctype: str, frac: int, unit: str, lo: float, hi: float, doc: str) -> Signal:
    fmt = Fmt(ctype, frac, unit)
    raw_lo = max(CTYPES[ctype][0], math.ceil(lo * 2.0**frac - 1e-9))
    raw_hi = min(CTYPES[ctype][1], math.floor(hi * 2.0**frac + 1e-9))
    return {
        "name": name, "ctype": ctype, "frac": frac, "lsb": fmt.lsb, "lsb_text": f"2^-{frac}",
        "offset": 0.0, "unit": unit, "min": raw_lo * fmt.lsb, "max": raw_hi * fmt.lsb,
        "raw_min": raw_lo, "raw_max": raw_hi, "doc": doc,
    }


def interface_signals(d: ControllerDesign) -> tuple[list[Signal], list[Signal]]:
    """Inputs and outputs of clutch_ctrl_step (:data:`gen.codegen.layout.INPUTS` / ``OUTPUTS``) with their
    raw formats and physical ranges."""
    frac = {"weight": WEIGHT_FRAC, "speed": frac_bits(d.speed_max, "int16_t"),
            "torque": frac_bits(d.torque_max, "int16_t")}
    bound = {"0": 0.0, "1": 1.0, "speed_max": d.speed_max, "torque_max": d.torque_max,
             "clamp_torque": d.clamp_torque}
    counts = {"0": 0, "1": 1, "phase_max": int(max(Phase)), "counter_max": CAN_COUNTER_MASK,
              "count_max": CTYPES["uint16_t"][1]}

    def value(name: str) -> float:
        return -bound[name[1:]] if name.startswith("-") else bound[name]

    def signal(s: layout.Signal) -> Signal:
        if s.quantity == "count":  # an integer: raw value = value, lsb 1
            lo, hi = counts[s.lo], counts[s.hi]
            return {"name": s.name, "ctype": s.ctype, "frac": 0, "lsb": 1, "lsb_text": "1", "offset": 0,
                    "unit": s.unit, "min": lo, "max": hi, "raw_min": lo, "raw_max": hi, "doc": s.doc}
        return _signal(s.name, s.ctype, frac[s.quantity], s.unit, value(s.lo), value(s.hi), s.doc)

    return [signal(s) for s in INPUTS], [signal(s) for s in OUTPUTS]


#: Significant digits of a table's quantisation error in interface.json.
MAX_ERROR_DIGITS = 6


def _describe_tables(qt: QuantisedTables, fs: int, ft: int) -> dict[str, Table]:
    out: dict[str, Table] = {}
    for name, t in qt.tables.items():
        f_int = ft if t.unit == "N m" else fs
        out[name] = {
            "name": name, "c_name": f"CLUTCH_{name.upper()}", "ctype": t.ctype, "frac": t.frac,
            "lsb": t.lsb, "unit": t.unit, "shape": list(t.shape), "axes": list(t.axes),
            # Six significant digits: the QP's solution moves in the 11th from one CPU or numpy release
            # to another, and interface.json must be the same bytes wherever it is generated.
            "max_error": float(f"{t.max_error:.{MAX_ERROR_DIGITS}g}"), "bytes": t.nbytes, "doc": t.doc,
            "corner_shift": t.frac + CORNER_FRAC - f_int, "internal": f"Q{f_int}",
            "raw": t.raw.tolist(),
        }
    return out


def _interp_consts(b: Builder, veh: Vehicle, d: ControllerDesign, qt: QuantisedTables,
                   fs: int, ft: int, n_t: int) -> None:
    ge, dg = veh.grid.gamma_e0, veh.grid.dgamma_c
    c = b.consts
    c.add("GE_MIN", q(ge.min, ft), "int32_t", f"Gamma_e0 axis start {ge.min:g} N m, Q{ft}")
    c.add("GE_MAX", q(ge.max, ft), "int32_t", f"Gamma_e0 axis end {ge.max:g} N m, Q{ft}")
    c.add("DG_MIN", q(dg.min, ft), "int32_t", f"dGamma_c axis start {dg.min:g} N m, Q{ft}")
    c.add("DG_MAX", q(dg.max, ft), "int32_t", f"dGamma_c axis end {dg.max:g} N m, Q{ft}")
    b.gain("interp", "GE_INV", 1.0 / ge.step, ft, WEIGHT_FRAC, q(ge.max - ge.min, ft), "cells per N m",
           "reciprocal of the Gamma_e0 step")
    b.gain("interp", "DG_INV", 1.0 / dg.step, ft, WEIGHT_FRAC, q(dg.max - dg.min, ft), "cells per N m",
           "reciprocal of the dGamma_c step")
    b.gain("interp", "T_STEP", d.t_step_cells, 0, WEIGHT_FRAC, d.horizon_steps, "cells per period",
           "controller period over the table step")
    b.gain("interp", "CF_RATIO", d.cf_ratio, ft, ft, q(max(abs(ge.max), d.torque_max), ft), "1",
           "Gamma_cf / Gamma_e0 = (J_g + J_v) / (J_e + J_g + J_v)")
    gcf_min = c.add("GCF_MIN", q(float(gamma_cf(veh.driveline, ge.min)), ft) - 1, "int32_t",
                    f"Gamma_cf at the axis start, Q{ft}")
    gcf_max = c.add("GCF_MAX", q(float(gamma_cf(veh.driveline, ge.max)), ft) + 1, "int32_t",
                    f"Gamma_cf at the axis end, Q{ft}")
    c.add("HORIZON_STEPS", d.horizon_steps, "uint32_t", "controller periods in the optimal phase")
    if qt.layout == "separable":
        t = qt.tables
        c.shift("S_Y10_SHIFT", t["s_y10"].frac + ft - fs, "s_y10 dGamma_c to speed format")
        c.shift("S_C_SHIFT", t["s_c"].frac, "s_c dGamma_c to torque format")
        c.shift("S_Y1_SHIFT", t["s_y1"].frac + ft - fs, "s_y1 dGamma_c to speed format")
    r = b.ranges
    r.add("interp", "axis_position", "int64_t", WEIGHT_FRAC, "cells", 0,
          max(ge.samples, dg.samples, n_t) * 2**WEIGHT_FRAC, "Q15 position in an axis, below 2^32")
    separable = qt.layout == "separable"
    if not separable:
        b.consts.add("CORNER_ONE", 2**CORNER_FRAC, "int32_t", f"corner weight 1.0, Q{CORNER_FRAC}")
        b.consts.shift("CORNER_SHIFT", CORNER_FRAC, "binary point of a corner weight")
        r.add("interp", "corner_weight", "int32_t", CORNER_FRAC, "1", 0, 2**CORNER_FRAC,
              "a corner's bilinear weight, from the product of two axis weights")
    for name, tab in qt.tables.items():
        # Full tables are interpolated in the internal format; the separable shape
        # functions in their stored format, then scaled by dGamma_c.
        f_int = tab.frac if separable else (ft if tab.unit == "N m" else fs)
        lo = int(tab.raw.min()) * 2 ** max(f_int - tab.frac, 0) >> max(tab.frac - f_int, 0)
        hi = int(tab.raw.max()) * 2 ** max(f_int - tab.frac, 0) >> max(tab.frac - f_int, 0)
        if name != "y10":  # past t_{N-1} the upper sample is the end of the problem at t_s:
            # 0 for y1* and for both shapes, Gamma_cf (clamped to GCF_MIN .. GCF_MAX) for Gamma_c*.
            end = (gcf_min, gcf_max) if name == "gamma_c_opt" else (0, 0)
            lo, hi = min(lo, end[0]), max(hi, end[1])
        if separable:
            r.add("interp", f"{name}_sample", "int32_t", f_int, tab.unit, lo - 1, hi + 1,
                  f"a sample of {name} in its stored format, or its value at t_s")
        else:
            # The four corners' samples weighted by Q14 weights that sum to 2^14: a convex combination.
            r.add("interp", f"{name}_corner_sum", "int32_t" if tab.ctype == "int16_t" else "int64_t",
                  tab.frac + CORNER_FRAC, tab.unit,
                  int(tab.raw.min()) * 2**CORNER_FRAC, int(tab.raw.max()) * 2**CORNER_FRAC,
                  f"{name} over a cell's four corners, before its rounding shift")
            r.add("interp", f"{name}_sample", "int32_t", f_int, tab.unit, lo - 1, hi + 1,
                  f"{name} over a cell's corners in the internal format"
                  + ("" if name == "y10" else " at a time sample, or its value at t_s"))
        if separable or name != "y10":  # the full y10 is a bilinear alone: no cf_lerp along t
            r.add("interp", f"{name}_lerp_diff", "int64_t", f_int, tab.unit, lo - hi - 2, hi - lo + 2,
                  "difference of two samples inside cf_lerp")
        if separable:
            m = int(np.max(np.abs(tab.raw))) + 1
            r.product("interp", f"{name}_times_dg", (-m, m), (0, q(dg.max, ft)), tab.frac + ft, tab.unit,
                      f"{name} times dGamma_c, before its shift")


def _observer_consts(b: Builder, d: ControllerDesign, fs: int, ft: int) -> None:
    sm, tm = d.speed_max, d.torque_max
    c = b.consts
    c.add("SPEED_STATE_MIN", -q(1.5 * sm, fs), "int32_t", f"speed state bound -1.5 speed_max, Q{fs}")
    c.add("SPEED_STATE_MAX", q(1.5 * sm, fs), "int32_t", f"speed state bound 1.5 speed_max, Q{fs}")
    c.add("TORQUE_STATE_MIN", -q(1.5 * tm, ft), "int32_t", f"torque state bound -1.5 torque_max, Q{ft}")
    c.add("TORQUE_STATE_MAX", q(1.5 * tm, ft), "int32_t", f"torque state bound 1.5 torque_max, Q{ft}")
    M = d.observer.M
    e_w, e_g = q(3.0 * sm, fs), q(3.0 * tm, ft)
    r = b.ranges
    r.add("observer", "omega_hat", "int32_t", fs, "rad/s", -q(1.5 * sm, fs), q(1.5 * sm, fs), "state, clamped")
    r.add("observer", "gamma_c_hat", "int32_t", ft, "N m", -q(1.5 * tm, ft), q(1.5 * tm, ft), "state, clamped")
    r.add("observer", "e_w", "int32_t", fs, "rad/s", -e_w, e_w, "speed innovation omega_bar - omega_hat")
    r.add("observer", "e_g", "int32_t", ft, "N m", -e_g, e_g, "torque innovation Gamma_e_bar - Gamma_c_hat")
    b.gain("observer", "OBS_M11", float(M[0, 0]), fs, fs, e_w, "1", "M11 of I - exp(F T)")
    b.gain("observer", "OBS_M12", float(M[0, 1]), ft, fs, e_g, "rad/s per N m", "M12 of I - exp(F T)")
    b.gain("observer", "OBS_M21", float(M[1, 0]), fs, ft, e_w, "N m per rad/s", "M21 of I - exp(F T)")
    b.gain("observer", "OBS_M22", float(M[1, 1]), ft, ft, e_g, "1", "M22 of I - exp(F T)")
    b.gain("predictor", "PRED_GAIN", d.pred_gain, ft, fs, e_g, "rad/s per N m", "tau_0 / J_e")
    r.add("predictor", "omega_pred", "int32_t", fs, "rad/s", -q(1.5 * sm, fs), q(1.5 * sm, fs),
          "delay-free engine speed, clamped")


def _stab_consts(b: Builder, d: ControllerDesign, fs: int, ft: int) -> None:
    sm = d.speed_max
    b.consts.add("SLIP_MIN", -q(2.0 * sm, fs), "int32_t", f"slip bound -2 speed_max, Q{fs}")
    b.consts.add("SLIP_MAX", q(2.0 * sm, fs), "int32_t", f"slip bound 2 speed_max, Q{fs}")
    b.consts.add("STAB_LIMIT", q(d.stab_limit, ft), "int32_t", f"|Gamma_stab| bound {d.stab_limit:g} N m, Q{ft}")
    e = q(4.0 * sm, fs)
    b.ranges.add("stab", "e", "int32_t", fs, "rad/s", -e, e, "tracking error y1 - y1*")
    # Calibratable up to T_cl = one controller period (calibration.LIMITS): the shift represents that.
    b.gain("stab", "STAB_KP", d.kp, fs, ft, e, "N m per rad/s", "K_p = J_s / T_cl", coef_max=kp_max(d))


def _ctrl_consts(b: Builder, veh: Vehicle, d: ControllerDesign, inputs: list[Signal],
                 outputs: list[Signal], fs: int, ft: int) -> LaunchTables:
    c = b.consts
    sig = {s["name"]: s for s in inputs + outputs}
    c.add("IN_SPEED_SCALE", 2 ** (fs - sig["engine_speed_can"]["frac"]), "int32_t",
          "raw interface speed to the internal format (exact)")
    c.add("IN_TORQUE_SCALE", 2 ** (ft - sig["engine_torque_can"]["frac"]), "int32_t",
          "raw interface torque to the internal format (exact)")
    c.shift("OUT_TORQUE_SHIFT", ft - sig["clutch_torque_cmd"]["frac"], "internal torque to the raw interface format")
    c.shift("OUT_SPEED_SHIFT", fs - sig["engine_speed_pred"]["frac"], "internal speed to the raw interface format")
    c.add("PEDAL_ON", q(d.pedal_on, WEIGHT_FRAC), "int32_t", f"pedal {d.pedal_on:g} that starts a launch, Q15")
    c.add("CLUTCH_STEP", q(d.clutch_rate * d.period, ft), "int32_t",
          f"phase-1 clutch torque change per period ({d.clutch_rate:g} N m/s), Q{ft}")
    c.add("CLOSE_STEP", q(d.close_rate * d.period, ft), "int32_t",
          f"phase-3 clutch torque change per period ({d.close_rate:g} N m/s), Q{ft}")
    c.add("CLAMP_TORQUE", q(d.clamp_torque, ft), "int32_t", f"clutch torque once locked {d.clamp_torque:g} N m, Q{ft}")
    c.add("ENGINE_CMD_MAX", q(d.torque_max, ft), "int32_t", f"largest engine torque request, Q{ft}")
    c.add("LOCK_SLIP", q(veh.controller.lock_slip, fs), "int32_t", f"engaged slip in phase 1, Q{fs}")
    c.add("ACT_DG_MIN", q(veh.grid.dgamma_c.min, ft), "int32_t", f"smallest dGamma_c of the tables, Q{ft}")
    c.add("KCORR_MIN", q(d.k_corr_min, KCORR_FRAC), "int32_t", "lower bound of k_corr, Q14")
    c.add("KCORR_MAX", q(d.k_corr_max, KCORR_FRAC), "int32_t", "upper bound of k_corr, Q14")
    c.add("KCORR_ONE", q(1.0, KCORR_FRAC), "int32_t", "k_corr = 1, Q14")
    c.add("STALL_GUARD", q(d.stall_guard, fs), "int32_t", f"stall guard {d.stall_guard:g} rad/s, Q{fs}")
    c.add("STALL_MARGIN", q(d.stall_margin, fs), "int32_t", f"stall guard's margin {d.stall_margin:g} rad/s, Q{fs}")
    c.add("FALLBACK_STEP", max(1, q(d.fallback_rate * d.period, ft)), "int32_t",
          f"fallback clutch torque change per period ({d.fallback_rate:g} N m/s), Q{ft}")
    timeout = round(d.open_loop_timeout / d.period)
    if timeout >= 2**16 - 1:
        raise UserError(veh.source, "controller.open_loop_timeout",
                        f"expected fewer than {2**16 - 1} controller periods, got {timeout}")
    c.add("OPEN_LOOP_TIMEOUT", timeout, "uint32_t",
          f"open-loop periods before the fallback ({d.open_loop_timeout:g} s)")
    b.gain("ctrl", "FALLBACK_RATIO", d.fallback_ratio, ft, ft, q(d.torque_max, ft), "1",
           "fallback clutch over engine torque", coef_max=1.0)
    n = len(d.launch_pedal)
    c.add("LAUNCH_N", n, "uint32_t", "breakpoints of the launch tables")
    # Breakpoints are int16_t Q15 (clutch_cal_t): a full pedal (1.0) is the interface's largest pedal.
    pedal = [min(q(p, WEIGHT_FRAC), sig["pedal"]["raw_max"]) for p in d.launch_pedal]
    if pedal[0] < 0 or any(b2 <= b1 for b1, b2 in itertools.pairwise(pedal)):
        raise UserError(veh.source, "launch.pedal", "expected breakpoints distinct at Q15 resolution")
    engine = [q(y, ft) for y in d.launch_engine]
    clutch = [q(y, ft) for y in d.launch_clutch]
    # launch_lookup: cf_lerp of two samples, each calibratable in 0 .. torque_max, then saturated.
    tq = q(d.torque_max, ft)
    b.ranges.add("ctrl", "launch_lerp_diff", "int64_t", ft, "N m", -tq - 2, tq + 2,
                 "difference of two launch table samples inside cf_lerp (any samples within the limits)")
    kmax = KCORR_TOP  # the calibration limit of kcorr_max: the ranges hold for any calibration
    r = b.ranges
    sm, tm = q(1.5 * d.speed_max, fs), q(1.5 * d.torque_max, ft)
    r.add("ctrl", "y1", "int32_t", fs, "rad/s", -sm - q(d.speed_max, fs), sm + q(d.speed_max, fs),
          "slip: predicted engine speed (clamped) minus gearbox speed (saturated input)")
    r.add("ctrl", "dgamma_c", "int32_t", ft, "N m", -2 * tm, 2 * tm, "Gamma_c_hat - Gamma_cf(Gamma_e)")
    r.product("ctrl", "k_corr_search_part", (1, 2**15), (1, tm), ft + KCORR_FRAC, "N m",
              "k_corr search: Gamma_c_hat times the bit tried, 2^15 .. 1")
    r.product("ctrl", "k_corr_search_remainder", (0, q(d.clamp_torque, ft)), (2**KCORR_FRAC, 2**KCORR_FRAC),
              ft + KCORR_FRAC, "N m", "k_corr search: the command times 2^14 less k Gamma_c_hat, never below 0")
    # Gamma_c* never exceeds Gamma_c0 <= Gamma_cf(Gamma_e0 max) + dGamma_c max (u <= 0, verified per grid
    # point), nor goes below 0 by more than the solver's tolerance: 1 N m of margin covers both.
    gmax = c.items["GCF_MAX"]["value"] + c.items["DG_MAX"]["value"] + q(1.0, ft)
    r.product("ctrl", "k_corr_times_gamma_c_ref", (0, kmax), (-gmax, gmax), ft + KCORR_FRAC, "N m",
              "k_corr Gamma_c*(t), before the shift by 14")
    stab = q(d.torque_max, ft)  # the calibration limit of stab_limit
    r.add("ctrl", "cmd", "int64_t", ft, "N m", -(kmax * gmax >> KCORR_FRAC) - stab - 1,
          (kmax * gmax >> KCORR_FRAC) + stab + 1, "k_corr Gamma_c* + Gamma_stab, before saturation")
    if c.items["KCORR_MAX"]["value"] > KCORR_TOP:
        raise UserError(veh.source, "stabiliser.k_corr_max", "expected at most 3.99 (Q14 in 16 bits)")
    return LaunchTables(pedal=pedal, engine=engine, clutch=clutch)


def _can_consts(b: Builder, veh: Vehicle, d: ControllerDesign, ft: int) -> None:
    """The engine frames' freshness (alive counter, timeout) and the abort rate."""
    c = b.consts
    c.add("CAN_COUNTER_MASK", CAN_COUNTER_MASK, "uint32_t", "the 4 bits of the engine frames' alive counter")
    c.add("CAN_COUNTER_NONE", CAN_COUNTER_MASK + 1, "uint32_t",
          "can_counter before the first frame since clutch_ctrl_init (no counter value)")
    steps = round(d.can_timeout / d.period)
    c.add("CAN_TIMEOUT_STEPS", steps, "uint32_t",
          f"periods without a fresh engine frame that are a CAN timeout ({d.can_timeout:g} s)")
    c.add("ABORT_STEP", q(d.abort_rate * d.period, ft), "int32_t",
          f"aborted clutch torque change per period ({d.abort_rate:g} N m/s), Q{ft}")


#: Constants that more than one C source uses: defined once, in clutch_consts.h.
SHARED_CONSTS = (
    "CF_RATIO", "CF_RATIO_SHIFT", "HORIZON_STEPS",
    "SPEED_STATE_MIN", "SPEED_STATE_MAX", "TORQUE_STATE_MIN", "TORQUE_STATE_MAX", "FRIC_ONE",
    "FRIC_F_MIN", "FRIC_F_MAX", "FRIC_T_JE", "FRIC_T_JE_SHIFT",
)
#: Constants private to clutch_ctrl.c.
CTRL_CONSTS = (
    "IN_SPEED_SCALE", "IN_TORQUE_SCALE", "OUT_TORQUE_SHIFT", "OUT_SPEED_SHIFT",
    "ENGINE_CMD_MAX", "ACT_DG_MIN", "KCORR_ONE", "FALLBACK_RATIO_SHIFT", "CAN_COUNTER_MASK", "CAN_COUNTER_NONE",
    "STRATEGY_PAPER", "STRATEGY_TDC", "LAG_STEPS", "GENTLE_STEPS", "LOCK_STEP", "GENTLE_SLIP", "GENTLE_HIDDEN",
    "GENTLE_K", "GENTLE_V_MAX", "GENTLE_NEED_SHIFT", "GENTLE_NEED_BITS", "GENTLE_BITS", "GENTLE_STEP_MAX",
    "GENTLE_SHIFT", "RATE_INV", "RATE_INV_SHIFT", "KCORR_INV_NUM",
)


#: Which configuration key sets each constant or intermediate (first match of a name prefix).
KEY_OF = (
    ("GE_", "grid.gamma_e0"), ("GCF_", "grid.gamma_e0"), ("DG_", "grid.dgamma_c"), ("ACT_DG", "grid.dgamma_c"),
    ("T_STEP", "controller.period"), ("HORIZON", "optimal.horizon"), ("CF_RATIO", "driveline"),
    ("OBS_", "observer"), ("PRED_GAIN", "can.delay"), ("STAB_KP", "stabiliser.time_constant"),
    ("STAB_LIMIT", "stabiliser.limit"), ("CLUTCH_STEP", "launch.clutch_rate"), ("CLOSE_STEP", "controller.close_rate"),
    ("FALLBACK_STEP", "controller.fallback_rate"), ("ABORT_STEP", "controller.abort_rate"),
    ("CAN_TIMEOUT", "can.timeout"), ("FALLBACK_RATIO", "controller.fallback_ratio"),
    ("STALL", "controller.stall_guard"), ("LAUNCH", "launch"), ("KCORR", "stabiliser.k_corr_max"),
    ("CLAMP", "controller.clamp_torque"), ("LOCK_SLIP", "controller.lock_slip"), ("PEDAL_ON", "controller.pedal_on"),
    ("OPEN_LOOP", "controller.open_loop_timeout"), ("FRIC_", "plant.actuator_lag"),
    ("GENTLE_HIDDEN", "observer.speed_noise"),
    ("GENTLE", "controller.close_rate"), ("LAG_STEPS", "plant.actuator_lag"), ("RATE_INV", "plant.actuator_lag"),
    ("LOCK_STEP", "controller.period"), ("STRATEGY", "controller.strategy"), ("friction.", "controller.speed_max"),
    ("CAN_TIMEOUT", "can.timeout"),
    ("interp.", "controller.speed_max"), ("observer.", "controller.speed_max"), ("predictor.", "controller.speed_max"),
    ("stab.", "controller.speed_max"), ("ctrl.", "controller.torque_max"),
)


def build_spec(veh: Vehicle, d: ControllerDesign, qt: QuantisedTables, version: str,
               tables_meta: dict[str, str]) -> Spec:
    """The complete description of the firmware of one vehicle; UserError when a value does not fit."""
    try:
        return _build_spec(veh, d, qt, version, tables_meta)
    except (OverflowError, ValueError) as exc:
        text = str(exc)
        name = text.split()[1] if text.startswith(("constant ", "shift ")) else text.split(":")[0]
        key = next((k for prefix, k in KEY_OF if name.upper().startswith(prefix.upper())), "")
        raise UserError(veh.source, key, f"expected values that fit the fixed-point formats ({text})") from exc


def _build_spec(veh: Vehicle, d: ControllerDesign, qt: QuantisedTables, version: str,
                tables_meta: dict[str, str]) -> Spec:
    """The complete description of the firmware of one vehicle."""
    if d.horizon_steps > MAX_CTRL_STEPS:
        raise UserError(veh.source, "controller.period",
                        f"expected at most {MAX_CTRL_STEPS} periods in the horizon, got {d.horizon_steps}")
    fs = frac_bits(4.0 * d.speed_max, "int32_t")
    ft = frac_bits(4.0 * d.torque_max, "int32_t")
    inputs, outputs = interface_signals(d)
    if fs < inputs[1]["frac"] or ft < inputs[2]["frac"]:
        raise AssertionError("internal formats coarser than the interface")
    b = Builder()
    n_t = veh.optimal.N
    _interp_consts(b, veh, d, qt, fs, ft, n_t)
    _observer_consts(b, d, fs, ft)
    _stab_consts(b, d, fs, ft)
    launch = _ctrl_consts(b, veh, d, inputs, outputs, fs, ft)
    _can_consts(b, veh, d, ft)
    friction = friction_consts(b, d, fs, ft, SHARED_CONSTS)
    tdc_consts(b, d, fs, ft)
    b.consts.add("STRATEGY", STRATEGIES.index(d.strategy), "uint32_t",
                 f"the controller a launch runs, {d.strategy!r} (controller.strategy)")
    ge, dg = veh.grid.gamma_e0, veh.grid.dgamma_c
    ob = d.observer
    return {
        "generator": {"name": "clutchgen", "version": version},
        "vehicle": {"name": veh.name, "sha256": veh.sha256},
        "tables_meta": tables_meta,
        "period_s": d.period,
        "period_us": round(d.period * 1e6),
        "inputs": inputs,
        "outputs": outputs,
        "phases": phases(),
        "layout": qt.layout,
        "word_length": qt.word_length,
        "table_bytes": qt.nbytes,
        "separable_error": qt.separable_error,
        "tables": _describe_tables(qt, fs, ft),
        "axes": {
            "gamma_e0": {"min": ge.min, "max": ge.max, "samples": ge.samples, "step": ge.step, "unit": "N m"},
            "dgamma_c": {"min": dg.min, "max": dg.max, "samples": dg.samples, "step": dg.step, "unit": "N m"},
            "t": {"min": 0.0, "max": (n_t - 1) * veh.optimal.dt, "samples": n_t, "dt": veh.optimal.dt, "unit": "s"},
        },
        "fmt": {
            "speed": {"ctype": "int32_t", "frac": fs, "unit": "rad/s"},
            "torque": {"ctype": "int32_t", "frac": ft, "unit": "N m"},
            "weight": {"ctype": "int32_t", "frac": WEIGHT_FRAC, "unit": "1"},
            "kcorr": {"ctype": "int32_t", "frac": KCORR_FRAC, "unit": "1"},
            "friction": {"ctype": "int32_t", "frac": FRICTION_FRAC, "unit": "1"},
        },
        "consts": b.consts.items,
        "shared_consts": list(SHARED_CONSTS),
        "ctrl_consts": list(CTRL_CONSTS),
        "launch": launch,
        "cal": cal_entries(d, b.consts.items, launch, inputs[0], veh.can.period, fs, ft),
        "ranges": [row.as_dict() for row in b.ranges.rows],
        "design": {
            "lam": ob.lam, "k1": ob.k1, "k2": ob.k2, "a": ob.a, "b": ob.b,
            "gamma1": ob.gamma1, "gamma2": ob.gamma2,
            "M": ob.M.tolist(), "tau0": d.tau0, "delay_steps": d.delay_steps, "pred_gain": d.pred_gain,
            "J_s": d.J_s, "kp": d.kp, "time_constant": veh.stabiliser.time_constant,
            "stab_limit": d.stab_limit, "cf_ratio": d.cf_ratio, "horizon": veh.optimal.horizon,
            "horizon_steps": d.horizon_steps, "t_step_cells": d.t_step_cells,
            "pedal_on": d.pedal_on, "clutch_rate": d.clutch_rate, "clamp_torque": d.clamp_torque,
            "close_rate": d.close_rate, "k_corr_min": d.k_corr_min, "k_corr_max": d.k_corr_max,
            "lock_slip": veh.controller.lock_slip, "stall_guard": d.stall_guard,
            "open_loop_timeout": d.open_loop_timeout, "fallback_ratio": d.fallback_ratio,
            "stall_margin": d.stall_margin, "fallback_rate": d.fallback_rate,
            "abort_rate": d.abort_rate, "can_timeout": d.can_timeout, "can_period": veh.can.period,
            "can_timeout_steps": round(d.can_timeout / d.period),
            "strategy": d.strategy, "lag_steps": round(d.friction.act_lag / d.period),
        },
        "friction": friction,
    }


def _fields(entry: Mapping[str, object]) -> Mapping[str, object]:
    """A spec entry read by key name (any TypedDict is such a mapping)."""
    return entry


def interface_json(spec: Spec) -> str:
    """The interface.json document: what a harness needs to drive clutch_ctrl_step."""
    strip = ("lsb_text",)
    doc = {
        "period_s": spec["period_s"],
        "inputs": [{k: v for k, v in s.items() if k not in strip} for s in spec["inputs"]],
        "outputs": [{k: v for k, v in s.items() if k not in strip} for s in spec["outputs"]],
        "phases": spec["phases"],
        "tables": {
            name: {k: _fields(t)[k] for k in ("ctype", "lsb", "frac", "unit", "shape", "axes", "max_error", "bytes")}
            for name, t in spec["tables"].items()
        },
        "table_layout": spec["layout"],
        "axes": spec["axes"],
        "vehicle": spec["vehicle"],
        "generator": spec["generator"],
    }
    return json.dumps(doc, indent=2, sort_keys=False) + "\n"
