"""Every derived constant of the controller design from an independent derivation, for two vehicles.

Each test states the physics or the algebra the constant comes from and
recomputes it without :mod:`gen.offline.design`'s formula: eigenvalues of the
error dynamics, an ODE integration, the rigid-shaft slip equation, the
lock-up condition of equation (1) in exact rationals, the first-order
closed-loop time constant, the sampling arithmetic of the CAN frames.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gen.config import Vehicle, load_vehicle, with_overrides
from gen.offline.design import ControllerDesign, design, observer_bound


def _variant() -> Vehicle:
    """A second car: heavier engine flywheel, stiffer shaft, slower CAN and a 10 ms task."""
    v = load_vehicle()
    v = with_overrides(v, "driveline", J_e=0.21, J_g=0.027, k=85.0, beta=2.5)
    v = with_overrides(v, "can", delay=0.05, torque_delay=0.01)
    return with_overrides(v, "controller", period=0.01)


VEHICLES = {"reference": load_vehicle, "variant": _variant}


# Function scope on purpose: mutmut maps each test to the functions it calls, and a design computed once
# per module would be charged to the first test only (design() costs a 2x2 expm).
@pytest.fixture(params=sorted(VEHICLES))
def car(request: pytest.FixtureRequest) -> tuple[Vehicle, ControllerDesign]:
    veh = VEHICLES[request.param]()
    return veh, design(veh)


def test_the_variant_differs_where_it_matters() -> None:
    """The second vehicle would expose a formula that ignores an inertia, the delay or the period."""
    a, b = design(load_vehicle()), design(_variant())
    assert a.J_e != b.J_e and a.tau0 != b.tau0 and a.period != b.period and a.cf_ratio != b.cf_ratio


def test_observer_error_dynamics_have_the_double_pole(car: tuple[Vehicle, ControllerDesign]) -> None:
    """Theorem 1's error system w' = [[-k1, -1/J_e], [k2, 0]] w must have both eigenvalues at lambda.

    Built here from k1, k2 and J_e (not from the design's F): trace 2 lambda, determinant lambda^2."""
    veh, d = car
    o = d.observer
    E = np.array([[-o.k1, -1.0 / veh.driveline.J_e], [o.k2, 0.0]])
    assert np.trace(E) == pytest.approx(2.0 * o.lam, rel=1e-12)
    assert np.linalg.det(E) == pytest.approx(o.lam**2, rel=1e-9)
    assert o.lam < 0.0 and o.k1 > 0.0 and o.k2 > 0.0


def test_the_pole_minimises_the_papers_bound(car: tuple[Vehicle, ControllerDesign]) -> None:
    """lambda* is where gamma_1 a + gamma_2 b is least (unless limited by lambda_max): a grid search agrees."""
    veh, d = car
    o = d.observer
    lams = -np.geomspace(0.1, veh.observer.lambda_max, 20001)
    best = lams[np.argmin([observer_bound(veh.driveline.J_e, float(x), o.a, o.b) for x in lams])]
    assert o.lam == pytest.approx(float(best), rel=2e-3)
    assert o.a == pytest.approx(float(np.hypot(veh.observer.torque_error, veh.observer.u_max)))


def test_observer_bound_constants_are_the_papers(car: tuple[Vehicle, ControllerDesign]) -> None:
    """Theorem 1 for the double pole (the paper's text): gamma_1 = -1 / (J_e lambda), gamma_2 = -4 lambda, with
    a = |[Gamma_e_tilde, u_max]| and b the speed noise level; in exact rationals from the pole."""
    veh, d = car
    o = d.observer
    lam, J_e = Fraction(o.lam), Fraction(veh.driveline.J_e)
    assert o.gamma1 == pytest.approx(float(-1 / (J_e * lam)), rel=1e-12)
    assert o.gamma2 == pytest.approx(float(-4 * lam), rel=1e-12)
    assert o.b == veh.observer.speed_noise
    te, um = Fraction(veh.observer.torque_error), Fraction(veh.observer.u_max)
    assert Fraction(o.a) ** 2 == pytest.approx(te**2 + um**2, rel=1e-12)
    # the design's continuous error matrix is Theorem 1's, built from the gains
    E = np.array([[-o.k1, -1.0 / veh.driveline.J_e], [o.k2, 0.0]])
    np.testing.assert_allclose(o.F, E, rtol=1e-15)


def test_observer_discretisation_matches_an_ode_solve(car: tuple[Vehicle, ControllerDesign]) -> None:
    """x+ = x + M (m - x) over one period with the measurements held: integrate x' = F (x - m) and compare."""
    veh, d = car
    o = d.observer
    J_e = veh.driveline.J_e
    m = np.array([150.0, 60.0])  # held measurement: omega_bar [rad/s], Gamma_e_bar [N m]
    x0 = np.array([140.0, 10.0])

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        w_hat, g_hat = x
        return np.array([(m[1] - g_hat) / J_e + o.k1 * (m[0] - w_hat), -o.k2 * (m[0] - w_hat)])

    sol = solve_ivp(rhs, (0.0, d.period), x0, rtol=1e-12, atol=1e-12, method="DOP853")
    assert np.allclose(x0 + o.M @ (m - x0), sol.y[:, -1], rtol=1e-9, atol=1e-9)


def test_predictor_gain_from_a_synthetic_engine(car: tuple[Vehicle, ControllerDesign]) -> None:
    """J_e omega' = Gamma_e - Gamma_c: over tau_0 the speed moves by tau_0 (Gamma_e - Gamma_c) / J_e.

    An engine with constant torques is integrated over tau_0; the predictor's gain times the torque
    difference must give that change (so a gain of (tau_0 + T) / J_e fails)."""
    veh, d = car
    g_e, g_c = 90.0, 55.0
    sol = solve_ivp(lambda _t, w: [(g_e - g_c) / veh.driveline.J_e], (0.0, veh.can.delay), [100.0], rtol=1e-12)
    assert d.pred_gain * (g_e - g_c) == pytest.approx(sol.y[0, -1] - 100.0, rel=1e-9)
    assert d.tau0 == veh.can.delay


def test_delay_line_aligns_the_torque_with_the_speed(car: tuple[Vehicle, ControllerDesign]) -> None:
    """The speed is tau_0 old, the torque torque_delay old: holding the torque delay_steps periods makes them
    the same age, to within half a period (the line holds whole periods)."""
    veh, d = car
    age_gap = Fraction(veh.can.delay).limit_denominator(10**6) - Fraction(veh.can.torque_delay).limit_denominator(10**6)
    period = Fraction(d.period).limit_denominator(10**6)
    assert abs(d.delay_steps * period - age_gap) <= period / 2
    assert d.delay_steps >= 0


def test_slip_inertia_from_the_rigid_shaft(car: tuple[Vehicle, ControllerDesign]) -> None:
    """With the shaft rigid, J_e w_e' = Gamma_e - Gamma_c and (J_g + J_v) w_g' = Gamma_c: the slip y1 = w_e - w_g
    obeys y1' = Gamma_e / J_e - Gamma_c (1 / J_e + 1 / (J_g + J_v)), so J_s is the series inertia."""
    veh, d = car
    p = veh.driveline
    J_s = Fraction(1) / (1 / Fraction(p.J_e) + 1 / (Fraction(p.J_g) + Fraction(p.J_v)))
    assert d.J_s == pytest.approx(float(J_s), rel=1e-12)


def test_stabiliser_gain_gives_the_time_constant(car: tuple[Vehicle, ControllerDesign]) -> None:
    """Gamma_stab = K_p (y1 - y1*) on J_s e' = -Gamma_stab: the error decays with J_s / K_p = T_cl."""
    veh, d = car
    tc = veh.stabiliser.time_constant
    sol = solve_ivp(lambda _t, e: [-d.kp * e[0] / d.J_s], (0.0, tc), [1.0], rtol=1e-12, atol=1e-14)
    assert sol.y[0, -1] == pytest.approx(np.exp(-1.0), rel=1e-7)


def test_final_clutch_torque_ratio_from_equation_1(car: tuple[Vehicle, ControllerDesign]) -> None:
    """No lurch: all three inertias accelerate alike, a = Gamma_e / J; the clutch carries Gamma_e - J_e a.

    In exact rationals from the inertias, whatever the shaft's k and beta (their terms cancel in the sum)."""
    veh, d = car
    p = veh.driveline
    J_e, J_g, J_v = (Fraction(x) for x in (p.J_e, p.J_g, p.J_v))
    gamma_e = Fraction(1)
    a = gamma_e / (J_e + J_g + J_v)
    assert d.cf_ratio == pytest.approx(float(gamma_e - J_e * a), rel=1e-12)


def test_table_time_step_and_horizon_in_periods(car: tuple[Vehicle, ControllerDesign]) -> None:
    """t_k = k dt: one controller period advances T / dt table samples; the horizon lasts horizon / T periods."""
    veh, d = car
    T, dt, H = (Fraction(x).limit_denominator(10**6) for x in (d.period, veh.optimal.dt, veh.optimal.horizon))
    assert Fraction(d.t_step_cells).limit_denominator(10**6) == T / dt
    assert d.horizon_steps == H / T


def test_launch_tables_interpolate_the_configured_breakpoints(car: tuple[Vehicle, ControllerDesign]) -> None:
    """Inside every segment, the twin's launch look-up (bit-exact with the C) is the straight line between the
    configured breakpoints to within the formats' resolution: the Q15 pedal axis (half an lsb per breakpoint,
    one for the floor of the weight) times the segment's slope, plus the torque samples' rounding."""
    from gen.codegen.firmware import generate
    from gen.twins.twin import Twin

    veh, _ = car
    spec = generate(veh).spec
    twin = Twin(spec)
    ft = spec["fmt"]["torque"]["frac"]
    ps = [Fraction(p) for p in veh.launch.pedal]
    for key, ys in (("engine", veh.launch.engine_torque), ("clutch", veh.launch.clutch_torque)):
        for i in range(len(ps) - 1):
            slope = (Fraction(ys[i + 1]) - Fraction(ys[i])) / (ps[i + 1] - ps[i])
            for frac in (Fraction(1, 4), Fraction(1, 2), Fraction(7, 8)):
                p = ps[i] + frac * (ps[i + 1] - ps[i])
                raw = round(p * 2**15)
                want = Fraction(ys[i]) + slope * (Fraction(raw, 2**15) - ps[i])
                got = Fraction(twin.launch_lookup(raw, key), 2**ft)
                tol = abs(slope) * Fraction(3, 2**16) + Fraction(2, 2**ft)
                assert abs(got - want) <= tol, (key, i, frac, float(got), float(want))


def test_the_pole_is_limited_by_lambda_max() -> None:
    """A lambda_max below the unconstrained optimum sqrt(a / (4 J_e b)) (where d/dlambda of
    a / (J_e |lambda|) + 4 |lambda| b vanishes) is where the pole sits; above it, the optimum."""
    veh = load_vehicle()
    ob = veh.observer
    best = (Fraction(ob.torque_error) ** 2 + Fraction(ob.u_max) ** 2) / (4 * Fraction(veh.driveline.J_e)
                                                                      * Fraction(ob.speed_noise)) ** 2
    # |lambda*|^2 = a / (4 J_e b) and a^2 = te^2 + um^2, so |lambda*|^4 = a^2 / (4 J_e b)^2
    lam_star = float(best) ** 0.25
    limited = with_overrides(veh, "observer", lambda_max=lam_star / 2)
    assert design(limited).observer.lam == pytest.approx(-lam_star / 2, rel=1e-12)
    free = with_overrides(veh, "observer", lambda_max=lam_star * 2)
    assert design(free).observer.lam == pytest.approx(-lam_star, rel=1e-12)
