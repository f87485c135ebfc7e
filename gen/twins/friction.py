"""The float form of issue 9's candidate controller: the TDC friction observer and the gentle close.

The generated C runs it as the ``tdc`` strategy (``controller.strategy``, clutch_cal.strategy;
integer twin in :mod:`gen.twins.twin`); the simulator runs this float form as the
``python`` controller of a vehicle whose strategy is ``tdc``. It is the float reference controller of
:mod:`gen.twins.reference` with these changes:

* In phases 1 and 2 and the gentle close the slip is the friction observer's current engine speed
  estimate (the schedule and its model are in :mod:`gen.offline.friction`) minus the
  gearbox speed, instead of the paper's tau_0 predictor; the engine speed output of these
  phases and the stall guard's speed are that estimate, and the paper's observer rests, held
  at the held CAN speed and f_hat a (its clutch torque estimate output). In the other phases
  the paper's observer and predictor run from there: they feed the fallback and the clutch
  torque estimate output.
* At the switch the cell's dGamma_c is f_hat a - Gamma_cf with a the command through the
  nominal actuator lag (one time base, now), and the slip compared with y10 is the slip at t_0:
  the trajectory's first sample acts in the period after the switch, so the slip is taken on by
  the change it made over the last period, 2 y1 - y1_last. From the switch on k_corr = 1 / f_hat, since the
  samples of phase 2 go on refining f_hat; it is refreshed in each period of phase 2 that takes no
  sample (the C's periods then carry one long division at most); and the command leads the
  planned torque by the actuator lag tau_a (a first-order lag delays a ramp by tau_a),
  while the slip is compared with y1* of the present period.
* After the horizon, while the slip the estimate can hide, y + b, is above
  y_g = J_s a_lock^2 / (2 r_close) (under it the paper's close, which on the gentle ramp's own
  path locks at no more than sqrt(2) a_lock), the clutch torque moves at the ramp r that locks
  at the slip rate a_lock = LOCK_RATE. b is the engine speed samples' error level
  (``observer.speed_noise``): the gearbox speed is measured here, so the slip estimate is no
  better than the engine speed's.
  In the slow model J_s y1'' = -r, so from a slip y with rate v the slip rate falls
  linearly to -a_lock over t = 2 y / (a_lock - v), which takes r = J_s (a_lock^2 - v^2) / (2 y)
  (:func:`lock_ramp`). The ramp is planned for the slip within +-b that locks hardest under
  it: y + b while |v| <= a_lock, max(y - b, y_g) when the slip falls faster (then r is
  negative, the clutch opens). It never opens below cf Gamma_e_bar k_corr (k_corr = 1 / f_hat
  of the last optimal period), the torque a locked driveline carries, and follows that torque's
  change from one period to the next (the phase raises the engine torque toward the driver's
  request, which would slip a clutch locked at a gentle ramp); the ramp is bounded by +-r_close.
  v is the observer's engine acceleration (Gamma_e_bar - f_hat a) / J_e minus the gearbox speed's
  change over the last tau_a (centred tau_a / 2 back: the two halves of v are not of quite
  the same instant). At most GENTLE_MAX, then the paper's close. From (y, v) that ramp takes
  2 y / (a_lock - v); when that is longer than the gentle close has left, T_left, the ramp locks at
  a = 2 y / T_left + v instead, the gentlest rate that reaches zero slip within it.
* In the gentle close the friction observer goes on taking the engine speed samples, each as a new
  interval: the sample sets the speed at its instant and f_hat stays. On the model alone the estimate
  would drift with f_hat's error times the clutch torque (over J_e), which grows through the close; a
  sample bounds the error by the samples' own, b. The paper's observer rests there as in phases 1
  and 2, and takes over with the paper's close.
"""

from __future__ import annotations

from gen.codegen.layout import Phase
from gen.config import Vehicle
from gen.offline.design import ControllerDesign
from gen.offline.friction import A_MIN, GENTLE_MAX, LOCK_RATE, M_LAST, FrictionSchedule
from gen.offline.tables import Tables
from gen.twins.reference import COUNTER_MODULO, ReferenceController, stab, toward


