"""The observer of the generated C (and of the twin) against Theorem 1's steady-state theory.

The observer (gen/offline/design.py's docstring, the paper's Theorem 1 with
the derivative sign) is

    d omega_hat/dt   = (Gamma_e_bar - Gamma_c_hat) / J_e + k1 (omega_bar - omega_hat)
    d Gamma_c_hat/dt = -k2 (omega_bar - omega_hat)

with k1 = -2 lambda, k2 = J_e lambda^2 for the double pole lambda < 0. The
engine is J_e omega' = Gamma_e - Gamma_c. With the errors e_w = omega_hat -
omega and e_g = Gamma_c_hat - Gamma_c, and the clutch torque ramping at u
[N m/s]:

    e_w' = -k1 e_w - e_g / J_e,     e_g' = k2 e_w - u

whose equilibrium is e_w = u / k2 and e_g = -k1 J_e u / k2 = -2 u / |lambda|:
the estimate lags a rising clutch torque by 2 u / |lambda| newton metres,
and by nothing for a constant one (u = 0).

The C discretises the observer exactly with the measurements held over the
period T (x+ = x + (I - exp(F T)) (m - x)). Here the engine torque ramps with
the clutch torque, so that the engine speed is constant (the launch regime:
speed held while both torques rise) and its sample is exact; the held engine
torque lags the true one by d(t) = u (t - kT) in [0, u T). That lag enters
the error as e_g = -2 u / |lambda| - (h * d) with the impulse response
h(t) = lambda^2 t exp(lambda t) >= 0 of unit area (the transfer
lambda^2 / (s - lambda)^2 from a Gamma_e_bar offset to e_g, derived from the
two error equations). So after the transient, at every sample,

    -2 u / |lambda| - u T  <=  e_g  <=  -2 u / |lambda|

plus the fixed-point terms: half a torque lsb on the held input (unit DC
gain) and, per step, the rounding of the four gain products and the stored
gains' resolution, propagated by the discrete error system
A = exp(F T) (its l1 gain, summed here from A's powers with scipy's expm,
independently of the design's M).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from helpers.fwfixtures import Built

from gen.codegen.fixedpoint import q
from gen.offline.design import design
from gen.twins.state import Observer

OMEGA_0 = 150.0  # rad/s, the engine speed held during the ramp
GAMMA_0 = 20.0  # N m, the clutch (and engine) torque at the start of the ramp


def _fracs(b: Built) -> tuple[int, int]:
    return int(b.spec["fmt"]["speed"]["frac"]), int(b.spec["fmt"]["torque"]["frac"])


def _rounding_bound(b: Built, lam: float, e_w_max: float, e_g_max: float) -> float:
    """The l1 gain of A = exp(F T) from a per-step injection into the torque estimate's error, times the
    largest injection: two half-lsb roundings per state component, plus each stored gain c / 2^s's
    difference from the exact I - exp(F T) times the largest innovation [N m]."""
    veh = b.fw.vehicle
    J_e, T = veh.driveline.J_e, veh.controller.period
    fs, ft = _fracs(b)
    k1, k2 = -2.0 * lam, J_e * lam * lam
    F = np.array([[-k1, -1.0 / J_e], [k2, 0.0]])
    A = scipy.linalg.expm(F * T)
    M = np.eye(2) - A
    c = b.spec["consts"]
    # raw gains: M11 speed->speed, M12 torque->speed, M21 speed->torque, M22 torque->torque
    scale = {"OBS_M11": 1.0, "OBS_M12": 2.0 ** (fs - ft), "OBS_M21": 2.0 ** (ft - fs), "OBS_M22": 1.0}
    exact = {"OBS_M11": M[0, 0], "OBS_M12": M[0, 1], "OBS_M21": M[1, 0], "OBS_M22": M[1, 1]}
    derr = {k: abs(int(c[k]["value"]) / 2.0 ** int(c[k + "_SHIFT"]["value"]) - exact[k] * scale[k])
            for k in exact}
    # per-step injection in SI: rounding (2 half lsb) + coefficient error x innovation (raw -> SI)
    r_w = 2.0**-fs + (derr["OBS_M11"] * e_w_max * 2.0**fs + derr["OBS_M12"] * e_g_max * 2.0**ft) * 2.0**-fs
    r_g = 2.0**-ft + (derr["OBS_M21"] * e_w_max * 2.0**fs + derr["OBS_M22"] * e_g_max * 2.0**ft) * 2.0**-ft
    gain_w = gain_g = 0.0
    P = np.eye(2)
    for _ in range(20000):
        gain_w += abs(P[1, 0])
        gain_g += abs(P[1, 1])
        P = A @ P
        if np.max(np.abs(P)) < 1e-14:
            break
    return gain_w * r_w + gain_g * r_g + 0.5 * 2.0**-ft


def _run(b: Built, u: float, steps: int, w_hat0: float, g_hat0: float) -> tuple[np.ndarray, np.ndarray]:
    """The torque estimation error Gamma_c_hat - Gamma_c [N m] after each step, C and twin. Step k is
    given the samples at t = kT; the estimate it returns is the one for t = (k + 1) T."""
    veh = b.fw.vehicle
    T = veh.controller.period
    fs, ft = _fracs(b)
    o_c = b.ffi.new("clutch_observer_t *", {"omega_hat": q(w_hat0, fs), "gamma_c_hat": q(g_hat0, ft)})
    o_t = Observer(q(w_hat0, fs), q(g_hat0, ft))
    err_c, err_t = np.empty(steps), np.empty(steps)
    for k in range(steps):
        gamma_e = GAMMA_0 + u * k * T  # equal to Gamma_c: the engine speed stays OMEGA_0
        b.lib.clutch_observer_step(o_c, q(OMEGA_0, fs), q(gamma_e, ft))
        b.twin.observer_step(o_t, q(OMEGA_0, fs), q(gamma_e, ft))
        truth = GAMMA_0 + u * (k + 1) * T
        err_c[k] = o_c.gamma_c_hat * 2.0**-ft - truth
        err_t[k] = o_t.gamma_c_hat * 2.0**-ft - truth
    return err_c, err_t


def _settled(lam: float, T: float) -> int:
    """Steps after which the double pole's transient t exp(lambda t) terms are below 1e-9 of their start."""
    t = 1.0 / abs(lam)
    while math.exp(lam * t) * (1.0 + abs(lam) * t) > 1e-9:
        t += T
    return math.ceil(t / T)


