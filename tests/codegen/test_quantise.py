"""Quantisation of the tables, against exact rationals and against tables built to be separable.

No firmware build: these run in well under a second each, so that mutation
testing can afford them for every mutant of gen/codegen/quantise.py.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gen.codegen.fixedpoint import CTYPES, frac_bits
from gen.codegen.quantise import WORD_CTYPE, quantise_array, quantise_tables, separable_fit
from gen.errors import UserError
from gen.offline.tables import Tables


def round_half_away(x: Fraction) -> int:
    m = math.floor(abs(x) + Fraction(1, 2))
    return m if x >= 0 else -m


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-500.0, 500.0, allow_nan=False), min_size=2, max_size=30),
       st.sampled_from([16, 32]))
def test_tables_are_quantised_to_nearest_at_the_finest_point(values: list[float], word_length: int) -> None:
    """Every stored sample is the exact nearest integer of v 2^f (half an lsb at most), f the finest point."""
    arr = np.asarray(values)
    if float(np.max(np.abs(arr))) < 1e-3:  # a physical table spans more than a thousandth of its unit
        return
    t = quantise_array("x", arr, word_length, "N m", ("t",), "test")
    ctype = WORD_CTYPE[word_length]
    assert t.frac == frac_bits(float(np.max(np.abs(arr))), ctype)
    lo, hi = CTYPES[ctype]
    for v, r in zip(values, t.raw.tolist(), strict=True):
        assert r == round_half_away(Fraction(v) * Fraction(2) ** t.frac)
        assert lo <= r <= hi


def _tables(s_y10: float, s_c: np.ndarray, s_y1: np.ndarray, cf_ratio: float, bend: float = 0.0) -> Tables:
    """Tables exactly of the separable form of the QP's homogeneity, plus an optional non-separable bend."""
    ge = np.linspace(30.0, 120.0, 4)
    dg = np.linspace(5.0, 40.0, 3)
    t = np.arange(len(s_c)) * 0.01
    gcf = cf_ratio * ge
    y10 = dg[None, :] * s_y10 * np.ones((len(ge), 1))
    gc = gcf[:, None, None] + dg[None, :, None] * s_c[None, None, :]
    y1 = dg[None, :, None] * s_y1[None, None, :] + bend * (dg[None, :, None] ** 2) * np.ones((len(ge), 1, 1))
    return Tables(t=t, gamma_e0=ge, dgamma_c=dg, y10=y10, gamma_c_opt=gc, y1_opt=y1,
                  u_opt=np.zeros_like(gc), gamma_cf=gcf, meta={})


S_C = np.linspace(1.0, 0.0, 6)
S_Y1 = np.linspace(2.0, 0.0, 6) ** 2


def test_separable_fit_recovers_the_shape_functions() -> None:
    """Tables built as Gamma_cf + dGamma_c s_c(t) and dGamma_c s_y1(t): the fit returns those shapes and a
    deviation at rounding level."""
    shapes, rel = separable_fit(_tables(2.03, S_C, S_Y1, 0.77))
    assert rel < 1e-12
    assert shapes["s_y10"][0] == pytest.approx(2.03, rel=1e-12)
    assert np.allclose(shapes["s_c"], S_C, rtol=1e-12, atol=1e-12)
    assert np.allclose(shapes["s_y1"], S_Y1, rtol=1e-12, atol=1e-12)


def test_a_non_separable_table_is_measured_and_refused() -> None:
    """A bend quadratic in dGamma_c is not of the separable form: the deviation is the bend's relative size,
    and the separable layout is refused with a one-line error naming the key."""
    tab = _tables(2.03, S_C, S_Y1, 0.77, bend=0.01)
    _, rel = separable_fit(tab)
    assert rel > 1e-3
    with pytest.raises(UserError, match=r"fixedpoint\.table_layout"):
        quantise_tables(tab, 16, "separable", 1e-4, "veh.toml")
    assert quantise_tables(tab, 16, "full", 1e-4, "veh.toml").layout == "full"


@pytest.mark.parametrize("word_length", [16, 32])
def test_layout_sizes_are_the_element_counts_times_the_word(word_length: int) -> None:
    """Full: ne nc + 2 ne nc nt words; separable: 1 + 2 nt words (bytes = words x word_length / 8)."""
    tab = _tables(2.03, S_C, S_Y1, 0.77)
    ne, nc, nt = tab.gamma_c_opt.shape
    word = word_length // 8
    full = quantise_tables(tab, word_length, "full", 1e-4, "v")
    assert full.nbytes == full.full_bytes == word * (ne * nc + 2 * ne * nc * nt)
    sep = quantise_tables(tab, word_length, "separable", 1e-4, "v")
    assert sep.nbytes == word * (1 + 2 * nt) and sep.full_bytes == full.full_bytes
    for qt in (full, sep):
        for t in qt.tables.values():
            assert t.ctype == WORD_CTYPE[word_length]


def test_quantised_separable_shapes_are_nearest() -> None:
    """The stored shape functions are the nearest integers of the fitted shapes at their finest point."""
    tab = _tables(2.03, S_C, S_Y1, 0.77)
    sep = quantise_tables(tab, 16, "separable", 1e-4, "v")
    for name, want in (("s_c", S_C), ("s_y1", S_Y1)):
        t = sep.tables[name]
        for v, r in zip(want.tolist(), t.raw.tolist(), strict=True):
            assert abs(r - v * 2.0**t.frac) <= 0.5 + 1e-9


def test_each_table_is_named_typed_and_documented_as_its_key() -> None:
    """The C names, the A2L and the docs use the table's own name, unit and axes: they must be its key's."""
    tab = _tables(2.03, S_C, S_Y1, 0.77)
    units = {"y10": "rad/s", "gamma_c_opt": "N m", "y1_opt": "rad/s", "s_y10": "rad/s per N m", "s_c": "1",
             "s_y1": "rad/s per N m"}
    for layout in ("full", "separable"):
        qt = quantise_tables(tab, 16, layout, 1e-4, "v")
        for key, t in qt.tables.items():
            assert t.name == key and t.unit == units[key] and t.doc and t.axes
