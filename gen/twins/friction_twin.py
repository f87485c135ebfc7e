"""The integer twin of the TDC strategy: the friction observer block (``clutch_friction.c``) and the
supervisor's TDC helpers of ``clutch_ctrl.c`` (tdc_period, lock_step, gentle_close), operation for operation.

:class:`gen.twins.twin.Twin` holds one :class:`FrictionTwin` (``fr``) and one :class:`TdcTwin` (``tdc``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

from gen.codegen.fixedpoint import sat, shr_rnd
from gen.codegen.layout import Phase
from gen.codegen.spectypes import Spec
from gen.twins import fixed

if TYPE_CHECKING:
    from gen.twins.state import Ctrl
    from gen.twins.twin import Twin


@dataclass
class Friction:
    """Twin of clutch_friction_t (:data:`gen.codegen.layout.FRICTION`)."""

    omega_hat: int = 0
    f_hat: int = 0
    a_hat: int = 0
    win_u: list[int] = field(default_factory=list)
    win_s: list[int] = field(default_factory=list)
    sum_u: int = 0
    sum_s: int = 0
    b_acc: int = 0
    a_mask: int = 0
    head: int = 0
    m: int = 0
    b_valid: int = 0


def _unseen(name: str, value: int) -> None:
    """No range probe: the intermediate is not recorded."""


class SampleInstant(NamedTuple):
    """A sample's view of the friction state (:meth:`FrictionTwin.at_instant`), integers of the C's formats:
    f_hat and B clamped, the speed now, the estimate at the sample's instant, b, whether f may move, and m."""

    f: int
    ss: int
    w: int
    w_j: int
    b: int
    moves: bool
    m: int


