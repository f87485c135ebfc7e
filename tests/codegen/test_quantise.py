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


def _bent(which: str, bend: float) -> Tables:
    """Separable tables with a non-separable bend (quadratic in dGamma_c) in one table only."""
    import dataclasses

    tab = _tables(2.03, S_C, S_Y1, 0.77)
    dg2 = tab.dgamma_c**2
    if which == "y10":
        return dataclasses.replace(tab, y10=tab.y10 + bend * dg2[None, :])
    if which == "gamma_c_opt":
        return dataclasses.replace(tab, gamma_c_opt=tab.gamma_c_opt + bend * dg2[None, :, None] * S_C[None, None, :])
    return dataclasses.replace(tab, y1_opt=tab.y1_opt + bend * dg2[None, :, None] * S_Y1[None, None, :])


def _scaled(tab: Tables, k: float) -> Tables:
    return Tables(t=tab.t, gamma_e0=tab.gamma_e0 * k, dgamma_c=tab.dgamma_c * k, y10=tab.y10 * k,
                  gamma_c_opt=tab.gamma_c_opt * k, y1_opt=tab.y1_opt * k, u_opt=tab.u_opt,
                  gamma_cf=tab.gamma_cf * k, meta={})


@pytest.mark.parametrize("which", ["y10", "gamma_c_opt", "y1_opt"])
def test_the_separable_deviation_is_relative(which: str) -> None:
    """The deviation is relative: every table and axis times k (a change of units of the torques) leaves it
    unchanged, and a bend in any one table alone is seen. Independently of the fit: the bend b dGamma_c^2
    (times the shape) is not in the span of dGamma_c, so its deviation is at least the least-squares
    residual of dGamma_c^2 on dGamma_c, relative to the table's largest magnitude."""
    tab = _bent(which, 0.01)
    _, rel = separable_fit(tab)
    _, rel_k = separable_fit(_scaled(tab, 7.0))
    assert rel_k == pytest.approx(rel, rel=1e-9)
    dg = tab.dgamma_c
    resid = dg**2 - dg * float(dg @ dg**2) / float(dg @ dg)
    shape = {"y10": 1.0, "gamma_c_opt": float(np.max(np.abs(S_C))), "y1_opt": float(np.max(np.abs(S_Y1)))}[which]
    table = {"y10": tab.y10, "gamma_c_opt": tab.gamma_c_opt - tab.gamma_cf[:, None, None], "y1_opt": tab.y1_opt}
    floor = 0.01 * float(np.max(np.abs(resid))) * shape / float(np.max(np.abs(table[which])))
    assert rel >= floor * (1 - 1e-9) and rel < 1.0


def test_the_tolerance_is_inclusive_and_the_refusal_names_file_and_key() -> None:
    """Tables that deviate by exactly tol are separable to tol (allowed); above it, one line naming the vehicle
    file, the key and both figures."""
    tab = _bent("y1_opt", 0.01)
    _, rel = separable_fit(tab)
    ok = quantise_tables(tab, 16, "separable", rel, "veh.toml")
    assert ok.layout == "separable" and ok.separable_error == rel and ok.word_length == 16
    with pytest.raises(UserError) as exc:
        quantise_tables(tab, 32, "separable", rel / 2, "veh.toml")
    assert str(exc.value) == (f"clutchgen: error: veh.toml: fixedpoint.table_layout: 'separable' needs tables "
                              f"separable to {rel / 2:g} (relative), these deviate by {rel:.3g}; use 'full'")


@pytest.mark.parametrize("word_length", [16, 32])
def test_the_result_records_layout_word_and_deviation(word_length: int) -> None:
    tab = _bent("y10", 0.01)
    _, rel = separable_fit(tab)
    for layout in ("full", "separable"):
        qt = quantise_tables(tab, word_length, layout, 1.0, "v")
        assert (qt.layout, qt.word_length, qt.separable_error) == (layout, word_length, rel)


def test_each_table_axis_is_a_dimension_of_its_array() -> None:
    """The axes name the Tables fields that index the array, in order (``one`` for a single element), so that
    the A2L and the docs describe the stored shape."""
    tab = _tables(2.03, S_C, S_Y1, 0.77)
    for layout in ("full", "separable"):
        for t in quantise_tables(tab, 16, layout, 1e-4, "v").tables.values():
            assert len(t.axes) == t.raw.ndim
            for axis, n in zip(t.axes, t.raw.shape, strict=True):
                assert n == (1 if axis == "one" else len(getattr(tab, axis))), (t.name, axis)


