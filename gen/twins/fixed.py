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


def cf_udiv_sat(n: int, d: int, bits: int) -> int:
    """Twin of cf_udiv_sat: min(floor(n / d), 2^bits - 1) of unsigned 32-bit n and d; d = 0 saturates."""
    if not (0 <= n < 2**32 and 0 <= d and d << bits <= 2**31 and 1 <= bits <= 31):
        raise ValueError(f"cf_udiv_sat({n}, {d}, {bits}) outside its domain")
    top = (1 << bits) - 1
    return n // d if (n >> bits) < d else top


def cf_udiv64_sat(n: int, d: int, bits: int) -> int:
    """Twin of cf_udiv64_sat: saturated exactly at n >= d 2^bits; below, n and d drop the same low bits (shifts
    of 16, 8, 4, 2, 1) until d has at most 31 - bits bits, then cf_udiv_sat."""
    if not (0 <= n < 2**63 and 0 <= d < 2**31 and 1 <= bits <= 29):
        raise ValueError(f"cf_udiv64_sat({n}, {d}, {bits}) outside its domain")
    if n >= d << bits:
        return (1 << bits) - 1
    lead = 30 - bits
    for k in (16, 8, 4, 2, 1):
        if d >> k >= 1 << lead:
            d, n = d >> k, n >> k
    return cf_udiv_sat(n, d, bits)