@pytest.mark.parametrize("u", [40.0, 100.0, 250.0])
def test_observer_lags_a_clutch_torque_ramp_by_2u_over_lambda(fw_default: Built, u: float) -> None:
    """A ramp of u N m/s: the steady error is -2 u / |lambda|, within the hold band u T below it (module
    docstring) and the fixed-point terms, in the C and in the twin."""
    b = fw_default
    veh = b.fw.vehicle
    lam, T = design(veh).observer.lam, veh.controller.period
    n0 = _settled(lam, T)
    steps = n0 + 100
    top = int(b.spec["consts"]["TORQUE_STATE_MAX"]["value"]) * 2.0 ** -_fracs(b)[1]
    assert GAMMA_0 + u * steps * T < top, "the ramp must stay inside the torque state's range"
    err_c, err_t = _run(b, u, steps, OMEGA_0, GAMMA_0)
    theory = -2.0 * u / abs(lam)
    slack = _rounding_bound(b, lam, e_w_max=u / (veh.driveline.J_e * lam * lam) + 1.0,
                            e_g_max=2.0 * u / abs(lam) + u * T + 1.0)
    for err in (err_c, err_t):
        tail = err[n0:]
        assert np.all(tail <= theory + slack), (tail.max(), theory)
        assert np.all(tail >= theory - u * T - slack), (tail.min(), theory - u * T)
    # the hold band is a real effect of the sampled torque, not slack: the mean sits inside it
    assert theory - u * T < float(np.mean(err_c[n0:])) < theory


def test_observer_has_no_steady_error_on_a_constant_clutch_torque(fw_default: Built) -> None:
    """u = 0: started 10 rad/s and 60 N m off, the estimate converges onto the constant clutch torque and
    the engine speed (the innovation form makes a steady measurement a fixed point) to the fixed-point
    terms only."""
    b = fw_default
    veh = b.fw.vehicle
    lam, T = design(veh).observer.lam, veh.controller.period
    n0 = _settled(lam, T)
    err_c, err_t = _run(b, 0.0, n0 + 100, OMEGA_0 - 10.0, GAMMA_0 + 60.0)
    slack = _rounding_bound(b, lam, e_w_max=1.0, e_g_max=1.0)
    for err in (err_c, err_t):
        assert np.all(np.abs(err[n0:]) <= slack), np.abs(err[n0:]).max()
