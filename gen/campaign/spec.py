"""The campaign file (SPEC.toml): variants, dispersion, strategies, cars, chunks and seed.

Every mistake is a :class:`~gen.errors.UserError` naming the file, the key and what
was expected, as for vehicle files; a variant's vehicle file and its overrides are
validated by :mod:`gen.config` itself. :data:`EXAMPLE` is the documented example that
``clutchgen campaign --example`` prints, and is parsed by the tests.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gen.config import Vehicle, load_vehicle, vehicle_from_dict
from gen.errors import UserError
from gen.sim.montecarlo import DISPERSION, DRAWN, DURATION, Dispersion
from gen.sim.report import STRATEGIES

#: Largest number of cars per variant accepted (10^5 per variant is the sign-off size; ten times that).
MAX_CARS = 10_000_000
#: Largest number of cars in one chunk (a chunk is one vectorised fleet held in a worker's memory).
MAX_CHUNK_CARS = 100_000
#: Default cars per chunk. A chunk is one vectorised fleet per strategy, whose cost is a fixed part per
#: plant step (numpy's per-call overhead, the same for 1 or 1000 cars) plus a small part per car: about
#: a thousand cars amortise the fixed part (``make bench``, section "campaign").
CHUNK_CARS = 1000

#: Units of the dispersion keys, for messages.
_UNITS = {"extra_mass": "kg", "can_delay": "s"}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

EXAMPLE = """\
# A clutchgen robustness campaign (clutchgen campaign SPEC.toml --out DIR).
# Every variant's cars are drawn from the same dispersion; the cars of chunk c of
# variant v come only from (seed, v, c), so the results do not depend on the cluster.

[campaign]
seed = 0                     # seed of every draw
cars = 40                    # cars per variant (--cars overrides it)
chunk_cars = 20              # cars per chunk: the unit of work and of resuming
strategies = ["optimal", "standard", "manual"]
duration = 6.0               # simulated time per launch [s]; not locked by then = failed

# Uniform ranges [low, high]; absent keys keep the Monte Carlo defaults of issue 4.
[dispersion]
extra_mass = [0.0, 400.0]        # ballast over the file's mass [kg]
friction_factor = [0.75, 1.25]   # clutch friction over its calibration [1]
stiffness_factor = [0.85, 1.15]  # shaft stiffness over driveline.k [1]
torque_bias = [-0.10, 0.10]      # engine torque estimate error [1]
can_delay = [0.030, 0.050]       # CAN engine speed delay tau_0 [s]
pedal = [0.20, 1.00]             # driver's pedal level [1]
clutch_wear = [0.0, 1.0]         # share of the facing life used [1]
slope = [0.0, 0.05]              # road grade, rise over run [1]
wear_torque_loss = 0.15          # clutch torque lost per command at the end of the facing life [1]

# Variants: a vehicle file (relative to this file; absent: the packaged reference)
# and overrides of its keys, validated like a vehicle file.
[[variant]]
name = "reference"

