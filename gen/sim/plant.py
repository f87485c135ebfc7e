"""Launch plant: equation (1) with dry friction, lock-up, lags, idle governor and stall.

More faithful than the control model of :mod:`gen.offline.model`, so that a simulated
launch tests something. Every quantity is a numpy array of shape
``(n_cars,)``: one simulation advances many cars at once, each with its own
parameters.

Continuous state, one row of ``PlantState.x`` each (SI units):

=============  ==========================================================
``W_E``        engine speed omega_e [rad/s]
``W_G``        gearbox input speed omega_g [rad/s]
``W_V``        vehicle speed referred to the gearbox input omega_v [rad/s]
``THETA``      transmission shaft torsion theta [rad]
``GC``         clutch actuator torque (first-order lag on the command) [N m]
``GE``         engine torque (first-order lag on the request) [N m]
``CRANK``      crank angle, integral of omega_e [rad]
``E_ENG``      engine work, integral of Gamma_e omega_e [J]
``E_CLUTCH``   clutch dissipation, integral of Gamma_c y1 (+ lock-up merge) [J]
``E_DAMP``     shaft damping loss, integral of beta y2^2 [J]
``E_LOAD``     work against the road slope, integral of Gamma_load omega_v [J]
=============  ==========================================================

Dynamics, per car:

* slipping: equation (1) with ``Gamma_c = sign(y1) * friction_scale * GC``;
* locked (``omega_e = omega_g``): one inertia ``J_e + J_g`` driven by
  ``Gamma_e - shaft``; the clutch transmits the torque needed to hold it,
  ``(J_g Gamma_e + J_e shaft) / (J_e + J_g)``. It locks when the slip crosses
  zero and that torque is within the static capacity
  ``static_ratio * friction_scale * GC``, and breaks away when it is not;
* the vehicle side carries the slope load ``Gamma_load``; a hill holder (the
  brake) keeps ``omega_v >= 0``: it holds the car while the shaft pulls less
  than the load, and removes (into ``brake_loss``) what little backward speed
  a step would give;
* engine torque follows ``clip(request + governor, 0, engine_max_torque)``
  through the lag ``engine_lag``; the engine unit's governor adds
  ``idle_gain * max(idle_speed - omega_e, 0)`` under idle and takes away
  ``rev_limit_gain * max(omega_e - rev_limit, 0)`` above the rev limit (so an
  engine that nothing loads settles at ``rev_limit + request / rev_limit_gain``,
  not at whatever speed its torque alone would reach). The lower limit is 0 N m:
  the model of (1) has no engine friction, so no drag torque either;
* a car whose engine speed falls below ``stall_speed`` has stalled: it is
  frozen from then on.

Integration: classical RK4 at a fixed step ``plant.step`` with the commands
held (zero-order hold) over the step; mode changes (lock-up, break-away, the
hill holder, stall) are handled between steps. The fastest mode is the
slipping shaft mode (8.9 Hz, |lambda| ~ 60 1/s) or the actuator lag (50 1/s):
``|lambda| dt ~ 0.03``, far inside RK4's stability region, with a local error
of order ``(lambda dt)^5 / 120 ~ 2e-10`` relative.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, cast

import numpy as np

from gen.config import Vehicle

#: Standard gravity [m/s^2].
GRAVITY = 9.80665
#: Lowest engine torque [N m]: no drag torque, as equation (1) has no engine friction.
ENGINE_MIN_TORQUE = 0.0

#: Rows of the continuous state ``PlantState.x``.
W_E, W_G, W_V, THETA, GC, GE, CRANK, E_ENG, E_CLUTCH, E_DAMP, E_LOAD = range(11)
N_STATES = 11


# --------------------------------------------------------------------------- parameters


def vehicle_inertia(mass: Any, wheel_radius: Any, wheel_inertia: Any, ratio: Any) -> np.ndarray:
    """J_v = (m r^2 + wheel inertia) / i^2 [kg m^2] from mass [kg], radius [m], inertia [kg m^2], ratio [1]."""
    return cast(np.ndarray, (np.asarray(mass) * np.asarray(wheel_radius) ** 2 + wheel_inertia) / np.asarray(ratio) ** 2)


def grade_torque(mass: Any, slope: Any, wheel_radius: Any, ratio: Any) -> np.ndarray:
    """Slope load at the gearbox input, m g r sin(atan(slope)) / i [N m]; slope is rise over run [1]."""
    return cast(np.ndarray, np.asarray(mass) * GRAVITY * np.asarray(wheel_radius) * np.sin(np.arctan(slope)) / ratio)


@dataclass(frozen=True)
class PlantParams:
    """Per-car plant parameters, each an array (n_cars,) in SI units.

    Inertias [kg m^2], ``k`` [N m/rad], ``beta`` [N m s/rad], ``friction_scale`` and
    ``static_ratio`` [1], lags [s], speeds [rad/s], ``idle_gain`` and ``rev_limit_gain`` [N m s/rad],
    torques [N m], ``wheel_radius`` [m], ``ratio`` [1], ``mass`` [kg].
    """

    J_e: np.ndarray
    J_g: np.ndarray
    J_v: np.ndarray
    k: np.ndarray
    beta: np.ndarray
    friction_scale: np.ndarray
    static_ratio: np.ndarray
    actuator_lag: np.ndarray
    engine_lag: np.ndarray
    idle_speed: np.ndarray
    idle_gain: np.ndarray
    stall_speed: np.ndarray
    rev_limit: np.ndarray
    rev_limit_gain: np.ndarray
    engine_max_torque: np.ndarray
    load_torque: np.ndarray
    wheel_radius: np.ndarray
    ratio: np.ndarray
    mass: np.ndarray

    @property
    def n_cars(self) -> int:
        """Number of cars."""
        return int(self.J_e.shape[0])

    @property
    def J_eg(self) -> np.ndarray:
        """Locked engine and gearbox inertia J_e + J_g [kg m^2]."""
        return cast(np.ndarray, self.J_e + self.J_g)

    @property
    def J_t1(self) -> np.ndarray:
        """Series inertia J_e J_g / (J_e + J_g) [kg m^2] (the slip mode's)."""
        return cast(np.ndarray, self.J_e * self.J_g / (self.J_e + self.J_g))

    @property
    def speed_factor(self) -> np.ndarray:
        """Vehicle speed per gearbox-side vehicle speed, r / i [m/rad]."""
        return cast(np.ndarray, self.wheel_radius / self.ratio)

    def car(self, i: int) -> PlantParams:
        """The parameters of car i alone, as a 1-car set."""
        return replace(self, **{f.name: getattr(self, f.name)[i : i + 1] for f in fields(self)})


def plant_params(
    veh: Vehicle,
    n_cars: int = 1,
    *,
    extra_mass: Any = 0.0,
    slope: Any = 0.0,
    friction_factor: Any = 1.0,
    **overrides: Any,
) -> PlantParams:
    """Plant parameters of ``n_cars`` copies of a vehicle, each argument scalar or (n_cars,).

    ``extra_mass`` [kg] is ballast: a car with none keeps the file's ``driveline.J_v``
    (the nominal, equal to the formula for ``plant.mass`` within rounding); a car
    with some gets J_v from :func:`vehicle_inertia` with ``plant.mass + extra_mass``.
    ``slope`` [1, rise over run] gives the load :func:`grade_torque`.
    ``friction_factor`` [1] multiplies the file's ``plant.friction_scale``.
    ``overrides`` replace any other field of :class:`PlantParams` (e.g. ``k=...``).
    """
    d, pl = veh.driveline, veh.plant
    shape = (n_cars,)

    def full(v: Any) -> np.ndarray:
        return np.broadcast_to(np.asarray(v, dtype=float), shape).copy()

    extra = full(extra_mass)
    mass = pl.mass + extra
    formula = vehicle_inertia(mass, pl.wheel_radius, pl.wheel_inertia, pl.ratio)
    values: dict[str, np.ndarray] = {
        "J_e": full(d.J_e),
        "J_g": full(d.J_g),
        "J_v": np.where(extra == 0.0, d.J_v, formula),
        "k": full(d.k),
        "beta": full(d.beta),
        "friction_scale": full(pl.friction_scale) * full(friction_factor),
        "static_ratio": full(pl.static_ratio),
        "actuator_lag": full(pl.actuator_lag),
        "engine_lag": full(pl.engine_lag),
        "idle_speed": full(pl.idle_speed),
        "idle_gain": full(pl.idle_gain),
        "stall_speed": full(pl.stall_speed),
        "rev_limit": full(pl.rev_limit),
        "rev_limit_gain": full(pl.rev_limit_gain),
        "engine_max_torque": full(pl.engine_max_torque),
        "load_torque": full(grade_torque(mass, full(slope), pl.wheel_radius, pl.ratio)),
        "wheel_radius": full(pl.wheel_radius),
        "ratio": full(pl.ratio),
        "mass": mass,
    }
    for name, v in overrides.items():
        if name not in values:
            raise TypeError(f"plant_params: unknown parameter {name!r}")
        values[name] = full(v)
    return PlantParams(**values)


# --------------------------------------------------------------------------- state


@dataclass
class PlantState:
    """State of every car: continuous rows ``x`` (N_STATES, n_cars) and the discrete modes.

    ``locked``: clutch stuck (omega_e = omega_g); ``slip_dir``: sign of the slip
    friction (+1 engine faster) while slipping; ``stalled``: frozen failed launch;
    ``brake_loss``: energy the hill holder removed [J].
    """

    x: np.ndarray
    locked: np.ndarray
    slip_dir: np.ndarray
    stalled: np.ndarray
    brake_loss: np.ndarray

    @property
    def omega_e(self) -> np.ndarray:
        """Engine speed [rad/s]."""
        return cast(np.ndarray, self.x[W_E])

    @property
    def omega_g(self) -> np.ndarray:
        """Gearbox input speed [rad/s]."""
        return cast(np.ndarray, self.x[W_G])

    @property
    def omega_v(self) -> np.ndarray:
        """Vehicle speed referred to the gearbox input [rad/s]."""
        return cast(np.ndarray, self.x[W_V])

    @property
    def slip(self) -> np.ndarray:
        """Clutch slip y1 = omega_e - omega_g [rad/s]."""
        return cast(np.ndarray, self.x[W_E] - self.x[W_G])

    def copy(self) -> PlantState:
        """An independent copy."""
        return PlantState(self.x.copy(), self.locked.copy(), self.slip_dir.copy(), self.stalled.copy(),
                          self.brake_loss.copy())


def initial_state(p: PlantParams) -> PlantState:
    """Standing start: car at rest, shaft relaxed, engine at idle speed, no torques."""
    n = p.n_cars
    x = np.zeros((N_STATES, n))
    x[W_E] = p.idle_speed
    return PlantState(
        x=x,
        locked=np.zeros(n, dtype=bool),
        slip_dir=np.ones(n),
        stalled=np.zeros(n, dtype=bool),
        brake_loss=np.zeros(n),
    )


# --------------------------------------------------------------------------- dynamics


def shaft_torque(x: np.ndarray, p: PlantParams) -> np.ndarray:
    """Shaft torque k theta + beta (omega_g - omega_v) [N m]."""
    return cast(np.ndarray, p.k * x[THETA] + p.beta * (x[W_G] - x[W_V]))


def hold_torque(x: np.ndarray, p: PlantParams, shaft: np.ndarray) -> np.ndarray:
    """Clutch torque that keeps omega_e = omega_g, (J_g Gamma_e + J_e shaft) / (J_e + J_g) [N m]."""
    return cast(np.ndarray, (p.J_g * x[GE] + p.J_e * shaft) / p.J_eg)


def static_capacity(x: np.ndarray, p: PlantParams) -> np.ndarray:
    """Largest torque a stuck clutch holds, static_ratio * friction_scale * actuator torque [N m]."""
    return cast(np.ndarray, p.static_ratio * p.friction_scale * x[GC])


def engine_target(x: np.ndarray, p: PlantParams, engine_cmd: np.ndarray) -> np.ndarray:
    """Torque the engine tends to: request + governor (idle and rev limit), within [0, engine_max_torque] [N m]."""
    w_e = x[W_E]
    governor = p.idle_gain * np.maximum(p.idle_speed - w_e, 0.0) - p.rev_limit_gain * np.maximum(w_e - p.rev_limit, 0.0)
    return cast(np.ndarray, np.clip(engine_cmd + governor, ENGINE_MIN_TORQUE, p.engine_max_torque))


def clutch_torque(x: np.ndarray, p: PlantParams, locked: np.ndarray, slip_dir: np.ndarray,
                  shaft: np.ndarray) -> np.ndarray:
    """Torque the clutch transmits [N m]: the hold torque when locked, else sign * friction."""
    return np.where(locked, hold_torque(x, p, shaft), slip_dir * p.friction_scale * x[GC])


def rhs(x: np.ndarray, p: PlantParams, locked: np.ndarray, slip_dir: np.ndarray,
        clutch_cmd: np.ndarray, engine_cmd: np.ndarray) -> np.ndarray:
    """Time derivative of every row of x (N_STATES, n) under held commands [N m]."""
    w_e, w_g, w_v = x[W_E], x[W_G], x[W_V]
    shaft = shaft_torque(x, p)
    tc = clutch_torque(x, p, locked, slip_dir, shaft)
    net_v = shaft - p.load_torque
    held = (w_v <= 0.0) & (net_v < 0.0)
    y2 = w_g - w_v
    dx = np.empty_like(x)
    dx[W_E] = (x[GE] - tc) / p.J_e
    dx[W_G] = (tc - shaft) / p.J_g
    dx[W_V] = np.where(held, 0.0, net_v / p.J_v)
    dx[THETA] = y2
    dx[GC] = (clutch_cmd - x[GC]) / p.actuator_lag
    dx[GE] = (engine_target(x, p, engine_cmd) - x[GE]) / p.engine_lag
    dx[CRANK] = w_e
    dx[E_ENG] = x[GE] * w_e
    dx[E_CLUTCH] = tc * (w_e - w_g)
    dx[E_DAMP] = p.beta * y2 * y2
    dx[E_LOAD] = p.load_torque * w_v
    return dx


@dataclass(frozen=True)
class StepInfo:
    """What happened over one plant step, per car.

    Values at the start of the step: ``slip_rate`` dy1/dt [rad/s^2], ``clutch_torque``
    transmitted [N m], ``shaft`` torque [N m], ``accel`` vehicle acceleration [m/s^2],
    ``jerk`` [m/s^3]. Events during it: ``locked_now``, ``unlocked_now``,
    ``stalled_now``, and ``lock_fraction`` (where in the step the slip crossed zero, 0..1).
    """

    slip_rate: np.ndarray
    clutch_torque: np.ndarray
    shaft: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray
    locked_now: np.ndarray
    unlocked_now: np.ndarray
    stalled_now: np.ndarray
    lock_fraction: np.ndarray


def _rk4(x: np.ndarray, dt: float, f: Any, k1: np.ndarray) -> np.ndarray:
    k2 = f(x + (0.5 * dt) * k1)
    k3 = f(x + (0.5 * dt) * k2)
    k4 = f(x + dt * k3)
    return cast(np.ndarray, x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4))


