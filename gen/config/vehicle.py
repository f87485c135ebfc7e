"""Vehicle configuration: a TOML file, validated against :data:`~gen.config.schema.SCHEMA`.

Stage 1 of the pipeline. A key absent from a file takes its default; an
unknown key, a wrong type, a non-finite number or a value outside its
constraint is a :class:`~gen.errors.UserError` naming the file, the key path
and what was expected. Relations between keys that the generated C relies on
are checked once every key is valid.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Callable
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from gen.config.plausible import check_plausible, table_bytes
from gen.config.schema import SCHEMA, Key
from gen.config.sections import (
    Axis,
    Can,
    Controller,
    DrivelineParams,
    FixedPoint,
    Grid,
    Launch,
    Observer,
    Optimal,
    Plant,
    Stabiliser,
    Standard,
    Vehicle,
)
from gen.errors import UserError

#: Largest number of QP grid points (n_e * n_c) accepted.
MAX_GRID_POINTS = 10_000
#: Largest number of stored table samples (n_e * n_c * N) accepted: 32 M samples
#: of float64 in three tables is about 0.8 GB, the most we allow on a 24 GiB machine.
MAX_TABLE_SAMPLES = 32_000_000
#: Largest horizon / dt accepted (the sparse QP has 6 N variables).
MAX_HORIZON_STEPS = 20_000


def default_vehicle_path() -> Path:
    """The packaged reference vehicle (a copy of shared/vehicles/reference.toml)."""
    return Path(str(resources.files("gen.config") / "reference.toml"))


#: Every section: what the simulating commands read.
ALL_SECTIONS: frozenset[str] = frozenset(SCHEMA)
#: The sections `firmware` reads: not the simulator's [plant] and [standard].
FIRMWARE_SECTIONS: frozenset[str] = ALL_SECTIONS - {"plant", "standard"}
#: The sections `tables` reads: the model, the problem, the grid and the table format, and the controller's
#: strategy and the CAN timing that set the flat lock-up's default window (:func:`lockup_window`).
TABLES_SECTIONS: frozenset[str] = frozenset({"vehicle", "driveline", "optimal", "grid", "fixedpoint", "controller",
                                             "can"})


def load_vehicle(path: str | Path | None = None, sections: frozenset[str] = ALL_SECTIONS) -> Vehicle:
    """Read, validate and complete a vehicle file (the packaged default when None).

    Only ``sections`` are validated; a mistake in another section (one the command does not
    read) leaves that key at its default. A UTF-8 byte-order mark is accepted.
    """
    p = Path(path) if path is not None else default_vehicle_path()
    where = str(p)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(where, "", f"expected a readable vehicle file ({exc.strerror or exc})") from exc
    try:
        doc = tomllib.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise UserError(where, "", "expected a UTF-8 text file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UserError(where, "", f"expected valid TOML ({exc})") from exc
    except ValueError as exc:  # e.g. an integer literal past Python's int-to-str digit limit
        raise UserError(where, "", f"expected valid TOML ({_one_line(str(exc))})") from exc
    return vehicle_from_dict(doc, where, hashlib.sha256(data).hexdigest(), p.stem, sections)


#: Synchronisation error the TDC strategy's flat lock-up absorbs [s]: issue 9's bound on |t_lock - t_s|.
SYNC_TOLERANCE = 0.03


def lockup_window(raw: dict[str, dict[str, Any]]) -> float:
    """optimal.lockup_window [s] as the file states it, or its default for the file's strategy.

    The paper's strategy solves the paper's problem (0). The TDC strategy locks within tens of ms of
    t_s, so its tables end flat over the lock-up's timing error: SYNC_TOLERANCE plus the age of the
    freshest engine speed, can.delay + can.period (80 ms on the reference car).
    """
    given = raw["optimal"]["lockup_window"]
    if given is not None:
        return float(given)
    if raw["controller"]["strategy"] != "tdc":
        return 0.0
    return SYNC_TOLERANCE + float(raw["can"]["delay"]) + float(raw["can"]["period"])


def vehicle_from_dict(doc: dict[str, Any], where: str, sha256: str, stem: str,
                      sections: frozenset[str] = ALL_SECTIONS) -> Vehicle:
    """Validate a parsed TOML document against :data:`SCHEMA` and build a :class:`Vehicle`."""
    raw = _validate(doc, where, sections | {"vehicle"})
    notes = _one_car(raw, doc, where)
    veh = Vehicle(
        name=raw["vehicle"]["name"] or stem,
        driveline=DrivelineParams(**raw["driveline"]),
        optimal=Optimal(
            horizon=raw["optimal"]["horizon"],
            dt=raw["optimal"]["dt"],
            q=tuple(raw["optimal"]["q"]),
            r=raw["optimal"]["r"],
            u_max=raw["optimal"]["u_max"],
            lockup_window=lockup_window(raw),
            lockup_rate_ratio=raw["optimal"]["lockup_rate_ratio"],
        ),
        grid=Grid(
            gamma_e0=Axis(**raw["grid"]["gamma_e0"]),
            dgamma_c=Axis(**raw["grid"]["dgamma_c"]),
        ),
        can=Can(**raw["can"]),
        controller=Controller(**raw["controller"]),
        launch=Launch(
            pedal=tuple(raw["launch"]["pedal"]),
            engine_torque=tuple(raw["launch"]["engine_torque"]),
            clutch_torque=tuple(raw["launch"]["clutch_torque"]),
            clutch_rate=raw["launch"]["clutch_rate"],
        ),
        observer=Observer(**raw["observer"]),
        stabiliser=Stabiliser(**raw["stabiliser"]),
        fixedpoint=FixedPoint(**raw["fixedpoint"]),
        plant=Plant(**raw["plant"]),
        standard=Standard(**raw["standard"]),
        source=where,
        sha256=sha256,
        raw=raw,
        notes=notes,
        plausibility=raw["vehicle"]["plausibility"],
    )
    _check_relations(veh, where, sections)
    if raw["vehicle"]["plausibility"] == "on":  # after the hard checks, whose messages say more
        units = {f"{s}.{k}": spec.unit for s, keys in SCHEMA.items() for k, spec in keys.items()}
        given = frozenset(f"{s}.{k}" for s, keys in doc.items() if isinstance(keys, dict) for k in keys)
        check_plausible(raw, units, where, sections, given)
    return veh


#: The [plant] keys that fix driveline.J_v = (mass wheel_radius^2 + wheel_inertia) / ratio^2.
_J_V_PLANT_KEYS = ("mass", "wheel_radius", "wheel_inertia", "ratio")


def plant_j_v(plant: dict[str, Any]) -> float:
    """The vehicle inertia at the gearbox input the plant's values give, (m r^2 + I_w) / i^2 [kg m^2]."""
    return float((plant["mass"] * plant["wheel_radius"] ** 2 + plant["wheel_inertia"]) / plant["ratio"] ** 2)


