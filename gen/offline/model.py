"""Simplified driveline model of the paper, section 2.1 and 2.2.

Every equation of the model lives here and nowhere else:

* equation (1), the four-inertia driveline with a torsional shaft,
  in :func:`driveline_rhs`;
* the state-space form (2) ``x' = A x + B u`` with
  ``x = [y1, y2, theta, Gamma_e, Gamma_c]`` in :func:`state_space`;
* the lurch-free equilibrium (3) in :func:`equilibrium`;
* the final clutch torque ``Gamma_cf(Gamma_e0)`` in :func:`gamma_cf`;
* the quasi-static initial state ``x0(y10, Gamma_e0, Gamma_c0)`` of
  section 3.2 in :func:`initial_state`;
* the exact zero-order-hold discretisation in :func:`discretise_zoh`.

The vehicle's parameters and the series inertias J_t1, J_t2 of (2) are
:class:`gen.config.DrivelineParams`. Units are SI: rad/s, rad, N m, kg m^2, N m/rad, N m s/rad, s.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import expm

from gen.config import DrivelineParams, Vehicle
from gen.errors import UserError

#: Names of the state components of (2), in order.
STATE_NAMES: tuple[str, ...] = ("y1", "y2", "theta", "gamma_e", "gamma_c")
#: Index of each state component.
Y1, Y2, THETA, GAMMA_E, GAMMA_C = range(5)


def driveline_rhs(
    p: DrivelineParams,
    omega: np.ndarray,
    theta: float,
    gamma_e: float,
    gamma_c: float,
) -> tuple[np.ndarray, float]:
    """Right-hand side of equation (1) while the clutch slips.

    ``omega = [omega_e, omega_g, omega_v]`` [rad/s], ``theta`` shaft torsion [rad],
    torques [N m]. Returns ``(d omega/dt [rad/s^2], d theta/dt [rad/s])``.
    """
    _w_e, w_g, w_v = (float(v) for v in omega)  # omega_e does not enter the right-hand side
    shaft = p.k * theta + p.beta * (w_g - w_v)
    dw = np.array(
        [
            (gamma_e - gamma_c) / p.J_e,
            (gamma_c - shaft) / p.J_g,
            shaft / p.J_v,
        ]
    )
    return dw, w_g - w_v


def state_space(p: DrivelineParams) -> tuple[np.ndarray, np.ndarray]:
    """Matrices A (5x5) and B (5x1) of equation (2), exactly as printed."""
    A = np.array(
        [
            [0.0, p.beta / p.J_g, p.k / p.J_g, 1.0 / p.J_e, -1.0 / p.J_t1],
            [0.0, -p.beta / p.J_t2, -p.k / p.J_t2, 0.0, 1.0 / p.J_g],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    B = np.array([[0.0], [0.0], [0.0], [0.0], [1.0]])
    return A, B


def gamma_cf(p: DrivelineParams, gamma_e0: float | np.ndarray) -> float | np.ndarray:
    """Final clutch torque (J_g + J_v) Gamma_e0 / (J_e + J_g + J_v) [N m]."""
    return (p.J_g + p.J_v) * gamma_e0 / p.J_total


def equilibrium(p: DrivelineParams, gamma_e0: float) -> np.ndarray:
    """Lurch-free equilibrium x_eq of equation (3) for a constant engine torque [N m]."""
    return np.array(
        [
            0.0,
            0.0,
            p.J_v * gamma_e0 / (p.k * p.J_total),
            gamma_e0,
            gamma_cf(p, gamma_e0),
        ]
    )


def initial_state(p: DrivelineParams, y10: float, gamma_e0: float, gamma_c0: float) -> np.ndarray:
    """Initial state x0 of section 3.2: slip y10 [rad/s], y2 = 0, shaft twist in quasi-statics."""
    return np.array(
        [
            y10,
            0.0,
            p.J_v * gamma_c0 / (p.k * (p.J_g + p.J_v)),
            gamma_e0,
            gamma_c0,
        ]
    )


def discretise_zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation over dt [s] via one augmented matrix exponential.

    ``exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def check_discretisable(v: Vehicle) -> None:
    """The model (2) and its ZOH at dt must be finite numbers (extreme but positive values can overflow)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            A, B = state_space(v.driveline)
            Ad, Bd = discretise_zoh(A, B, v.optimal.dt)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):  # a series inertia that underflows to 0
            A = Ad = Bd = np.full((1, 1), np.nan)
    if not all(np.all(np.isfinite(m)) for m in (A, Ad, Bd)):
        raise UserError(v.source, "driveline", "expected inertias, stiffness and damping for which the model (2) "
                        f"discretised at optimal.dt = {v.optimal.dt:g} s is finite")
