"""The vehicle file's schema: one table of every section and key.

:data:`SCHEMA` is the single description of every section and key (type,
default, constraint, unit, meaning); the loader (:mod:`gen.config.vehicle`),
its error messages and the key table in the documentation all read it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gen.config.plausible import PLAUSIBILITY_CHOICES, range_text


@dataclass(frozen=True)
class Key:
    """One configuration key: kind, default, constraint, unit and meaning."""

    kind: str  # "float", "int", "str", "floats", "axis", "choice", "float?", "float*" (absent: derived)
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
        "plausibility": Key("choice", "on", "", "'off' accepts values outside the plausible ranges of a passenger "
                            "car with a dry clutch", choices=PLAUSIBILITY_CHOICES),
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
        "lockup_window": Key("float*", None, "s", "final window of the flat lock-up, in which |y1_{k+1} - y1_k| / dt "
                             "<= lockup_rate_ratio y10 / horizon (0: the paper's problem; absent: 0 with controller."
                             "strategy 'paper', with 'tdc' 30 ms + can.delay + can.period, the lock-up's timing error)",
                             "nonneg"),
        "lockup_rate_ratio": Key("float", 0.1, "1", "slip rate allowed over lockup_window, as a fraction of the "
                                 "engagement's mean y10 / horizon", "pos"),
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
        "timeout": Key("float", 0.1, "s", "time without a fresh engine frame (alive counter unmoved) after which "
                       "phases 1 and 2 take the fallback's no-stall branch; 2 to 15 CAN periods", "pos"),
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
        "abort_rate": Key("float", 250.0, "N m/s", "rate at which clutch_ctrl_abort opens the clutch: 80 N m "
                          "released over 0.32 s, longer than the locked shuffle period", "pos"),
        "speed_max": Key("float", 800.0, "rad/s", "largest engine or gearbox speed the interface carries", "pos"),
        "torque_max": Key("float", 250.0, "N m", "largest engine or clutch torque the interface carries", "pos"),
        "strategy": Key("choice", "tdc", "", "the controller a launch runs: 'tdc' with a friction observer of the "
                        "engine's top-dead-centre speed samples and a gentle close to lock-up, or 'paper' as the "
                        "paper prints it; also calibratable (clutch_cal.strategy)",
                        choices=("paper", "tdc")),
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
        "speed_noise": Key("float", 2.0, "rad/s", "engine speed sampling noise level b (also the slip the TDC "
                           "strategy's gentle close plans for beyond its estimate)", "pos"),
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
        "flash_budget": Key("float", 64.0, "KiB", "largest flash the tables may take; a larger grid is refused "
                            "before solving", "pos"),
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
        "rev_limit": Key("float", 500.0, "rad/s", "engine speed above which its governor cuts the torque (rev limiter)",
                         "pos"),
        "rev_limit_gain": Key("float", 4.0, "N m s/rad", "rev limiter proportional gain", "pos"),
        "engine_max_torque": Key("float", 200.0, "N m", "engine's largest torque", "pos"),
        "step": Key("float", 0.0005, "s", "plant integration step", "pos"),
    },
}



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


def _valid_text(spec: Key, path: str = "") -> str:
    plausible = range_text(path, spec.unit)
    text = _valid_kind_text(spec)
    return f"{text}; {plausible}" if plausible else text


def _valid_kind_text(spec: Key) -> str:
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
    if spec.kind == "float*":
        return f"{_VALID[spec.check]}, or absent for the default the meaning states"
    return _VALID[spec.check]


def schema_markdown() -> str:
    """The key table of :data:`KEY_TABLE_DOC`, generated from :data:`SCHEMA` (a test keeps them equal)."""
    rows = ["| section | key | default | unit | valid values | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    for section, keys in SCHEMA.items():
        for name, spec in keys.items():
            default = "absent" if spec.default is None else f"`{_toml_value(spec.default)}`"
            unit = spec.unit or "-"
            cells = (f"`[{section}]`", f"`{name}`", default, unit, _valid_text(spec, f"{section}.{name}"), spec.doc)
            rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows) + "\n"



#: The document, relative to the repository, that holds the key table between the markers below.
KEY_TABLE_DOC = "docs/configuration.md"
README_TABLE_BEGIN = "<!-- config-table:begin -->\n"
README_TABLE_END = "<!-- config-table:end -->"


def with_schema_table(readme: str) -> str:
    """``readme`` with the text between the config-table markers replaced by :func:`schema_markdown`."""
    head, sep, rest = readme.partition(README_TABLE_BEGIN)
    _, sep2, tail = rest.partition(README_TABLE_END)
    if not sep or not sep2:
        raise ValueError("README lacks the config-table markers")
    return head + README_TABLE_BEGIN + schema_markdown() + README_TABLE_END + tail