def _one_car(raw: dict[str, dict[str, Any]], doc: dict[str, Any], where: str) -> tuple[str, ...]:
    """Make driveline.J_v and the plant's mass agree when the file gives only one side; what was derived.

    Where the side given already agrees with the other's defaults within J_V_TOLERANCE (the
    reference's J_v = 0.52 is the plant's 0.5196 rounded) nothing is derived.
    """
    plant_given = [k for k in _J_V_PLANT_KEYS if k in doc.get("plant", {})]
    jv_given = "J_v" in doc.get("driveline", {})
    p = raw["plant"]
    if abs(raw["driveline"]["J_v"] - plant_j_v(p)) <= J_V_TOLERANCE * raw["driveline"]["J_v"]:
        return ()
    if jv_given and not plant_given:
        j_v = raw["driveline"]["J_v"]
        mass = (j_v * p["ratio"] ** 2 - p["wheel_inertia"]) / p["wheel_radius"] ** 2
        if mass <= 0.0:
            raise UserError(where, "driveline.J_v",
                            f"expected more than the wheels' inertia alone, plant.wheel_inertia / ratio^2 = "
                            f"{p['wheel_inertia'] / p['ratio'] ** 2:.4g} kg m^2, got {j_v:g}")
        p["mass"] = mass
        return (f"plant.mass = {mass:.1f} kg derived from driveline.J_v = {j_v:g} kg m^2 "
                f"(wheel radius {p['wheel_radius']:g} m, wheel inertia {p['wheel_inertia']:g} kg m^2, "
                f"ratio {p['ratio']:g})",)
    if plant_given and not jv_given:
        j_v = plant_j_v(p)
        raw["driveline"]["J_v"] = j_v
        return (f"driveline.J_v = {j_v:.4g} kg m^2 derived from the plant, (mass r^2 + wheel_inertia) / "
                f"ratio^2 with {', '.join(f'{k} = {p[k]:g}' for k in _J_V_PLANT_KEYS)}",)
    return ()