def lock_ramp(slip: float, slip_rate: float, J_s: float, lock_rate: float = LOCK_RATE) -> float:
    """Clutch torque ramp [N m/s] that brings a slip [rad/s] moving at ``slip_rate`` [rad/s^2, < 0
    when closing] to zero at -``lock_rate`` in the slow model J_s y1'' = -ramp (J_s [kg m^2]).

    From (y, v) a constant ramp r reaches zero at the rate -sqrt(v^2 + 2 r y / J_s), so
    r = J_s (a^2 - v^2) / (2 y). It is negative (the clutch opens) when the slip falls faster
    than a. A slip rising faster than a cannot lock at a under any ramp: there the ramp is
    J_s (v^2 - a^2) / (2 y), still closing (opening would only speed the rise), and the lock
    comes at sqrt(2 v^2 - a^2).
    """
    ramp = J_s * (lock_rate ** 2 - slip_rate ** 2) / (2.0 * slip)
    return abs(ramp) if slip_rate > 0.0 else ramp


class FrictionObserver:
    """omega_hat now [rad/s] and f_hat [1], from the held CAN values and the unit's own command.

    A history of the last ``meas_steps + 1`` periods keeps omega_hat, S = int a dt / J_e
    [rad/s per unit f] and a [N m], so that each new speed value is compared with the
    estimate of its own TDC instant, f is held when a was under A_MIN at that instant,
    and the correction is carried forward to every later entry.
    """

    def __init__(self, veh: Vehicle, sched: FrictionSchedule) -> None:
        self.sched = sched
        self.J_e = veh.driveline.J_e
        self.T = veh.controller.period
        self.reset(0.0)

    def reset(self, omega: float) -> None:
        """Clutch open at rest: the speed is the measurement, f its prior 1."""
        n = self.sched.meas_steps + 1
        self.omega, self.f, self.m, self.a, self.S = omega, 1.0, 0, 0.0, 0.0
        self.hist_omega = [omega] * n
        self.hist_S = [0.0] * n
        self.hist_a = [0.0] * n
        self.S_prev: float | None = None  # S at the last sample's TDC (None: the next sample only resets)

    def propagate(self, command: float, gamma_e_bar: float) -> None:
        """One period under the held command [N m] and CAN torque [N m]: exact ZOH of the actuator lag."""
        s = self.sched
        a0 = self.a
        int_a = command * self.T + (a0 - command) * s.act_lag * (1.0 - s.act_decay)  # [N m s]
        self.a = a0 * s.act_decay + command * (1.0 - s.act_decay)
        self.omega += (gamma_e_bar * self.T - self.f * int_a) / self.J_e
        self.S += int_a / self.J_e
        self.hist_omega = [*self.hist_omega[1:], self.omega]
        self.hist_S = [*self.hist_S[1:], self.S]
        self.hist_a = [*self.hist_a[1:], self.a]

    def sample(self, omega_meas: float) -> None:
        """A new TDC value [rad/s]: correct its instant, then every later estimate."""
        s = self.sched
        e = omega_meas - self.hist_omega[0]
        S_j = self.hist_S[0]
        if self.hist_a[0] < A_MIN or self.S_prev is None or S_j - self.S_prev <= 0.0:
            dw, df = e, 0.0  # nothing to say about f: take the speed
        else:
            m = min(self.m, M_LAST)
            f_new = min(max(self.f - s.g_f[m] * e / (S_j - self.S_prev), s.f_min), s.f_max)
            dw, df = s.k_w[m] * e, f_new - self.f
            self.m += 1
        self.S_prev = S_j
        self.f += df
        self.hist_omega = [w + dw - df * (S - S_j) for w, S in zip(self.hist_omega, self.hist_S, strict=True)]
        self.omega = self.hist_omega[-1]

    def skip(self) -> None:
        """Frames were lost: the next value's TDC can lie anywhere in the unseen span."""
        self.S_prev = None


