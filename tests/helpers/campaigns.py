"""Small campaign specs for the tests of gen.campaign (a few cars, short launches)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from gen.campaign.spec import CampaignSpec, parse_spec

#: Two variants whose firmware differs (J_v), two chunks of three cars each, two strategies.
#: 1.5 s launches: the optimal strategy locks some cars (measured: 6 of 12, after 0.72 to 1.37 s of
#: slip) and not the others, the standard one 1 of 12, so both outcomes are in the data.
SMALL = """\
[campaign]
seed = 11
cars = 6
chunk_cars = 3
strategies = ["optimal", "standard"]
duration = 1.5

[dispersion]
clutch_wear = [0.0, 1.0]
slope = [0.0, 0.05]

[[variant]]
name = "reference"

[[variant]]
name = "heavy"
[variant.overrides.plant]
mass = 1375.0
[variant.overrides.driveline]
J_v = 0.6063
"""


def manual_small(duration: float | None = None) -> str:
    """:data:`SMALL` with the manual strategy only (no firmware to build) and, when given, launches of
    ``duration`` [s]."""
    edits = [('["optimal", "standard"]', '["manual"]')]
    if duration is not None:
        edits.append(("duration = 1.5", f"duration = {duration!r}"))
    out = SMALL
    for old, new in edits:
        assert out.count(old) == 1, f"SMALL no longer holds {old!r}"
        out = out.replace(old, new)
    return out


def write_spec(folder: Path, text: str = SMALL, name: str = "spec.toml") -> Path:
    """``text`` as a spec file in ``folder``."""
    path = folder / name
    path.write_text(text)
    return path


def small_spec(text: str = SMALL) -> CampaignSpec:
    """A parsed spec of the tests."""
    return parse_spec(text, "spec.toml")


def partitions(out: Path) -> dict[str, bytes]:
    """Every partition of a campaign folder: {path under data/: bytes}."""
    data = out / "data"
    return {str(p.relative_to(data)): p.read_bytes() for p in sorted(data.rglob("*.parquet"))}


def summary(out: Path) -> dict[str, bytes]:
    """Every file of a campaign's summary/ folder."""
    root = out / "summary"
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def same_contents(a: pa.Table, b: pa.Table) -> bool:
    """Same schema and the same values, column by column (a NaN equals a NaN: a launch without the metric)."""
    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name), b.column(name)
        if pa.types.is_floating(x.type):
            if not np.array_equal(x.to_numpy(), y.to_numpy(), equal_nan=True):
                return False
        elif x.to_pylist() != y.to_pylist():
            return False
    return True