[[variant]]
name = "heavy"
[variant.overrides.plant]
mass = 1375.0                    # +200 kg [kg]
[variant.overrides.driveline]
J_v = 0.6063                     # (m r^2 + I_w) / i^2 with the new mass [kg m^2]
"""


@dataclass(frozen=True)
class Variant:
    """One vehicle variant: its name, the vehicle (file plus overrides, validated) and where it came from."""

    name: str
    vehicle: Vehicle
    source: str
    overrides: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign: ``cars`` per variant in chunks of ``chunk_cars``, ``duration`` [s] per launch."""

    source: str
    seed: int
    cars: int
    chunk_cars: int
    strategies: tuple[str, ...]
    duration: float
    dispersion: Dispersion
    variants: tuple[Variant, ...]

    def with_cars(self, cars: int) -> CampaignSpec:
        """The same campaign with another number of cars per variant (``--cars``)."""
        if cars < 1 or cars > MAX_CARS:
            raise UserError("clutchgen campaign", "--cars", f"expected a number of cars in 1 .. {MAX_CARS}, got {cars}")
        return CampaignSpec(self.source, self.seed, cars, self.chunk_cars, self.strategies, self.duration,
                            self.dispersion, self.variants)

    def n_chunks(self) -> int:
        """Chunks per variant."""
        return -(-self.cars // self.chunk_cars)

    def identity(self) -> dict[str, Any]:
        """What determines the results: every value of the spec and each variant's vehicle, as plain data."""
        return {
            "seed": self.seed, "cars": self.cars, "chunk_cars": self.chunk_cars,
            "strategies": list(self.strategies), "duration_s": self.duration,
            "dispersion": asdict(self.dispersion),
            "variants": [{"name": v.name, "vehicle_sha256": v.vehicle.sha256, "vehicle": v.vehicle.raw}
                         for v in self.variants],
        }

    def sha256(self) -> str:
        """Hash of :meth:`identity` (a resumed campaign must have the same)."""
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _table(doc: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    v = doc.get(key, {})
    if not isinstance(v, dict):
        raise UserError(where, key, "expected a table [" + key + "]")
    return v


def _int(v: Any, where: str, key: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise UserError(where, key, f"expected an integer in {lo} .. {hi}, got {v!r}")
    if not lo <= v <= hi:
        raise UserError(where, key, f"expected an integer in {lo} .. {hi}, got {v}")
    return int(v)


def _float(v: Any, where: str, key: str, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise UserError(where, key, f"expected a number [{unit}], got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise UserError(where, key, f"expected a finite number [{unit}], got {v!r}")
    return x


def _range(v: Any, where: str, key: str) -> tuple[float, float]:
    unit = _UNITS.get(key.split(".")[-1], "1")
    if not isinstance(v, list) or len(v) != 2:
        raise UserError(where, key, f"expected [low, high] [{unit}], got {v!r}")
    lo, hi = (_float(x, where, f"{key}[{i}]", unit) for i, x in enumerate(v))
    if lo > hi:
        raise UserError(where, key, f"expected low <= high, got [{lo:g}, {hi:g}]")
    return lo, hi


def _dispersion(doc: dict[str, Any], where: str) -> Dispersion:
    given = _table(doc, "dispersion", where)
    valid = (*DRAWN, "wear_torque_loss")
    for key in given:
        if key not in valid:
            raise UserError(where, f"dispersion.{key}", f"unknown key (expected one of {', '.join(valid)})")
    values: dict[str, Any] = {k: _range(given[k], where, f"dispersion.{k}") for k in DRAWN if k in given}
    if "wear_torque_loss" in given:
        loss = _float(given["wear_torque_loss"], where, "dispersion.wear_torque_loss", "1")
        if not 0.0 <= loss < 1.0:
            raise UserError(where, "dispersion.wear_torque_loss", f"expected a number in [0, 1), got {loss:g}")
        values["wear_torque_loss"] = loss
    d = Dispersion(**{**asdict(DISPERSION), **values})
    checks: dict[str, tuple[Callable[[float], bool], str]] = {
        "extra_mass": (lambda lo: lo >= 0.0, "a ballast >= 0 kg"),
        "friction_factor": (lambda lo: lo > 0.0, "factors > 0"),
        "stiffness_factor": (lambda lo: lo > 0.0, "factors > 0"),
        "torque_bias": (lambda lo: lo > -1.0, "a bias > -1"),
        "can_delay": (lambda lo: lo >= 0.0, "delays >= 0 s"),
        "pedal": (lambda lo: lo > 0.0, "pedal levels > 0"),
        "clutch_wear": (lambda lo: lo >= 0.0, "a share of life in [0, 1]"),
        "slope": (lambda lo: lo > -1.0, "a grade > -1"),
    }
    for key, (ok, what) in checks.items():
        lo, hi = getattr(d, key)
        if not ok(lo):
            raise UserError(where, f"dispersion.{key}", f"expected {what}, got [{lo:g}, {hi:g}]")
    if d.pedal[1] > 1.0 or d.clutch_wear[1] > 1.0:
        bad = "pedal" if d.pedal[1] > 1.0 else "clutch_wear"
        raise UserError(where, f"dispersion.{bad}", f"expected values <= 1, got {getattr(d, bad)[1]:g}")
    return d


def _variant(i: int, v: Any, spec_path: Path, where: str) -> Variant:
    key = f"variant[{i}]"
    if not isinstance(v, dict):
        raise UserError(where, key, "expected a table [[variant]]")
    for k in v:
        if k not in ("name", "vehicle", "overrides"):
            raise UserError(where, f"{key}.{k}", "unknown key (expected name, vehicle, overrides)")
    name = v.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise UserError(where, f"{key}.name", f"expected a name of letters, digits, '_', '.', '-', got {name!r}")
    file = v.get("vehicle")
    if file is not None and not isinstance(file, str):
        raise UserError(where, f"{key}.vehicle", f"expected a file name, got {file!r}")
    base = load_vehicle(None if file is None else spec_path.parent / file)
    overrides = v.get("overrides", {})
    if not isinstance(overrides, dict) or not all(isinstance(t, dict) for t in overrides.values()):
        raise UserError(where, f"{key}.overrides", "expected tables [variant.overrides.SECTION] of keys")
    raw = {s: dict(t) for s, t in base.raw.items()}
    for section, keys in overrides.items():
        if section not in raw:
            raise UserError(where, f"{key}.overrides.{section}", f"unknown section (expected one of {', '.join(raw)})")
        raw[section].update(keys)
    raw["vehicle"] = {**raw["vehicle"], "name": name}  # the variant's name; its other [vehicle] keys kept
    # The variant's vehicle is validated like a file; its errors name the spec and the variant.
    veh = vehicle_from_dict(raw, f"{where} ({key} {name!r})", base.sha256, name)
    return Variant(name, veh, base.source, {s: dict(t) for s, t in overrides.items()})


def parse_spec(text: str, where: str, path: Path | None = None) -> CampaignSpec:
    """Validate a campaign document ``text`` read from ``where`` (vehicle files relative to ``path``)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(where, "", f"expected valid TOML ({exc})") from exc
    except ValueError as exc:
        raise UserError(where, "", f"expected valid TOML ({' '.join(str(exc).split())})") from exc
    for key in doc:
        if key not in ("campaign", "dispersion", "variant"):
            raise UserError(where, key, "unknown section (expected campaign, dispersion, variant)")
    c = _table(doc, "campaign", where)
    valid = ("seed", "cars", "chunk_cars", "strategies", "duration")
    for key in c:
        if key not in valid:
            raise UserError(where, f"campaign.{key}", f"unknown key (expected one of {', '.join(valid)})")
    seed = _int(c.get("seed", 0), where, "campaign.seed", 0, 2**63 - 1)
    cars = _int(c.get("cars", 1000), where, "campaign.cars", 1, MAX_CARS)
    chunk = _int(c.get("chunk_cars", CHUNK_CARS), where, "campaign.chunk_cars", 1, MAX_CHUNK_CARS)
    strategies = c.get("strategies", list(STRATEGIES))
    if (not isinstance(strategies, list) or not strategies or len(set(map(str, strategies))) != len(strategies)
            or any(s not in STRATEGIES for s in strategies)):
        raise UserError(where, "campaign.strategies",
                        f"expected a list of distinct names out of {', '.join(STRATEGIES)}, got {strategies!r}")
    duration = _float(c.get("duration", DURATION), where, "campaign.duration", "s")
    if not 0.0 < duration <= 60.0:
        raise UserError(where, "campaign.duration", f"expected a time in (0, 60] s, got {duration:g}")
    dispersion = _dispersion(doc, where)
    variants = doc.get("variant")
    if not isinstance(variants, list) or not variants:
        raise UserError(where, "variant", "expected at least one [[variant]] table")
    base = path if path is not None else Path(where)
    vs = tuple(_variant(i, v, base, where) for i, v in enumerate(variants))
    names = [v.name for v in vs]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise UserError(where, f"variant[{i}].name", f"expected distinct variant names, {n!r} is repeated")
    return CampaignSpec(where, seed, cars, chunk, tuple(strategies), duration, dispersion, vs)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate SPEC.toml."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(str(p), "", f"expected a readable campaign file ({exc.strerror or exc})") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(str(p), "", "expected a UTF-8 text file") from exc
    return parse_spec(text, str(p), p)