class FrictionController(ReferenceController):
    """The float reference with the friction observer in phases 1 and 2 and the gentle close."""

    def __init__(self, veh: Vehicle, tab: Tables, design: ControllerDesign,
                 sched: FrictionSchedule | None = None) -> None:
        super().__init__(veh, tab, design)
        self.friction = FrictionObserver(veh, sched if sched is not None else design.friction)
        self.last_counter: int | None = None
        self.last_value: float | None = None
        self.gentle_time = 0.0  # time spent in the gentle close [s]
        self.gentle = False  # the gentle close may run (set at the switch)
        self.y1_now = 0.0
        self.y1_last = 0.0  # the slip of the last period [rad/s] (the C's y1_last, 0 from init)
        self.torque_last = 0.0  # the last period's CAN engine torque [N m] (the C's torque_last, 0 from init)
        # The nominal actuator lag in periods: the command's lead in phase 2, and the span of the
        # gearbox speeds [rad/s] the gentle close differentiates (at least one period).
        self.lag_steps = round(self.friction.sched.act_lag / design.period)
        self.rate_steps = max(1, self.lag_steps)
        self.gearbox_hist: list[float] = []

    def step(self, pedal: float, engine_speed_can: float, engine_torque_can: float,
             gearbox_speed: float, engine_frame_counter: float) -> dict[str, float]:
        """The friction observer's period, then the reference controller's."""
        s, o = self.state, self.friction
        self.gearbox_hist = [*self.gearbox_hist, gearbox_speed][-(self.rate_steps + 1):]
        o.propagate(s.clutch_cmd, s.can_torque)
        counter = int(engine_frame_counter) % COUNTER_MODULO
        moved = None if self.last_counter is None else (counter - self.last_counter) % COUNTER_MODULO
        self.last_counter = counter
        # Phase 2 up to the horizon: the period that reaches it starts the gentle close (samples: the speed alone).
        planning = s.phase == Phase.OPTIMAL and s.k < self.d.horizon_steps
        closing = not planning and self.gentle_on()
        if (s.phase == Phase.IDLE and s.clutch_cmd == 0.0) or self.last_value is None:
            o.reset(engine_speed_can)
            self.last_value = engine_speed_can
        elif moved is not None and moved > 1:
            o.skip()
            self.last_value = engine_speed_can
        elif moved == 1 and engine_speed_can != self.last_value and (s.phase == Phase.OPEN_LOOP or planning or closing):
            if closing:
                # The gentle close: each new value sets the speed at its instant, f held (a new interval), so that
                # the estimate stays within the samples' error of the engine speed instead of drifting with f_hat.
                o.skip()
            o.sample(engine_speed_can)
            self.last_value = engine_speed_can
        if planning:
            self.follow_friction()  # in the period of the sample that moved f_hat, and every other
        self.y1_now = o.omega - gearbox_speed
        out = super().step(pedal, engine_speed_can, engine_torque_can, gearbox_speed, engine_frame_counter)
        self.y1_last = self.y1_now
        self.torque_last = s.can_torque
        if self.fric_phase():
            out["engine_speed_pred"] = o.omega  # the estimate the slip of these phases is made of
        return out

    def engine_speed_now(self, engine_speed_can: float, gamma_e_bar: float) -> float:
        """In phases 1 and 2 and the gentle close the friction observer's speed [rad/s] (the stall guard's too), the
        paper's observer resting at the held CAN speed and f_hat a [N m]; in the others the paper's observer and
        predictor."""
        s, o = self.state, self.friction
        if self.fric_phase():
            s.obs.omega_hat, s.obs.gamma_c_hat = engine_speed_can, o.f * o.a
            return o.omega
        return super().engine_speed_now(engine_speed_can, gamma_e_bar)

    def gentle_on(self) -> bool:
        """The gentle close may run: set at the switch, in phase 2 or 3, until the paper's close takes over."""
        return self.gentle and self.state.phase in (Phase.OPTIMAL, Phase.LOCKED)

    def fric_phase(self) -> bool:
        """The phases whose slip is the friction observer's, which takes the samples there: open loop, optimal
        and the gentle close."""
        return self.state.phase in (Phase.OPEN_LOOP, Phase.OPTIMAL) or self.gentle_on()

    def follow_friction(self) -> None:
        """k_corr = 1 / f_hat, within the calibration's bounds."""
        d = self.d
        self.state.k_corr = min(max(1.0 / self.friction.f, d.k_corr_min), d.k_corr_max)

    def switch_torque(self) -> float:
        """The cell is planned from f_hat a [N m], the clutch torque now (one time base)."""
        return self.friction.f * self.friction.a

    def excess_enough(self, dg: float) -> bool:
        """Any excess over Gamma_cf [N m]: under the grid's smallest dGamma_c the cell clamps to it, where the
        launch would otherwise run the open loop down to lock_slip."""
        return dg > 0.0

    def switch_slip(self, y1: float) -> float:
        """The slip [rad/s] at t_0: the trajectory's first sample acts in the period after the switch, by
        which the slip has moved on as it did over the last period."""
        return 2.0 * y1 - self.y1_last

    def _open_loop(self, pedal: float, y1: float) -> None:
        was = self.state.phase
        super()._open_loop(pedal, self.y1_now)
        if self.state.phase == Phase.OPTIMAL and was != Phase.OPTIMAL:
            self.gentle, self.gentle_time = True, 0.0
            self.follow_friction()  # 1 / f_hat from the switch on, not the command over the estimate

    def _optimal(self, pedal: float, y1: float) -> None:
        s, d = self.state, self.d
        if s.k >= d.horizon_steps or s.cell is None or self.omega_pred < d.stall_guard:
            super()._optimal(pedal, self.y1_now)
            return
        # The clutch follows its command through the actuator lag, which delays a ramp by tau_a:
        # the command leads the planned torque by that lag, the slip is compared with y1* now.
        gamma_c_ref, _ = self.interp.traj(s.cell, s.k + self.lag_steps)
        _, y1_ref = self.interp.traj(s.cell, s.k)
        cmd = s.k_corr * gamma_c_ref + stab(d, self.y1_now, y1_ref)
        s.clutch_cmd = min(max(cmd, 0.0), d.clamp_torque)
        s.engine_cmd = s.gamma_e0
        s.slip_ref = y1_ref
        s.k += 1

    def _locked(self, pedal: float) -> None:
        s, d = self.state, self.d
        y_gentle = d.J_s * LOCK_RATE ** 2 / (2.0 * d.close_rate)  # [rad/s]
        hidden = d.observer.b  # the slip [rad/s] the estimate can hide: the engine speed samples' error level
        if self.gentle_on() and self.y1_now + hidden > y_gentle \
                and self.gentle_time < GENTLE_MAX - 1e-9 and len(self.gearbox_hist) > self.rate_steps:
            o = self.friction
            gearbox_rate = (self.gearbox_hist[-1] - self.gearbox_hist[0]) / (self.rate_steps * d.period)
            slip_rate = (s.can_torque - o.f * o.a) / d.J_e - gearbox_rate  # [rad/s^2]
            # The ramp locks every slip the estimate can hide at no more than a_lock: the largest, y + b,
            # while the slip's rate is under a_lock; the smallest, y - b, when it falls faster (the ramp opens).
            y_plan = self.y1_now + hidden if abs(slip_rate) <= LOCK_RATE else max(self.y1_now - hidden, y_gentle)
            # From (y, v) the ramp locks at -a after 2 y / (a - v): when a_lock would take longer than the
            # gentle close has left, the gentlest lock within it, a = 2 y / left + v.
            left = max(GENTLE_MAX - self.gentle_time, d.period)  # [s], this period included
            lock_rate = max(LOCK_RATE, 2.0 * y_plan / left + slip_rate)
            rate = min(max(lock_ramp(y_plan, slip_rate, d.J_s, lock_rate), -d.close_rate), d.close_rate)
            # Opening stops at the torque a locked driveline carries, Gamma_cf = cf Gamma_e_bar through
            # k_corr = 1 / f_hat of the last optimal period (f_hat is held here), and should the clutch already
            # be stuck, a capacity above that keeps it stuck. The clutch also follows that torque's change with
            # the engine torque, which this phase raises toward the request.
            carried = d.cf_ratio * s.can_torque * s.k_corr
            follow = carried - d.cf_ratio * self.torque_last * s.k_corr
            floor = min(s.clutch_cmd, carried)
            self.gentle_time += d.period
            s.phase = Phase.LOCKED
            s.clutch_cmd = min(max(s.clutch_cmd + rate * d.period + follow, floor, 0.0), d.clamp_torque)
            request = self.launch(pedal, d.launch_engine) if pedal >= d.pedal_on else 0.0
            s.engine_cmd = toward(s.engine_cmd, request, d.clutch_rate * d.period)
            return
        self.gentle = False
        super()._locked(pedal)
