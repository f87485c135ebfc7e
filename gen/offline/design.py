"""Stage 5: the controller's design in floating point, section 3.3 and 3.4 of the paper.

Everything here is a real number with its SI unit; :mod:`gen.codegen.quantise` and
:mod:`gen.codegen.spec` turn it into fixed-point constants. The equations:

Observer (Theorem 1), on the delayed time axis t - tau_0, with the sign
convention that makes the error dynamics stable (k1, k2 > 0)::

    d omega_hat/dt   = (Gamma_e_bar - Gamma_c_hat) / J_e + k1 (omega_bar - omega_hat)
    d Gamma_c_hat/dt = -k2 (omega_bar - omega_hat)

The error w = [omega_e - omega_hat, Gamma_c - Gamma_c_hat] then obeys
w' = [[-k1, -1/J_e], [k2, 0]] w + [Gamma_e_tilde / J_e, u], characteristic
polynomial s^2 + k1 s + k2 / J_e; a double pole lambda < 0 gives k1 = -2 lambda
and k2 = J_e lambda^2. (The paper prints the second line as Gamma_c_hat = k2 (.)
and means its derivative; with its sign, k2 would have to be negative.)

lambda minimises the paper's bound gamma_1 a + gamma_2 b with gamma_1 = -1/(J_e lambda),
gamma_2 = -4 lambda, a = |[Gamma_e_tilde, u_max]|, b = the speed sampling noise:
lambda* = -sqrt(a / (4 J_e b)), limited to |lambda| <= lambda_max.

Discretisation at the controller period T with the measurements held over the
step (zero-order hold): writing the observer as x' = F (x - m) with
x = [omega_hat, Gamma_c_hat], m = [omega_bar, Gamma_e_bar] and
F = [[-k1, -1/J_e], [k2, 0]], exactly x+ = x + (I - exp(F T)) (m - x).
The innovation form keeps any fixed point of the measurements a fixed point of
the estimate, whatever the rounding of the coefficients.

Predictor (section 3.3, with the factor tau_0 the paper's formula omits)::

    omega_hat(t) = omega_hat(t - tau_0) + tau_0 / J_e (Gamma_e_bar(t - tau_0) - Gamma_c_hat(t - tau_0))

Stabiliser by direct synthesis: at frequencies below the slipping mode the
slip obeys J_s y1' = J_s Gamma_e / J_e - Gamma_c with
J_s = J_e (J_g + J_v) / (J_e + J_g + J_v); asking the tracking error for a
first-order response with time constant T_cl gives the proportional law
Gamma_stab = (J_s / T_cl) (y1 - y1*).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from gen.config import Vehicle
from gen.offline.friction import FrictionSchedule, friction_schedule


@dataclass(frozen=True)
class ObserverDesign:
    """Observer gains and their discretisation."""

    a: float  # input disturbance level |[Gamma_e_tilde, u_max]| [N m, N m/s]
    b: float  # speed noise level [rad/s]
    lam: float  # double pole [rad/s], negative
    k1: float  # [1/s]
    k2: float  # [N m s / rad ... N m per (rad/s) per s]
    F: np.ndarray  # continuous error/observer matrix (2x2)
    M: np.ndarray  # I - exp(F T): innovation gains per period (2x2)
    gamma1: float  # -1/(J_e lambda) [rad/s per N m]
    gamma2: float  # -4 lambda [1/s]


@dataclass(frozen=True)
class ControllerDesign:
    """The whole controller in SI units, ready to quantise."""

    period: float  # T [s]
    J_e: float  # [kg m^2]
    observer: ObserverDesign
    tau0: float  # CAN speed delay [s]
    delay_steps: int  # torque samples held to align Gamma_e_bar with omega_bar
    pred_gain: float  # tau_0 / J_e [rad/s per N m]
    J_s: float  # slip inertia for the stabiliser [kg m^2]
    kp: float  # stabiliser gain J_s / T_cl [N m per rad/s]
    stab_limit: float  # |Gamma_stab| bound [N m]
    cf_ratio: float  # Gamma_cf / Gamma_e0 = (J_g + J_v) / J_total [1]
    horizon_steps: int  # optimal phase length in controller periods
    t_step_cells: float  # table cells advanced per controller period, T / dt [1]
    k_corr_min: float
    k_corr_max: float
    pedal_on: float  # [1]
    launch_pedal: tuple[float, ...]  # [1]
    launch_engine: tuple[float, ...]  # [N m]
    launch_clutch: tuple[float, ...]  # [N m]
    clutch_rate: float  # [N m/s]
    clamp_torque: float  # [N m]
    close_rate: float  # [N m/s]
    stall_guard: float  # [rad/s]
    open_loop_timeout: float  # [s]
    fallback_ratio: float  # [1]
    stall_margin: float  # [rad/s]
    fallback_rate: float  # [N m/s]
    abort_rate: float  # [N m/s]
    can_timeout: float  # [s]
    speed_max: float  # [rad/s]
    torque_max: float  # [N m]
    friction: FrictionSchedule  # the TDC friction observer's gains and constants (issue 9)
    strategy: str  # the controller a launch runs: 'paper' or 'tdc'


def observer_bound(J_e: float, lam: float, a: float, b: float) -> float:
    """The paper's bound gamma_1 a + gamma_2 b for a double pole lam < 0 [rad/s]."""
    return -a / (J_e * lam) - 4.0 * lam * b


