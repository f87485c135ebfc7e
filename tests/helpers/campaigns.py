"""Small campaign specs for the tests of gen.campaign (a few cars, short launches)."""

from __future__ import annotations

from pathlib import Path

from gen.campaign.spec import CampaignSpec, parse_spec

#: Two variants whose firmware differs (J_v), two chunks of three cars each, two strategies.
#: 2.0 s launches: long enough for the optimal strategy to lock (about 1 to 1.5 s), short
#: enough that the standard one leaves cars slipping, so failures are in the data.
SMALL = """\
[campaign]
seed = 11
cars = 6
chunk_cars = 3
strategies = ["optimal", "standard"]
duration = 2.0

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