def _merge(x: np.ndarray, p: PlantParams, where: np.ndarray) -> None:
    """Give engine and gearbox their common, momentum-conserving speed where ``where`` [in place]."""
    w = (p.J_e * x[W_E] + p.J_g * x[W_G]) / p.J_eg
    x[W_E] = np.where(where, w, x[W_E])
    x[W_G] = np.where(where, w, x[W_G])


def step(s: PlantState, p: PlantParams, clutch_cmd: np.ndarray, engine_cmd: np.ndarray,
         dt: float) -> tuple[PlantState, StepInfo]:
    """Advance every car by dt [s] under held commands: clutch actuator and engine torque [N m].

    A negative clutch command is taken as 0 (the actuator cannot push the plates apart
    further than open). Returns the new state (``s`` is left unchanged) and a :class:`StepInfo`.
    """
    cc = np.maximum(np.asarray(clutch_cmd, dtype=float), 0.0)
    ec = np.asarray(engine_cmd, dtype=float)
    locked, slip_dir = s.locked, s.slip_dir

    def f(x: np.ndarray) -> np.ndarray:
        return rhs(x, p, locked, slip_dir, cc, ec)

    k1 = f(s.x)
    x = _rk4(s.x, dt, f, k1)
    info_start = _start_values(s.x, p, locked, slip_dir, k1)

    # Hill holder: no backward roll; the kinetic energy it removes is booked as brake loss.
    back = x[W_V] < 0.0
    brake_loss = s.brake_loss + np.where(back, 0.5 * p.J_v * x[W_V] ** 2, 0.0)
    x[W_V] = np.where(back, 0.0, x[W_V])

    # Locked cars: keep omega_e = omega_g exact, then test the static capacity.
    _merge(x, p, locked)
    y1_old, y1 = s.x[W_E] - s.x[W_G], x[W_E] - x[W_G]
    slipping = ~locked
    crossed = slipping & (y1 * slip_dir <= 0.0)
    # Torque needed to hold engine and gearbox together, at their common speed.
    w_m = (p.J_e * x[W_E] + p.J_g * x[W_G]) / p.J_eg
    shaft_m = p.k * x[THETA] + p.beta * (w_m - x[W_V])
    need = hold_torque(x, p, shaft_m)
    cap = static_capacity(x, p)
    holds = np.abs(need) <= cap
    lock_now = crossed & holds
    x[E_CLUTCH] += np.where(lock_now, 0.5 * p.J_t1 * y1 * y1, 0.0)
    _merge(x, p, lock_now)
    unlock_now = locked & ~holds
    new_dir = np.where(y1 != 0.0, np.sign(y1), np.sign(need))
    slip_dir = np.where(crossed & ~holds, new_dir, slip_dir)
    slip_dir = np.where(unlock_now, np.sign(need), slip_dir)
    slip_dir = np.where(slip_dir == 0.0, 1.0, slip_dir)
    new_locked = (locked & ~unlock_now) | lock_now

    # Stall: freeze a car whose engine has fallen under the stall speed.
    frozen = s.stalled
    stall_now = ~frozen & (x[W_E] < p.stall_speed)
    x = np.where(frozen, s.x, x)
    denom = np.where(lock_now, y1_old - y1, 1.0)
    frac = np.where(lock_now, np.clip(y1_old / np.where(denom == 0.0, 1.0, denom), 0.0, 1.0), 0.0)
    new = PlantState(
        x=x,
        locked=np.where(frozen, s.locked, new_locked),
        slip_dir=np.where(frozen, s.slip_dir, slip_dir),
        stalled=frozen | stall_now,
        brake_loss=np.where(frozen, s.brake_loss, brake_loss),
    )
    info = StepInfo(
        slip_rate=info_start["slip_rate"],
        clutch_torque=info_start["clutch_torque"],
        shaft=info_start["shaft"],
        accel=info_start["accel"],
        jerk=info_start["jerk"],
        locked_now=lock_now & ~frozen,
        unlocked_now=unlock_now & ~frozen,
        stalled_now=stall_now,
        lock_fraction=frac,
    )
    return new, info


