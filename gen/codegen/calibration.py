"""The calibration: the members of ``clutch_cal_t`` with their values, formats and limits.

:data:`gen.codegen.layout.CAL_MEMBERS` names each member, its C type, quantity and the
names of its limits; this module turns them into the spec's ``cal`` entries that the
C (``clutch_cal.h`` / ``clutch_cal.c``), the A2L and the README read. A member's value
is the spec constant (or launch table) the generator derived from the vehicle file, so
the integer twin, which reads the same constants, stays bit-exact with the C.

The limits are those under which the fixed-point range table (``clutch_ranges.md``) and
with it the overflow proof hold: the ranges that depend on a calibratable value are
computed from its limit, not from its value (:func:`gen.codegen.spec.Builder.gain` with
``coef_max``; ``k_corr`` and ``Gamma_stab`` in the supervisor's ``cmd``; the launch
tables' ``cf_lerp``). Inside them a calibration needs no new proof; outside them, regenerate.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from gen.codegen import layout
from gen.codegen.fixedpoint import CTYPES
from gen.codegen.friction_spec import STRATEGIES
from gen.codegen.spectypes import CalEntry, Const, LaunchTables, Signal
from gen.offline.design import ControllerDesign

#: The largest k_corr the supervisor's 16-bit search represents, Q14 (3.99994).
KCORR_TOP = 0xFFFF
#: The longest open-loop timeout: k saturates at 65535 periods.
TIMEOUT_TOP = 2**16 - 2


def kp_max(d: ControllerDesign) -> float:
    """Upper limit of the stabiliser gain [N m s/rad]: J_s / T, a slip time constant T_cl no
    shorter than one controller period (a faster first-order loop than the sampling is not
    one the discrete stabiliser can follow)."""
    return d.J_s / d.period


def _factors(d: ControllerDesign, consts: dict[str, Const], fs: int, ft: int) -> dict[str, float]:
    """Physical value of one raw count of each quantity [its unit]."""
    return {
        "weight": 2.0**-15, "speed": 2.0**-fs, "torque": 2.0**-ft, "torque_step": 2.0**-ft / d.period,
        "kcorr": 2.0**-14, "ratio": 2.0 ** -consts["FALLBACK_RATIO_SHIFT"]["value"],
        "stab_gain": 2.0 ** -(ft - fs + consts["STAB_KP_SHIFT"]["value"]), "periods": d.period,
        "choice": 1.0,
    }


def _formats(consts: dict[str, Const], fs: int, ft: int) -> dict[str, str]:
    """How a member's raw value reads, per quantity (the C comment)."""
    return {
        "weight": "Q15", "speed": f"Q{fs}", "torque": f"Q{ft}", "torque_step": f"Q{ft} per controller period",
        "kcorr": "Q14", "ratio": f"Q{consts['FALLBACK_RATIO_SHIFT']['value']}",
        "stab_gain": f"gain from speed Q{fs} to torque Q{ft} with shift STAB_KP_SHIFT = "
                     f"{consts['STAB_KP_SHIFT']['value']}", "periods": "controller periods",
        "choice": ", ".join(f"{i} {name}" for i, name in enumerate(STRATEGIES)),
    }


def _limits(d: ControllerDesign, pedal: Signal, can_period: float) -> dict[str, Callable[[float], float]]:
    """Each limit's physical value [the member's unit], given the member's factor (one raw count).

    The CAN timeout spans 2 to 15 CAN periods: one lost frame rides through, and the 4-bit alive
    counter cannot tell 16 lost frames from none (as the vehicle file's check)."""
    return {
        "can_timeout_min": lambda f: 2.0 * can_period, "can_timeout_max": lambda f: 15.0 * can_period,
        "0": lambda f: 0.0, "1": lambda f: 1.0, "pedal_max": lambda f: pedal["max"],
        "torque_max": lambda f: d.torque_max, "clamp_torque": lambda f: d.clamp_torque,
        "speed_max": lambda f: d.speed_max, "step_weight": lambda f: f, "step_min": lambda f: f,
        "step_max": lambda f: d.clamp_torque / d.period, "kcorr_top": lambda f: KCORR_TOP * f,
        "kp_max": lambda f: kp_max(d), "one_period": lambda f: f, "timeout_max": lambda f: TIMEOUT_TOP * f,
        "strategy_max": lambda f: float(len(STRATEGIES) - 1),
    }


def cal_entries(d: ControllerDesign, consts: dict[str, Const], launch: LaunchTables, pedal: Signal,
                can_period: float, fs: int, ft: int) -> list[CalEntry]:
    """The members of clutch_cal_t in declaration order (can_period: the engine frames' period [s]);
    OverflowError naming the constant when a derived value lies outside its limits."""
    factors, formats = _factors(d, consts, fs, ft), _formats(consts, fs, ft)
    limits = _limits(d, pedal, can_period)
    tables = {"pedal": launch["pedal"], "engine": launch["engine"], "clutch": launch["clutch"]}
    out: list[CalEntry] = []
    for m in layout.CAL_MEMBERS:
        f = factors[m.quantity]
        t_lo, t_hi = CTYPES[m.ctype]
        raw_min = max(t_lo, math.ceil(limits[m.lo](f) / f - 1e-9))
        raw_max = min(t_hi, math.floor(limits[m.hi](f) / f + 1e-9))
        values = list(tables[m.const]) if m.length is not None else [consts[m.const]["value"]]
        bad = [v for v in values if not raw_min <= v <= raw_max]
        if bad:
            name = f"LAUNCH_{m.const.upper()}" if m.length is not None else m.const
            raise OverflowError(f"constant {name} = {bad[0]} outside the calibration limits {raw_min} .. {raw_max}")
        out.append({
            "name": m.name, "ctype": m.ctype, "length": len(values) if m.length is not None else 0,
            "length_macro": m.length or "", "quantity": m.quantity, "unit": m.unit, "factor": f,
            "format": f"{m.ctype} {formats[m.quantity]}", "values": values, "raw_min": raw_min, "raw_max": raw_max,
            "min": raw_min * f, "max": raw_max * f, "doc": m.doc, "axis": m.axis or "", "const": m.const,
        })
    return out
