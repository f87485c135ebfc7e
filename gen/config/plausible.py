"""Plausible ranges of the physical keys, for a passenger car with a dry clutch and an AMT.

A value outside its range is almost always a typing or unit slip (``J_e = 160``: g m^2 typed
for kg m^2), so it is refused with the range and, where a factor of 1000 brings it in, a unit
hint. ``[vehicle] plausibility = "off"`` turns the check off for an unusual vehicle; the type,
sign and relational checks of :mod:`gen.config` stay.

Driveline values are referred to the gearbox input shaft in first gear (ratio i of 8 to 20):
J_v = (m r^2 + I_w) / i^2 of a 600 to 3500 kg car on 0.25 to 0.40 m wheels lies in 0.05 .. 10 kg m^2,
and the shaft stiffness of 5 to 100 kN m/rad at the wheels is 12 .. 1600 N m/rad there. Engine
values are those of 40 to 400 kW engines idling at 500 to 1400 rpm (52 .. 147 rad/s).
"""

from __future__ import annotations

from typing import Any

from gen.errors import UserError

#: (section.key) -> (lowest, highest) plausible value, in the key's unit (see SCHEMA).
#: Weights (optimal.q, optimal.r), tolerances, choices and names have none.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "driveline.J_e": (0.05, 1.5),
    "driveline.J_g": (0.002, 0.3),
    "driveline.J_v": (0.05, 10.0),
    "driveline.k": (5.0, 2000.0),
    "driveline.beta": (0.01, 50.0),
    "optimal.horizon": (0.1, 5.0),
    "optimal.dt": (0.0005, 0.1),
    "optimal.u_max": (10.0, 100_000.0),
    "optimal.lockup_window": (0.0, 1.0),
    "optimal.lockup_rate_ratio": (0.001, 1.0),
    "grid.gamma_e0": (1.0, 800.0),
    "grid.dgamma_c": (0.1, 400.0),
    "can.delay": (0.0, 0.5),
    "can.period": (0.001, 0.1),
    "can.torque_delay": (0.0, 0.5),
    "can.timeout": (0.002, 1.5),
    "controller.period": (0.0005, 0.1),
    "controller.clamp_torque": (20.0, 2000.0),
    "controller.close_rate": (1.0, 100_000.0),
    "controller.pedal_on": (0.0, 0.5),
    "controller.lock_slip": (0.1, 100.0),
    "controller.stall_guard": (10.0, 300.0),
    "controller.open_loop_timeout": (0.1, 30.0),
    "controller.fallback_ratio": (0.1, 2.0),
    "controller.stall_margin": (0.5, 200.0),
    "controller.fallback_rate": (1.0, 100_000.0),
    "controller.abort_rate": (1.0, 100_000.0),
    "controller.speed_max": (100.0, 4000.0),
    "controller.torque_max": (20.0, 4000.0),
    "launch.pedal": (0.0, 1.0),
    "launch.engine_torque": (1.0, 800.0),
    "launch.clutch_torque": (1.0, 2000.0),
    "launch.clutch_rate": (1.0, 100_000.0),
    "standard.clutch_rate": (1.0, 100_000.0),
    "observer.torque_error": (0.1, 200.0),
    "observer.u_max": (10.0, 100_000.0),
    "observer.speed_noise": (0.01, 50.0),
    "observer.lambda_max": (1.0, 1000.0),
    "stabiliser.time_constant": (0.005, 5.0),
    "stabiliser.limit": (0.1, 500.0),
    "stabiliser.k_corr_min": (0.1, 1.0),
    "stabiliser.k_corr_max": (1.0, 10.0),
    "fixedpoint.flash_budget": (1.0, 4096.0),
    "plant.mass": (500.0, 4000.0),
    "plant.wheel_radius": (0.2, 0.45),
    "plant.wheel_inertia": (0.2, 20.0),
    "plant.ratio": (5.0, 25.0),
    "plant.friction_scale": (0.3, 3.0),
    "plant.static_ratio": (1.0, 2.0),
    "plant.actuator_lag": (0.001, 0.5),
    "plant.engine_lag": (0.001, 1.0),
    "plant.idle_speed": (50.0, 150.0),
    "plant.idle_gain": (0.1, 100.0),
    "plant.stall_speed": (20.0, 120.0),
    "plant.rev_limit": (200.0, 1000.0),
    "plant.rev_limit_gain": (0.1, 100.0),
    "plant.engine_max_torque": (30.0, 1000.0),
    "plant.step": (1e-6, 0.0005),
}

#: The values of ``[vehicle] plausibility``.
PLAUSIBILITY_CHOICES = ("on", "off")


def range_text(path: str, unit: str) -> str:
    """The plausible range of a key as the key table shows it ("" when it has none)."""
    if path not in PLAUSIBLE:
        return ""
    lo, hi = PLAUSIBLE[path]
    return f"plausible {lo:g} .. {hi:g}" + (f" {unit}" if unit and unit != "1" else "")


def _hint(x: float, lo: float, hi: float) -> str:
    """A unit hint when x / 1000 or x * 1000 lies in [lo, hi]."""
    for factor, word in ((1e-3, "/ 1000"), (1e3, "x 1000")):
        if lo <= x * factor <= hi:
            return f"; {x:g} {word} = {x * factor:g} is in range: a unit off by 1000?"
    return ""


def _values(value: Any) -> list[tuple[str, float]]:
    """(suffix, number) of a key's value: a number, a list of numbers, or a grid axis."""
    if isinstance(value, bool) or value is None:
        return []
    if isinstance(value, (int, float)):
        return [("", float(value))]
    if isinstance(value, list):
        return [(f"[{i}]", float(v)) for i, v in enumerate(value)]
    if isinstance(value, dict):
        return [(f".{k}", float(value[k])) for k in ("min", "max") if k in value]
    return []


def check_plausible(raw: dict[str, dict[str, Any]], units: dict[str, str], where: str,
                    sections: frozenset[str], given: frozenset[str] = frozenset()) -> None:
    """Refuse the first value of the used ``sections`` outside its plausible range (UserError).

    The keys the file ``given`` are judged before the ones derived from them, so the error names
    what the user typed.
    """
    for path, (lo, hi) in sorted(PLAUSIBLE.items(), key=lambda item: item[0] not in given):
        section, key = path.split(".")
        if section not in sections or key not in raw.get(section, {}):
            continue
        for suffix, x in _values(raw[section][key]):
            if not lo <= x <= hi:
                unit = units.get(path, "")
                shown = f" {unit}" if unit and unit != "1" else ""
                raise UserError(where, path + suffix,
                                f"expected a plausible value for a passenger car with a dry clutch, "
                                f"{lo:g} .. {hi:g}{shown}, got {x:g}{_hint(x, lo, hi)} "
                                f"([vehicle] plausibility = \"off\" accepts it)")


def table_bytes(n_e: int, n_c: int, n: int, word_length: int, layout: str) -> int:
    """Flash the firmware's tables take [byte]: y10 (n_e x n_c) and the two (n_e x n_c x N) trajectory tables,
    or for the separable layout one y10 slope and the two length-N shape functions."""
    words = (1 + 2 * n) if layout == "separable" else n_e * n_c * (1 + 2 * n)
    return words * word_length // 8