def test_each_doc_is_a_phrase_in_the_papers_symbols() -> None:
    """A doc is the lower-case phrase that follows the table's name in the header and the A2L, and writes the
    paper's symbols with their case (Gamma for a torque, y for a slip)."""
    tab = _tables(2.03, S_C, S_Y1, 0.77)
    symbols = {"y10": ("y10(Gamma_e0, dGamma_c)",), "gamma_c_opt": ("Gamma_c*(t)",), "y1_opt": ("y1*(t)",),
               "s_y10": ("dGamma_c",), "s_c": ("Gamma_c*(t) - Gamma_cf", "dGamma_c"), "s_y1": ("y1*(t)", "dGamma_c")}
    for layout in ("full", "separable"):
        for key, t in quantise_tables(tab, 16, layout, 1e-4, "v").tables.items():
            assert t.doc[0] in "abcdefghijklmnopqrstuvwxyz(" and t.doc[-1] in "abcdefghijklmnopqrstuvwxyz_)", t.doc
            assert t.doc == t.doc.strip()
            for sym in symbols[key]:
                assert sym in t.doc, (key, sym)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_table_is_one_line_naming_the_table(bad: float) -> None:
    """A NaN or an infinity in a table (a failed solve that slipped through) is refused with the project's
    one-line error naming the table, never a ValueError from the binary-point search."""
    with pytest.raises(UserError) as exc:
        quantise_array("y1_opt", np.array([1.0, bad, -2.0]), 16, "rad/s", ("t",), "d")
    assert str(exc.value) == ("clutchgen: error: quantisation: tables.y1_opt: expected finite values to store as "
                              "int16_t (got NaN or infinity)")


@pytest.mark.parametrize("tiny", [5e-324, 1e-310, 1e-305, 1e-300])
@pytest.mark.parametrize("word_length", [16, 32])
def test_a_magnitude_no_binary_point_holds_is_one_line_naming_the_table(tiny: float, word_length: int) -> None:
    """A subnormal or near-subnormal largest magnitude needs f > 1000 (the type's top over it overflows a
    double, or 2^f nears the largest double, 2^1023): the project's one-line error naming the file and
    the table, never an OverflowError from math.floor(inf)."""
    with pytest.raises(UserError) as exc:
        quantise_array("gamma_c_opt", np.array([tiny, 0.0]), word_length, "N m", ("t",), "d",
                       where="car.toml")
    line = str(exc.value)
    assert line.startswith("clutchgen: error: car.toml: tables.gamma_c_opt: expected values a binary point can "
                           "store (magnitude ") and line.endswith("); the grid's torques set them"), line


@pytest.mark.parametrize("layout", ["full", "separable"])
def test_quantise_tables_names_the_vehicle_file_in_its_errors(layout: str) -> None:
    """A table no format holds is refused naming the vehicle file it came from (and the table)."""
    tab = _tables(2.0, S_C, S_Y1, 0.77)
    bad = Tables(**{**tab.__dict__, "gamma_c_opt": tab.gamma_c_opt * 0.0 + 1e-310})
    with pytest.raises(UserError) as exc:
        quantise_tables(bad, 16, layout, 1e-6, "car.toml")
    assert str(exc.value).startswith("clutchgen: error: car.toml: tables.gamma_c_opt: expected values"), exc.value


@pytest.mark.parametrize("ctype", ["int16_t", "int32_t"])
def test_frac_bits_at_the_edges_of_its_range(ctype: str) -> None:
    """The largest f with m 2^f <= the type's top, from exact rationals, at both ends of the accepted range."""
    top = CTYPES[ctype][1]
    for m in (2.0**-900, 3.0 * 2.0**-950, 2.0**900, 1.5 * 2.0**960):
        f = frac_bits(m, ctype)
        assert Fraction(m) * Fraction(2) ** f <= top < Fraction(m) * Fraction(2) ** (f + 1), (m, f)
    for bad in (math.nan, math.inf, -math.inf, 2.0**-1040, 2.0**-990):
        with pytest.raises(ValueError, match="magnitude"):
            frac_bits(bad, ctype)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=12), st.sampled_from([16, 32]))
def test_stored_integers_and_reported_error_are_exact(values: list[float], word_length: int) -> None:
    """raw is an int64 array; max_error is max |raw 2^-f - v| in exact rationals, at most half an lsb."""
    if float(np.max(np.abs(values))) < 1e-3:  # a physical table spans more than a thousandth of its unit
        return
    t = quantise_array("x", np.array(values), word_length, "u", ("t",), "d")
    assert t.raw.dtype == np.int64
    exact = max(abs(Fraction(int(r)) / Fraction(2) ** t.frac - Fraction(v)) for r, v in zip(t.raw, values, strict=True))
    assert t.max_error == pytest.approx(float(exact), rel=1e-12, abs=1e-300)
    assert Fraction(t.max_error) <= Fraction(1, 2) * Fraction(2) ** -t.frac * (1 + Fraction(1, 10**9))


@pytest.mark.parametrize("word_length", [16, 32])
def test_the_largest_value_of_the_word_is_stored_at_q0(word_length: int) -> None:
    """A table whose largest magnitude is exactly the type's largest integer fits at Q0, that integer."""
    hi = CTYPES[WORD_CTYPE[word_length]][1]
    t = quantise_array("x", np.array([float(hi), -1.0]), word_length, "u", ("t",), "d")
    assert t.frac == 0 and t.raw.tolist() == [hi, -1] and t.max_error == 0.0


def test_physical_values_are_the_integers_times_the_lsb() -> None:
    """physical() = raw 2^-f, element by element, exactly (a power-of-two scaling is exact in binary)."""
    t = quantise_array("x", np.array([0.3, -1.7, 2.49]), 16, "u", ("t",), "d")
    assert t.lsb == 2.0**-t.frac
    assert t.physical().tolist() == [float(Fraction(int(r), 2**t.frac)) for r in t.raw]
