"""The float reference of every block: the algorithm as specified, in SI units.

It uses the unquantised tables and the float design, with the same structure
as the C (phases, clamps, rate limits), but none of the fixed-point formats.
The integer twin must stay within format-derived bounds of these functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gen.codegen.layout import Phase
from gen.config import Vehicle
from gen.offline.design import ControllerDesign
from gen.offline.tables import Tables


def axis_pos(x: float, lo: float, step: float, n: int) -> tuple[int, float]:
    """Cell and weight of the upper sample for x on a uniform axis, clamped to its ends."""
    pos = max(0.0, (x - lo) / step)
    i = int(np.floor(pos))
    if i > n - 2:
        return n - 2, 1.0
    return i, pos - i


def lerp(a: float, b: float, w: float) -> float:
    """a + (b - a) w."""
    return a + (b - a) * w


@dataclass(frozen=True)
class FloatCell:
    """Where (Gamma_e0 [N m], dGamma_c [N m]) falls in the grid."""

    ie: int
    ic: int
    we: float
    wc: float
    dg: float
    gcf: float


class FloatInterp:
    """Trilinear / bilinear interpolation of the exact tables, clamped at every edge."""

    def __init__(self, tab: Tables, design: ControllerDesign) -> None:
        self.tab = tab
        self.d = design
        self.ge_step = float(tab.gamma_e0[1] - tab.gamma_e0[0])
        self.dg_step = float(tab.dgamma_c[1] - tab.dgamma_c[0])

    def cell(self, gamma_e0: float, dgamma_c: float) -> FloatCell:
        """Locate (Gamma_e0, dGamma_c) [N m]."""
        t = self.tab
        ge = float(np.clip(gamma_e0, t.gamma_e0[0], t.gamma_e0[-1]))
        dg = float(np.clip(dgamma_c, t.dgamma_c[0], t.dgamma_c[-1]))
        ie, we = axis_pos(ge, float(t.gamma_e0[0]), self.ge_step, len(t.gamma_e0))
        ic, wc = axis_pos(dg, float(t.dgamma_c[0]), self.dg_step, len(t.dgamma_c))
        return FloatCell(ie, ic, we, wc, dg, self.d.cf_ratio * ge)

    def y10(self, c: FloatCell) -> float:
        """Activation slip [rad/s]."""
        v = self.tab.y10
        lo = lerp(v[c.ie, c.ic], v[c.ie, c.ic + 1], c.wc)
        hi = lerp(v[c.ie + 1, c.ic], v[c.ie + 1, c.ic + 1], c.wc)
        return float(lerp(lo, hi, c.we))

    def traj(self, c: FloatCell, k: int) -> tuple[float, float]:
        """(Gamma_c* [N m], y1* [rad/s]) at t = k T after activation.

        Over the last step [t_{N-1}, t_s) both move linearly to the end of the problem,
        Gamma_cf(Gamma_e0) and zero slip; from t_s on they hold it.
        """
        n = len(self.tab.t)
        # n + 1 time samples: the last cell [t_{N-1}, t_s) ends at the terminal state (3).
        it, wt = axis_pos(min(k, self.d.horizon_steps) * self.d.t_step_cells, 0.0, 1.0, n + 1)

        def tri(v: np.ndarray, end: float) -> float:
            def at(i: int, j: int) -> float:
                return float(lerp(v[i, j, it], v[i, j, it + 1] if it + 1 < n else end, wt))

            lo = lerp(at(c.ie, c.ic), at(c.ie, c.ic + 1), c.wc)
            hi = lerp(at(c.ie + 1, c.ic), at(c.ie + 1, c.ic + 1), c.wc)
            return float(lerp(lo, hi, c.we))

        return tri(self.tab.gamma_c_opt, c.gcf), tri(self.tab.y1_opt, 0.0)


@dataclass
class FloatObserver:
    """Theorem 1 observer state at t - tau_0: engine speed [rad/s], clutch torque [N m]."""

    omega_hat: float = 0.0
    gamma_c_hat: float = 0.0


def observer_step(d: ControllerDesign, o: FloatObserver, omega_bar: float, gamma_e_bar: float) -> None:
    """x+ = x + M (m - x): exact ZOH of the observer over one period."""
    M = d.observer.M
    e_w = omega_bar - o.omega_hat
    e_g = gamma_e_bar - o.gamma_c_hat
    o.omega_hat += float(M[0, 0] * e_w + M[0, 1] * e_g)
    o.gamma_c_hat += float(M[1, 0] * e_w + M[1, 1] * e_g)


def predict(d: ControllerDesign, o: FloatObserver, gamma_e_bar_delayed: float) -> float:
    """omega_hat(t) = omega_hat(t - tau_0) + tau_0 / J_e (Gamma_e_bar - Gamma_c_hat) [rad/s]."""
    return o.omega_hat + d.pred_gain * (gamma_e_bar_delayed - o.gamma_c_hat)


def stab(d: ControllerDesign, y1: float, y1_ref: float) -> float:
    """Gamma_stab = K_p (y1 - y1*) limited to +-limit [N m]."""
    return float(np.clip(d.kp * (y1 - y1_ref), -d.stab_limit, d.stab_limit))


def toward(x: float, target: float, step: float) -> float:
    """x moved towards target by at most step."""
    return min(x + step, target) if x < target else max(x - step, target)


@dataclass
class FloatCtrl:
    """The supervisor's state, SI units."""

    obs: FloatObserver = field(default_factory=FloatObserver)
    line: list[float] = field(default_factory=list)
    cell: FloatCell | None = None
    clutch_cmd: float = 0.0
    engine_cmd: float = 0.0
    gamma_e0: float = 0.0
    k_corr: float = 1.0
    slip_ref: float = 0.0
    k: int = 0
    phase: int = Phase.IDLE
    can_counter: int | None = None  # alive counter of the last fresh frame (None: none since init)
    can_speed: float = 0.0  # engine speed of the last fresh frame [rad/s]
    can_torque: float = 0.0  # engine torque estimate of the last fresh frame [N m]
    can_age: int = 0  # controller periods since the last fresh frame
    can_lost: int = 0  # frames lost (alive counter skips), saturating at 65535


