"""The orchestrator: vehicle file to the complete firmware package, in memory.

config -> tables (QP sweep) -> quantise -> design -> spec -> render. Nothing
is written here; the CLI moves the result into place in one step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from typing import Any

from gen.codegen.handoff import HANDOFF_FILES, render_handoff
from gen.codegen.quantise import QuantisedTables, quantise_tables
from gen.codegen.render import manifest, ranges_markdown, render_c
from gen.codegen.spec import build_spec, interface_json
from gen.codegen.spectypes import Spec
from gen.config import Vehicle, with_overrides
from gen.interrupt import checkpoint
from gen.offline.design import ControllerDesign, design
from gen.offline.tables import Tables, sweep


@dataclass(frozen=True)
class Firmware:
    """Everything generated for one vehicle."""

    vehicle: Vehicle
    tables: Tables
    qtables: QuantisedTables
    design: ControllerDesign
    spec: Spec
    files: dict[str, bytes]


def apply_options(veh: Vehicle, word_length: int | None, layout: str | None) -> Vehicle:
    """The vehicle with command-line overrides of [fixedpoint] applied."""
    values: dict[str, Any] = {}
    if word_length is not None:
        values["word_length"] = word_length
    if layout is not None:
        values["table_layout"] = layout
    return with_overrides(veh, "fixedpoint", **values) if values else veh


def design_spec(veh: Vehicle, progress: Callable[[int], None] | None = None, tables: Tables | None = None
                ) -> tuple[Tables, QuantisedTables, ControllerDesign, Spec]:
    """The pipeline up to the spec: tables (solved unless given), quantised tables, design, spec."""
    tab = tables if tables is not None else sweep(veh, progress=progress)[0]
    fp = veh.fixedpoint
    qt = quantise_tables(tab, fp.word_length, fp.table_layout, fp.separable_tol, veh.source)
    des = design(veh)
    return tab, qt, des, build_spec(veh, des, qt, version("clutchgen"), tab.meta)


def generate(veh: Vehicle, progress: Callable[[int], None] | None = None,
             tables: Tables | None = None) -> Firmware:
    """Run the pipeline for one vehicle; raises UserError or SolveError on bad input."""
    tab, qt, des, spec = design_spec(veh, progress, tables)
    checkpoint("render")
    files = render_c(spec)
    files["interface.json"] = interface_json(spec).encode()
    files["clutch_ranges.md"] = ranges_markdown(spec).encode()
    files.update(render_handoff(spec, [*files, *HANDOFF_FILES, "manifest.json"]))
    files["manifest.json"] = manifest(files, spec).encode()
    return Firmware(veh, tab, qt, des, spec, files)


def summary(fw: Firmware) -> list[str]:
    """What the firmware command prints: design figures and table report."""
    d = fw.design.observer
    lines = [
        f"{fw.vehicle.name}: observer double pole lambda = {d.lam:.4g} rad/s, k1 = {d.k1:.4g} 1/s, "
        f"k2 = {d.k2:.4g} N m/rad (bound gamma1 a + gamma2 b = {d.gamma1 * d.a + d.gamma2 * d.b:.4g} rad/s)",
        f"stabiliser K_p = {fw.design.kp:.4g} N m per rad/s; predictor tau_0/J_e = {fw.design.pred_gain:.4g}",
        f"tables: layout {fw.qtables.layout}, {fw.qtables.word_length}-bit words, {fw.qtables.nbytes} bytes "
        f"(full layout at this word length: {fw.qtables.full_bytes} bytes, so "
        f"{fw.qtables.full_bytes - fw.qtables.nbytes} bytes saved; deviation from the separable form "
        f"{fw.qtables.separable_error:.2e})",
    ]
    for t in fw.qtables.tables.values():
        lines.append(f"  {t.name:12s} {t.ctype} Q{t.frac:<3d} shape {t.shape}  max error {t.max_error:.3g} "
                     f"{t.unit}  {t.nbytes} bytes")
    return lines