def _start_values(x: np.ndarray, p: PlantParams, locked: np.ndarray, slip_dir: np.ndarray,
                  dx: np.ndarray) -> dict[str, np.ndarray]:
    """Outputs at the start of a step from the state and its derivative dx."""
    shaft = shaft_torque(x, p)
    tc = clutch_torque(x, p, locked, slip_dir, shaft)
    # d(shaft)/dt = k y2 + beta dy2/dt; the car's acceleration is (shaft - load) / J_v unless held.
    held = (x[W_V] <= 0.0) & (shaft - p.load_torque < 0.0)
    dshaft = p.k * (x[W_G] - x[W_V]) + p.beta * (dx[W_G] - dx[W_V])
    return {
        "slip_rate": dx[W_E] - dx[W_G],
        "clutch_torque": tc,
        "shaft": shaft,
        "accel": dx[W_V] * p.speed_factor,
        "jerk": np.where(held, 0.0, dshaft / p.J_v) * p.speed_factor,
    }


# --------------------------------------------------------------------------- energy


@dataclass(frozen=True)
class EnergyBudget:
    """Energy terms since the start [J], per car: the engine's work and where it went."""

    engine_work: np.ndarray
    kinetic: np.ndarray
    shaft_potential: np.ndarray
    clutch_loss: np.ndarray
    damping_loss: np.ndarray
    load_work: np.ndarray
    brake_loss: np.ndarray

    @property
    def residual(self) -> np.ndarray:
        """Engine work minus every sink [J]; zero for an exact integration."""
        return cast(np.ndarray, self.engine_work - (self.kinetic + self.shaft_potential + self.clutch_loss
                                                    + self.damping_loss + self.load_work + self.brake_loss))


def kinetic_energy(x: np.ndarray, p: PlantParams) -> np.ndarray:
    """0.5 (J_e omega_e^2 + J_g omega_g^2 + J_v omega_v^2) [J]."""
    return cast(np.ndarray, 0.5 * (p.J_e * x[W_E] ** 2 + p.J_g * x[W_G] ** 2 + p.J_v * x[W_V] ** 2))


def energy_budget(s: PlantState, s0: PlantState, p: PlantParams) -> EnergyBudget:
    """Energy terms of state ``s`` relative to the initial state ``s0``, from the plant's integrals."""
    return EnergyBudget(
        engine_work=s.x[E_ENG] - s0.x[E_ENG],
        kinetic=kinetic_energy(s.x, p) - kinetic_energy(s0.x, p),
        shaft_potential=0.5 * p.k * (s.x[THETA] ** 2 - s0.x[THETA] ** 2),
        clutch_loss=s.x[E_CLUTCH] - s0.x[E_CLUTCH],
        damping_loss=s.x[E_DAMP] - s0.x[E_DAMP],
        load_work=s.x[E_LOAD] - s0.x[E_LOAD],
        brake_loss=s.brake_loss - s0.brake_loss,
    )
