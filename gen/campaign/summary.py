"""The end of a campaign: per variant x strategy yields and percentiles, the worst cars, the plots.

Built from the Parquet partitions alone (never from what one run happened to
compute), so an interrupted and resumed campaign ends with the same summary as an
uninterrupted one. Percentiles (p5 / p50 / p95) are over the cars that locked
without stall, as in ``clutchgen montecarlo``; the failures are counted by kind.

The worst cars of a variant are those of its first strategy (the one signed off):
the stalled, then the not locked, then the locked ones by decreasing peak jerk,
listed with every quantity they were drawn with.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.compute as pc  # type: ignore[import-untyped]
import pyarrow.csv as pacsv  # type: ignore[import-untyped]

from gen.campaign.chunks import DRAW_COLUMNS
from gen.campaign.spec import CampaignSpec
from gen.sim.montecarlo import PERCENTILES, percentiles

#: Cars listed per variant in worst.csv and summary.md.
WORST = 10
#: Summarised quantities: (column, key in summary.json, label with unit, scale from the column, format).
QUANTITIES = (
    ("slip_time_s", "slip_time_s", "slip time [s]", 1.0, "{:.3f}"),
    ("peak_jerk_m_s3", "peak_jerk_m_s3", "peak jerk [m/s^3]", 1.0, "{:.1f}"),
    ("slip_rate_at_lock_rad_s2", "slip_rate_at_lock_rad_s2", "dy1/dt at lock [rad/s^2]", 1.0, "{:.0f}"),
    ("dissipated_energy_j", "dissipated_energy_kj", "energy [kJ]", 1e-3, "{:.2f}"),
)
_RANK = {"stalled": 0, "not_locked": 1, "locked": 2}


def _np(t: pa.Table, col: str) -> np.ndarray:
    return np.asarray(t.column(col).to_numpy(zero_copy_only=False))


def stats(t: pa.Table, spec: CampaignSpec) -> list[dict[str, Any]]:
    """One record per variant x strategy (spec order): counts, yield, percentiles of :data:`QUANTITIES`."""
    out = []
    for v in spec.variants:
        for s in spec.strategies:
            rows = t.filter(pc.and_(pc.equal(t["variant"], v.name), pc.equal(t["strategy"], s)))
            status = _np(rows, "status")
            ok = _np(rows, "success")
            rec: dict[str, Any] = {
                "variant": v.name, "strategy": s, "cars": rows.num_rows, "succeeded": int(ok.sum()),
                "stalled": int((status == "stalled").sum()), "not_locked": int((status == "not_locked").sum()),
                "fallback": int(_np(rows, "fallback").sum()),
                "yield": float(ok.mean()) if rows.num_rows else float("nan"),
            }
            for col, key, _, scale, _ in QUANTITIES:
                rec[key] = {k: x * scale for k, x in percentiles(_np(rows, col)[ok]).items()}
            out.append(rec)
    return out


def worst(t: pa.Table, spec: CampaignSpec, n: int = WORST) -> pa.Table:
    """The ``n`` worst cars of each variant under its first strategy, with their draws."""
    parts = []
    for v in spec.variants:
        rows = t.filter(pc.and_(pc.equal(t["variant"], v.name), pc.equal(t["strategy"], spec.strategies[0])))
        rank = np.array([_RANK[s] for s in _np(rows, "status")])
        jerk = np.nan_to_num(_np(rows, "peak_jerk_m_s3"), nan=-np.inf)
        order = np.lexsort((_np(rows, "car"), -jerk, rank))[:n]
        parts.append(rows.take(pa.array(order, type=pa.int64())))
    return pa.concat_tables(parts)


def _cell(x: float, fmt: str) -> str:
    return "-" if not np.isfinite(x) else fmt.format(x)


def summary_markdown(spec: CampaignSpec, recs: list[dict[str, Any]], bad: pa.Table) -> str:
    """summary.md: the campaign, one table of every variant x strategy, the worst cars, the plots."""
    pct = " / ".join(f"p{p}" for p in PERCENTILES)
    head = ["variant", "strategy", "yield", "stalled", "not locked", "fallback", *(f"{q[2]} {pct}" for q in QUANTITIES)]
    lines = [f"# Campaign: {len(spec.variants)} variants x {spec.cars} cars x {len(spec.strategies)} strategies",
             "", f"Seed {spec.seed}, chunks of {spec.chunk_cars} cars, {spec.duration:g} s per launch. Yield: locked "
             "without stall by the end of the run; percentiles over those cars.", "",
             "| quantity | range | unit |", "| --- | --- | --- |",
             *(f"| {q} | {r} | {u} |" for q, r, u in spec.dispersion.rows()),
             f"| clutch torque lost at the end of the facing life | {spec.dispersion.wear_torque_loss:g} | 1 |", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in recs:
        cells = [r["variant"], r["strategy"], f"{100 * r['yield']:.1f} % ({r['succeeded']}/{r['cars']})",
                 str(r["stalled"]), str(r["not_locked"]), str(r["fallback"])]
        cells += [" / ".join(_cell(x, fmt) for x in r[key].values()) for _, key, _, _, fmt in QUANTITIES]
        lines.append("| " + " | ".join(cells) + " |")
    draws = list(DRAW_COLUMNS.values())
    cols = ["variant", "car", "status", "peak_jerk_m_s3", "slip_time_s", *draws]
    lines += ["", f"## Worst cars per variant ({spec.strategies[0]}; every draw in worst.csv)", "",
              "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for row in bad.select(cols).to_pylist():
        lines.append("| " + " | ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in row.values()) + " |")
    lines += ["", *(f"![{v.name}](plots/{v.name}.png)" for v in spec.variants), ""]
    return "\n".join(lines)


def plot(t: pa.Table, spec: CampaignSpec, variant: str) -> bytes:
    """Histograms of slip time, peak jerk and dy1/dt at lock of one variant's successful cars, per strategy."""
    from gen.sim.figures import histograms

    samples = {}
    for s in spec.strategies:
        rows = t.filter(pc.and_(pc.and_(pc.equal(t["variant"], variant), pc.equal(t["strategy"], s)),
                                t["success"]))
        samples[s] = {q: _np(rows, q) for q, _, _, _, _ in QUANTITIES[:3]}
    labels = {q: label for q, _, label, _, _ in QUANTITIES[:3]}
    return histograms(samples, labels, title=f"campaign: {variant}, {spec.cars} cars, seed {spec.seed}")


def summary_files(spec: CampaignSpec, t: pa.Table) -> dict[str, bytes]:
    """summary/: summary.md, summary.json, worst.csv and plots/VARIANT.png."""
    recs = stats(t, spec)
    bad = worst(t, spec)
    buf = io.BytesIO()
    pacsv.write_csv(bad, buf)
    doc = {"spec_sha256": spec.sha256(), "rows": t.num_rows, "summary": recs}
    files = {"summary.md": summary_markdown(spec, recs, bad).encode(), "worst.csv": buf.getvalue(),
             "summary.json": (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()}
    for v in spec.variants:
        files[f"plots/{v.name}.png"] = plot(t, spec, v.name)
    return files
