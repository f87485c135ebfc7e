"""The shape of the spec: every level of :func:`gen.codegen.spec.build_spec`'s dict as a TypedDict.

The spec stays a plain dict of numbers, strings and lists (it is what the templates,
``interface.json``, the integer twin and the checks read), but mypy now knows every key
and the type of its value, so a misspelt key is a type error where it is written.
Physical values are SI (rad/s, N m, s); a raw integer counts lsb of its ``frac`` format.
"""

from __future__ import annotations

from typing import Any, TypedDict


class Generator(TypedDict):
    """The generator that wrote the firmware."""

    name: str
    version: str


class VehicleId(TypedDict):
    """The vehicle file the firmware was generated from: its name and the SHA-256 of its bytes."""

    name: str
    sha256: str


class Signal(TypedDict):
    """An input or output of clutch_ctrl_step: a raw ``ctype`` counting ``lsb`` [unit] (Q``frac``).

    ``min``/``max`` are physical [unit]; ``raw_min``/``raw_max`` the same bounds in lsb.
    """

    name: str
    ctype: str
    frac: int
    lsb: float
    lsb_text: str
    offset: float
    unit: str
    min: float
    max: float
    raw_min: int
    raw_max: int
    doc: str


class Table(TypedDict):
    """A stored table: ``ctype`` samples of ``lsb`` [unit] (Q``frac``), interpolated into ``internal``.

    A value over (Gamma_e0, dGamma_c) is the sum of four samples weighted Q14 (Q``frac`` + 14), brought to
    ``internal`` by a rounding shift of ``corner_shift`` bits (an exact left shift when negative).

    ``raw`` is the nested list of samples (``shape``),
    ``max_error`` the worst quantisation error [unit] and ``bytes`` its size in ROM.
    """

    name: str
    c_name: str
    ctype: str
    frac: int
    lsb: float
    unit: str
    shape: list[int]
    axes: list[str]
    max_error: float
    bytes: int
    doc: str
    corner_shift: int
    internal: str
    raw: list[Any]  # nested lists of int, as deep as ``shape`` is long


class GridAxis(TypedDict):
    """A table axis over a torque: ``min``..``max`` [N m] in ``samples`` points ``step`` apart."""

    min: float
    max: float
    samples: int
    step: float
    unit: str


class TimeAxis(TypedDict):
    """The tables' time axis: ``min``..``max`` [s] in ``samples`` points ``dt`` [s] apart."""

    min: float
    max: float
    samples: int
    dt: float
    unit: str


class Axes(TypedDict):
    """The three axes of the optimal tables."""

    gamma_e0: GridAxis
    dgamma_c: GridAxis
    t: TimeAxis


class Format(TypedDict):
    """An internal fixed-point format: ``ctype`` with ``frac`` fractional bits of ``unit``."""

    ctype: str
    frac: int
    unit: str


class Formats(TypedDict):
    """The internal formats: speeds [rad/s], torques [N m], Q15 weights, the Q14 correction and the Q14
    friction factor [1]."""

    speed: Format
    torque: Format
    weight: Format
    kcorr: Format
    friction: Format


class Const(TypedDict):
    """A C constant: its integer ``value`` of type ``ctype``, and what it means (with unit and format)."""

    value: int
    ctype: str
    doc: str


class Range(TypedDict):
    """The value range of one intermediate of a block: raw lsb of Q``frac`` and physical [unit]."""

    block: str
    name: str
    ctype: str
    frac: int
    unit: str
    min_raw: int
    max_raw: int
    min: float
    max: float
    doc: str


class LaunchTables(TypedDict):
    """The open-loop launch tables: Q15 pedal breakpoints and torques in the internal torque format."""

    pedal: list[int]
    engine: list[int]
    clutch: list[int]


class CalEntry(TypedDict):
    """A member of ``clutch_cal_t``: ``values`` (one for a scalar, ``length`` for a curve) of ``ctype``,
    physical = raw * ``factor`` [unit]; calibration limits ``raw_min`` .. ``raw_max`` (``min`` .. ``max``
    physical). ``axis`` names the member a curve is tabulated over ('' for none), ``const`` the spec
    constant or launch table the value comes from.
    """

    name: str
    ctype: str
    length: int
    length_macro: str
    quantity: str
    unit: str
    factor: float
    format: str
    values: list[int]
    raw_min: int
    raw_max: int
    min: float
    max: float
    doc: str
    axis: str
    const: str


class Design(TypedDict):
    """The float design the constants were quantised from (SI units, see gen/offline/design.py)."""

    lam: float
    k1: float
    k2: float
    a: float
    b: float
    gamma1: float
    gamma2: float
    M: list[list[float]]
    tau0: float
    delay_steps: int
    pred_gain: float
    J_s: float
    kp: float
    time_constant: float
    stab_limit: float
    cf_ratio: float
    horizon: float
    horizon_steps: int
    t_step_cells: float
    pedal_on: float
    clutch_rate: float
    clamp_torque: float
    close_rate: float
    k_corr_min: float
    k_corr_max: float
    lock_slip: float
    stall_guard: float
    open_loop_timeout: float
    fallback_ratio: float
    stall_margin: float
    fallback_rate: float
    abort_rate: float
    can_timeout: float
    can_period: float
    can_timeout_steps: int
    strategy: str
    lag_steps: int


class FrictionSpec(TypedDict):
    """The names of the constants clutch_friction.c defines, the block's gain tables (Q15), its window length
    ``n`` [periods] and the nominal actuator lag ``act_lag`` [s] (see :mod:`gen.codegen.friction_spec`)."""

    consts: list[str]
    k_w: list[int]
    g_f: list[int]
    n: int
    act_lag: float


class Spec(TypedDict):
    """The one description of a vehicle's firmware, as built by :func:`gen.codegen.spec.build_spec`.

    ``period_s`` is the task period [s] (``period_us`` in microseconds); ``table_bytes`` is the
    tables' ROM size [byte]; ``separable_error`` is relative [1].
    """

    generator: Generator
    vehicle: VehicleId
    tables_meta: dict[str, str]
    period_s: float
    period_us: int
    inputs: list[Signal]
    outputs: list[Signal]
    phases: dict[str, int]
    layout: str
    word_length: int
    table_bytes: int
    separable_error: float
    tables: dict[str, Table]
    axes: Axes
    fmt: Formats
    consts: dict[str, Const]
    shared_consts: list[str]
    ctrl_consts: list[str]
    launch: LaunchTables
    cal: list[CalEntry]
    ranges: list[Range]
    design: Design
    friction: FrictionSpec