#: The engine frames' alive counter counts modulo 16 (4 bits).
COUNTER_MODULO = 16


class ReferenceController:
    """The whole controller in floating point: clutch_ctrl_step as specified."""

    def __init__(self, veh: Vehicle, tab: Tables, design: ControllerDesign) -> None:
        self.veh = veh
        self.d = design
        self.interp = FloatInterp(tab, design)
        self.state = self.init()

    def init(self) -> FloatCtrl:
        """A fresh state (clutch_ctrl_init)."""
        return FloatCtrl(line=[0.0] * self.d.delay_steps)

    def launch(self, pedal: float, values: tuple[float, ...]) -> float:
        """Open-loop launch table over the pedal [N m]."""
        return float(np.interp(pedal, self.d.launch_pedal, values))

    def abort(self) -> None:
        """clutch_ctrl_abort: phase 5 from the next step on, until init."""
        self.state.phase = Phase.ABORTED

    def timed_out(self) -> bool:
        """No fresh engine frame for can.timeout [s]."""
        return self.state.can_age * self.d.period >= self.d.can_timeout - 1e-9

    def _receive(self, raw_counter: float, speed: float, torque: float) -> None:
        """Take the frame when the alive counter moved (mod 16); a skip of d counts d - 1 lost frames."""
        s = self.state
        counter = int(raw_counter) % COUNTER_MODULO
        moved = None if s.can_counter is None else (counter - s.can_counter) % COUNTER_MODULO
        if moved is None or moved != 0:
            s.can_lost = min(s.can_lost + (0 if moved is None else moved - 1), 2**16 - 1)
            s.can_counter, s.can_speed, s.can_torque, s.can_age = counter, speed, torque, 0
        else:
            s.can_age = min(s.can_age + 1, 2**16 - 1)

    def step(self, pedal: float, engine_speed_can: float, engine_torque_can: float,
             gearbox_speed: float, engine_frame_counter: float) -> dict[str, float]:
        """One controller period from physical inputs to physical outputs (the counter a whole number)."""
        d, s = self.d, self.state
        pedal = float(np.clip(pedal, 0.0, 1.0))
        self._receive(engine_frame_counter, engine_speed_can, engine_torque_can)
        engine_speed_can, engine_torque_can = s.can_speed, s.can_torque
        if d.delay_steps > 0:
            s.line.append(engine_torque_can)
            gamma_e_bar = s.line.pop(0)
        else:
            gamma_e_bar = engine_torque_can
        if s.phase == Phase.IDLE and s.clutch_cmd == 0.0:
            # Clutch open: Gamma_c = 0 and the delayed engine speed is the measurement.
            s.obs.omega_hat, s.obs.gamma_c_hat = engine_speed_can, 0.0
        omega_pred = self.engine_speed_now(engine_speed_can, gamma_e_bar)
        y1 = omega_pred - gearbox_speed
        s.slip_ref = 0.0
        self.omega_pred = omega_pred
        released = pedal < d.pedal_on
        if s.phase in (Phase.OPEN_LOOP, Phase.FALLBACK) and released:
            self._idle(pedal, y1)
        elif s.phase in (Phase.OPEN_LOOP, Phase.OPTIMAL) and self.timed_out():
            self._fallback(pedal, y1)  # no engine speed: the no-stall branch
        else:
            {Phase.OPEN_LOOP: self._open_loop, Phase.OPTIMAL: self._optimal, Phase.LOCKED: self._locked_p,
             Phase.FALLBACK: self._fallback, Phase.IDLE: self._idle, Phase.ABORTED: self._aborted,
             }[Phase(s.phase)](pedal, y1)
        active = s.phase not in (Phase.IDLE, Phase.ABORTED) and not (s.phase == Phase.LOCKED and released)
        return {
            "clutch_torque_cmd": s.clutch_cmd, "engine_torque_cmd": s.engine_cmd,
            "engine_speed_pred": omega_pred, "clutch_torque_est": s.obs.gamma_c_hat,
            "slip_ref": s.slip_ref, "phase": s.phase, "engine_torque_request_active": int(active),
            "can_frames_lost": s.can_lost,
        }

    def engine_speed_now(self, engine_speed_can: float, gamma_e_bar: float) -> float:
        """The observer's period on the held CAN speed [rad/s] and Gamma_e_bar(t - tau_0) [N m], then the
        predictor's engine speed now [rad/s]."""
        observer_step(self.d, self.state.obs, engine_speed_can, gamma_e_bar)
        return predict(self.d, self.state.obs, gamma_e_bar)

    def _aborted(self, pedal: float, y1: float) -> None:
        """Phase 5: the clutch opens at the abort rate; no engine request."""
        s, d = self.state, self.d
        s.phase = Phase.ABORTED
        s.engine_cmd = 0.0
        s.clutch_cmd = toward(s.clutch_cmd, 0.0, d.abort_rate * d.period)

    def _idle(self, pedal: float, y1: float) -> None:
        s, d = self.state, self.d
        if pedal >= d.pedal_on:
            s.k = 0
            (self._fallback if self.timed_out() else self._open_loop)(pedal, y1)
        else:
            s.phase = Phase.IDLE
            s.engine_cmd = 0.0
            s.clutch_cmd = toward(s.clutch_cmd, 0.0, d.clutch_rate * d.period)

    def switch_torque(self) -> float:
        """The clutch torque estimate the switch plans from [N m]: the observer's Gamma_c_hat."""
        return self.state.obs.gamma_c_hat

    def switch_slip(self, y1: float) -> float:
        """The slip [rad/s] the switch compares with y10: the paper's, as it is."""
        return y1

    def _open_loop(self, pedal: float, y1: float) -> None:
        s, d = self.state, self.d
        gamma_e = self.launch(pedal, d.launch_engine)
        target = self.launch(pedal, d.launch_clutch)
        dg = self.switch_torque() - d.cf_ratio * gamma_e
        s.phase = Phase.OPEN_LOOP
        s.engine_cmd = gamma_e
        s.clutch_cmd = toward(s.clutch_cmd, target, d.clutch_rate * d.period)
        s.k += 1
        if y1 <= self.veh.controller.lock_slip:
            self._locked(pedal)
        elif self.omega_pred < d.stall_guard or s.k * d.period > d.open_loop_timeout + 1e-9:
            self._fallback(pedal, y1)
        elif self.excess_enough(dg):
            cell = self.interp.cell(gamma_e, dg)
            if self.switch_slip(y1) <= self.interp.y10(cell):
                s.cell = cell
                s.gamma_e0 = gamma_e
                est = self.switch_torque()
                s.k_corr = d.k_corr_max if est <= 0 else float(np.clip(s.clutch_cmd / est, d.k_corr_min, d.k_corr_max))
                s.k = 0
                s.phase = Phase.OPTIMAL  # the trajectory starts with the next period

    def excess_enough(self, dg: float) -> bool:
        """Whether the switch may plan from the clutch torque's excess over Gamma_cf [N m]: inside the grid."""
        return dg >= self.veh.grid.dgamma_c.min

    def _optimal(self, pedal: float, y1: float) -> None:
        s, d = self.state, self.d
        if s.k >= d.horizon_steps or s.cell is None:
            self._locked(pedal)
            return
        if self.omega_pred < d.stall_guard:
            self._fallback(pedal, y1)
            return
        gamma_c_ref, y1_ref = self.interp.traj(s.cell, s.k)
        cmd = s.k_corr * gamma_c_ref + stab(d, y1, y1_ref)
        s.clutch_cmd = float(np.clip(cmd, 0.0, d.clamp_torque))
        s.engine_cmd = s.gamma_e0
        s.slip_ref = y1_ref
        s.k += 1

    def _fallback(self, pedal: float, y1: float) -> None:
        """Phase 4: back off under the stall guard (or after a CAN timeout, the speed unknown), close slowly
        above it plus the margin, hold between; lock-up on the slip unless timed out."""
        s, d = self.state, self.d
        timed_out = self.timed_out()
        s.phase = Phase.FALLBACK
        gamma_e = self.launch(pedal, d.launch_engine)
        s.engine_cmd = gamma_e
        if y1 <= self.veh.controller.lock_slip and not timed_out:
            self._locked(pedal)  # one rate limit in the switch period
        elif timed_out or self.omega_pred < d.stall_guard:
            s.clutch_cmd = toward(s.clutch_cmd, d.fallback_ratio * gamma_e, d.clutch_rate * d.period)
        elif self.omega_pred > d.stall_guard + d.stall_margin:
            s.clutch_cmd = toward(s.clutch_cmd, d.clamp_torque, d.fallback_rate * d.period)

    def _locked_p(self, pedal: float, y1: float) -> None:
        self._locked(pedal)

    def _locked(self, pedal: float) -> None:
        s, d = self.state, self.d
        s.phase = Phase.LOCKED
        s.clutch_cmd = toward(s.clutch_cmd, d.clamp_torque, d.close_rate * d.period)
        request = self.launch(pedal, d.launch_engine) if pedal >= d.pedal_on else 0.0
        s.engine_cmd = toward(s.engine_cmd, request, d.clutch_rate * d.period)