def with_overrides(veh: Vehicle, section: str, **values: Any) -> Vehicle:
    """A copy of ``veh`` with keys of one section replaced, validated again."""
    raw = {s: dict(v) for s, v in veh.raw.items()}
    raw[section].update(values)
    raw["vehicle"]["name"] = veh.name
    again = vehicle_from_dict(raw, veh.source, veh.sha256, veh.name)
    return replace(again, notes=veh.notes)


# --------------------------------------------------------------------------- checks


def _validate(doc: dict[str, Any], where: str, sections: frozenset[str]) -> dict[str, dict[str, Any]]:
    """Every key of SCHEMA: the file's value, checked, or the default; sections not used are not checked."""
    out: dict[str, dict[str, Any]] = {}
    for section in doc:
        if section not in SCHEMA:
            raise UserError(where, section, f"unknown section (expected one of {', '.join(SCHEMA)})")
        if not isinstance(doc[section], dict) and section in sections:
            raise UserError(where, section, "expected a table [section]")
    for section, keys in SCHEMA.items():
        given = doc.get(section, {})
        if not isinstance(given, dict):
            given = {}
        used = section in sections
        for key in given:
            if key not in keys and used:
                raise UserError(where, f"{section}.{key}", f"unknown key (expected one of {', '.join(keys)})")
        out[section] = {}
        for key, spec in keys.items():
            value = spec.default
            if key in given:
                try:
                    value = _value(given[key], spec, where, f"{section}.{key}")
                except UserError:
                    if used:
                        raise  # in a section the command does not read, a bad value keeps the default
            out[section][key] = value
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
    if spec.kind in ("float?", "float*") and v is None:  # absent key, as with_overrides passes it back
        return None
    if spec.kind in ("float", "float?", "float*"):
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


