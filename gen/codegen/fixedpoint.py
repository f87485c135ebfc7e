"""Fixed-point formats, the C integer primitives in Python, and the range analysis.

A value v [unit] is stored as the integer round(v * 2^f) in a C integer type;
f is its number of fractional bits ("Q f"), lsb = 2^-f. The helpers below are
the exact Python twins of the static inline functions of ``clutch_fixed.h``:
C and Python compute the same integers because both use only operations whose
result C99 defines completely (no shift of a negative value, no overflow).

Rounding: ``shr_rnd(x, s)`` divides by 2^s rounding half away from zero, on
the magnitude, so that it is symmetric and never shifts a negative number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gen.codegen.spectypes import Range

#: Inclusive ranges of the C integer types used by the generated code.
CTYPES: dict[str, tuple[int, int]] = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
#: The binary points frac_bits computes: 2^f stays a normal double, with room for the scaling steps.
FRAC_LIMIT_LO, FRAC_LIMIT_HI = -1000, 1000
#: Largest magnitude shr_rnd accepts (|x| + 2^(s-1) must fit uint64 with margin).
SHR_MAX = 2**62


def shr_rnd(x: int, s: int) -> int:
    """x / 2^s rounded half away from zero (twin of cf_shr_rnd)."""
    if not 1 <= s <= 62:
        raise ValueError(f"shift {s} outside 1..62")
    if abs(x) > SHR_MAX:
        raise OverflowError(f"shr_rnd argument {x} outside +-2^62")
    m = (abs(x) + (1 << (s - 1))) >> s
    return m if x >= 0 else -m


def sat(x: int, lo: int, hi: int) -> int:
    """x limited to [lo, hi] (twin of cf_sat)."""
    return lo if x < lo else hi if x > hi else x


def q(value: float, frac: int) -> int:
    """round(value * 2^frac), half away from zero."""
    y = abs(value * math.ldexp(1.0, frac))  # exact: a power-of-two scaling
    if not math.isfinite(y):
        raise OverflowError(f"value {value:g} times 2^{frac} is not a finite number")
    r = math.floor(y)
    if y - r >= 0.5:  # y - floor(y) is exact in binary floating point; y + 0.5 is not past 2^52
        r += 1
    return int(r if value >= 0 else -r)


def frac_bits(max_abs: float, ctype: str, headroom: float = 1.0) -> int:
    """Largest f such that max_abs * headroom * 2^f fits ctype (f may be negative).

    ValueError (turned into the one-line error of the value's key by the callers) for a magnitude
    that no binary point of a double represents: NaN, infinity, or so close to 0 or so large that
    2^f itself leaves the range of a double (|f| > 1000).
    """
    hi = CTYPES[ctype][1]
    if not math.isfinite(max_abs * headroom):
        raise ValueError(f"magnitude {max_abs:g} (x {headroom:g} headroom) is not a finite number for {ctype}")
    if max_abs <= 0.0:
        return 0
    ratio = hi / (max_abs * headroom)
    if not math.isfinite(ratio) or not FRAC_LIMIT_LO <= math.log2(ratio) <= FRAC_LIMIT_HI:
        raise ValueError(f"magnitude {max_abs:g} needs a binary point 2^-f with |f| > {FRAC_LIMIT_HI} for {ctype}")
    f = math.floor(math.log2(ratio))
    while max_abs * headroom * 2.0**f > hi:
        f -= 1
    while max_abs * headroom * 2.0 ** (f + 1) <= hi:
        f += 1
    return f


@dataclass(frozen=True)
class Fmt:
    """A fixed-point format: C type and fractional bits; lsb = 2^-frac [unit]."""

    ctype: str
    frac: int
    unit: str

    @property
    def lsb(self) -> float:
        """Physical value of one count [unit]."""
        return math.ldexp(1.0, -self.frac)

    def raw(self, value: float) -> int:
        """The integer that represents value [unit], rounded, saturated to the type."""
        lo, hi = CTYPES[self.ctype]
        return sat(q(value, self.frac), lo, hi)

    def comment(self) -> str:
        """E.g. 'int32_t Q16 [rad/s]'."""
        return f"{self.ctype} Q{self.frac} [{self.unit}]"


@dataclass
class RangeRow:
    """One intermediate of a block: its physical range, format and integer range."""

    block: str
    name: str
    ctype: str
    frac: int
    unit: str
    lo: int
    hi: int
    doc: str

    @property
    def phys(self) -> tuple[float, float]:
        """The range in physical units."""
        return (math.ldexp(self.lo, -self.frac), math.ldexp(self.hi, -self.frac))

    def as_dict(self) -> Range:
        """Serialisable form (for the spec and the range tables)."""
        lo_p, hi_p = self.phys
        return Range(
            block=self.block, name=self.name, ctype=self.ctype, frac=self.frac,
            unit=self.unit, min_raw=self.lo, max_raw=self.hi,
            min=lo_p, max=hi_p, doc=self.doc,
        )


@dataclass
class RangeTable:
    """The value range of every intermediate, checked against its type when recorded."""

    rows: list[RangeRow] = field(default_factory=list)

    def add(self, block: str, name: str, ctype: str, frac: int, unit: str,
            lo: int, hi: int, doc: str) -> tuple[int, int]:
        """Record an intermediate; raise if its range does not fit its C type."""
        tlo, thi = CTYPES[ctype]
        if lo > hi or lo < tlo or hi > thi:
            raise OverflowError(f"{block}.{name}: range [{lo}, {hi}] does not fit {ctype}")
        self.rows.append(RangeRow(block, name, ctype, frac, unit, lo, hi, doc))
        return lo, hi

    def product(self, block: str, name: str, a: tuple[int, int], b: tuple[int, int],
                frac: int, unit: str, doc: str) -> tuple[int, int]:
        """Record the int64_t product of two ranges."""
        ends = [x * y for x in a for y in b]
        return self.add(block, name, "int64_t", frac, unit, min(ends), max(ends), doc)

    def block(self, name: str) -> list[RangeRow]:
        """Rows of one block, in the order recorded."""
        return [r for r in self.rows if r.block == name]
