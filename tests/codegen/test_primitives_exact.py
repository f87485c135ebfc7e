"""The fixed-point primitives against exact rational arithmetic.

clutch_fixed.h (through a cffi shim) and the integer twin's copies are both
compared with :class:`fractions.Fraction` and the rounding rule the firmware's
documents state: divide exactly, then round half away from zero; saturate at
the bounds. The C and the twin agreeing with each other is not enough: a
rounding bug made the same way in both (truncation for round-to-nearest, say)
passes every C-against-twin test and fails here.
"""

from __future__ import annotations

import math
from fractions import Fraction
from importlib import resources
from pathlib import Path
from typing import Any

import cffi
import pytest
from helpers.fwfixtures import Built
from hypothesis import given, settings
from hypothesis import strategies as st

from gen.codegen.fixedpoint import SHR_MAX, sat, shr_rnd
from gen.codegen.toolchain import STRICT_FLAGS
from gen.twins import fixed as twin

I32_MIN, I32_MAX = -(2**31), 2**31 - 1
#: Q15 weight of one (the interpolators' weights run 0..2^15).
W_ONE = 2**15


def round_half_away(x: Fraction) -> int:
    """The documented rounding rule, on an exact rational: nearest integer, ties away from zero."""
    m = math.floor(abs(x) + Fraction(1, 2))
    return m if x >= 0 else -m


def oracle_shr_rnd(x: int, s: int) -> int:
    return round_half_away(Fraction(x, 2**s))


def oracle_sat(x: int, lo: int, hi: int) -> int:
    return max(lo, min(hi, x))


def oracle_lerp(a: int, b: int, w: int) -> int:
    """a + (b - a) w / 2^15 with the increment rounded, saturated to int32."""
    return oracle_sat(a + round_half_away(Fraction((b - a) * w, W_ONE)), I32_MIN, I32_MAX)


def oracle_gain(x: int, c: int, s: int) -> int:
    return round_half_away(Fraction(x * c, 2**s))


