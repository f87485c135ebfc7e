"""The fixed-point description of the TDC friction observer block (issue 9's candidate), beside the spec.

The float form is :class:`gen.twins.friction.FrictionObserver`, its gains
:func:`gen.offline.friction.friction_schedule`. The block keeps the same estimates
with O(1) work a period: instead of a history of estimates that every sample corrects,
it keeps the window of the last N = ``meas_steps`` periods' increments

    u_i = Gamma_e_bar T / J_e,   dS_i = int a dt / J_e   (per unit f),

and their sums U and B, so that the estimate at the sample's TDC instant t_j, N periods
back, is omega_hat - U + f B, and a correction (dw, df) made at t_j moves the estimate now by
dw - df B (the float history's correction of its newest entry). S(t_j) - S(previous sample)
is b = b_acc - B, with b_acc = S(now) - S(previous sample). The update's one division,
G e / b, is a bounded long division (no division instruction, Cortex-M0).

Formats: speeds and the S increments (rad/s per unit f) are the internal speed format
Q fs, torques Q ft, f Q14 in [1 / k_corr_max, 1 / k_corr_min], the gains K_w and G Q15.
The supervisor runs it when its strategy is the TDC one (``controller.strategy``); its
constants and ranges join the spec's, and its gain tables are ``spec["friction"]``.
:func:`tdc_consts` adds the supervisor's own constants of that strategy: the table lead, the
gentle close's lock ramp and its bounds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gen.codegen.fixedpoint import q
from gen.codegen.spectypes import FrictionSpec
from gen.offline.design import ControllerDesign
from gen.offline.friction import A_MIN, GENTLE_MAX, LOCK_RATE, M_LAST

if TYPE_CHECKING:
    from gen.codegen.spec import Builder

#: Fraction bits of f (as k_corr's Q14).
FRICTION_FRAC = 14
#: Fraction bits of the gains K_w and G (both in [0, 1]).
GAIN_FRAC = 15
#: The widest window the a_mask bits hold (bit N is the sample's instant).
N_MAX = 31


def friction_consts(b: Builder, d: ControllerDesign, fs: int, ft: int, shared: tuple[str, ...]) -> FrictionSpec:
    """The block's constants and ranges into b (speeds Q fs, torques Q ft), its tables and the names of
    the constants clutch_friction.c defines (those not in ``shared``) returned; OverflowError when it does
    not fit."""
    sched = d.friction
    n = sched.meas_steps
    if not 1 <= n <= N_MAX:
        raise OverflowError(f"constant FRIC_N = {n}: the window must hold 1 to {N_MAX} controller periods")
    c, r = b.consts, b.ranges
    sm, tm = c.items["SPEED_STATE_MAX"]["value"], c.items["TORQUE_STATE_MAX"]["value"]
    T, J_e = d.period, d.J_e
    lag = sched.act_lag * (1.0 - sched.act_decay)  # int of the lag's transient over a period [s]
    c.add("FRIC_M_LAST", M_LAST, "uint32_t", "last entry of the gain schedule")
    c.add("FRIC_GAINS", M_LAST + 1, "uint32_t", "entries of the gain schedule")
    c.add("FRIC_MASK", (1 << (n + 1)) - 1, "uint32_t", "a_mask bits 0 .. CLUTCH_FRIC_N")
    c.add("FRIC_BIT_J", 1 << n, "uint32_t", "a_mask bit of the sample's instant, CLUTCH_FRIC_N periods ago")
    c.add("FRIC_A_MIN", q(A_MIN, ft), "int32_t", f"a_hat under which a sample says nothing of f ({A_MIN:g} N m), Q{ft}")
    f_min, f_max = q(sched.f_min, FRICTION_FRAC), q(sched.f_max, FRICTION_FRAC)
    c.add("FRIC_F_MIN", f_min, "int32_t", f"smallest f, 1 / k_corr_max = {sched.f_min:g}, Q14")
    c.add("FRIC_F_MAX", f_max, "int32_t", f"largest f, 1 / k_corr_min = {sched.f_max:g}, Q14")
    c.add("FRIC_ONE", q(1.0, FRICTION_FRAC), "int32_t", "f = 1, Q14")
    # A step of f_max - f_min or more lands f on the same bound of [f_min, f_max] from any f inside it,
    # so a quotient saturated at 2^bits - 1 >= f_max - f_min changes nothing.
    bits = (f_max - f_min).bit_length()
    c.add("FRIC_STEP_BITS", bits, "uint32_t", f"quotient bits of the friction step's division: its "
          f"saturation {(2**bits - 1) / 2**FRICTION_FRAC:g} spans the f range {sched.f_min:g} .. {sched.f_max:g}")
    b.gain("friction", "FRIC_ACT", 1.0 - sched.act_decay, ft, ft, tm, "1",
           "1 - exp(-T / tau_a): the actuator lag's step under a held command")
    # Its input is a torque of the state's range, or (the TDC strategy's slip rate) a difference of two.
    b.gain("friction", "FRIC_T_JE", T / J_e, ft, fs, 2 * tm, "rad/s per N m", "T / J_e")
    b.gain("friction", "FRIC_LAG_JE", lag / J_e, ft, fs, tm, "rad/s per N m",
           "tau_a (1 - exp(-T / tau_a)) / J_e: the lag's transient over a period")
    u_max = -(-(c.items["FRIC_T_JE"]["value"] * tm) >> c.items["FRIC_T_JE_SHIFT"]["value"]) + 1
    ds_max = u_max + (-(-(c.items["FRIC_LAG_JE"]["value"] * tm) >> c.items["FRIC_LAG_JE_SHIFT"]["value"])) + 1
    c.add("FRIC_U_MAX", u_max, "int32_t", f"bound of a window's u, Gamma_e_bar T / J_e, Q{fs}")
    c.add("FRIC_S_MAX", ds_max, "int32_t", f"bound of a window's dS, Q{fs}")
    c.add("FRIC_SUM_U_MAX", n * u_max, "int32_t", f"bound of U, Q{fs}")
    c.add("FRIC_SUM_S_MAX", n * ds_max, "int32_t", f"bound of B, Q{fs}")
    c.add("FRIC_B_CAP", sm, "int32_t", f"b_acc's saturation, the speed state bound, Q{fs}: past it b is unknown")
    k_w = [q(g, GAIN_FRAC) for g in sched.k_w]
    g_f = [q(g, GAIN_FRAC) for g in sched.g_f]
    if not all(0 <= g <= 2**GAIN_FRAC for g in k_w + g_f):
        raise OverflowError("constant FRIC_K_W: the gains must lie in [0, 1]")
    sums = n * u_max + (f_max * n * ds_max >> FRICTION_FRAC) + 1
    r.add("friction", "fric_f_times_ds", "int64_t", fs + FRICTION_FRAC, "rad/s", -f_max * ds_max, f_max * ds_max,
          "f dS, before the shift by 14")
    r.add("friction", "fric_omega_j", "int32_t", fs, "rad/s", -sm - sums, sm + sums,
          "omega_hat - U + f B, the estimate at the sample's instant, before saturation")
    r.add("friction", "fric_e", "int32_t", fs, "rad/s", -2 * sm, 2 * sm, "innovation omega_meas - omega_hat(t_j)")
    r.add("friction", "fric_b", "int32_t", fs, "rad/s", -sm - n * ds_max, sm + n * ds_max, "b = b_acc - B")
    r.product("friction", "fric_g_times_e", (0, 2**GAIN_FRAC), (-2 * sm, 2 * sm), GAIN_FRAC + fs, "rad/s",
              "G e, the division's dividend")
    r.product("friction", "fric_step_part", (1, 2 * (sm + n * ds_max)), (1, 2**bits), GAIN_FRAC + fs, "rad/s",
              f"2 b times 2^{bits}, the division's saturation test")
    carried = 3 * sm + (2 * f_max * n * ds_max >> FRICTION_FRAC) + 1  # |w| + |dw| <= 3 sm, |df B| below
    r.add("friction", "fric_omega_new", "int64_t", fs, "rad/s", -carried, carried,
          "omega_hat + dw - df B, before saturation")
    # The sums the C forms in 32 bits: each range must fit int32_t.
    act_max = -(-(c.items["FRIC_ACT"]["value"] * tm) >> c.items["FRIC_ACT_SHIFT"]["value"]) + 1
    r.add("friction", "fric_a_sum", "int32_t", ft, "N m", -act_max, tm + act_max,
          "a_hat plus the actuator lag's step, before saturation")
    r.add("friction", "fric_ds_sum", "int32_t", fs, "rad/s", -ds_max, ds_max, "dS's two terms, before saturation")
    w_max = sm + u_max + (f_max * ds_max >> FRICTION_FRAC) + 1
    r.add("friction", "fric_w_sum", "int32_t", fs, "rad/s", -w_max, w_max, "omega_hat + u - f dS, before saturation")
    r.add("friction", "fric_su_sum", "int32_t", fs, "rad/s", -(n + 2) * u_max, (n + 2) * u_max,
          "U + u less the window's oldest u, before saturation")
    r.add("friction", "fric_ss_sum", "int32_t", fs, "rad/s", -(n + 2) * ds_max, (n + 2) * ds_max,
          "B + dS less the window's oldest dS, before saturation")
    r.add("friction", "fric_b_sum", "int32_t", fs, "rad/s", -sm - ds_max, sm + ds_max, "b_acc + dS, before saturation")
    return {
        "consts": [name for name in c.items if name.startswith("FRIC_") and name not in shared],
        "k_w": k_w, "g_f": g_f, "n": n, "act_lag": sched.act_lag,
    }



#: The supervisor's strategies: the value of ``clutch_cal.strategy`` and ``clutch_ctrl_t.strategy``.
STRATEGIES = ("paper", "tdc")
#: Largest |slip rate| the gentle close computes with, per period [rad/s]: 64 rad/s a period is 12,800
#: rad/s^2 at 5 ms, past any driveline; beyond it the lock ramp saturates at the close rate either way.
V_MAX = 64.0
#: The gentle close computes the lock rate that locks within its time left to LOCK_RATE / NEED_PARTS [1].
NEED_PARTS = 64


def tdc_consts(b: Builder, d: ControllerDesign, fs: int, ft: int) -> None:
    """The supervisor's constants of the TDC strategy (gen/twins/friction.py): the table lead, the
    gentle close's lock ramp r = J_s (a_lock^2 - v^2) / (2 y) per period, and its bounds."""
    c, r = b.consts, b.ranges
    T = d.period
    for i, name in enumerate(STRATEGIES):
        c.add(f"STRATEGY_{name.upper()}", i, "uint32_t", f"clutch_cal.strategy of the {name!r} controller")
    lag = round(d.friction.act_lag / T)
    c.add("LAG_STEPS", lag, "uint32_t", "the nominal actuator lag tau_a in periods: the command's lead in phase 2")
    c.add("GENTLE_STEPS", round(GENTLE_MAX / T), "uint32_t", f"longest gentle close ({GENTLE_MAX:g} s) in periods")
    c.add("LOCK_STEP", q(LOCK_RATE * T, fs), "int32_t",
          f"the lock slip rate a_lock = {LOCK_RATE:g} rad/s^2 times T: per period, Q{fs}")
    c.add("GENTLE_SLIP", q(d.J_s * LOCK_RATE**2 / (2.0 * d.close_rate), fs), "int32_t",
          f"slip J_s a_lock^2 / (2 close_rate) under which the gentle close hands over to phase 3's, Q{fs}")
    c.add("GENTLE_HIDDEN", q(d.observer.b, fs), "int32_t",
          f"the slip the estimate can hide: the engine speed samples' error level b = {d.observer.b:g} rad/s, Q{fs}")
    c.add("GENTLE_K", q(d.J_s / (2.0 * T), ft), "int32_t", f"J_s / (2 T) [N m per rad/s], Q{ft}")
    c.add("GENTLE_V_MAX", q(V_MAX, fs), "int32_t", f"bound of the slip rate per period, Q{fs}")
    # 2 y_plan over the periods left saturates past 2 GENTLE_V_MAX, and is needed no finer than
    # a_lock / NEED_PARTS: the dividend drops the low bits under that, and more if cf_udiv_sat's divisor up to
    # GENTLE_STEPS leaves fewer than the quotient's bits (31 - bits(GENTLE_STEPS)).
    need_bits = (2 * c.items["GENTLE_V_MAX"]["value"]).bit_length()
    room = 31 - c.items["GENTLE_STEPS"]["value"].bit_length()
    fine = max(0, (c.items["LOCK_STEP"]["value"] // NEED_PARTS).bit_length() - 1)
    c.add("GENTLE_NEED_SHIFT", max(fine, need_bits - room), "uint32_t",
          f"low bits of 2 y_plan (Q{fs}) dropped before its division by the periods left: under a_lock / {NEED_PARTS}")
    c.add("GENTLE_NEED_BITS", need_bits - c.items["GENTLE_NEED_SHIFT"]["value"], "uint32_t",
          "quotient bits of that division: with the shift, it saturates past 2 GENTLE_V_MAX")
    _k_corr_inv(b)
    close = c.items["CLOSE_STEP"]["value"]
    bits = close.bit_length()
    c.add("GENTLE_BITS", bits, "uint32_t", "quotient bits of the lock ramp's long division: CLOSE_STEP fits")
    c.add("GENTLE_STEP_MAX", close, "int32_t", f"bound of the lock ramp's step: the close rate {d.close_rate:g} N m/s "
          f"of the vehicle file, per period, Q{ft}")
    c.shift("GENTLE_SHIFT", fs, f"a square of two Q{fs} speeds back to Q{fs}")
    sm_if = q(d.speed_max, fs)
    b.gain("ctrl", "RATE_INV", 1.0 / max(1, lag), fs, fs, 2 * sm_if, "1",
           "1 / the gearbox speed's difference span in periods")
    vmax = c.items["GENTLE_V_MAX"]["value"]
    v_sq = (vmax * vmax) >> fs
    r.add("ctrl", "gentle_v", "int32_t", fs, "rad/s", -vmax, vmax, "slip rate per period, clamped")
    # The planned slip's bound: the estimate less the gearbox speed, plus the slip the estimate can hide.
    y_max = c.items["SPEED_STATE_MAX"]["value"] + sm_if + c.items["GENTLE_HIDDEN"]["value"]
    r.add("ctrl", "gentle_need", "int64_t", fs, "rad/s", -vmax, 2 * y_max + vmax,
          "2 y_plan over the periods left plus v: the lock rate per period that locks within them")
    r.add("ctrl", "gentle_num", "int64_t", 2 * fs, "rad/s", -vmax * vmax, vmax * vmax, "a_lock^2 - v^2, per period^2")
    r.product("ctrl", "gentle_dividend", (0, v_sq + 1), (0, c.items["GENTLE_K"]["value"]), fs + ft, "N m",
              "|a_lock^2 - v^2| back to Q fs, times J_s / (2 T)")
    r.product("ctrl", "gentle_part", (1, y_max), (1, 2**bits), fs + ft, "N m",
              f"the planned slip times 2^{bits}, the division's saturation test")


def _k_corr_inv(b: Builder) -> None:
    """k_corr_inv's dividend: floor(2^28 / f) in 16 quotient bits over f in [FRIC_F_MIN, FRIC_F_MAX]."""
    c = b.consts
    dividend = c.items["FRIC_ONE"]["value"] * c.items["KCORR_ONE"]["value"]  # 1 in Q14 over f Q14, to Q14
    f_min = c.items["FRIC_F_MIN"]["value"]
    if not dividend < f_min * 2**16:
        raise OverflowError(f"k_corr_inv: 2^28 / f for f >= {f_min} does not fit 16 quotient bits")
    c.add("KCORR_INV_NUM", dividend, "uint32_t", "k_corr_inv's dividend: 1 in Q14 over f_hat Q14, in Q14 (2^28)")
