"""The typed form of a vehicle file: one frozen dataclass per section of the schema.

Every field is a key of :data:`~gen.config.schema.SCHEMA` (SI units, as listed there), so a
misspelt key is a type error rather than a failure at render time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt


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
    def values(self) -> npt.NDArray[np.float64]:
        """The axis samples, min and max included."""
        return np.linspace(self.min, self.max, self.samples)

    @property
    def step(self) -> float:
        """Spacing between samples."""
        return (self.max - self.min) / (self.samples - 1)


@dataclass(frozen=True)
class Optimal:
    """The offline problem of section 2.2: horizon and dt [s], weights q, r, optional u_max [N m/s].

    ``lockup_window`` [s] and ``lockup_rate_ratio`` [1] bound the mean slip rate
    |y1_{k+1} - y1_k| / dt by lockup_rate_ratio y10 / horizon over the last :attr:`window_steps`
    steps (0 s: the paper's problem).
    """

    horizon: float
    dt: float
    q: tuple[float, ...]
    r: float
    u_max: float | None
    lockup_window: float
    lockup_rate_ratio: float

    @property
    def window_steps(self) -> int:
        """Steps W of the final window under the slip-rate bound (0: none).

        The fewest whole steps that cover lockup_window, at most half the horizon's N: the bound
        then leaves the first half of the engagement to the paper's cost alone whatever the file's dt.
        """
        covering = math.ceil(self.lockup_window / self.dt - 1e-9)
        return max(0, min(covering, self.N // 2))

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
class Can:
    """[can]: engine speed offset ``delay``, broadcast ``period``, ``torque_delay`` and the frame ``timeout`` [s]."""

    delay: float
    period: float
    torque_delay: float
    timeout: float


@dataclass(frozen=True)
class Controller:
    """[controller]: task ``period`` [s], torques [N m], rates [N m/s], speeds and slips [rad/s].

    ``pedal_on`` is a pedal position in [0, 1] and ``fallback_ratio`` a ratio [1].
    """

    period: float
    clamp_torque: float
    close_rate: float
    pedal_on: float
    lock_slip: float
    stall_guard: float
    open_loop_timeout: float
    fallback_ratio: float
    stall_margin: float
    fallback_rate: float
    abort_rate: float
    speed_max: float
    torque_max: float
    strategy: Literal["paper", "tdc"]


@dataclass(frozen=True)
class Launch:
    """[launch]: ``pedal`` breakpoints [1], engine and clutch torque at each [N m], ``clutch_rate`` [N m/s]."""

    pedal: tuple[float, ...]
    engine_torque: tuple[float, ...]
    clutch_torque: tuple[float, ...]
    clutch_rate: float


@dataclass(frozen=True)
class Standard:
    """[standard]: the conventional AMT baseline's ``clutch_rate`` [N m/s]."""

    clutch_rate: float


@dataclass(frozen=True)
class Observer:
    """[observer]: ``torque_error`` [N m], ``u_max`` [N m/s], ``speed_noise`` and ``lambda_max`` [rad/s]."""

    torque_error: float
    u_max: float
    speed_noise: float
    lambda_max: float


@dataclass(frozen=True)
class Stabiliser:
    """[stabiliser]: ``time_constant`` [s], correction ``limit`` [N m], ``k_corr_min``/``k_corr_max`` [1]."""

    time_constant: float
    limit: float
    k_corr_min: float
    k_corr_max: float


@dataclass(frozen=True)
class FixedPoint:
    """[fixedpoint]: table ``word_length`` [bit], ``table_layout`` and ``separable_tol`` [1]."""

    word_length: Literal[16, 32]
    table_layout: Literal["full", "separable"]
    separable_tol: float
    flash_budget: float  # largest flash of the tables [KiB]


@dataclass(frozen=True)
class Plant:
    """[plant]: the simulated car. ``mass`` [kg], ``wheel_radius`` [m], ``wheel_inertia`` [kg m^2],
    ``ratio``, ``friction_scale``, ``static_ratio`` [1], lags and ``step`` [s], speeds [rad/s],
    ``idle_gain`` and ``rev_limit_gain`` [N m s/rad], ``engine_max_torque`` [N m]."""

    mass: float
    wheel_radius: float
    wheel_inertia: float
    ratio: float
    friction_scale: float
    static_ratio: float
    actuator_lag: float
    engine_lag: float
    idle_speed: float
    idle_gain: float
    stall_speed: float
    rev_limit: float
    rev_limit_gain: float
    engine_max_torque: float
    step: float


#: The frozen dataclass that holds each section of :data:`~gen.config.schema.SCHEMA` (a test checks
#: that their fields are the schema's keys, with the Python type of each key's kind).
SECTION_TYPES: dict[str, type] = {
    "driveline": DrivelineParams,
    "optimal": Optimal,
    "grid": Grid,
    "can": Can,
    "controller": Controller,
    "launch": Launch,
    "standard": Standard,
    "observer": Observer,
    "stabiliser": Stabiliser,
    "fixedpoint": FixedPoint,
    "plant": Plant,
}


@dataclass(frozen=True)
class Vehicle:
    """A validated vehicle: every section of :data:`~gen.config.schema.SCHEMA`, plus where it came from.

    ``name`` is the [vehicle] section's one key; ``source`` the file read and ``sha256`` its hash;
    ``raw`` the validated sections as plain dicts (what :func:`~gen.config.vehicle.with_overrides`
    edits and hashes).
    """

    name: str
    driveline: DrivelineParams
    optimal: Optimal
    grid: Grid
    can: Can
    controller: Controller
    launch: Launch
    observer: Observer
    stabiliser: Stabiliser
    fixedpoint: FixedPoint
    plant: Plant
    standard: Standard
    source: str
    sha256: str
    raw: dict[str, dict[str, Any]] = field(repr=False, default_factory=dict)
    #: What the loader derived rather than read (one car, one source), for the commands to say.
    notes: tuple[str, ...] = ()
    #: [vehicle] plausibility: "off" accepts values outside the plausible ranges (gen.config.plausible).
    plausibility: Literal["on", "off"] = "on"