def oracle_udiv_sat(n: int, d: int, bits: int) -> int:
    """min(floor(n / d), 2^bits - 1); a zero divisor saturates."""
    return (1 << bits) - 1 if d == 0 else min(n // d, (1 << bits) - 1)


CDEF = """
    int64_t shim_shr_rnd(int64_t x, uint32_t s);
    int32_t shim_sat32(int64_t x, int32_t lo, int32_t hi);
    int64_t shim_mul(int32_t a, int32_t b);
    int64_t shim_gain(int32_t x, int32_t c, uint32_t s);
    int32_t shim_lerp(int32_t a, int32_t b, int32_t w);
    uint32_t shim_udiv_sat(uint32_t n, uint32_t d, uint32_t bits);
    uint32_t shim_udiv64_sat(uint64_t n, uint32_t d, uint32_t bits);
"""


def _shim(fw: Built, out: Path, loop: bool) -> Any:
    """clutch_fixed.h of the firmware, compiled with the strict flags behind the shim; loop defines
    CF_DIVIDE_LOOP (the Cortex-M0's division; without it the C division, as on the host and the Cortex-M4)."""
    name = f"_clutch_fixed_shim{int(loop)}"
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    shim = (resources.files("gen.templates") / "harness" / "fixed_shim.c").read_text(encoding="utf-8")
    ffi.set_source(name, shim, include_dirs=[str(fw.path)],
                   define_macros=[("CF_DIVIDE_LOOP", None)] if loop else [],
                   extra_compile_args=[f for f in STRICT_FLAGS if f != "-Wpedantic"])
    lib_path = ffi.compile(tmpdir=str(out), verbose=False)
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, lib_path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.lib


@pytest.fixture(scope="module")
def prim(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """clutch_fixed.h of the default firmware with the host's division."""
    return _shim(fw_default, tmp_path_factory.mktemp("fixed_shim"), False)


@pytest.fixture(scope="module")
def prim_loop(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The same with the Cortex-M0's division loop (CF_DIVIDE_LOOP), run on the host."""
    return _shim(fw_default, tmp_path_factory.mktemp("fixed_shim_loop"), True)

SHIFTS = st.integers(1, 62)
SHR_ARGS = st.integers(-SHR_MAX, SHR_MAX)
I32 = st.integers(I32_MIN, I32_MAX)
I64 = st.integers(-(2**63), 2**63 - 1)


def _ties(s: int) -> list[int]:
    """Arguments on and next to the rounding ties of a shift by s, both signs, and the domain edges."""
    half = 1 << (s - 1)
    base = [0, 1, -1, half, -half, half - 1, -(half - 1), half + 1, -(half + 1), 3 * half, -3 * half,
            (1 << s) - 1, -((1 << s) - 1), SHR_MAX, -SHR_MAX, SHR_MAX - half, -(SHR_MAX - half)]
    return [x for x in base if abs(x) <= SHR_MAX]


@pytest.mark.parametrize("s", [1, 2, 7, 14, 15, 16, 31, 32, 61, 62])
def test_shr_rnd_on_ties_and_edges(prim: Any, s: int) -> None:
    for x in _ties(s):
        want = oracle_shr_rnd(x, s)
        assert prim.shim_shr_rnd(x, s) == want, (x, s)
        assert shr_rnd(x, s) == want, (x, s)


@settings(max_examples=2000, deadline=None)
@given(SHR_ARGS, SHIFTS)
def test_shr_rnd_exact(prim: Any, x: int, s: int) -> None:
    want = oracle_shr_rnd(x, s)
    assert prim.shim_shr_rnd(x, s) == want
    assert shr_rnd(x, s) == want


def test_shr_rnd_is_odd_and_ties_go_away_from_zero(prim: Any) -> None:
    """Symmetry about zero is the stated reason for rounding the magnitude: -x gives -(x), ties to +-(n+1)."""
    for s in (1, 5, 15):
        for n in range(0, 9):
            tie = (2 * n + 1) << (s - 1)  # exactly (n + 1/2) 2^s
            assert prim.shim_shr_rnd(tie, s) == n + 1
            assert prim.shim_shr_rnd(-tie, s) == -(n + 1)


@settings(max_examples=1000, deadline=None)
@given(I64, I32, I32)
def test_sat32_exact(prim: Any, x: int, a: int, b: int) -> None:
    lo, hi = min(a, b), max(a, b)
    want = oracle_sat(x, lo, hi)
    assert prim.shim_sat32(x, lo, hi) == want
    assert sat(x, lo, hi) == want


@settings(max_examples=1000, deadline=None)
@given(I32, I32)
def test_mul_exact(prim: Any, a: int, b: int) -> None:
    assert prim.shim_mul(a, b) == a * b


@settings(max_examples=2000, deadline=None)
@given(st.integers(-(2**30), 2**30), st.integers(-(2**31) + 1, 2**31 - 1), SHIFTS)
def test_gain_exact(prim: Any, x: int, c: int, s: int) -> None:
    """round(x c / 2^s) for |x c| <= 2^61 (the range the spec's analysis allows a gain product)."""
    if abs(x * c) > SHR_MAX:
        return
    want = oracle_gain(x, c, s)
    assert prim.shim_gain(x, c, s) == want
    assert twin.cf_gain(x, c, s) == want


W = st.integers(0, W_ONE)


@settings(max_examples=3000, deadline=None)
@given(I32, I32, W)
def test_lerp_exact(prim: Any, a: int, b: int, w: int) -> None:
    want = oracle_lerp(a, b, w)
    assert prim.shim_lerp(a, b, w) == want
    assert twin.cf_lerp(a, b, w) == want


def test_lerp_on_nodes_ties_and_edges(prim: Any) -> None:
    """w = 0 and w = 2^15 give the nodes exactly; half-lsb increments round away from zero; int32 extremes."""
    cases = [(I32_MIN, I32_MAX, 0), (I32_MIN, I32_MAX, W_ONE), (I32_MAX, I32_MIN, W_ONE), (0, 1, W_ONE // 2),
             (0, -1, W_ONE // 2), (0, 3, W_ONE // 2), (0, -3, W_ONE // 2), (10, 11, W_ONE // 2 - 1),
             (I32_MIN, I32_MAX, W_ONE // 2), (I32_MAX, I32_MIN, W_ONE - 1), (-7, 7, 1), (7, -7, W_ONE - 1)]
    for a, b, w in cases:
        want = oracle_lerp(a, b, w)
        assert prim.shim_lerp(a, b, w) == want, (a, b, w)
        assert twin.cf_lerp(a, b, w) == want, (a, b, w)
    assert prim.shim_lerp(0, 1, W_ONE // 2) == 1  # exactly half an lsb: away from zero
    assert prim.shim_lerp(0, -1, W_ONE // 2) == -1


@st.composite
def udiv_args(draw: st.DrawFn) -> tuple[int, int, int]:
    """cf_udiv_sat's domain: d 2^bits <= 2^31, any n; d near its edges and n near the saturation."""
    bits = draw(st.integers(1, 31))
    d_max = 2 ** (31 - bits)
    d = draw(st.one_of(st.integers(0, d_max), st.sampled_from([0, 1, d_max, max(d_max - 1, 0)])))
    edge = d << bits
    n = draw(st.one_of(st.integers(0, 2**32 - 1),
                       st.integers(max(edge - 2, 0), min(edge + 1, 2**32 - 1)), st.integers(0, 3)))
    return n, d, bits


@settings(max_examples=4000, deadline=None)
@given(udiv_args())
def test_udiv_sat_is_the_saturated_floor_both_ways(prim: Any, prim_loop: Any, args: tuple[int, int, int]) -> None:
    """The C division and the Cortex-M0's restoring loop, each against floor(n / d) limited to bits bits."""
    n, d, bits = args
    want = oracle_udiv_sat(n, d, bits)
    assert prim.shim_udiv_sat(n, d, bits) == want
    assert prim_loop.shim_udiv_sat(n, d, bits) == want
    assert twin.cf_udiv_sat(n, d, bits) == want


@st.composite
def udiv64_args(draw: st.DrawFn) -> tuple[int, int, int]:
    """cf_udiv64_sat's domain: n < 2^63, d < 2^31, bits 1 .. 29; divisors on both sides of 2^(31 - bits)."""
    bits = draw(st.integers(1, 29))
    exact = 2 ** (31 - bits)
    d = draw(st.one_of(st.integers(0, 2**31 - 1), st.integers(max(exact - 2, 0), exact + 2),
                       st.integers(1, 2**16), st.sampled_from([2**31 - 1])))
    edge = d << bits
    n = draw(st.one_of(st.integers(0, 2**63 - 1), st.integers(0, edge), st.integers(max(edge - 2, 0), edge + 1),
                       st.integers(0, 2**20)))
    return n, d, bits


@settings(max_examples=4000, deadline=None)
@given(udiv64_args())
def test_udiv64_sat_within_its_stated_bound_of_the_floor(prim: Any, prim_loop: Any,
                                                          args: tuple[int, int, int]) -> None:
    """clutch_fixed.h's bound: exact saturation at n >= d 2^bits; floor(n / d) exactly while d < 2^(31 - bits);
    beyond, Q - 1 .. Q + 1 + Q / (2^(30 - bits) - 1) of Q = floor(n / d), within bits bits."""
    n, d, bits = args
    q = prim.shim_udiv64_sat(n, d, bits)
    assert prim_loop.shim_udiv64_sat(n, d, bits) == q
    assert twin.cf_udiv64_sat(n, d, bits) == q
    top = (1 << bits) - 1
    if d == 0 or n >= d << bits:
        assert q == top
        return
    floor_q = n // d
    if d < 2 ** (31 - bits):
        assert q == min(floor_q, top)
    else:
        assert floor_q - 1 <= q <= min(top, floor_q + 1 + Fraction(floor_q, 2 ** (30 - bits) - 1))


def test_udiv64_sat_drops_bits_only_when_the_divisor_needs_it(prim: Any) -> None:
    """A divisor of 31 - bits bits divides exactly; one bit more, and an odd dividend loses its low bit."""
    bits = 15
    d = 2**16 - 1  # 16 = 31 - 15 bits: exact
    n = d * 12345 + d - 1
    assert prim.shim_udiv64_sat(n, d, bits) == 12345
    d2 = 2**16 + 1  # 17 bits: both drop one, 2^15 / (2^15 + 0) and n // 2
    n2 = d2 * 3 + d2 - 1
    assert prim.shim_udiv64_sat(n2, d2, bits) == (n2 >> 1) // (d2 >> 1)


# --------------------------------------------------------- quantisation of constants and tables

FRACS = st.integers(-8, 40)


@settings(max_examples=2000, deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False), FRACS)
def test_q_rounds_half_away_from_zero(value: float, frac: int) -> None:
    """q(v, f) = round(v 2^f), ties away from zero, on the exact binary value of the float v."""
    from gen.codegen.fixedpoint import q

    assert q(value, frac) == round_half_away(Fraction(value) * Fraction(2) ** frac)


@pytest.mark.parametrize("ctype", ["int16_t", "int32_t"])
@settings(max_examples=500, deadline=None)
@given(st.floats(1e-6, 1e7, allow_nan=False))
def test_frac_bits_is_the_finest_that_fits(ctype: str, max_abs: float) -> None:
    """f is the largest binary point with max_abs 2^f within the type: one more bit would overflow."""
    from gen.codegen.fixedpoint import CTYPES, frac_bits

    f = frac_bits(max_abs, ctype)
    hi = CTYPES[ctype][1]
    assert Fraction(max_abs) * Fraction(2) ** f <= hi < Fraction(max_abs) * Fraction(2) ** (f + 1)

