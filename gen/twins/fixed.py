"""The integer twins of the C primitives of clutch_fixed.h that the twin's blocks call.

The twin calls them through this module (``fixed.cf_gain``), so that the range probe
(:mod:`gen.checks.ranges`) can route every call through itself while it replays a trace.
"""

from __future__ import annotations

from gen.codegen.fixedpoint import sat, shr_rnd

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
W_ONE = 1 << 15


def cf_gain(x: int, c: int, s: int) -> int:
    """Twin of cf_gain: round(x c / 2^s)."""
    return shr_rnd(x * c, s)


def cf_lerp(a: int, b: int, w: int) -> int:
    """Twin of cf_lerp: a + round((b - a) w / 2^15), saturated to int32."""
    return sat(a + shr_rnd((b - a) * w, 15), INT32_MIN, INT32_MAX)
