"""The paper's formulas, transcribed for the tests independently of gen/offline/model.py.

Section 2.2: (2) and (3); section 3.2: x0. The ZOH here is scipy's
``cont2discrete``, not the matrix exponential of gen/offline/model.py.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import cont2discrete

from gen.offline.model import DrivelineParams


def paper_A_B(p: DrivelineParams) -> tuple[np.ndarray, np.ndarray]:
    """A (5x5) and B (5x1) of (2), as printed."""
    Jt1 = p.J_e * p.J_g / (p.J_e + p.J_g)
    Jt2 = p.J_g * p.J_v / (p.J_g + p.J_v)
    A = np.zeros((5, 5))
    A[0] = [0, p.beta / p.J_g, p.k / p.J_g, 1 / p.J_e, -1 / Jt1]
    A[1] = [0, -p.beta / Jt2, -p.k / Jt2, 0, 1 / p.J_g]
    A[2] = [0, 1, 0, 0, 0]
    return A, np.array([[0.0], [0.0], [0.0], [0.0], [1.0]])


def paper_gamma_cf(p: DrivelineParams, ge: float) -> float:
    """Gamma_cf = (J_g + J_v) Gamma_e0 / (J_e + J_g + J_v) [N m]."""
    return (p.J_g + p.J_v) * ge / (p.J_e + p.J_g + p.J_v)


def paper_x_eq(p: DrivelineParams, ge: float) -> np.ndarray:
    """x_eq of (3)."""
    J = p.J_e + p.J_g + p.J_v
    return np.array([0.0, 0.0, p.J_v * ge / (p.k * J), ge, (p.J_g + p.J_v) * ge / J])


def paper_x0(p: DrivelineParams, y10: float, ge: float, gc0: float) -> np.ndarray:
    """x0 of section 3.2."""
    return np.array([y10, 0.0, p.J_v * gc0 / (p.k * (p.J_g + p.J_v)), ge, gc0])


def scipy_zoh(p: DrivelineParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of (2) over dt [s] by scipy.signal.cont2discrete."""
    A, B = paper_A_B(p)
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(5), np.zeros((5, 1))), dt, method="zoh")
    return Ad, Bd[:, 0]


def simulate(p: DrivelineParams, dt: float, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States x_0 .. x_N of the ZOH model under u_0 .. u_{N-1}, shape (N + 1, 5)."""
    Ad, Bd = scipy_zoh(p, dt)
    x = np.empty((len(u) + 1, 5))
    x[0] = x0
    for k, uk in enumerate(u):
        x[k + 1] = Ad @ x[k] + Bd * uk
    return x