class FrictionTwin:
    """The friction observer block (``clutch_friction.c``) as integer Python, operation for operation."""

    def __init__(self, spec: Spec) -> None:
        self.c = {name: item["value"] for name, item in spec["consts"].items()}
        friction = spec["friction"]
        self.n = friction["n"]
        self.k_w, self.g_f = friction["k_w"], friction["g_f"]
        self.see: Callable[[str, int], None] = _unseen  # the range probe's hook (gen.checks.ranges)

    def reset(self, fr: Friction, omega_meas: int) -> None:
        """Twin of clutch_friction_reset."""
        c = self.c
        fr.omega_hat = sat(omega_meas, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        fr.f_hat, fr.a_hat = c["FRIC_ONE"], 0
        fr.win_u, fr.win_s = [0] * self.n, [0] * self.n
        fr.sum_u = fr.sum_s = fr.b_acc = fr.a_mask = fr.head = fr.m = fr.b_valid = 0

    def propagate(self, fr: Friction, command: int, gamma_e_bar: int) -> None:
        """Twin of clutch_friction_propagate."""
        c = self.c
        tsm = c["TORQUE_STATE_MAX"]
        cmd = sat(command, 0, tsm)
        a0 = sat(fr.a_hat, 0, tsm)
        ge = sat(gamma_e_bar, c["TORQUE_STATE_MIN"], tsm)
        f = sat(fr.f_hat, c["FRIC_F_MIN"], c["FRIC_F_MAX"])
        h = fr.head if fr.head < self.n else 0
        a = a0 + fixed.cf_gain(cmd - a0, c["FRIC_ACT"], c["FRIC_ACT_SHIFT"])
        self.see("fric_a_sum", a)
        a = sat(a, 0, tsm)
        ds = (fixed.cf_gain(cmd, c["FRIC_T_JE"], c["FRIC_T_JE_SHIFT"])
              + fixed.cf_gain(a0 - cmd, c["FRIC_LAG_JE"], c["FRIC_LAG_JE_SHIFT"]))
        self.see("fric_ds_sum", ds)
        ds = sat(ds, -c["FRIC_S_MAX"], c["FRIC_S_MAX"])
        du = sat(fixed.cf_gain(ge, c["FRIC_T_JE"], c["FRIC_T_JE_SHIFT"]), -c["FRIC_U_MAX"], c["FRIC_U_MAX"])
        self.see("fric_f_times_ds", f * ds)
        w = sat(fr.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"]) + du - shr_rnd(f * ds, 14)
        su = (sat(fr.sum_u, -c["FRIC_SUM_U_MAX"], c["FRIC_SUM_U_MAX"]) + du
              - sat(fr.win_u[h], -c["FRIC_U_MAX"], c["FRIC_U_MAX"]))
        ss = (sat(fr.sum_s, -c["FRIC_SUM_S_MAX"], c["FRIC_SUM_S_MAX"]) + ds
              - sat(fr.win_s[h], -c["FRIC_S_MAX"], c["FRIC_S_MAX"]))
        b = sat(fr.b_acc, -c["FRIC_B_CAP"], c["FRIC_B_CAP"]) + ds
        for name, value in (("fric_w_sum", w), ("fric_su_sum", su), ("fric_ss_sum", ss), ("fric_b_sum", b)):
            self.see(name, value)
        fr.omega_hat = sat(w, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        fr.sum_u = sat(su, -c["FRIC_SUM_U_MAX"], c["FRIC_SUM_U_MAX"])
        fr.sum_s = sat(ss, -c["FRIC_SUM_S_MAX"], c["FRIC_SUM_S_MAX"])
        fr.win_u[h], fr.win_s[h] = du, ds
        fr.head = h + 1 if h + 1 < self.n else 0
        if b >= c["FRIC_B_CAP"] or b <= -c["FRIC_B_CAP"]:
            fr.b_valid = 0
        fr.b_acc = sat(b, -c["FRIC_B_CAP"], c["FRIC_B_CAP"])
        fr.a_mask = ((fr.a_mask & (c["FRIC_MASK"] >> 1)) << 1) | int(a >= c["FRIC_A_MIN"])
        fr.a_hat = a

    def step(self, e: int, g: int, b: int) -> int:
        """Twin of friction_step: |g e| / (2 b) with the sign of e, saturating at 2^FRIC_STEP_BITS - 1."""
        bits = self.c["FRIC_STEP_BITS"]
        self.see("fric_g_times_e", g * e)
        self.see("fric_step_part", (2 * b) << bits)
        q = fixed.cf_udiv64_sat(abs(g * e), 2 * b, bits)
        return q if e >= 0 else -q

    def at_instant(self, fr: Friction) -> SampleInstant:
        """What clutch_friction_sample reads of the state before its update: the estimate at the sample's
        instant and whether f may move (the a_mask bit of that instant, a valid interval, b > 0)."""
        c = self.c
        f = sat(fr.f_hat, c["FRIC_F_MIN"], c["FRIC_F_MAX"])
        su = sat(fr.sum_u, -c["FRIC_SUM_U_MAX"], c["FRIC_SUM_U_MAX"])
        ss = sat(fr.sum_s, -c["FRIC_SUM_S_MAX"], c["FRIC_SUM_S_MAX"])
        w = sat(fr.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        self.see("fric_omega_j", w - su + shr_rnd(f * ss, 14))
        w_j = sat(w - su + shr_rnd(f * ss, 14), c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        b = sat(fr.b_acc, -c["FRIC_B_CAP"], c["FRIC_B_CAP"]) - ss
        moves = bool(fr.a_mask & c["FRIC_BIT_J"]) and fr.b_valid != 0 and b > 0
        return SampleInstant(f, ss, w, w_j, b, moves, min(fr.m, c["FRIC_M_LAST"]))

    def sample(self, fr: Friction, omega_meas: int) -> None:
        """Twin of clutch_friction_sample."""
        c = self.c
        f, ss, w, w_j, b, moves, m = self.at_instant(fr)
        e = sat(omega_meas, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"]) - w_j
        self.see("fric_e", e)
        self.see("fric_b", b)
        dw, df = e, 0
        if moves:
            df = sat(f - self.step(e, self.g_f[m], b), c["FRIC_F_MIN"], c["FRIC_F_MAX"]) - f
            dw = shr_rnd(self.k_w[m] * e, 15)
            fr.m = min(m + 1, c["FRIC_M_LAST"])
        fr.f_hat = f + df
        self.see("fric_omega_new", w + dw - shr_rnd(df * ss, 14))
        fr.omega_hat = sat(w + dw - shr_rnd(df * ss, 14), c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        fr.b_acc = ss
        fr.b_valid = 1

    @staticmethod
    def skip(fr: Friction) -> None:
        """Twin of clutch_friction_skip."""
        fr.b_valid = 0


class TdcTwin:
    """The supervisor's TDC helpers, on the base twin ``t`` (its constants, inputs and launch tables)."""

    def __init__(self, t: Twin) -> None:
        self.t = t

    def is_tdc(self, s: Ctrl) -> bool:
        """Twin of is_tdc."""
        return s.strategy == self.t.c["STRATEGY_TDC"]

    def gentle_on(self, s: Ctrl) -> bool:
        """Twin of gentle_on: the gentle close may run (set at the switch, phase 2 or 3)."""
        return s.gentle != 0 and s.phase in (Phase.OPTIMAL, Phase.LOCKED)

    def fric_phase(self, s: Ctrl) -> bool:
        """Twin of fric_phase: the TDC strategy's open loop, optimal phase and gentle close."""
        return self.is_tdc(s) and (s.phase in (Phase.OPEN_LOOP, Phase.OPTIMAL) or self.gentle_on(s))

    def fric_f(self, s: Ctrl) -> int:
        """Twin of fric_f."""
        return sat(s.fric.f_hat, self.t.c["FRIC_F_MIN"], self.t.c["FRIC_F_MAX"])

    def k_corr_inv(self, f: int) -> int:
        """Twin of k_corr_inv: floor(2^28 / f) (f > 0), limited to the calibration's."""
        c = self.t.c
        return sat(fixed.cf_udiv_sat(c["KCORR_INV_NUM"], f, 16), c["KCORR_MIN"], c["KCORR_MAX"])

    def fric_torque(self, s: Ctrl) -> int:
        """Twin of fric_torque: f_hat a_hat."""
        c = self.t.c
        a = sat(s.fric.a_hat, 0, c["TORQUE_STATE_MAX"])
        return sat(shr_rnd(self.fric_f(s) * a, 14), c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])

    def torque_in(self, raw: int) -> int:
        """Twin of torque_in."""
        return self.t._input("engine_torque_can", raw) * self.t.c["IN_TORQUE_SCALE"]

    def can_torque(self, s: Ctrl) -> int:
        """Twin of can_torque."""
        return self.torque_in(s.can_torque)

    def carried_torque(self, gamma_e_bar: int, k_corr: int) -> int:
        """Twin of carried_torque: cf Gamma_e_bar k_corr."""
        c = self.t.c
        return shr_rnd(fixed.cf_gain(gamma_e_bar, c["CF_RATIO"], c["CF_RATIO_SHIFT"]) * k_corr, 14)

    def lock_step(self, s: Ctrl, y: int, left: int) -> int:
        """Twin of lock_step: the gentle close's torque step of one period, ``left`` periods of it left."""
        c = self.t.c
        oldest = s.gearbox_head if s.gearbox_head < self.t.rate_n else 0
        newest = self.t.rate_n - 1 if oldest == 0 else oldest - 1
        dg = (self.t._input("gearbox_speed", s.gearbox[newest])
              - self.t._input("gearbox_speed", s.gearbox[oldest])) * c["IN_SPEED_SCALE"]
        v_model = fixed.cf_gain(self.can_torque(s) - self.fric_torque(s), c["FRIC_T_JE"], c["FRIC_T_JE_SHIFT"])
        v = sat(v_model - fixed.cf_gain(dg, c["RATE_INV"], c["RATE_INV_SHIFT"]), -c["GENTLE_V_MAX"], c["GENTLE_V_MAX"])
        hidden = (c["GENTLE_HIDDEN"] if -c["LOCK_STEP"] <= v <= c["LOCK_STEP"] else -c["GENTLE_HIDDEN"])
        y_plan = sat(y + hidden, c["GENTLE_SLIP"] + 1, fixed.INT32_MAX)
        # 2 y_plan over the periods left; plus v, the lock rate per period that locks y_plan within them
        shift = c["GENTLE_NEED_SHIFT"]
        need = fixed.cf_udiv_sat((2 * y_plan) >> shift, max(left, 1), c["GENTLE_NEED_BITS"]) << shift
        a_plan = sat(need + v, c["LOCK_STEP"], c["GENTLE_V_MAX"])
        num = a_plan * a_plan - v * v
        rem = shr_rnd(abs(num), c["GENTLE_SHIFT"]) * c["GENTLE_K"]
        see = self.t.fr.see
        see("gentle_v", v)
        see("gentle_need", need + v)
        see("gentle_num", num)
        see("gentle_dividend", rem)
        bits, top = c["GENTLE_BITS"], c["GENTLE_STEP_MAX"]
        see("gentle_part", y_plan << bits)
        q = fixed.cf_udiv64_sat(rem, y_plan, bits)
        step = min(q, top)
        return step if num >= 0 or v > 0 else -step

    def gentle_close(self, s: Ctrl, pedal: int, y1_fric: int) -> bool:
        """Twin of gentle_close: True when it ran."""
        c = self.t.c
        if not (self.is_tdc(s) and self.gentle_on(s) and y1_fric + c["GENTLE_HIDDEN"] > c["GENTLE_SLIP"]
                and s.gentle_k < c["GENTLE_STEPS"] and s.gearbox_n >= self.t.rate_n):
            return False
        k_corr = sat(s.k_corr, c["KCORR_MIN"], c["KCORR_MAX"])
        carried = self.carried_torque(self.can_torque(s), k_corr)
        hold = sat(carried, 0, s.clutch_cmd)
        request = self.t.launch_lookup(pedal, "engine") if pedal >= c["PEDAL_ON"] else 0
        left = c["GENTLE_STEPS"] - s.gentle_k
        s.gentle_k = (s.gentle_k + 1) & 0xFFFF
        s.phase = Phase.LOCKED
        follow = carried - self.carried_torque(self.torque_in(s.torque_last), k_corr)
        s.clutch_cmd = sat(s.clutch_cmd + self.lock_step(s, y1_fric, left) + follow, hold, c["CLAMP_TORQUE"])
        s.engine_cmd = self.t.toward(s.engine_cmd, request, c["CLUTCH_STEP"])
        return True

    def period(self, s: Ctrl, inp: dict[str, int], open_idle: bool) -> None:
        """Twin of tdc_period."""
        c = self.t.c
        moved = self.t.frames_moved(s, inp["engine_frame_counter"])
        planning = s.phase == Phase.OPTIMAL and s.k < c["HORIZON_STEPS"]
        known = s.can_counter <= c["CAN_COUNTER_MASK"]
        closing = not planning and self.gentle_on(s)
        value = self.t._input("engine_speed_can", inp["engine_speed_can"])
        h = s.gearbox_head if s.gearbox_head < self.t.rate_n else 0
        s.gearbox[h] = self.t._input("gearbox_speed", inp["gearbox_speed"])
        s.gearbox_head = h + 1 if h + 1 < self.t.rate_n else 0
        s.gearbox_n = min(s.gearbox_n + 1, self.t.rate_n)
        self.t.fr.propagate(s.fric, s.clutch_cmd, self.can_torque(s))
        if open_idle:
            self.t.fr.reset(s.fric, value * c["IN_SPEED_SCALE"])
            s.fric_value = value
        elif known and moved > 1:
            self.t.fr.skip(s.fric)
            s.fric_value = value
        elif known and moved == 1 and value != s.fric_value and (s.phase == Phase.OPEN_LOOP or planning or closing):
            if closing:
                self.t.fr.skip(s.fric)  # the gentle close: a new interval, the sample sets the speed alone
            self.t.fr.sample(s.fric, value * c["IN_SPEED_SCALE"])
            s.fric_value = value
        if planning:
            s.k_corr = self.k_corr_inv(self.fric_f(s))  # meets each sample in its own period
