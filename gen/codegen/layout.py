"""The layout of the generated C's data, in one place: the phases, the state structs and the interface.

Everything that names a field of ``clutch_ctrl_t`` (and of its sub-structs
``clutch_observer_t``, ``clutch_delay_t``, ``clutch_cell_t``) or of the in/out
structs derives from the tuples here: the struct blocks of the C headers
(``templates/_macros.j2``), the cffi declarations (``templates/harness/cffi.cdef.j2``),
the sizes and offsets of :func:`gen.codegen.toolchain.struct_layout`, the
integer twin's state order (:func:`gen.twins.twin.flatten`), the fuzz harness's
state X-macros (``templates/harness/fuzz_limits.h.j2``) and the trace replay.
The phase numbers are :class:`Phase`: the header's ``CLUTCH_PHASE_*``,
``interface.json`` and every Python module read them from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Phase(IntEnum):
    """Phases of a launch: the values of the output ``phase`` and of ``clutch_ctrl_t.phase``."""

    IDLE = 0
    OPEN_LOOP = 1
    OPTIMAL = 2
    LOCKED = 3
    FALLBACK = 4
    ABORTED = 5

    @property
    def key(self) -> str:
        """The name in interface.json and in ``CLUTCH_PHASE_<KEY>``: 'open_loop'."""
        return self.name.lower()

    @property
    def label(self) -> str:
        """How the documents name it: 'open loop', 'fallback (conventional strategy)'."""
        return _LABELS.get(self, self.key.replace("_", " "))


_LABELS = {Phase.FALLBACK: "fallback (conventional strategy)"}


def phases() -> dict[str, int]:
    """{key: number} of every phase, in number order (interface.json's "phases")."""
    return {p.key: int(p) for p in Phase}


def phase_doc() -> str:
    """'0 idle, 1 open loop, ...': the meaning of the output ``phase``."""
    return ", ".join(f"{int(p)} {p.label}" for p in Phase)


# --------------------------------------------------------------------------- the state structs


@dataclass(frozen=True)
class Field:
    """One member of a generated struct.

    ``ctype`` is a ``<stdint.h>`` type or the name of another struct of
    :data:`STRUCTS`; ``length`` the C macro of an array's length; ``fmt`` the key
    of ``spec["fmt"]`` whose fixed-point format (e.g. 'int32_t Q21 [N m]') ends
    the comment; ``doc`` may hold ``{ie_max}`` / ``{ic_max}`` (the last cell of
    each grid axis), filled in by the renderer.
    """

    name: str
    ctype: str
    doc: str
    fmt: str | None = None
    length: str | None = None

    @property
    def signed(self) -> bool:
        """A signed integer member (int8_t .. int32_t)."""
        return self.ctype.startswith("int")

    def declaration(self, length: str | None = None) -> str:
        """'int16_t line[CLUTCH_DELAY_STEPS]' (or with the given length), without the ';'."""
        if self.length is None:
            return f"{self.ctype} {self.name}"
        return f"{self.ctype} {self.name}[{self.length if length is None else length}]"


@dataclass(frozen=True)
class Struct:
    """A generated struct: its C name, the header that declares it, its members in order.

    ``width`` is the column (after the indent) at which the members' comments start.
    """

    name: str
    header: str
    fields: tuple[Field, ...]
    width: int

    def field(self, name: str) -> Field:
        """The member called name."""
        return next(f for f in self.fields if f.name == name)


CELL = Struct("clutch_cell_t", "clutch_interp.h", (
    Field("ie", "uint16_t", "Gamma_e0 cell, 0..{ie_max}"),
    Field("ic", "uint16_t", "dGamma_c cell, 0..{ic_max}"),
    Field("we", "int32_t", "weight of cell ie + 1, Q15, 0..32768"),
    Field("wc", "int32_t", "weight of cell ic + 1, Q15, 0..32768"),
    Field("dg", "int32_t", "dGamma_c clamped to the grid", fmt="torque"),
    Field("gcf", "int32_t", "Gamma_cf(Gamma_e0 clamped)", fmt="torque"),
), width=16)

OBSERVER = Struct("clutch_observer_t", "clutch_observer.h", (
    Field("omega_hat", "int32_t", "engine speed estimate at t - tau_0", fmt="speed"),
    Field("gamma_c_hat", "int32_t", "clutch torque estimate at t - tau_0", fmt="torque"),
), width=22)

#: The C macro of the delay line's length (``clutch_predictor.h``).
DELAY_LENGTH = "CLUTCH_DELAY_STEPS"

DELAY = Struct("clutch_delay_t", "clutch_predictor.h", (
    Field("line", "int16_t", "raw engine torque estimates, interface format", length=DELAY_LENGTH),
    Field("head", "uint16_t", "next slot to overwrite"),
), width=35)

#: The C macro of the friction observer's window length (``clutch_friction.h``).
FRIC_LENGTH = "CLUTCH_FRIC_N"

FRICTION = Struct("clutch_friction_t", "clutch_friction.h", (
    Field("omega_hat", "int32_t", "engine speed estimate now", fmt="speed"),
    Field("f_hat", "int32_t", "clutch friction factor f: the clutch transmits f a_hat", fmt="friction"),
    Field("a_hat", "int32_t", "clutch torque command through the nominal actuator lag", fmt="torque"),
    Field("win_u", "int32_t", "Gamma_e_bar T / J_e of each period of the window", fmt="speed", length=FRIC_LENGTH),
    Field("win_s", "int32_t", "dS = int a_hat dt / J_e of each period of the window, per unit f", fmt="speed",
          length=FRIC_LENGTH),
    Field("sum_u", "int32_t", "sum of win_u", fmt="speed"),
    Field("sum_s", "int32_t", "sum of win_s, S(now) - S(t_j), per unit f", fmt="speed"),
    Field("b_acc", "int32_t", "S(now) - S at the last sample's instant, per unit f", fmt="speed"),
    Field("a_mask", "uint32_t", "bit n: a_hat >= FRIC_A_MIN n periods ago"),
    Field("head", "uint16_t", "next window slot to overwrite"),
    Field("m", "uint8_t", "friction updates since the reset, saturating at FRIC_M_LAST"),
    Field("b_valid", "uint8_t", "1: b_acc starts at the last sample's instant"),
), width=34)

#: The C macro of the gearbox speed history's length (``clutch_ctrl.h``): the span of the slip rate
#: the gentle close differentiates, plus one.
RATE_LENGTH = "CLUTCH_RATE_N"

CTRL = Struct("clutch_ctrl_t", "clutch_ctrl.h", (
    Field("obs", OBSERVER.name, "Theorem 1 observer, at t - tau_0"),
    Field("delay", DELAY.name, "engine torque estimates awaiting alignment"),
    Field("cell", CELL.name, "trajectory chosen at activation"),
    Field("clutch_cmd", "int32_t", "clutch torque command", fmt="torque"),
    Field("engine_cmd", "int32_t", "engine torque command", fmt="torque"),
    Field("gamma_e0", "int32_t", "engine torque held in phase 2", fmt="torque"),
    Field("k_corr", "int32_t", "friction correction fixed at activation", fmt="kcorr"),
    Field("slip_ref", "int32_t", "y1*(t) of this period (0 outside phase 2)", fmt="speed"),
    Field("y1_last", "int32_t", "the slip of the last period (the TDC strategy's switch: its change)", fmt="speed"),
    Field("k", "uint16_t", "periods since activation"),
    Field("phase", "uint8_t", "CLUTCH_PHASE_*"),
    Field("can_counter", "uint8_t", "alive counter of the last fresh frame, 0..15; CAN_COUNTER_NONE before one"),
    Field("can_speed", "int16_t", "engine_speed_can of the last fresh frame, raw interface format"),
    Field("can_torque", "int16_t", "engine_torque_can of the last fresh frame, raw interface format"),
    Field("torque_last", "int16_t", "can_torque of the last period, raw (the gentle close follows its change)"),
    Field("can_age", "uint16_t", "periods since the last fresh frame, saturating at 65535"),
    Field("can_lost", "uint16_t", "frames lost (alive counter skips) since init, saturating at 65535"),
    Field("fric", "clutch_friction_t", "TDC friction observer, at t (strategy tdc)"),
    Field("gearbox", "int16_t", "gearbox speeds of the last LAG_STEPS + 1 periods, raw interface format",
          length=RATE_LENGTH),
    Field("fric_value", "int16_t", "engine_speed_can of the friction observer's last sample or reset, raw"),
    Field("gentle_k", "uint16_t", "periods spent in the gentle close"),
    Field("strategy", "uint8_t", "STRATEGY_* of this launch, taken from clutch_cal.strategy while idle and open"),
    Field("gentle", "uint8_t", "1: the gentle close may run (set at the switch to phase 2)"),
    Field("gearbox_head", "uint8_t", "next gearbox slot to overwrite"),
    Field("gearbox_n", "uint8_t", "gearbox speeds held, saturating at CLUTCH_RATE_N"),
), width=25)

#: The state structs, every one after the structs it contains (the order of a C declaration).
STRUCTS: tuple[Struct, ...] = (CELL, OBSERVER, DELAY, FRICTION, CTRL)
BY_NAME = {s.name: s for s in STRUCTS}


@dataclass(frozen=True)
class Leaf:
    """A scalar or array member reached from a struct: its C path ('obs.omega_hat') and its field."""

    path: str
    field: Field


def leaves(struct: Struct, prefix: str = "") -> tuple[Leaf, ...]:
    """The integer members of struct, nested structs expanded, in declaration (memory) order."""
    out: list[Leaf] = []
    for f in struct.fields:
        if f.ctype in BY_NAME:
            out += leaves(BY_NAME[f.ctype], f"{prefix}{f.name}.")
        else:
            out.append(Leaf(prefix + f.name, f))
    return tuple(out)


# --------------------------------------------------------------------------- the interface


@dataclass(frozen=True)
class Signal:
    """One member of ``clutch_ctrl_in_t`` / ``clutch_ctrl_out_t``.

    ``quantity`` picks the interface format ('weight' Q15, 'speed', 'torque', or
    'count' for an integer whose raw value is its value: the phase, a counter, a flag);
    ``lo`` and ``hi`` name the physical bounds [SI] among the design's: '0', '1', 'speed_max',
    'torque_max', 'clamp_torque', 'phase_max', 'counter_max' (15, the 4-bit alive counter),
    'count_max' (65535), each optionally negated with a leading '-'.
    """

    name: str
    ctype: str
    quantity: str
    unit: str
    lo: str
    hi: str
    doc: str


INPUTS: tuple[Signal, ...] = (
    Signal("pedal", "int16_t", "weight", "1", "0", "1", "throttle pedal position"),
    Signal("engine_speed_can", "int16_t", "speed", "rad/s", "0", "speed_max", "engine speed as last received on CAN"),
    Signal("engine_torque_can", "int16_t", "torque", "N m", "-torque_max", "torque_max",
           "engine ECU's engine torque estimate"),
    Signal("gearbox_speed", "int16_t", "speed", "rad/s", "-speed_max", "speed_max",
           "gearbox input speed measured by the gearbox unit"),
    Signal("engine_frame_counter", "uint8_t", "count", "", "0", "counter_max",
           "alive counter (bits 0..3) of the engine speed and torque frame"),
)
OUTPUTS: tuple[Signal, ...] = (
    Signal("clutch_torque_cmd", "int16_t", "torque", "N m", "0", "clamp_torque", "clutch torque command"),
    Signal("engine_torque_cmd", "int16_t", "torque", "N m", "0", "torque_max", "engine torque request"),
    Signal("engine_speed_pred", "int16_t", "speed", "rad/s", "-speed_max", "speed_max",
           "delay-free engine speed estimate omega_hat(t)"),
    Signal("clutch_torque_est", "int16_t", "torque", "N m", "-torque_max", "torque_max",
           "observer's clutch torque estimate Gamma_c_hat(t - tau_0)"),
    Signal("slip_ref", "int16_t", "speed", "rad/s", "0", "speed_max",
           "optimal slip y1*(t) being tracked (0 outside phase 2)"),
    Signal("phase", "uint8_t", "count", "", "0", "phase_max", phase_doc()),
    Signal("engine_torque_request_active", "uint8_t", "count", "", "0", "1",
           "1: engine_torque_cmd is a request; 0: none (not 0 N m)"),
    Signal("can_frames_lost", "uint16_t", "count", "", "0", "count_max",
           "engine frames lost (counter skips) since init, saturating"),
)
#: The in/out structs' C names.
IN_STRUCT, OUT_STRUCT = "clutch_ctrl_in_t", "clutch_ctrl_out_t"


# --------------------------------------------------------------------------- the calibration


#: The C macro of the launch tables' length (``clutch_cal.h``).
LAUNCH_LENGTH = "CLUTCH_LAUNCH_N"


@dataclass(frozen=True)
class CalMember:
    """One member of the calibration struct ``clutch_cal_t`` (its one global ``clutch_cal``).

    ``quantity`` picks its fixed-point format and physical conversion (see
    :mod:`gen.codegen.calibration`): 'weight' Q15 [1], 'speed' / 'torque' the internal formats,
    'torque_step' a torque per controller period shown as a rate [N m/s], 'kcorr' Q14 [1],
    'ratio' Q30 [1], 'stab_gain' the stabiliser gain's format [N m per rad/s], 'periods'
    controller periods shown in seconds. ``const`` names the spec constant holding its value
    (scalars; the launch tables come from ``spec["launch"]``); ``lo`` / ``hi`` name its
    calibration limits (see ``calibration.LIMITS``); ``axis`` is the member a curve is
    tabulated over.
    """

    name: str
    ctype: str
    quantity: str
    unit: str
    const: str
    lo: str
    hi: str
    doc: str
    length: str | None = None
    axis: str | None = None


CAL_MEMBERS: tuple[CalMember, ...] = (
    CalMember("launch_pedal", "int16_t", "weight", "1", "pedal", "0", "pedal_max",
              "pedal breakpoints of the launch tables, strictly increasing", length=LAUNCH_LENGTH),
    CalMember("launch_engine", "int32_t", "torque", "N m", "engine", "0", "torque_max",
              "open-loop engine torque request over the pedal", length=LAUNCH_LENGTH, axis="launch_pedal"),
    CalMember("launch_clutch", "int32_t", "torque", "N m", "clutch", "0", "torque_max",
              "open-loop clutch torque target over the pedal; the command saturates at clamp_torque",
              length=LAUNCH_LENGTH, axis="launch_pedal"),
    CalMember("pedal_on", "int32_t", "weight", "1", "PEDAL_ON", "step_weight", "pedal_max",
              "pedal at or above which a launch starts (and below which it ends in phases 1 and 4)"),
    CalMember("clutch_step", "int32_t", "torque_step", "N m/s", "CLUTCH_STEP", "step_min", "step_max",
              "clutch torque rate of phases 0, 1 and the fallback's backing off; engine request rate of phase 3"),
    CalMember("close_step", "int32_t", "torque_step", "N m/s", "CLOSE_STEP", "step_min", "step_max",
              "clutch torque rate of phase 3, closing to clamp_torque"),
    CalMember("fallback_step", "int32_t", "torque_step", "N m/s", "FALLBACK_STEP", "step_min", "step_max",
              "clutch torque rate of the fallback's closing above the stall guard plus margin"),
    CalMember("clamp_torque", "int32_t", "torque", "N m", "CLAMP_TORQUE", "step_min", "clamp_torque",
              "clutch torque once locked, and the largest clutch torque command"),
    CalMember("lock_slip", "int32_t", "speed", "rad/s", "LOCK_SLIP", "0", "speed_max",
              "slip at or below which the clutch counts as engaged (to phase 3)"),
    CalMember("stall_guard", "int32_t", "speed", "rad/s", "STALL_GUARD", "0", "speed_max",
              "engine speed estimate under which phases 1 and 2 go to the fallback"),
    CalMember("stall_margin", "int32_t", "speed", "rad/s", "STALL_MARGIN", "0", "speed_max",
              "hysteresis: the fallback closes the clutch once the engine speed is this far above the guard"),
    CalMember("fallback_ratio", "int32_t", "ratio", "1", "FALLBACK_RATIO", "0", "1",
              "fallback clutch torque over engine torque while the engine speed is under the guard"),
    CalMember("kcorr_min", "int32_t", "kcorr", "1", "KCORR_MIN", "0", "kcorr_top",
              "lower bound of the friction correction k_corr fixed at activation"),
    CalMember("kcorr_max", "int32_t", "kcorr", "1", "KCORR_MAX", "0", "kcorr_top",
              "upper bound of the friction correction k_corr fixed at activation"),
    CalMember("stab_kp", "int32_t", "stab_gain", "N m s/rad", "STAB_KP", "0", "kp_max",
              "stabiliser gain K_p = J_s / T_cl"),
    CalMember("stab_limit", "int32_t", "torque", "N m", "STAB_LIMIT", "0", "torque_max",
              "bound of the magnitude of the stabiliser's correction Gamma_stab"),
    CalMember("open_loop_timeout", "uint16_t", "periods", "s", "OPEN_LOOP_TIMEOUT", "one_period", "timeout_max",
              "time in phase 1 after which the fallback takes over"),
    CalMember("can_timeout", "uint16_t", "periods", "s", "CAN_TIMEOUT_STEPS", "can_timeout_min", "can_timeout_max",
              "time without a fresh engine frame (alive counter unmoved) that is a CAN timeout"),
    CalMember("abort_step", "int32_t", "torque_step", "N m/s", "ABORT_STEP", "step_min", "step_max",
              "clutch torque rate of an aborted launch (phase 5), opening the clutch"),
    CalMember("strategy", "uint8_t", "choice", "1", "STRATEGY", "0", "strategy_max",
              "the controller a launch runs: 0 the paper's, 1 the TDC friction observer's; taken at the start of "
              "each launch"),
)
#: The calibration struct and its global.
CAL_STRUCT, CAL_GLOBAL = "clutch_cal_t", "clutch_cal"
CAL = Struct(CAL_STRUCT, "clutch_cal.h", tuple(
    Field(m.name, m.ctype, m.doc, length=m.length) for m in CAL_MEMBERS), width=40)
