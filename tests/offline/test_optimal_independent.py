"""The sweep's QP against a second formulation written straight from the problem statement.

gen/offline/optimal.py solves a scaled, sparse problem with Gamma_e eliminated as a parameter. Here the
problem of the reference.toml comment is posed again as literally as possible: five states in SI
units, the ZOH model of (2) as an explicit equality per step, x_0 = x0(y10), x_N = x_eq on the
four components that are not implied, and the cost summed term by term. Both optima must agree:
the problem is strictly convex in u (r > 0) and y10 is then fixed by the dynamics, so the optimum
is unique and any difference beyond the solvers' tolerance is a formulation error.

The flat lock-up (optimal.lockup_window covered by W steps, lockup_rate_ratio rho) is posed here as it
reads: two inequalities -rho y10 dt / T <= y1_{k+1} - y1_k <= rho y10 dt / T for each of the last W steps
(T the horizon), on the SI states. The paper's problem is the same file with lockup_window = 0.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from gen.config import Vehicle, load_vehicle, with_overrides
from gen.offline.model import discretise_zoh, equilibrium, gamma_cf, initial_state, state_space
from gen.offline.optimal import EngagementQP
from gen.offline.tables import problem_spec

#: The reference file with the paper's strategy: it names no lock-up key, so its window is 0, the paper's
#: problem (the default strategy's window is WINDOW's, tests/config/test_config.py).
VEH = with_overrides(load_vehicle(), "controller", strategy="paper")
#: The window of docs/model-and-problem.md: 80 ms at the default ratio.
WINDOW = with_overrides(VEH, "optimal", lockup_window=0.08)
#: A stronger flat lock-up: |slip rate| <= 0.05 y10 / T over the last 100 ms.
FLAT = with_overrides(VEH, "optimal", lockup_window=0.1, lockup_rate_ratio=0.05)


def literal_problem(veh: Vehicle, gamma_e0: float, gamma_c0: float) -> tuple[float, np.ndarray, float]:
    """(y10 [rad/s], u [N m/s], cost) of the problem exactly as stated, unscaled."""
    p, o = veh.driveline, veh.optimal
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
    W = round(o.lockup_window / o.dt)  # whole steps in these files
    rate_dt = o.lockup_rate_ratio * y10 * o.dt / o.horizon
    for k in range(N - W, N):
        constraints += [x[k + 1, 0] - x[k, 0] <= rate_dt, x[k, 0] - x[k + 1, 0] <= rate_dt]
    Q = np.diag(o.q)
    cost = sum(o.dt * (cp.quad_form(x[k] - x_eq, Q) + o.r * cp.square(u[k])) for k in range(N))
    prob = cp.Problem(cp.Minimize(cost), constraints)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(y10.value), np.asarray(u.value), float(prob.value)


@pytest.mark.parametrize("veh", [VEH, WINDOW, FLAT], ids=["paper", "window_80ms", "flat_lockup"])
@pytest.mark.parametrize(("gamma_e0", "dgamma_c"), [(30.0, 5.0), (75.0, 20.0), (120.0, 40.0)])
def test_sweep_qp_matches_the_literal_statement(veh: Vehicle, gamma_e0: float, dgamma_c: float) -> None:
    spec = problem_spec(veh)
    gamma_c0 = float(gamma_cf(veh.driveline, gamma_e0)) + dgamma_c
    sol = EngagementQP(spec).solve(gamma_e0, gamma_c0)
    y10, u, cost = literal_problem(veh, gamma_e0, gamma_c0)
    o = veh.optimal
    x_eq = equilibrium(veh.driveline, gamma_e0)
    ours = sum(o.dt * ((sol.x[k] - x_eq) @ np.diag(o.q) @ (sol.x[k] - x_eq) + o.r * sol.u[k] ** 2)
               for k in range(o.N))
    # Clarabel's default tolerances (1e-8 relative gap) in the literal problem bound the agreement.
    assert ours == pytest.approx(cost, rel=1e-6)
    assert sol.y10 == pytest.approx(y10, rel=1e-5)
    assert np.max(np.abs(sol.u - u)) <= 1e-4 * np.max(np.abs(u))


def test_flat_lockup_binds_and_holds_on_the_literal_states() -> None:
    """The paper's optimum approaches y1 = 0 faster than 0.05 y10 / T in its last 100 ms, so the bound is
    active: the flat optimum costs more, and its slip keeps |y1_{k+1} - y1_k| / dt <= 0.05 y10 / T over the
    window, so also y1 <= 0.05 y10 (t_s - t) / T there (it ends at 0)."""
    ge, dg = 120.0, 40.0
    gamma_c0 = float(gamma_cf(VEH.driveline, ge)) + dg
    _, _, cost_paper = literal_problem(VEH, ge, gamma_c0)
    _, _, cost_flat = literal_problem(FLAT, ge, gamma_c0)
    assert cost_flat > cost_paper * (1 + 1e-6)
    o = FLAT.optimal
    sol = EngagementQP(problem_spec(FLAT)).solve(ge, gamma_c0)
    W = round(o.lockup_window / o.dt)
    y = sol.x[o.N - W:, 0]
    rate = o.lockup_rate_ratio * sol.y10 / o.horizon
    assert np.max(np.abs(np.diff(y))) / o.dt <= rate * (1 + 1e-6)
    assert np.all(y <= rate * o.dt * np.arange(W, -1, -1) + 1e-6)