def choose_pole(J_e: float, a: float, b: float, lam_max: float) -> float:
    """lambda* = -sqrt(a / (4 J_e b)) minimises observer_bound; limited to |lambda| <= lam_max."""
    return -min(math.sqrt(a / (4.0 * J_e * b)), lam_max)


def design_observer(veh: Vehicle) -> ObserverDesign:
    """Gains from the configured noise levels and their ZOH discretisation at the controller period."""
    ob = veh.observer
    J_e = veh.driveline.J_e
    a = math.hypot(ob.torque_error, ob.u_max)
    b = ob.speed_noise
    lam = choose_pole(J_e, a, b, ob.lambda_max)
    k1, k2 = -2.0 * lam, J_e * lam * lam
    F = np.array([[-k1, -1.0 / J_e], [k2, 0.0]])
    M = np.eye(2) - expm(F * veh.controller.period)
    return ObserverDesign(a=a, b=b, lam=lam, k1=k1, k2=k2, F=F, M=M,
                          gamma1=-1.0 / (J_e * lam), gamma2=-4.0 * lam)


def design(veh: Vehicle) -> ControllerDesign:
    """The float design of every block for one vehicle."""
    p = veh.driveline
    c = veh.controller
    T = c.period
    J_s = p.J_e * (p.J_g + p.J_v) / p.J_total
    return ControllerDesign(
        period=T,
        J_e=p.J_e,
        observer=design_observer(veh),
        tau0=veh.can.delay,
        delay_steps=round((veh.can.delay - veh.can.torque_delay) / T),
        pred_gain=veh.can.delay / p.J_e,
        J_s=J_s,
        kp=J_s / veh.stabiliser.time_constant,
        stab_limit=veh.stabiliser.limit,
        cf_ratio=(p.J_g + p.J_v) / p.J_total,
        horizon_steps=round(veh.optimal.horizon / T),
        t_step_cells=T / veh.optimal.dt,
        k_corr_min=veh.stabiliser.k_corr_min,
        k_corr_max=veh.stabiliser.k_corr_max,
        pedal_on=c.pedal_on,
        launch_pedal=tuple(veh.launch.pedal),
        launch_engine=tuple(veh.launch.engine_torque),
        launch_clutch=tuple(veh.launch.clutch_torque),
        clutch_rate=veh.launch.clutch_rate,
        clamp_torque=c.clamp_torque,
        close_rate=c.close_rate,
        stall_guard=c.stall_guard,
        open_loop_timeout=c.open_loop_timeout,
        fallback_ratio=c.fallback_ratio,
        stall_margin=c.stall_margin,
        fallback_rate=c.fallback_rate,
        abort_rate=c.abort_rate,
        can_timeout=veh.can.timeout,
        speed_max=c.speed_max,
        torque_max=c.torque_max,
        friction=friction_schedule(veh),
        strategy=c.strategy,
    )
