"""Both sides of the supervisor's comparisons, in the C and the twin, from states built for each.

Each test constructs a controller state and an input that put one compared
quantity exactly on its threshold (and one raw unit beside it), steps the C
and the twin from that state, and checks the phase both take against the
rule the firmware documents: the launch starts at pedal >= pedal_on; the
optimal phase starts when y1 <= y10(Gamma_e, dGamma_c); the fallback when
the predicted engine speed is below the stall guard; k_corr = command /
estimate, limited to [k_corr_min, k_corr_max]. These run with the paper's strategy (its observer's slip);
the TDC strategy's own comparisons follow them.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from fractions import Fraction

import pytest
from helpers.fwfixtures import Built
from helpers.lockstep import c_ctrl_of, c_ctrl_state

from gen.codegen import layout
from gen.codegen.fixedpoint import q, sat
from gen.codegen.layout import phases
from gen.twins.fixed import cf_gain
from gen.twins.state import Ctrl, Observer
from gen.twins.twin import Twin

IN_KEYS = tuple(s.name for s in layout.INPUTS)


def step_both(b: Built, s: Ctrl, inp: dict[str, int]) -> tuple[Ctrl, dict[str, int]]:
    """One step of C and twin from the same state; they must agree; returns the new state and outputs."""
    c = c_ctrl_of(b, s)
    inp = {k: inp.get(k, 0) for k in IN_KEYS}  # a state from ctrl_init takes its first frame whatever the counter
    i = b.ffi.new("clutch_ctrl_in_t *", inp)
    o = b.ffi.new("clutch_ctrl_out_t *")
    b.lib.clutch_ctrl_step(c, i, o)
    s2 = copy.deepcopy(s)
    out = b.twin.ctrl_step(s2, inp)
    assert c_ctrl_state(c) == s2
    assert {k: getattr(o, k) for k in out} == out
    return s2, out


def _c(b: Built, name: str) -> int:
    return int(b.spec["consts"][name]["value"])


def _phase(b: Built, name: str) -> int:
    return phases()[name]  # gen/codegen/layout.py, the one definition


def _stepped_observer(tw: Twin, s: Ctrl, inp: dict[str, int], d_omega: int = 0) -> tuple[Observer, int]:
    """The observer after the step's delay line and observer update, on copies of s's (omega_hat moved by
    d_omega raw), and the delayed engine torque the step uses."""
    c = tw.c
    obs = replace(s.obs, omega_hat=s.obs.omega_hat + d_omega)
    delay = replace(s.delay, line=list(s.delay.line))
    gamma_e_bar = tw.delay_push(delay, inp["engine_torque_can"]) * c["IN_TORQUE_SCALE"]
    tw.observer_step(obs, inp["engine_speed_can"] * c["IN_SPEED_SCALE"], gamma_e_bar)
    return obs, gamma_e_bar


def _omega_pred(tw: Twin, s: Ctrl, inp: dict[str, int]) -> int:
    """The predicted engine speed the step will compute (delay line, observer, predictor on a copy)."""
    obs, gamma_e_bar = _stepped_observer(tw, s, inp)
    return tw.predict(obs, gamma_e_bar)


def _launch_state(b: Built, pedal: int, clutch: float, gamma_c_hat: float, w: float) -> tuple[Ctrl, dict[str, int]]:
    """An open-loop state in the middle of a launch and a steady input: engine at w [rad/s], torques held."""
    tw = b.twin
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    s = tw.ctrl_init()
    s.phase = _phase(b, "open_loop")
    s.k = 40
    s.clutch_cmd = q(clutch, ft)
    s.engine_cmd = tw.launch_lookup(pedal, "engine")
    g_raw = round(tw.launch_lookup(pedal, "engine") / tw.c["IN_TORQUE_SCALE"])
    s.delay.line = [g_raw] * len(s.delay.line)
    s.obs.omega_hat, s.obs.gamma_c_hat = q(w, fs), q(gamma_c_hat, ft)
    inp = {"pedal": pedal, "engine_speed_can": round(q(w, fs) / tw.c["IN_SPEED_SCALE"]),
           "engine_torque_can": g_raw, "gearbox_speed": 0}
    return s, inp


def _y10_after(b: Built, obs: Observer, inp: dict[str, int]) -> int:
    """y10 of the cell the open-loop step picks once its observer is obs (Gamma_e from the table,
    dGamma_c from the estimate)."""
    tw = b.twin
    c = tw.c
    gamma_e = tw.launch_lookup(inp["pedal"], "engine")
    g_hat = sat(obs.gamma_c_hat, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])
    dg = g_hat - cf_gain(gamma_e, c["CF_RATIO"], c["CF_RATIO_SHIFT"])
    assert dg >= c["ACT_DG_MIN"]
    return tw.interp_y10(tw.interp_cell(gamma_e, dg))


def _on_grid(b: Built, s: Ctrl, inp: dict[str, int]) -> tuple[Ctrl, int]:
    """s with omega_hat nudged so that the step's predicted speed minus its y10 is a whole gearbox-speed lsb
    (then a gearbox speed input puts the slip exactly on y10); returns the state and that y10."""
    tw = b.twin
    scale = tw.c["IN_SPEED_SCALE"]
    for d in range(0, 64 * scale):
        obs, gamma_e_bar = _stepped_observer(tw, s, inp, d)
        y10 = _y10_after(b, obs, inp)
        if (tw.predict(obs, gamma_e_bar) - y10) % scale == 0:
            t = copy.deepcopy(s)
            t.obs.omega_hat += d
            return t, y10
    raise AssertionError("no omega_hat offset puts the slip on the raw grid")


@pytest.mark.parametrize("offset,started", [(0, True), (-1, False), (1, True)])
def test_launch_starts_at_pedal_on(fw_paper: Built, offset: int, started: bool) -> None:
    b = fw_paper
    s = b.twin.ctrl_init()
    pedal = _c(b, "PEDAL_ON") + offset
    inp = {"pedal": pedal, "engine_speed_can": 2688, "engine_torque_can": 0, "gearbox_speed": 0}
    _, out = step_both(b, s, inp)
    assert (out["phase"] != _phase(b, "idle")) == started


@pytest.mark.parametrize("delta,switched", [(0, True), (1, False), (-1, True)])
def test_optimal_phase_starts_at_y1_equal_y10(fw_paper: Built, delta: int, switched: bool) -> None:
    """Section 3.4: the switch happens when the slip has come down to y10 (y1 <= y10), not only below it."""
    b = fw_paper
    pedal = q(0.6, 15)
    s, inp = _launch_state(b, pedal, clutch=110.0, gamma_c_hat=100.0, w=180.0)
    s, y10 = _on_grid(b, s, inp)
    scale = b.twin.c["IN_SPEED_SCALE"]
    w_pred = _omega_pred(b.twin, s, inp)
    inp["gearbox_speed"] = (w_pred - y10) // scale - delta  # slip = y10 + delta raw lsb
    assert w_pred - inp["gearbox_speed"] * scale == y10 + delta * scale
    _, out = step_both(b, s, inp)
    assert (out["phase"] == _phase(b, "optimal")) == switched


@pytest.mark.parametrize("ratio", [3.0, 1.3, 0.75, 0.2])
def test_k_corr_is_the_ratio_limited_to_its_bounds(fw_paper: Built, ratio: float) -> None:
    """At the switch k_corr = clutch command / Gamma_c_hat (Q14, rounded down by the bit search), limited to
    [k_corr_min, k_corr_max]; a ratio beyond either bound is clamped."""
    b = fw_paper
    veh = b.fw.vehicle
    pedal = q(0.6, 15)
    g_hat = 100.0
    s, inp = _launch_state(b, pedal, clutch=g_hat * ratio, gamma_c_hat=g_hat, w=180.0)
    s.clutch_cmd = min(s.clutch_cmd, _c(b, "CLAMP_TORQUE"))
    s, y10 = _on_grid(b, s, inp)
    scale = b.twin.c["IN_SPEED_SCALE"]
    inp["gearbox_speed"] = (_omega_pred(b.twin, s, inp) - y10) // scale
    # the command the switch period holds (the open loop's rate-limited move towards its target)
    t = copy.deepcopy(s)
    t2, out = step_both(b, s, inp)
    assert out["phase"] == _phase(b, "optimal")
    est = sat(_obs_after(b, t, inp), _c(b, "TORQUE_STATE_MIN"), _c(b, "TORQUE_STATE_MAX"))
    exact = min(Fraction(t2.clutch_cmd * 16384, est), Fraction(2**16 - 1))
    lo, hi = q(veh.stabiliser.k_corr_min, 14), q(veh.stabiliser.k_corr_max, 14)
    want = min(max(int(exact), lo), hi)
    assert t2.k_corr == want
    if ratio > veh.stabiliser.k_corr_max:
        assert t2.k_corr == hi
    if ratio * 0.95 < veh.stabiliser.k_corr_min:
        assert t2.k_corr == lo


def _obs_after(b: Built, s: Ctrl, inp: dict[str, int]) -> int:
    return _stepped_observer(b.twin, s, inp)[0].gamma_c_hat


@pytest.mark.parametrize("delta,fallback", [(0, False), (-1, True)])
def test_fallback_starts_below_the_stall_guard(fw_paper: Built, delta: int, fallback: bool) -> None:
    """Phase 2 leaves for the fallback when the predicted engine speed is under the guard (strictly)."""
    b = fw_paper
    guard = _c(b, "STALL_GUARD")
    pedal = q(0.6, 15)
    fs = b.spec["fmt"]["speed"]["frac"]
    s, inp = _launch_state(b, pedal, clutch=90.0, gamma_c_hat=90.0, w=guard * 2.0**-fs)
    s.phase = _phase(b, "optimal")
    s.k = 10
    s.cell = b.twin.interp_cell(s.engine_cmd, q(20.0, b.spec["fmt"]["torque"]["frac"]))
    s.k_corr = _c(b, "KCORR_ONE")
    target = guard + delta
    t = copy.deepcopy(s)
    for _ in range(50):  # omega_pred rises by about 1 - M[0][0] per unit of omega_hat: Newton, then exact
        err = target - _omega_pred(b.twin, t, inp)
        if err == 0:
            break
        t.obs.omega_hat += err if abs(err) < 4 else int(err / (1.0 - b.fw.design.observer.M[0][0]))
    assert _omega_pred(b.twin, t, inp) == target
    inp["gearbox_speed"] = 0
    _, out = step_both(b, t, inp)
    assert (out["phase"] == _phase(b, "fallback")) == fallback


@pytest.mark.parametrize("before,fallback", [(-1, False), (0, True)])
def test_open_loop_gives_up_after_its_timeout(fw_paper: Built, before: int, fallback: bool) -> None:
    """The open loop lasts open_loop_timeout / T periods (from the vehicle file, not the spec's constant):
    the step that would make it one period longer leaves for the fallback, the one before stays. The engine
    runs at 150 rad/s (far above the stall guard), the gearbox stands still (no lock-up) and the clutch
    estimate is nil (no activation), so the timeout is the only comparison that can fire."""
    b = fw_paper
    veh = b.fw.vehicle
    periods = round(veh.controller.open_loop_timeout / veh.controller.period)
    s, inp = _launch_state(b, q(0.6, 15), clutch=40.0, gamma_c_hat=0.0, w=150.0)
    s.k = periods + before
    _, out = step_both(b, s, inp)
    assert out["phase"] == _phase(b, "fallback" if fallback else "open_loop")


def _tdc_without_a_sample(b: Built, s: Ctrl, inp: dict[str, int]) -> None:
    """s runs the TDC strategy, its friction observer at the paper's speed estimate, and inp carries the engine
    frame s has already taken (the friction observer takes no sample)."""
    s.strategy = _c(b, "STRATEGY_TDC")
    s.fric.omega_hat = s.obs.omega_hat
    s.can_counter = 3
    s.can_speed = s.fric_value = inp["engine_speed_can"]
    inp["engine_frame_counter"] = 3


def _propagated(b: Built, s: Ctrl) -> Ctrl:
    """A copy of s after the period's friction observer propagation, the first thing the TDC period does."""
    t = copy.deepcopy(s)
    b.twin.fr.propagate(t.fric, t.clutch_cmd, b.twin.tdc.can_torque(t))
    return t


def _fric_speed(b: Built, t: Ctrl) -> int:
    """The friction observer's speed as the step reads it, clamped to the speed state's range."""
    return sat(t.fric.omega_hat, _c(b, "SPEED_STATE_MIN"), _c(b, "SPEED_STATE_MAX"))


def _planning_state(b: Built, f_hat: int, k: int) -> tuple[Ctrl, dict[str, int]]:
    """A TDC launch k periods into phase 2 with the friction estimate f_hat (Q14), k_corr at a marker value,
    and an input whose engine frame is the one already taken (no sample)."""
    tw = b.twin
    ft = b.spec["fmt"]["torque"]["frac"]
    s, inp = _launch_state(b, q(0.6, 15), clutch=80.0, gamma_c_hat=80.0, w=180.0)
    _tdc_without_a_sample(b, s, inp)
    s.phase = _phase(b, "optimal")
    s.k = k
    s.gamma_e0 = s.engine_cmd
    s.cell = tw.interp_cell(s.engine_cmd, q(20.0, ft))
    s.fric.f_hat = f_hat
    s.k_corr = 12345
    return s, inp


def _one_over(b: Built, f: int) -> int:
    """floor(2^28 / f): 1 / f in Q14 for f in Q14, within 16 bits and the vehicle file's k_corr bounds."""
    veh = b.fw.vehicle
    exact = min(int(Fraction(2**28, f)), 2**16 - 1)
    return min(max(exact, q(veh.stabiliser.k_corr_min, 14)), q(veh.stabiliser.k_corr_max, 14))


def test_tdc_k_corr_is_one_over_f_hat_in_a_period_without_a_sample(fw_tdc: Built) -> None:
    """Phase 2 of the TDC strategy: k_corr = 1 / f_hat, rounded down in Q14 and limited, at every f_hat of
    its range (both ends and every 97th value)."""
    b = fw_tdc
    lo, hi = _c(b, "FRIC_F_MIN"), _c(b, "FRIC_F_MAX")
    for f in sorted({lo, lo + 1, hi - 1, hi, *range(lo, hi, 97)}):
        s, inp = _planning_state(b, f, 10)
        s2, _ = step_both(b, s, inp)
        assert s2.fric.f_hat == f  # no sample: f_hat as it was
        assert s2.k_corr == _one_over(b, f), f


def test_tdc_k_corr_meets_a_sample_in_its_period_and_not_after_the_horizon(fw_tdc: Built) -> None:
    """A period that takes a sample sets k_corr = 1 / f_hat of the estimate it has just updated. The period
    that reaches the horizon, without the gentle close to start, takes no sample and leaves k_corr."""
    b = fw_tdc
    f0 = q(0.8, 14)
    s, inp = _planning_state(b, f0, 10)
    s.fric.b_valid, s.fric.a_mask, s.fric.b_acc = 1, (1 << (b.twin.fr.n + 1)) - 1, q(2.0, 20)
    inp = {**inp, "engine_frame_counter": 4, "engine_speed_can": inp["engine_speed_can"] - 40}
    s2, _ = step_both(b, s, inp)
    assert s2.fric_value == inp["engine_speed_can"] and s2.fric.f_hat != f0  # sampled, and f_hat moved
    assert s2.k_corr == _one_over(b, s2.fric.f_hat) != _one_over(b, f0)
    s, inp = _planning_state(b, f0, _c(b, "HORIZON_STEPS"))
    inp = {**inp, "engine_frame_counter": 4, "engine_speed_can": inp["engine_speed_can"] - 40}
    s2, _ = step_both(b, s, inp)
    assert s2.fric_value == s.fric_value and s2.fric.f_hat == f0 and s2.k_corr == 12345


@pytest.mark.parametrize("delta,fallback", [(0, False), (-1, True)])
def test_tdc_stall_guard_reads_the_friction_observer_and_the_paper_observer_rests(fw_tdc: Built, delta: int,
                                                                                  fallback: bool) -> None:
    """TDC strategy, phase 2: the fallback starts when the friction observer's speed (after the period's
    propagation) is under the guard, whatever the paper's observer holds; that observer rests at the held
    CAN speed and the clutch torque f_hat a_hat (Q14 times the torque format, rounded)."""
    b = fw_tdc
    fs = b.spec["fmt"]["speed"]["frac"]
    s, inp = _planning_state(b, q(0.9, 14), 10)
    s.obs.omega_hat = q(180.0, fs)  # the paper's estimate far above the guard
    t = _propagated(b, s)  # the speed the period will read
    s.fric.omega_hat += _c(b, "STALL_GUARD") - t.fric.omega_hat + delta
    s2, _ = step_both(b, s, inp)
    assert (s2.phase == _phase(b, "fallback")) == fallback
    assert s2.obs.omega_hat == s.can_speed * _c(b, "IN_SPEED_SCALE")
    a = sat(t.fric.a_hat, 0, _c(b, "TORQUE_STATE_MAX"))
    assert s2.obs.gamma_c_hat == (s2.fric.f_hat * a + 2**13) >> 14  # f_hat a_hat >= 0, rounded half up


def test_tdc_launch_starts_on_the_friction_observers_slip(fw_tdc: Built) -> None:
    """The first period of a TDC launch (idle and open, pedal pressed) already decides on the friction
    observer's slip, which starts at the measurement, not on the paper predictor's: with the engine 5 rad/s
    above the gearbox (over lock_slip) and a delayed engine torque of -30 N m (drag), the predictor's slip
    is under lock_slip, and the launch must still open the loop instead of counting as engaged."""
    b = fw_tdc
    tw = b.twin
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    s = tw.ctrl_init()
    g_raw = round(q(-30.0, ft) / tw.c["IN_TORQUE_SCALE"])
    s.delay.line = [g_raw] * len(s.delay.line)
    speed_raw = round(q(150.0, fs) / tw.c["IN_SPEED_SCALE"])
    gearbox_raw = speed_raw - round(q(5.0, fs) / tw.c["IN_SPEED_SCALE"])
    s.obs.omega_hat, s.obs.gamma_c_hat = speed_raw * tw.c["IN_SPEED_SCALE"], 0  # what the idle step sets
    inp = {"pedal": q(0.6, 15), "engine_speed_can": speed_raw, "engine_torque_can": g_raw,
           "gearbox_speed": gearbox_raw, "engine_frame_counter": 1}
    y1_paper = _omega_pred(tw, s, inp) - gearbox_raw * tw.c["IN_SPEED_SCALE"]
    assert y1_paper <= _c(b, "LOCK_SLIP") < q(5.0, fs)  # the two slips are on either side of lock_slip
    _, out = step_both(b, s, inp)
    assert out["phase"] == _phase(b, "open_loop")


@pytest.mark.parametrize("delta,switched", [(0, True), (1, False)])
def test_tdc_switch_judges_the_slip_one_period_on(fw_tdc: Built, delta: int, switched: bool) -> None:
    """The TDC strategy's switch: the trajectory's first sample acts in the next period (t_0), so the slip
    compared with y10 is the slip taken on by the change it made over the last period, y1 + (y1 - y1_last).
    The slip now is 3 rad/s above y10, where a switch on the slip as it is would wait; its extrapolation
    on y10 (delta = 0) switches, one internal lsb above (delta = 1) does not."""
    b = fw_tdc
    tw = b.twin
    fs = b.spec["fmt"]["speed"]["frac"]
    scale = _c(b, "IN_SPEED_SCALE")
    s, inp = _launch_state(b, q(0.6, 15), clutch=80.0, gamma_c_hat=0.0, w=180.0)
    _tdc_without_a_sample(b, s, inp)
    s.fric.a_hat = s.clutch_cmd
    s.fric.f_hat = q(1.0, 14)
    t = _propagated(b, s)  # the period's friction observer
    gamma_e = tw.launch_lookup(inp["pedal"], "engine")
    dg = tw.tdc.fric_torque(t) - cf_gain(gamma_e, tw.c["CF_RATIO"], tw.c["CF_RATIO_SHIFT"])
    assert dg >= _c(b, "ACT_DG_MIN")
    y10 = tw.interp_y10(tw.interp_cell(gamma_e, dg))
    omega_fric = _fric_speed(b, t)
    inp["gearbox_speed"] = (omega_fric - y10 - q(3.0, fs)) // scale
    y1 = omega_fric - inp["gearbox_speed"] * scale
    assert y1 > y10 + q(2.9, fs)
    s.y1_last = 2 * y1 - (y10 + delta)
    s2, out = step_both(b, s, inp)
    assert (out["phase"] == _phase(b, "optimal")) == switched
    assert s2.y1_last == y1  # the next period reads this one's slip


def _gentle_state(b: Built, y1: float, slip_rate: float = 0.0, follow: float = 0.0) -> tuple[Ctrl, dict[str, int], int]:
    """A TDC launch in its gentle close (phase 3, one period in): the clutch at 80 N m = f_hat a_hat with f_hat = 1,
    the engine torque estimate below that by J_e ``slip_rate`` [rad/s^2] (the model's slip rate, the gearbox
    speed held), the last period's engine torque ``follow`` [N m] below this one's, and an input whose gearbox
    speed puts the friction observer's slip exactly on ``y1`` [rad/s] after the period's propagation. Returns the
    state, the input and that slip (internal format)."""
    tw = b.twin
    c = tw.c
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    t_scale, s_scale = c["IN_TORQUE_SCALE"], c["IN_SPEED_SCALE"]
    s, inp = _launch_state(b, q(0.6, 15), clutch=80.0, gamma_c_hat=80.0, w=180.0)
    _tdc_without_a_sample(b, s, inp)
    J_e = b.fw.vehicle.driveline.J_e
    a_raw = round(q(80.0, ft) / t_scale)
    s.clutch_cmd = s.fric.a_hat = a_raw * t_scale  # the command through the lag: a_hat stays where it is
    s.fric.f_hat = q(1.0, 14)
    s.can_torque = a_raw + round(q(J_e * slip_rate, ft) / t_scale)
    s.torque_last = s.can_torque - round(q(follow, ft) / t_scale)
    s.phase, s.gentle, s.gentle_k, s.k = _phase(b, "locked"), 1, 1, _c(b, "HORIZON_STEPS") + 1
    s.k_corr = _c(b, "KCORR_ONE")
    t = _propagated(b, s)  # the period's friction observer
    omega_fric = _fric_speed(b, t)
    target = q(y1, fs)
    s.fric.omega_hat -= (omega_fric - target) % s_scale  # propagation moves omega_hat by a fixed increment
    gearbox_raw = (omega_fric - (omega_fric - target) % s_scale - target) // s_scale
    s.gearbox = [gearbox_raw] * len(s.gearbox)  # the gearbox speed held: its rate is zero
    s.gearbox_n = len(s.gearbox)
    inp["gearbox_speed"] = gearbox_raw
    return s, inp, target


@pytest.mark.parametrize("delta,gentle", [(1, True), (0, False)])
def test_tdc_gentle_close_runs_while_the_slip_the_estimate_can_hide_is_above_its_handover(
        fw_tdc: Built, delta: int, gentle: bool) -> None:
    """The gentle close runs while y1 + b > GENTLE_SLIP, b the engine speed samples' error level
    (observer.speed_noise): the slip may lie b above the estimate. One lsb above that threshold it runs, on it the
    paper's close takes over (the clutch then closes by CLOSE_STEP). The estimate there is under zero, where a
    close on the estimate alone would have handed over long before."""
    b = fw_tdc
    fs = b.spec["fmt"]["speed"]["frac"]
    hidden = q(b.fw.vehicle.observer.speed_noise, fs)
    assert _c(b, "GENTLE_HIDDEN") == hidden
    s, inp, y1 = _gentle_state(b, (_c(b, "GENTLE_SLIP") - hidden + delta) / 2**fs)
    assert y1 == _c(b, "GENTLE_SLIP") - hidden + delta < 0
    s2, _ = step_both(b, s, inp)
    assert (s2.gentle == 1 and s2.gentle_k == s.gentle_k + 1) == gentle
    if not gentle:
        assert s2.clutch_cmd == min(s.clutch_cmd + _c(b, "CLOSE_STEP"), _c(b, "CLAMP_TORQUE"))


def _ramp_exact(b: Built, y_plan: float, slip_rate: float) -> float:
    """The lock ramp's torque step of one period [N m], J_s (a_lock^2 - v^2) T / (2 y_plan), from the vehicle file."""
    p = b.fw.vehicle.driveline
    J_s = p.J_e * (p.J_g + p.J_v) / (p.J_e + p.J_g + p.J_v)
    T = b.fw.vehicle.controller.period
    return J_s * (20.0**2 - slip_rate**2) * T / (2.0 * y_plan)


@pytest.mark.parametrize("y1,slip_rate", [(3.0, 0.0), (5.0, -60.0)])
def test_tdc_gentle_ramp_plans_for_the_slip_that_locks_hardest(fw_tdc: Built, y1: float, slip_rate: float) -> None:
    """While the slip's rate is under a_lock = 20 rad/s^2 the ramp closes for the largest slip the estimate can
    hide, y1 + b; when the slip falls faster it opens for the smallest, y1 - b (the slow model's lock rate
    sqrt(v^2 + 2 r y / J_s) is then largest at the smallest y). The step is that of the exact formula within the
    lock ramp's division (a relative 2^-9) and a few lsb, and far from the ramp for the estimate itself."""
    b = fw_tdc
    ft = b.spec["fmt"]["torque"]["frac"]
    hidden = b.fw.vehicle.observer.speed_noise
    s, inp, _ = _gentle_state(b, y1, slip_rate=slip_rate)
    s2, _ = step_both(b, s, inp)
    step = (s2.clutch_cmd - s.clutch_cmd) / 2**ft
    y_plan = y1 + hidden if abs(slip_rate) <= 20.0 else y1 - hidden
    exact = _ramp_exact(b, y_plan, slip_rate)
    assert step == pytest.approx(exact, rel=2**-8, abs=4 * 2**-ft)
    assert abs(_ramp_exact(b, y1, slip_rate) - exact) > 0.2 * abs(exact)  # the test tells the two plans apart


def test_tdc_gentle_close_follows_the_engine_torque_a_locked_driveline_carries(fw_tdc: Built) -> None:
    """The engine torque rising by dGamma_e over a period raises the gentle close's command by cf k_corr dGamma_e
    (cf = (J_g + J_v) / J_total, k_corr = 1 here) on top of its ramp: the torque a locked driveline carries, which
    phase 3 raises toward the driver's request. Two states that differ only in the last period's torque."""
    b = fw_tdc
    ft = b.spec["fmt"]["torque"]["frac"]
    p = b.fw.vehicle.driveline
    cf = (p.J_g + p.J_v) / (p.J_e + p.J_g + p.J_v)
    s0, inp0, _ = _gentle_state(b, 3.0)
    s1, inp1, _ = _gentle_state(b, 3.0, follow=10.0)
    d_gamma = (s1.can_torque - s1.torque_last) * b.twin.c["IN_TORQUE_SCALE"] / 2**ft
    assert d_gamma == pytest.approx(10.0, abs=0.01)
    a0, _ = step_both(b, s0, inp0)
    a1, _ = step_both(b, s1, inp1)
    assert a0.torque_last == s0.can_torque  # the next period reads this one's torque
    # CF_RATIO's quantisation (Q31: far under a relative 2^-10) and two roundings of cf k_corr Gamma_e
    tol = cf * d_gamma * 2**-10 + 2 * 2**-ft
    assert (a1.clutch_cmd - a0.clutch_cmd) / 2**ft == pytest.approx(cf * d_gamma, abs=tol)


@pytest.mark.parametrize("slip_rate", [0.0, -10.0])
def test_tdc_gentle_ramp_locks_within_the_time_the_gentle_close_has_left(fw_tdc: Built, slip_rate: float) -> None:
    """With 0.2 s of the gentle close left and y_plan = y1 + b = 5 rad/s, a ramp locking at a_lock = 20 rad/s^2
    would take 2 y_plan / (a_lock - v) = 0.5 s (0.33 s falling at 10 rad/s^2): the ramp locks instead at
    a = 2 y_plan / T_left + v, the gentlest rate that reaches zero slip within the time left (the slow model's
    slip rate falls linearly from v to -a, averaging (v - a) / 2). Its step J_s (a^2 - v^2) T / (2 y_plan) is
    the exact formula's within the division's and the lock rate's resolutions (2^-9 and a_lock / 64), and
    far above a_lock's."""
    b = fw_tdc
    ft = b.spec["fmt"]["torque"]["frac"]
    T = b.fw.vehicle.controller.period
    y1, t_left = 3.0, 0.2
    y_plan = y1 + b.fw.vehicle.observer.speed_noise
    s, inp, _ = _gentle_state(b, y1, slip_rate=slip_rate)
    n = round(t_left / T)
    s.gentle_k = _c(b, "GENTLE_STEPS") - n
    s2, _ = step_both(b, s, inp)
    assert s2.gentle_k == s.gentle_k + 1 and s2.gentle == 1
    step = (s2.clutch_cmd - s.clutch_cmd) / 2**ft
    a = 2.0 * y_plan / (n * T) + slip_rate
    assert a > 20.0 and (a - slip_rate) * t_left / 2.0 == pytest.approx(y_plan)
    exact = _ramp_exact(b, y_plan, slip_rate) * (a**2 - slip_rate**2) / (20.0**2 - slip_rate**2)
    assert step == pytest.approx(exact, rel=2**-7, abs=4 * 2**-ft)
    assert step > 1.5 * _ramp_exact(b, y_plan, slip_rate)  # a_lock's ramp would lock after the time left


def _informative(b: Built, s: Ctrl) -> None:
    """The friction observer's window says something of f: an interval under way, a_hat over A_MIN throughout."""
    s.fric.b_valid, s.fric.a_mask, s.fric.b_acc = 1, (1 << (b.twin.fr.n + 1)) - 1, q(2.0, 20)


@pytest.mark.parametrize("where", ["horizon", "gentle"])
def test_tdc_gentle_close_samples_set_the_speed_alone(fw_tdc: Built, where: str) -> None:
    """In the gentle close (from the period that reaches the horizon) each new engine speed value sets the
    friction observer's speed and says nothing of f, even with a window that would move f in phase 2: f_hat and
    k_corr stay, and two values 40 lsb apart move the estimate now by exactly 40 lsb (a correction of gain 1,
    carried unchanged to now). The paper's observer rests there too, at the held CAN speed and f_hat a_hat."""
    b = fw_tdc
    scale = _c(b, "IN_SPEED_SCALE")
    f0 = q(0.8, 14)
    if where == "horizon":
        s, inp = _planning_state(b, f0, _c(b, "HORIZON_STEPS"))
        s.gentle = 1
    else:
        s, inp, _ = _gentle_state(b, 3.0)
        s.fric.f_hat, s.k_corr = f0, 12345
    _informative(b, s)
    fresh = {**inp, "engine_frame_counter": 4}
    a = sat(_propagated(b, s).fric.a_hat, 0, _c(b, "TORQUE_STATE_MAX"))
    ends = []
    for drop in (40, 80):
        s2, _ = step_both(b, s, {**fresh, "engine_speed_can": inp["engine_speed_can"] - drop})
        assert s2.fric_value == inp["engine_speed_can"] - drop  # sampled
        assert s2.fric.f_hat == f0 and s2.k_corr == s.k_corr  # f held
        assert s2.obs.omega_hat == s2.can_speed * scale  # the paper's observer rests
        assert s2.obs.gamma_c_hat == (f0 * a + 2**13) >> 14
        ends.append(s2.fric.omega_hat)
    assert ends[0] - ends[1] == 40 * scale
    # in phase 2 before the horizon the same window and value move f: the test tells the two apart
    s, inp = _planning_state(b, f0, 10)
    _informative(b, s)
    s2, _ = step_both(b, s, {**inp, "engine_frame_counter": 4, "engine_speed_can": inp["engine_speed_can"] - 40})
    assert s2.fric.f_hat != f0


@pytest.mark.parametrize("excess,switched", [(0.5, True), (-0.5, False)])
def test_tdc_switch_plans_an_excess_under_the_grid_from_its_lowest_cell(fw_tdc: Built, fw_paper: Built,
                                                                      excess: float, switched: bool) -> None:
    """The TDC strategy switches on any excess of f_hat a_hat over Gamma_cf: with half the grid's smallest
    dGamma_c the cell is the lowest one (its y10 that of the grid's smallest dGamma_c: the cell clamps), and the
    slip 3 rad/s under that y10 switches; with the clutch that much under Gamma_cf it does not. The paper's
    strategy, with the same excess in its observer's Gamma_c_hat, waits for the grid's smallest."""
    b = fw_tdc
    tw = b.twin
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    scale = _c(b, "IN_SPEED_SCALE")
    dg_min = b.fw.vehicle.grid.dgamma_c.min
    s, inp = _launch_state(b, q(0.6, 15), clutch=80.0, gamma_c_hat=0.0, w=180.0)
    _tdc_without_a_sample(b, s, inp)
    gamma_e = tw.launch_lookup(inp["pedal"], "engine")
    cf_e = cf_gain(gamma_e, tw.c["CF_RATIO"], tw.c["CF_RATIO_SHIFT"])
    s.clutch_cmd = s.fric.a_hat = cf_e + q(excess * dg_min, ft)  # a steady command: a_hat stays
    s.fric.f_hat = q(1.0, 14)
    t = _propagated(b, s)
    dg = tw.tdc.fric_torque(t) - cf_e
    assert dg == pytest.approx(q(excess * dg_min, ft), abs=2)
    y10 = tw.interp_y10(tw.interp_cell(gamma_e, q(dg_min, ft)))
    assert tw.interp_y10(tw.interp_cell(gamma_e, dg)) == y10  # the lowest cell
    omega_fric = _fric_speed(b, t)
    inp["gearbox_speed"] = (omega_fric - y10 + q(3.0, fs)) // scale
    s.y1_last = omega_fric - inp["gearbox_speed"] * scale  # the slip at rest: y1 at t_0 is y1 now
    assert y10 - q(3.1, fs) < s.y1_last < y10 - q(2.9, fs) and s.y1_last > _c(b, "LOCK_SLIP")
    _, out = step_both(b, s, inp)
    assert (out["phase"] == _phase(b, "optimal")) == switched
    if excess > 0:
        _paper_waits_for_the_grid(fw_paper, excess * dg_min)


def _paper_waits_for_the_grid(b: Built, excess: float) -> None:
    """The paper's strategy with its observer's excess over Gamma_cf at ``excess`` [N m] (under the grid's
    smallest dGamma_c) and the slip 3 rad/s, under the lowest cell's y10, stays in the open loop; with the
    smallest dGamma_c plus 1 N m it switches: the test is the grid's."""
    tw = b.twin
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    scale = _c(b, "IN_SPEED_SCALE")
    dg_min = b.fw.vehicle.grid.dgamma_c.min
    phases = []
    for dg_want in (excess, dg_min + 1.0):
        p, pin = _launch_state(b, q(0.6, 15), clutch=80.0, gamma_c_hat=0.0, w=180.0)
        gamma_e = tw.launch_lookup(pin["pedal"], "engine")
        cf_e = cf_gain(gamma_e, tw.c["CF_RATIO"], tw.c["CF_RATIO_SHIFT"])
        p.obs.gamma_c_hat = cf_e + q(dg_want, ft)
        obs, _ = _stepped_observer(tw, p, pin)
        dg = sat(obs.gamma_c_hat, _c(b, "TORQUE_STATE_MIN"), _c(b, "TORQUE_STATE_MAX")) - cf_e
        assert (dg < _c(b, "ACT_DG_MIN")) == (dg_want < dg_min)
        w_pred = _omega_pred(tw, p, pin)
        pin["gearbox_speed"] = (w_pred - q(3.0, fs)) // scale
        assert _c(b, "LOCK_SLIP") < w_pred - pin["gearbox_speed"] * scale < tw.interp_y10(tw.interp_cell(gamma_e, dg))
        _, out = step_both(b, p, pin)
        phases.append(out["phase"])
    assert phases == [_phase(b, "open_loop"), _phase(b, "optimal")]
