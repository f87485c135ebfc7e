"""Stage 4: quantise the optimal tables to signed integers with a binary-point scaling.

Each table gets the largest number of fractional bits f such that its largest
magnitude fits the word (int16_t by default, int32_t as in the paper); the
stored integer is round(v 2^f). The report of every table gives its format,
its largest absolute quantisation error in physical units (at most half an
lsb, 2^-(f+1)) and its size in bytes.

The ``separable`` layout exploits the homogeneity of the problem (see
:mod:`gen.offline.optimal`): with no rate limit, y10 = dGamma_c s_y10,
Gamma_c*(t) = Gamma_cf(Gamma_e0) + dGamma_c s_c(t) and y1*(t) = dGamma_c s_y1(t).
It is allowed only when the full tables agree with that form to the configured
relative tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gen.codegen.fixedpoint import frac_bits
from gen.errors import UserError
from gen.offline.tables import Tables

WORD_CTYPE = {16: "int16_t", 32: "int32_t"}


@dataclass(frozen=True)
class QTable:
    """One quantised table: raw integers, format and what quantisation cost."""

    name: str
    ctype: str
    frac: int
    unit: str
    raw: np.ndarray  # int64 array of the stored integers
    axes: tuple[str, ...]
    max_error: float  # largest |stored - exact| [unit]
    doc: str

    @property
    def lsb(self) -> float:
        """Physical value of one count [unit]."""
        return 2.0 ** -self.frac

    @property
    def nbytes(self) -> int:
        """Storage in bytes."""
        return int(self.raw.size) * (8 if self.ctype.endswith("64_t") else int(self.ctype[3:5]) // 8)

    @property
    def shape(self) -> tuple[int, ...]:
        """Dimensions, in the order of ``axes``."""
        return tuple(int(n) for n in self.raw.shape)

    def physical(self) -> np.ndarray:
        """The stored values in physical units."""
        return self.raw.astype(np.float64) * self.lsb


@dataclass(frozen=True)
class QuantisedTables:
    """All tables the firmware stores, in the chosen layout."""

    layout: str  # "full" or "separable"
    word_length: int
    tables: dict[str, QTable]
    separable_error: float  # worst relative deviation from the separable form [1]
    full_bytes: int  # bytes the full layout takes at this word length

    @property
    def nbytes(self) -> int:
        """Bytes of all stored tables."""
        return sum(t.nbytes for t in self.tables.values())


def quantise_array(name: str, values: np.ndarray, word_length: int, unit: str,
                   axes: tuple[str, ...], doc: str, where: str = "quantisation") -> QTable:
    """Quantise with the finest binary point that holds the table's largest magnitude.

    UserError (naming ``where``, the vehicle file, and the table) for values no format stores.
    """
    ctype = WORD_CTYPE[word_length]
    if not np.all(np.isfinite(values)):
        raise UserError(where, f"tables.{name}", f"expected finite values to store as {ctype} (got NaN or infinity)")
    # frac_bits leaves |v| 2^f <= the type's largest value, an integer, so rounding to nearest cannot leave it
    try:
        f = frac_bits(float(np.max(np.abs(values))), ctype)
    except ValueError as exc:
        raise UserError(where, f"tables.{name}", f"expected values a binary point can store ({exc}); "
                        "the grid's torques set them") from exc
    scaled = values * 2.0**f
    raw = (np.sign(scaled) * np.floor(np.abs(scaled) + 0.5)).astype(np.int64)
    err = float(np.max(np.abs(raw * 2.0**-f - values)))
    return QTable(name, ctype, f, unit, raw, axes, err, doc)


def separable_fit(tab: Tables) -> tuple[dict[str, np.ndarray], float]:
    """Least-squares shape functions and the worst relative deviation of the tables from them."""
    dg = tab.dgamma_c
    w = dg / float(dg @ dg)  # least squares of v_j = dg_j s over j (and i)
    ne = len(tab.gamma_e0)
    s_y10 = np.array([float(np.mean(tab.y10 @ w))])
    dev_c = tab.gamma_c_opt - tab.gamma_cf[:, None, None]
    s_c = np.einsum("ijk,j->k", dev_c, w) / ne
    s_y1 = np.einsum("ijk,j->k", tab.y1_opt, w) / ne
    fit_y10 = dg[None, :] * s_y10[0]
    fit_c = tab.gamma_cf[:, None, None] + dg[None, :, None] * s_c[None, None, :]
    fit_y1 = dg[None, :, None] * s_y1[None, None, :]
    rel = max(
        float(np.max(np.abs(fit_y10 - tab.y10)) / np.max(np.abs(tab.y10))),
        float(np.max(np.abs(fit_c - tab.gamma_c_opt)) / np.max(np.abs(dev_c))),
        float(np.max(np.abs(fit_y1 - tab.y1_opt)) / np.max(np.abs(tab.y1_opt))),
    )
    return {"s_y10": s_y10, "s_c": s_c, "s_y1": s_y1}, rel


def quantise_tables(tab: Tables, word_length: int, layout: str, tol: float, where: str) -> QuantisedTables:
    """The tables of the chosen layout, quantised at the chosen word length; errors name ``where``."""

    def quant(name: str, values: np.ndarray, unit: str, axes: tuple[str, ...], doc: str) -> QTable:
        return quantise_array(name, values, word_length, unit, axes, doc, where)

    full = {
        "y10": quant("y10", tab.y10, "rad/s", ("gamma_e0", "dgamma_c"), "activation slip y10(Gamma_e0, dGamma_c)"),
        "gamma_c_opt": quant("gamma_c_opt", tab.gamma_c_opt, "N m", ("gamma_e0", "dgamma_c", "t"),
                             "optimal clutch torque Gamma_c*(t)"),
        "y1_opt": quant("y1_opt", tab.y1_opt, "rad/s", ("gamma_e0", "dgamma_c", "t"), "optimal slip y1*(t)"),
    }
    full_bytes = sum(t.nbytes for t in full.values())
    shapes, rel = separable_fit(tab)
    if layout == "full":
        return QuantisedTables("full", word_length, full, rel, full_bytes)
    if rel > tol:
        raise UserError(where, "fixedpoint.table_layout",
                        f"'separable' needs tables separable to {tol:g} (relative), "
                        f"these deviate by {rel:.3g}; use 'full'")
    sep = {
        "s_y10": quant("s_y10", shapes["s_y10"], "rad/s per N m", ("one",), "activation slip per unit dGamma_c"),
        "s_c": quant("s_c", shapes["s_c"], "1", ("t",), "(Gamma_c*(t) - Gamma_cf) per unit dGamma_c"),
        "s_y1": quant("s_y1", shapes["s_y1"], "rad/s per N m", ("t",), "y1*(t) per unit dGamma_c"),
    }
    return QuantisedTables("separable", word_length, sep, rel, full_bytes)
