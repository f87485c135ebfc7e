"""The sweep's QP against a second formulation written straight from the problem statement.

gen/offline/optimal.py solves a scaled, sparse problem with Gamma_e eliminated as a parameter. Here the
problem of the reference.toml comment is posed again as literally as possible: five states in SI
units, the ZOH model of (2) as an explicit equality per step, x_0 = x0(y10), x_N = x_eq on the
four components that are not implied, and the cost summed term by term. Both optima must agree:
the problem is strictly convex in u (r > 0) and y10 is then fixed by the dynamics, so the optimum
is unique and any difference beyond the solvers' tolerance is a formulation error.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from gen.config import load_vehicle
from gen.offline.model import discretise_zoh, equilibrium, gamma_cf, initial_state, state_space
from gen.offline.optimal import EngagementQP
from gen.offline.tables import problem_spec

VEH = load_vehicle()


def literal_problem(gamma_e0: float, gamma_c0: float) -> tuple[float, np.ndarray, float]:
    """(y10 [rad/s], u [N m/s], cost) of the problem exactly as stated, unscaled."""
    p, o = VEH.driveline, VEH.optimal
    A, B = state_space(p)
    Ad, Bd = discretise_zoh(A, B, o.dt)
    N = o.N
    x = cp.Variable((N + 1, 5))
    u = cp.Variable(N)
    y10 = cp.Variable()
    x_eq = equilibrium(p, gamma_e0)
    x0 = initial_state(p, 0.0, gamma_e0, gamma_c0)
    constraints = [x[0, 0] == y10, x[0, 1:] == x0[1:], u <= 0, x[:, 0] >= 0]
    constraints += [x[N, i] == x_eq[i] for i in (0, 1, 2, 4)]  # Gamma_e's is implied by the dynamics
    constraints += [x[k + 1] == Ad @ x[k] + Bd[:, 0] * u[k] for k in range(N)]
    Q = np.diag(o.q)
    cost = sum(o.dt * (cp.quad_form(x[k] - x_eq, Q) + o.r * cp.square(u[k])) for k in range(N))
    prob = cp.Problem(cp.Minimize(cost), constraints)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(y10.value), np.asarray(u.value), float(prob.value)


@pytest.mark.parametrize(("gamma_e0", "dgamma_c"), [(30.0, 5.0), (75.0, 20.0), (120.0, 40.0)])
def test_sweep_qp_matches_the_literal_statement(gamma_e0: float, dgamma_c: float) -> None:
    spec = problem_spec(VEH)
    gamma_c0 = float(gamma_cf(VEH.driveline, gamma_e0)) + dgamma_c
    sol = EngagementQP(spec).solve(gamma_e0, gamma_c0)
    y10, u, cost = literal_problem(gamma_e0, gamma_c0)
    o = VEH.optimal
    x_eq = equilibrium(VEH.driveline, gamma_e0)
    ours = sum(o.dt * ((sol.x[k] - x_eq) @ np.diag(o.q) @ (sol.x[k] - x_eq) + o.r * sol.u[k] ** 2)
               for k in range(o.N))
    # Clarabel's default tolerances (1e-8 relative gap) in the literal problem bound the agreement.
    assert ours == pytest.approx(cost, rel=1e-6)
    assert sol.y10 == pytest.approx(y10, rel=1e-5)
    assert np.max(np.abs(sol.u - u)) <= 1e-4 * np.max(np.abs(u))
