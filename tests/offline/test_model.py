"""The driveline model: (2) derived from (1), the equilibrium (3), x0 of section 3.2, the exact ZOH.

The references here are the paper's equations and independent numerics
(finite differences, ODE integration, scipy's own discretisation), never the
module's output pasted back.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from helpers.paper import paper_A_B, paper_gamma_cf, paper_x0, paper_x_eq
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from gen.config import load_vehicle
from gen.offline.model import (
    STATE_NAMES,
    DrivelineParams,
    discretise_zoh,
    driveline_rhs,
    equilibrium,
    gamma_cf,
    initial_state,
    state_space,
)

REFERENCE = load_vehicle(None).driveline
#: A second, deliberately different driveline so that no identity holds by numerical coincidence.
OTHER = DrivelineParams(J_e=0.21, J_g=0.035, J_v=1.3, k=145.0, beta=2.2)
PARAMS = [pytest.param(REFERENCE, id="reference"), pytest.param(OTHER, id="other")]


def x_dot_from_eq1(p: DrivelineParams, x: np.ndarray, u: float, omega_v: float = 40.0) -> np.ndarray:
    """d/dt of x = [y1, y2, theta, Gamma_e, Gamma_c] computed through equation (1).

    x fixes only speed differences, so pick speeds consistent with it
    (omega_v arbitrary, omega_g = omega_v + y2, omega_e = omega_g + y1), evaluate
    (1), and map the derivatives back: y1' = omega_e' - omega_g', y2' = omega_g' - omega_v',
    Gamma_e' = 0 (constant engine torque), Gamma_c' = u.
    """
    y1, y2, theta, ge, gc = x
    omega_g = omega_v + y2
    omega = np.array([omega_g + y1, omega_g, omega_v])
    dw, dtheta = driveline_rhs(p, omega, theta, ge, gc)
    return np.array([dw[0] - dw[1], dw[1] - dw[2], dtheta, 0.0, u])


def test_state_names_follow_the_paper() -> None:
    assert STATE_NAMES == ("y1", "y2", "theta", "gamma_e", "gamma_c")


def test_equation_1_in_physical_form() -> None:
    """driveline_rhs is (1): check each line of (1) on a hand-chosen state."""
    p = OTHER
    w = np.array([150.0, 90.0, 88.0])
    theta, ge, gc = 0.3, 80.0, 60.0
    dw, dth = driveline_rhs(p, w, theta, ge, gc)
    shaft = p.k * theta + p.beta * (w[1] - w[2])
    assert dw[0] * p.J_e == pytest.approx(ge - gc, rel=1e-14)
    assert dw[1] * p.J_g == pytest.approx(gc - shaft, rel=1e-14)
    assert dw[2] * p.J_v == pytest.approx(shaft, rel=1e-14)
    assert dth == pytest.approx(w[1] - w[2], rel=1e-14)
    # Momentum balance: the total angular momentum changes only by the engine torque.
    assert p.J_e * dw[0] + p.J_g * dw[1] + p.J_v * dw[2] == pytest.approx(ge, rel=1e-12)


@pytest.mark.parametrize("p", PARAMS)
def test_equation_2_from_equation_1_by_finite_differences(p: DrivelineParams) -> None:
    A, B = state_space(p)
    rng = np.random.default_rng(2)
    x_ref = np.array([30.0, -2.0, 0.4, 70.0, 55.0])
    h = 1e-3
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        col = (x_dot_from_eq1(p, x_ref + e, 0.0) - x_dot_from_eq1(p, x_ref - e, 0.0)) / (2 * h)
        scale = np.max(np.abs(A)) + 1.0
        np.testing.assert_allclose(col, A[:, j], rtol=0, atol=1e-9 * scale, err_msg=f"column {STATE_NAMES[j]}")
    b = (x_dot_from_eq1(p, x_ref, h) - x_dot_from_eq1(p, x_ref, -h)) / (2 * h)
    np.testing.assert_allclose(b, B[:, 0], rtol=0, atol=1e-9)
    # The map is affine with no constant term: x' = A x + B u everywhere, whatever the common speed.
    for _ in range(20):
        x = rng.normal(size=5) * np.array([50.0, 5.0, 0.5, 100.0, 100.0])
        u = float(rng.normal() * 200.0)
        for omega_v in (0.0, 37.0, 400.0):
            lhs = x_dot_from_eq1(p, x, u, omega_v)
            np.testing.assert_allclose(lhs, A @ x + B[:, 0] * u, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("p", PARAMS)
def test_equation_2_exactly_as_printed(p: DrivelineParams) -> None:
    A, B = state_space(p)
    A_paper, B_paper = paper_A_B(p)
    np.testing.assert_allclose(A, A_paper, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(B, B_paper)
    assert p.J_t1 == pytest.approx(p.J_e * p.J_g / (p.J_e + p.J_g), rel=1e-15)
    assert p.J_t2 == pytest.approx(p.J_g * p.J_v / (p.J_g + p.J_v), rel=1e-15)


@pytest.mark.parametrize("p", PARAMS)
@pytest.mark.parametrize("ge", [30.0, 75.0, 120.0])
def test_equilibrium_3(p: DrivelineParams, ge: float) -> None:
    A, _ = state_space(p)
    x_eq = equilibrium(p, ge)
    J = p.J_e + p.J_g + p.J_v
    np.testing.assert_allclose(x_eq, paper_x_eq(p, ge), rtol=1e-15)
    # An equilibrium of (2) with u = 0.
    np.testing.assert_allclose(A @ x_eq, np.zeros(5), atol=1e-12 * ge)
    # Gamma_cf is its clutch torque.
    assert x_eq[4] == pytest.approx(gamma_cf(p, ge), rel=1e-15)
    assert gamma_cf(p, ge) == pytest.approx(paper_gamma_cf(p, ge), rel=1e-15)
    # Lurch free in (1): all three speeds equal and all three accelerate alike, at Gamma_e / J.
    w = np.full(3, 120.0)
    dw, dth = driveline_rhs(p, w, x_eq[2], ge, x_eq[4])
    np.testing.assert_allclose(dw, np.full(3, ge / J), rtol=1e-12)
    assert dth == 0.0


def test_gamma_cf_is_vectorised_and_linear() -> None:
    g = np.array([30.0, 60.0, 120.0])
    np.testing.assert_allclose(gamma_cf(REFERENCE, g), (0.02 + 0.52) / (0.16 + 0.02 + 0.52) * g, rtol=1e-15)


@pytest.mark.parametrize("p", PARAMS)
def test_initial_state_is_quasi_static(p: DrivelineParams) -> None:
    A, B = state_space(p)
    for y10, ge, gc0 in [(10.0, 30.0, 40.0), (81.0, 120.0, 150.0), (0.0, 50.0, 50.0)]:
        x0 = initial_state(p, y10, ge, gc0)
        np.testing.assert_allclose(x0, paper_x0(p, y10, ge, gc0), rtol=1e-15)
        assert x0[0] == y10 and x0[3] == ge and x0[4] == gc0
        assert x0[1] == 0.0  # y2(t0) = 0: the shaft oscillation has died out
        x_dot = A @ x0  # at t0, whatever u is, y2' does not depend on it (B[1] = 0)
        assert B[1, 0] == 0.0
        assert abs(x_dot[1]) <= 1e-12 * (np.max(np.abs(A)) * gc0)  # and it stays: dy2/dt = 0
        # The twist transmits the torque that accelerates gearbox and vehicle as one body.
        assert p.k * x0[2] == pytest.approx(p.J_v / (p.J_g + p.J_v) * gc0, rel=1e-14)


@pytest.mark.parametrize("p", PARAMS)
def test_x0_at_zero_slip_and_final_torque_is_x_eq(p: DrivelineParams) -> None:
    ge = 70.0
    np.testing.assert_allclose(initial_state(p, 0.0, ge, float(gamma_cf(p, ge))), equilibrium(p, ge), rtol=1e-14)


def rk4(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, t: float, steps: int) -> np.ndarray:
    """Classical fourth-order Runge-Kutta over [0, t] in ``steps`` steps."""
    h = t / steps
    x = x0.copy()
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("p", PARAMS)
@pytest.mark.parametrize("dt", [0.001, 0.005, 0.01, 0.05])
def test_zoh_against_integration_of_equation_1(p: DrivelineParams, dt: float) -> None:
    """x_{k+1} = Ad x_k + Bd u_k equals integrating (1) over dt with u held constant."""
    A, B = state_space(p)
    Ad, Bd = discretise_zoh(A, B, dt)
    rng = np.random.default_rng(int(dt * 1e4))
    for _ in range(3):
        x0 = np.array([40.0, 3.0, 0.5, 90.0, 80.0]) * rng.uniform(0.2, 1.5, 5)
        u = float(rng.uniform(-300.0, 0.0))
        step = Ad @ x0 + Bd[:, 0] * u
        ivp = solve_ivp(lambda _t, x, u=u: x_dot_from_eq1(p, x, u), (0.0, dt), x0,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(step, ivp.y[:, -1], rtol=1e-9, atol=1e-9)
        fine = rk4(lambda x, u=u: x_dot_from_eq1(p, x, u), x0, dt, 400)
        np.testing.assert_allclose(step, fine, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("p", PARAMS)
@pytest.mark.parametrize("dt", [0.001, 0.01, 0.1])
def test_zoh_against_scipy_cont2discrete(p: DrivelineParams, dt: float) -> None:
    A, B = state_space(p)
    Ad, Bd = discretise_zoh(A, B, dt)
    Ad_ref, Bd_ref, *_ = cont2discrete((A, B, np.eye(5), np.zeros((5, 1))), dt, method="zoh")
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("p", PARAMS)
def test_zoh_is_not_euler_and_composes(p: DrivelineParams) -> None:
    A, B = state_space(p)
    Ad, Bd = discretise_zoh(A, B, 0.01)
    Ad2, Bd2 = discretise_zoh(A, B, 0.02)
    # Two steps of dt with the same u are one step of 2 dt (semigroup property of the exact map).
    np.testing.assert_allclose(Ad @ Ad, Ad2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Ad @ Bd + Bd, Bd2, rtol=1e-12, atol=1e-14)
    # And it is not forward Euler, which differs at first order in the stiff slipping mode.
    assert np.max(np.abs(Ad - (np.eye(5) + A * 0.01))) > 1e-3
    # Gamma_e stays constant, Gamma_c integrates u exactly.
    np.testing.assert_array_equal(Ad[3], np.eye(5)[3])
    assert Bd[4, 0] == pytest.approx(0.01, rel=1e-14) and Bd[3, 0] == 0.0


def test_a_model_that_overflows_is_refused_quietly() -> None:
    """Inertias and stiffness far apart (each positive) overflow the ZOH at dt: one UserError naming the
    section and the step, and no floating-point warning escapes to the user's terminal."""
    import dataclasses
    import warnings

    from gen.config import DrivelineParams, load_vehicle
    from gen.errors import UserError
    from gen.offline.model import check_discretisable

    veh = load_vehicle()
    check_discretisable(veh)  # the reference vehicle is fine
    bad = dataclasses.replace(veh, driveline=DrivelineParams(J_e=1e-300, J_g=1e-300, J_v=0.5, k=1e300, beta=1e300))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UserError) as exc:
            check_discretisable(bad)
    text = str(exc.value)
    assert text.startswith(f"clutchgen: error: {veh.source}: driveline: expected inertias, stiffness and damping")
    assert "finite" in text and f"{veh.optimal.dt:g} s" in text
