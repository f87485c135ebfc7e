"""Vehicle configuration: a TOML file, validated against one schema table.

Stage 1 of the pipeline. :data:`SCHEMA` is the single description of every
section and key (type, default, constraint, unit, meaning); the loader, the
error messages and the README's key table all read it. A key absent from a
file takes its default; an unknown key, a wrong type, a non-finite number or
a value outside its constraint is a :class:`~gen.errors.UserError` naming the
file, the key path and what was expected.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gen.errors import UserError

#: Largest number of QP grid points (n_e * n_c) accepted.
MAX_GRID_POINTS = 10_000
#: Largest number of stored table samples (n_e * n_c * N) accepted: 32 M samples
#: of float64 in three tables is about 0.8 GB, the most we allow on a 24 GiB machine.
MAX_TABLE_SAMPLES = 32_000_000
#: Largest horizon / dt accepted (the sparse QP has 6 N variables).
MAX_HORIZON_STEPS = 20_000


@dataclass(frozen=True)
class Key:
    """One configuration key: kind, default, constraint, unit and meaning."""

    kind: str  # "float", "int", "str", "floats", "axis", "choice", "float?"
    default: Any
    unit: str
    doc: str
    check: str = ""  # "pos", "nonneg", "unit" (0..1), "pos_int", or "" for none
    choices: tuple[Any, ...] = ()
    length: int = 0  # for "floats": exact length (0 = any >= 2)


def _axis(lo: float, hi: float, n: int) -> dict[str, float | int]:
    return {"min": lo, "max": hi, "samples": n}


#: Every section and key of a vehicle file. Defaults are those of the reference car.
SCHEMA: dict[str, dict[str, Key]] = {
    "vehicle": {
        "name": Key("str", "", "", "vehicle name (defaults to the file name without extension)"),
    },
    "driveline": {
        "J_e": Key("float", 0.16, "kg m^2", "engine and flywheel inertia", "pos"),
        "J_g": Key("float", 0.02, "kg m^2", "clutch disc and gearbox input inertia", "pos"),
        "J_v": Key("float", 0.52, "kg m^2", "vehicle inertia referred to the gearbox input", "pos"),
        "k": Key("float", 60.0, "N m/rad", "transmission shaft stiffness", "pos"),
        "beta": Key("float", 0.5, "N m s/rad", "transmission shaft damping", "pos"),
    },
    "optimal": {
        "horizon": Key("float", 0.6, "s", "optimal phase length t_s - t_0", "pos"),
        "dt": Key("float", 0.01, "s", "table time step", "pos"),
        "q": Key("floats", [1.0, 1.0, 0.0, 0.0, 0.0], "SI", "state weights on y1, y2, theta, Gamma_e, Gamma_c",
                 "nonneg", length=5),
        "r": Key("float", 1.0, "SI", "weight on u = dGamma_c/dt", "pos"),
        "u_max": Key("float?", None, "N m/s", "optional actuator rate limit u >= -u_max (absent: none)", "pos"),
    },
    "grid": {
        "gamma_e0": Key("axis", _axis(30.0, 120.0, 9), "N m", "constant engine torque axis"),
        "dgamma_c": Key("axis", _axis(5.0, 40.0, 8), "N m", "clutch torque offset Gamma_c0 - Gamma_cf axis"),
    },
    "can": {
        "delay": Key("float", 0.040, "s", "engine speed offset tau_0 between engine ECU and gearbox unit", "pos"),
        "period": Key("float", 0.010, "s", "broadcast period of engine speed and torque frames", "pos"),
        "torque_delay": Key("float", 0.0, "s", "age of the engine torque estimate when received (paper eq. 5: 0)",
                            "nonneg"),
    },
    "controller": {
        "period": Key("float", 0.005, "s", "gearbox ECU task period of clutch_ctrl_step", "pos"),
        "clamp_torque": Key("float", 250.0, "N m", "clutch torque once locked, above the engine's maximum", "pos"),
        "close_rate": Key("float", 150.0, "N m/s", "rate at which the clutch closes to the clamp torque in phase 3",
                          "pos"),
        "pedal_on": Key("float", 0.05, "1", "pedal position that starts a launch (phase 0 to 1)", "unit"),
        "lock_slip": Key("float", 2.0, "rad/s", "slip under which an open-loop launch counts as engaged (phase 1 to 3)",
                         "pos"),
        "stall_guard": Key("float", 58.0, "rad/s",
                            "engine speed estimate under which phases 1 and 2 fall back (phase 4)", "pos"),
        "open_loop_timeout": Key("float", 3.0, "s", "longest open-loop phase before the fallback (phase 4)",
                                 "pos"),
        "fallback_ratio": Key("float", 0.9, "1",
                              "clutch over engine torque in the fallback while the engine is under the stall guard",
                              "pos"),
        "stall_margin": Key("float", 20.0, "rad/s",
                            "hysteresis: the fallback closes the clutch only this far above the stall guard", "pos"),
        "fallback_rate": Key("float", 40.0, "N m/s", "rate at which the fallback closes the clutch", "pos"),
        "speed_max": Key("float", 800.0, "rad/s", "largest engine or gearbox speed the interface carries", "pos"),
        "torque_max": Key("float", 250.0, "N m", "largest engine or clutch torque the interface carries", "pos"),
    },
    "launch": {
        "pedal": Key("floats", [0.1, 0.3, 0.5, 0.7, 1.0], "1", "pedal breakpoints of the open-loop launch tables",
                     "unit"),
        "engine_torque": Key("floats", [35.0, 50.0, 70.0, 90.0, 115.0], "N m",
                             "engine torque reference at each pedal breakpoint", "pos"),
        "clutch_torque": Key("floats", [63.0, 75.0, 90.0, 105.0, 125.0], "N m",
                             "phase-1 clutch torque target at each pedal breakpoint", "pos"),
        "clutch_rate": Key("float", 400.0, "N m/s", "rate at which the clutch torque rises to its phase-1 target",
                           "pos"),
    },
    "standard": {
        "clutch_rate": Key("float", 150.0, "N m/s",
                           "clutch torque rate of the conventional AMT baseline's comfort calibration (section 1)",
                           "pos"),
    },
    "observer": {
        "torque_error": Key("float", 10.0, "N m", "engine torque estimation error level (part of a)", "pos"),
        "u_max": Key("float", 1000.0, "N m/s", "bound on the clutch torque rate, the unknown input (part of a)", "pos"),
        "speed_noise": Key("float", 2.0, "rad/s", "engine speed sampling noise level b", "pos"),
        "lambda_max": Key("float", 60.0, "rad/s", "largest |lambda| allowed for the observer's double pole", "pos"),
    },
    "stabiliser": {
        "time_constant": Key("float", 0.1, "s", "closed-loop time constant of the slip tracking loop", "pos"),
        "limit": Key("float", 20.0, "N m", "bound on the stabiliser's clutch torque correction", "pos"),
        "k_corr_min": Key("float", 0.5, "1", "lower bound of the friction correction coefficient", "pos"),
        "k_corr_max": Key("float", 2.0, "1", "upper bound of the friction correction coefficient", "pos"),
    },
    "fixedpoint": {
        "word_length": Key("choice", 16, "bit", "word length of the stored tables", choices=(16, 32)),
        "table_layout": Key("choice", "full", "", "'full' 3-D tables or 'separable' shape functions",
                            choices=("full", "separable")),
        "separable_tol": Key("float", 1e-4, "1", "relative tolerance the tables must meet to be stored separable",
                             "pos"),
    },
    "plant": {
        "mass": Key("float", 1175.0, "kg", "vehicle mass", "pos"),
        "wheel_radius": Key("float", 0.29, "m", "wheel radius", "pos"),
        "wheel_inertia": Key("float", 3.2, "kg m^2", "inertia of all wheels", "pos"),
        "ratio": Key("float", 14.0, "1", "overall first-gear ratio", "pos"),
        "friction_scale": Key("float", 1.0, "1", "real clutch friction over the calibrated one", "pos"),
        "static_ratio": Key("float", 1.2, "1", "static over dynamic clutch friction", "pos"),
        "actuator_lag": Key("float", 0.02, "s", "clutch actuator first-order time constant", "pos"),
        "engine_lag": Key("float", 0.05, "s", "engine torque first-order time constant", "pos"),
        "idle_speed": Key("float", 84.0, "rad/s", "engine idle speed", "pos"),
        "idle_gain": Key("float", 4.0, "N m s/rad", "idle governor proportional gain", "pos"),
        "stall_speed": Key("float", 50.0, "rad/s", "engine speed under which the launch has failed", "pos"),
        "engine_max_torque": Key("float", 200.0, "N m", "engine's largest torque", "pos"),
        "step": Key("float", 0.0005, "s", "plant integration step", "pos"),
    },
}


@dataclass(frozen=True)
class DrivelineParams:
    """Inertias [kg m^2], shaft stiffness k [N m/rad] and damping beta [N m s/rad]."""

    J_e: float
    J_g: float
    J_v: float
    k: float
    beta: float

    @property
    def J_t1(self) -> float:
        """Series inertia of engine and gearbox, J_e J_g / (J_e + J_g) [kg m^2]."""
        return self.J_e * self.J_g / (self.J_e + self.J_g)

    @property
    def J_t2(self) -> float:
        """Series inertia of gearbox and vehicle, J_g J_v / (J_g + J_v) [kg m^2]."""
        return self.J_g * self.J_v / (self.J_g + self.J_v)

    @property
    def J_total(self) -> float:
        """Total inertia J_e + J_g + J_v [kg m^2]."""
        return self.J_e + self.J_g + self.J_v


@dataclass(frozen=True)
class Axis:
    """A uniform grid axis [unit of its quantity]."""

    min: float
    max: float
    samples: int

    @property
    def values(self) -> np.ndarray:
        """The axis samples, min and max included."""
        return np.linspace(self.min, self.max, self.samples)

    @property
    def step(self) -> float:
        """Spacing between samples."""
        return (self.max - self.min) / (self.samples - 1)


@dataclass(frozen=True)
class Optimal:
    """The offline problem of section 2.2: horizon and dt [s], weights q, r, optional u_max [N m/s]."""

    horizon: float
    dt: float
    q: tuple[float, ...]
    r: float
    u_max: float | None

    @property
    def N(self) -> int:
        """Number of control steps, horizon / dt."""
        return round(self.horizon / self.dt)


@dataclass(frozen=True)
class Grid:
    """Grid of the table sweep: engine torque [N m] and clutch torque offset [N m]."""

    gamma_e0: Axis
    dgamma_c: Axis


@dataclass(frozen=True)
class Section:
    """A plain section: its keys as attributes (see :data:`SCHEMA`)."""

    values: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["values"][name]
        except KeyError as exc:
            raise AttributeError(name) from exc


@dataclass(frozen=True)
class Vehicle:
    """A validated vehicle: every section of :data:`SCHEMA`, plus where it came from."""

    name: str
    driveline: DrivelineParams
    optimal: Optimal
    grid: Grid
    can: Section
    controller: Section
    launch: Section
    observer: Section
    stabiliser: Section
    fixedpoint: Section
    plant: Section
    standard: Section
    source: str
    sha256: str
    raw: dict[str, dict[str, Any]] = field(repr=False, default_factory=dict)


def default_vehicle_path() -> Path:
    """The packaged reference vehicle (a copy of shared/vehicles/reference.toml)."""
    return Path(str(resources.files("gen.config") / "reference.toml"))


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Read, validate and complete a vehicle file (the packaged default when None)."""
    p = Path(path) if path is not None else default_vehicle_path()
    where = str(p)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(where, "", f"expected a readable vehicle file ({exc.strerror or exc})") from exc
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise UserError(where, "", "expected a UTF-8 text file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UserError(where, "", f"expected valid TOML ({exc})") from exc
    except ValueError as exc:  # e.g. an integer literal past Python's int-to-str digit limit
        raise UserError(where, "", f"expected valid TOML ({_one_line(str(exc))})") from exc
    return vehicle_from_dict(doc, where, hashlib.sha256(data).hexdigest(), p.stem)


def vehicle_from_dict(doc: dict[str, Any], where: str, sha256: str, stem: str) -> Vehicle:
    """Validate a parsed TOML document against :data:`SCHEMA` and build a :class:`Vehicle`."""
    raw = _validate(doc, where)
    veh = Vehicle(
        name=raw["vehicle"]["name"] or stem,
        driveline=DrivelineParams(**raw["driveline"]),
        optimal=Optimal(
            horizon=raw["optimal"]["horizon"],
            dt=raw["optimal"]["dt"],
            q=tuple(raw["optimal"]["q"]),
            r=raw["optimal"]["r"],
            u_max=raw["optimal"]["u_max"],
        ),
        grid=Grid(
            gamma_e0=Axis(**raw["grid"]["gamma_e0"]),
            dgamma_c=Axis(**raw["grid"]["dgamma_c"]),
        ),
        can=Section(raw["can"]),
        controller=Section(raw["controller"]),
        launch=Section(raw["launch"]),
        observer=Section(raw["observer"]),
        stabiliser=Section(raw["stabiliser"]),
        fixedpoint=Section(raw["fixedpoint"]),
        plant=Section(raw["plant"]),
        standard=Section(raw["standard"]),
        source=where,
        sha256=sha256,
        raw=raw,
    )
    _check_relations(veh, where)
    return veh


def with_overrides(veh: Vehicle, section: str, **values: Any) -> Vehicle:
    """A copy of ``veh`` with keys of one section replaced, validated again."""
    raw = {s: dict(v) for s, v in veh.raw.items()}
    raw[section].update(values)
    raw["vehicle"]["name"] = veh.name
    return vehicle_from_dict(raw, veh.source, veh.sha256, veh.name)


# --------------------------------------------------------------------------- documentation


def _toml_value(v: Any) -> str:
    """A default written as it would be in a vehicle file."""
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return str(v)


_VALID: dict[str, str] = {"pos": "> 0", "nonneg": ">= 0", "unit": "in [0, 1]", "": "any"}


def _valid_text(spec: Key) -> str:
    if spec.kind == "choice":
        return " or ".join(_toml_value(c) for c in spec.choices)
    if spec.kind == "axis":
        return "min < max, samples integer >= 2"
    if spec.kind == "str":
        return "string"
    if spec.kind == "floats":
        size = f"{spec.length} numbers" if spec.length else "at least 2 numbers"
        return f"{size}, each {_VALID[spec.check]}"
    if spec.kind == "float?":
        return f"{_VALID[spec.check]}, or absent"
    return _VALID[spec.check]


def schema_markdown() -> str:
    """The README's configuration-key table, generated from :data:`SCHEMA` (a test keeps them equal)."""
    rows = ["| section | key | default | unit | valid values | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    for section, keys in SCHEMA.items():
        for name, spec in keys.items():
            default = "absent" if spec.default is None else f"`{_toml_value(spec.default)}`"
            unit = spec.unit or "-"
            cells = (f"`[{section}]`", f"`{name}`", default, unit, _valid_text(spec), spec.doc)
            rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------- checks


def _validate(doc: dict[str, Any], where: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section in doc:
        if section not in SCHEMA:
            raise UserError(where, section, f"unknown section (expected one of {', '.join(SCHEMA)})")
        if not isinstance(doc[section], dict):
            raise UserError(where, section, "expected a table [section]")
    for section, keys in SCHEMA.items():
        given = doc.get(section, {})
        for key in given:
            if key not in keys:
                raise UserError(where, f"{section}.{key}", f"unknown key (expected one of {', '.join(keys)})")
        out[section] = {
            key: _value(given[key], spec, where, f"{section}.{key}") if key in given else spec.default
            for key, spec in keys.items()
        }
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(v: Any, spec: Key, where: str, path: str) -> float:
    if not _is_number(v):
        raise UserError(where, path, f"expected a number [{spec.unit}], got {_show(v)}")
    try:
        x = float(v)
    except OverflowError:  # a TOML integer beyond the float range
        x = math.inf
    if not math.isfinite(x):
        raise UserError(where, path, f"expected a finite number [{spec.unit}], got {_show(v)}")
    _constraint(x, spec.check, where, path)
    return x


_CONSTRAINTS: dict[str, tuple[Callable[[float], bool], str]] = {
    "pos": (lambda x: x > 0.0, "a positive number"),
    "nonneg": (lambda x: x >= 0.0, "a non-negative number"),
    "unit": (lambda x: 0.0 <= x <= 1.0, "a number in [0, 1]"),
}


def _constraint(x: float, check: str, where: str, path: str) -> None:
    if check in _CONSTRAINTS:
        ok, what = _CONSTRAINTS[check]
        if not ok(x):
            raise UserError(where, path, f"expected {what}, got {x:g}")


def _value(v: Any, spec: Key, where: str, path: str) -> Any:
    if spec.kind == "float?" and v is None:  # absent optional key, as with_overrides passes it back
        return None
    if spec.kind in ("float", "float?"):
        return _number(v, spec, where, path)
    if spec.kind == "str":
        if not isinstance(v, str):
            raise UserError(where, path, f"expected a string, got {_show(v)}")
        return v
    if spec.kind == "choice":
        if isinstance(v, bool) or v not in spec.choices or type(v) is not type(spec.choices[0]):
            raise UserError(where, path, f"expected one of {', '.join(map(repr, spec.choices))}, got {_show(v)}")
        return v
    if spec.kind == "floats":
        return _floats(v, spec, where, path)
    if spec.kind == "axis":
        return _axis_value(v, spec, where, path)
    raise AssertionError(spec.kind)


def _floats(v: Any, spec: Key, where: str, path: str) -> list[float]:
    n = spec.length
    want = f"a list of {n} numbers" if n else "a list of at least 2 numbers"
    if not isinstance(v, list) or (n and len(v) != n) or (not n and len(v) < 2):
        raise UserError(where, path, f"expected {want} [{spec.unit}], got {_show(v)}")
    return [_number(x, spec, where, f"{path}[{i}]") for i, x in enumerate(v)]


def _axis_value(v: Any, spec: Key, where: str, path: str) -> dict[str, float | int]:
    if not isinstance(v, dict):
        raise UserError(where, path, "expected a table { min = ..., max = ..., samples = ... }")
    for key in v:
        if key not in ("min", "max", "samples"):
            raise UserError(where, f"{path}.{key}", "unknown key (expected min, max, samples)")
    for key in ("min", "max", "samples"):
        if key not in v:
            raise UserError(where, f"{path}.{key}", "missing (expected min, max and samples)")
    lo = _number(v["min"], Key("float", 0, spec.unit, ""), where, f"{path}.min")
    hi = _number(v["max"], Key("float", 0, spec.unit, ""), where, f"{path}.max")
    n = v["samples"]
    if isinstance(n, bool) or not isinstance(n, int):
        raise UserError(where, f"{path}.samples", f"expected an integer, got {_show(n)}")
    if n < 2:
        raise UserError(where, f"{path}.samples", f"expected an integer >= 2, got {n}")
    if lo >= hi:
        raise UserError(where, path, f"expected min < max, got min = {lo:g}, max = {hi:g}")
    return {"min": lo, "max": hi, "samples": n}


def _whole_multiple(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(a, b)


def _check_relations(v: Vehicle, where: str) -> None:
    o = v.optimal
    if o.horizon / o.dt > MAX_HORIZON_STEPS:
        raise UserError(where, "optimal.dt",
                        f"expected horizon / dt <= {MAX_HORIZON_STEPS}, got {o.horizon / o.dt:.0f}")
    if not _whole_multiple(o.horizon, o.dt):
        raise UserError(where, "optimal.horizon", f"expected a whole number of dt = {o.dt:g} s, got {o.horizon:g} s")
    g = v.grid
    points = g.gamma_e0.samples * g.dgamma_c.samples
    if points > MAX_GRID_POINTS:
        raise UserError(where, "grid", f"expected at most {MAX_GRID_POINTS} grid points, got {points}")
    if points * o.N > MAX_TABLE_SAMPLES:
        raise UserError(where, "grid",
                        f"expected at most {MAX_TABLE_SAMPLES} table samples (points x N), got {points * o.N}")
    if g.gamma_e0.min <= 0.0:
        raise UserError(where, "grid.gamma_e0.min", f"expected a positive engine torque, got {g.gamma_e0.min:g}")
    if g.dgamma_c.min <= 0.0:
        raise UserError(where, "grid.dgamma_c.min",
                        f"expected a positive offset (u <= 0 needs Gamma_c0 > Gamma_cf), got {g.dgamma_c.min:g}")
    c = v.controller
    if not _whole_multiple(v.can.delay, c.period):
        raise UserError(where, "can.delay", f"expected a whole number of controller periods ({c.period:g} s)")
    if v.can.torque_delay > v.can.delay:
        raise UserError(where, "can.torque_delay", f"expected at most can.delay = {v.can.delay:g} s")
    if not _whole_multiple(v.can.delay - v.can.torque_delay, c.period) and v.can.delay != v.can.torque_delay:
        raise UserError(where, "can.torque_delay",
                        "expected delay - torque_delay to be a whole number of controller periods")
    if not _whole_multiple(o.horizon, c.period):
        raise UserError(where, "controller.period",
                        f"expected the horizon {o.horizon:g} s to be a whole number of periods")
    if c.period > o.dt * o.N:
        raise UserError(where, "controller.period", "expected a period shorter than the horizon")
    if c.clamp_torque > c.torque_max:
        raise UserError(where, "controller.clamp_torque",
                        f"expected at most controller.torque_max = {c.torque_max:g} N m")
    la = v.launch
    n = len(la.pedal)
    for key in ("engine_torque", "clutch_torque"):
        if len(getattr(la, key)) != n:
            raise UserError(where, f"launch.{key}", f"expected {n} values, one per launch.pedal breakpoint")
    if any(b <= a for a, b in zip(la.pedal, la.pedal[1:], strict=False)):
        raise UserError(where, "launch.pedal", "expected strictly increasing breakpoints")
    if max(la.engine_torque + la.clutch_torque) > c.torque_max:
        raise UserError(where, "launch", f"expected torques at most controller.torque_max = {c.torque_max:g} N m")
    s = v.stabiliser
    if s.k_corr_min >= s.k_corr_max or not s.k_corr_min <= 1.0 <= s.k_corr_max:
        raise UserError(where, "stabiliser.k_corr_min", "expected k_corr_min <= 1 <= k_corr_max and min < max")
    p = v.plant
    if not _whole_multiple(c.period, p.step):
        raise UserError(where, "plant.step",
                        f"expected the controller period {c.period:g} s to be a whole number of steps")
    _check_controller(v, where)


#: Plant integration step bound of the host-in-the-loop issue [s].
MAX_PLANT_STEP = 0.0005
#: Largest interface speed [rad/s] and torque [N m]: an int16 then still resolves 1/8 rad/s and N m.
MAX_SPEED, MAX_TORQUE = 4000.0, 4000.0
#: Relative agreement asked between driveline.J_v and the plant's (m r^2 + I_w) / i^2.
J_V_TOLERANCE = 0.02


def _check_controller(v: Vehicle, where: str) -> None:
    """Relations between the controller's, the grid's and the plant's values that the C relies on."""
    c, p, g = v.controller, v.plant, v.grid
    if p.step > MAX_PLANT_STEP:
        raise UserError(where, "plant.step", f"expected at most {MAX_PLANT_STEP * 1e3:g} ms, got {p.step:g} s")
    if c.clamp_torque <= p.engine_max_torque:
        raise UserError(where, "controller.clamp_torque",
                        f"expected above the engine's largest torque plant.engine_max_torque = "
                        f"{p.engine_max_torque:g} N m, got {c.clamp_torque:g}")
    if c.speed_max > MAX_SPEED or c.torque_max > MAX_TORQUE:
        key = "controller.speed_max" if c.speed_max > MAX_SPEED else "controller.torque_max"
        raise UserError(where, key, f"expected at most {MAX_SPEED:g} (rad/s or N m)")
    gcf_max = (v.driveline.J_g + v.driveline.J_v) / v.driveline.J_total * g.gamma_e0.max
    if g.gamma_e0.max > c.torque_max or gcf_max + g.dgamma_c.max > c.torque_max:
        raise UserError(where, "grid", f"expected every table torque (Gamma_e0 up to {g.gamma_e0.max:g}, "
                        f"Gamma_c* up to {gcf_max + g.dgamma_c.max:.4g} N m) within controller.torque_max = "
                        f"{c.torque_max:g} N m")
    if not c.stall_guard + c.stall_margin < p.idle_speed < c.speed_max:
        raise UserError(where, "controller.stall_guard",
                        f"expected stall_guard + stall_margin < plant.idle_speed = {p.idle_speed:g} rad/s "
                        f"< controller.speed_max = {c.speed_max:g} rad/s")
    s = v.stabiliser
    if s.limit > c.torque_max:
        raise UserError(where, "stabiliser.limit", f"expected at most controller.torque_max = {c.torque_max:g} N m")
    if s.time_constant < 2.0 * c.period:
        raise UserError(where, "stabiliser.time_constant",
                        f"expected at least two controller periods ({2.0 * c.period:g} s), got {s.time_constant:g}")
    lsb = 2.0 ** -math.floor(math.log2(32767.0 / c.torque_max))  # the interface's torque lsb [N m]
    for key, rate in (("launch.clutch_rate", v.launch.clutch_rate), ("controller.close_rate", c.close_rate),
                      ("controller.fallback_rate", c.fallback_rate), ("standard.clutch_rate", v.standard.clutch_rate)):
        if not lsb <= rate * c.period <= c.torque_max:
            raise UserError(where, key, f"expected a change per period between the torque lsb {lsb:g} N m and "
                            f"controller.torque_max, got {rate * c.period:g} N m")
    j_v = (p.mass * p.wheel_radius**2 + p.wheel_inertia) / p.ratio**2
    if abs(v.driveline.J_v - j_v) > J_V_TOLERANCE * v.driveline.J_v:
        raise UserError(where, "driveline.J_v",
                        f"expected (plant.mass r^2 + wheel_inertia) / ratio^2 = {j_v:.4g} kg m^2 within "
                        f"{J_V_TOLERANCE:.0%} (one car for the model and the simulator), got {v.driveline.J_v:g}")


def _show(v: Any) -> str:
    try:
        text = repr(v)
    except ValueError:  # an int past the int-to-str digit limit
        return "an integer of more than 4300 digits"
    return text if len(text) <= 40 else text[:37] + "..."


def _one_line(text: str) -> str:
    return " ".join(text.split())


README_TABLE_BEGIN = "<!-- config-table:begin -->\n"
README_TABLE_END = "<!-- config-table:end -->"


def with_schema_table(readme: str) -> str:
    """``readme`` with the text between the config-table markers replaced by :func:`schema_markdown`."""
    head, sep, rest = readme.partition(README_TABLE_BEGIN)
    _, sep2, tail = rest.partition(README_TABLE_END)
    if not sep or not sep2:
        raise ValueError("README lacks the config-table markers")
    return head + README_TABLE_BEGIN + schema_markdown() + README_TABLE_END + tail