def _check_relations(v: Vehicle, where: str, sections: frozenset[str] = ALL_SECTIONS) -> None:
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
    fp = v.fixedpoint
    need = table_bytes(g.gamma_e0.samples, g.dgamma_c.samples, o.N, fp.word_length, fp.table_layout)
    if need > fp.flash_budget * 1024:
        raise UserError(where, "grid",
                        f"expected tables within fixedpoint.flash_budget = {fp.flash_budget:g} KiB, but "
                        f"{g.gamma_e0.samples} x {g.dgamma_c.samples} points x N = {o.N} ({fp.table_layout}, "
                        f"{fp.word_length}-bit) take {need} bytes ({need / 1024:.1f} KiB)")
    if not {"can", "controller", "launch", "stabiliser"} <= sections:
        return
    c = v.controller
    if not _whole_multiple(v.can.delay, c.period):
        raise UserError(where, "can.delay", f"expected a whole number of controller periods ({c.period:g} s)")
    if v.can.torque_delay > v.can.delay:
        raise UserError(where, "can.torque_delay", f"expected at most can.delay = {v.can.delay:g} s")
    if not _whole_multiple(v.can.delay - v.can.torque_delay, c.period) and v.can.delay != v.can.torque_delay:
        raise UserError(where, "can.torque_delay",
                        "expected delay - torque_delay to be a whole number of controller periods")
    frames = v.can.timeout / v.can.period
    if not 2.0 - 1e-9 <= frames <= 15.0 + 1e-9 or not _whole_multiple(v.can.timeout, c.period):
        raise UserError(where, "can.timeout",
                        f"expected a whole number of controller periods ({c.period:g} s) from 2 to 15 CAN periods "
                        f"({2 * v.can.period:g} .. {15 * v.can.period:g} s: one lost frame rides through, and the "
                        f"4-bit alive counter cannot tell 15 lost frames from none), got {v.can.timeout:g}")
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
    if "plant" in sections and not _whole_multiple(c.period, p.step):
        raise UserError(where, "plant.step",
                        f"expected the controller period {c.period:g} s to be a whole number of steps")
    _check_controller(v, where, "plant" in sections)


#: Plant integration step bound of the host-in-the-loop issue [s].
MAX_PLANT_STEP = 0.0005
#: Largest interface speed [rad/s] and torque [N m]: an int16 then still resolves 1/8 rad/s and N m.
MAX_SPEED, MAX_TORQUE = 4000.0, 4000.0
#: Relative agreement asked between driveline.J_v and the plant's (m r^2 + I_w) / i^2.
J_V_TOLERANCE = 0.02


def _check_controller(v: Vehicle, where: str, plant: bool = True) -> None:
    """Relations between the controller's, the grid's and the plant's values that the C relies on.

    Without ``plant`` (a command that simulates nothing) the simulator's own relations (its
    step, the standard strategy) are left out; the engine's facts the controller relies on
    (idle speed, largest torque) and J_v (one car for the model and the simulator) stay.
    """
    c, p, g = v.controller, v.plant, v.grid
    if plant and p.step > MAX_PLANT_STEP:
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
    top = p.rev_limit + p.engine_max_torque / p.rev_limit_gain  # an unloaded engine at full request settles here
    if plant and (not p.idle_speed < p.rev_limit or top > c.speed_max):
        raise UserError(where, "plant.rev_limit",
                        f"expected plant.idle_speed = {p.idle_speed:g} rad/s < rev_limit and rev_limit + "
                        f"engine_max_torque / rev_limit_gain = {top:g} rad/s within controller.speed_max = "
                        f"{c.speed_max:g} rad/s")
    s = v.stabiliser
    if s.limit > c.torque_max:
        raise UserError(where, "stabiliser.limit", f"expected at most controller.torque_max = {c.torque_max:g} N m")
    if s.time_constant < 2.0 * c.period:
        raise UserError(where, "stabiliser.time_constant",
                        f"expected at least two controller periods ({2.0 * c.period:g} s), got {s.time_constant:g}")
    lsb = 2.0 ** -math.floor(math.log2(32767.0 / c.torque_max))  # the interface's torque lsb [N m]
    rates = [("launch.clutch_rate", v.launch.clutch_rate), ("controller.close_rate", c.close_rate),
             ("controller.fallback_rate", c.fallback_rate), ("controller.abort_rate", c.abort_rate)]
    if plant:  # the standard strategy is the simulator's baseline, read with the plant
        rates.append(("standard.clutch_rate", v.standard.clutch_rate))
    for key, rate in rates:
        if not lsb <= rate * c.period <= c.torque_max:
            raise UserError(where, key, f"expected a change per period between the torque lsb {lsb:g} N m and "
                            f"controller.torque_max, got {rate * c.period:g} N m")
    j_v = plant_j_v(v.raw["plant"])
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
