"""The offline finite-horizon problem of section 2.2 and 3.2, solved with cvxpy + Clarabel.

Problem: the one in the comment of ``reference.toml``, plus the flat lock-up (last line)::

    minimise   sum_{k=0}^{N-1} dt ((x_k - x_eq)' diag(q) (x_k - x_eq) + r u_k^2)
    over       y10, u_0 .. u_{N-1}
    subject to x_{k+1} = Ad x_k + Bd u_k            (exact ZOH of (2))
               x_0 = x0(y10, Gamma_e0, Gamma_c0)    (section 3.2)
               x_N = x_eq(Gamma_e0)                 (equation (3))
               y1_k >= 0 for k = 0..N,  u_k <= 0   (and u_k >= -u_max if configured)
               |y1_{k+1} - y1_k| <= rho y10 dt / horizon for k = N-W..N-1
                    (the flat lock-up: W steps covering lockup_window, rho = lockup_rate_ratio;
                     none when W = 0, the paper's problem)

The last constraint is the flat lock-up of docs/model-and-problem.md: the controller follows
y1* interpolated linearly between samples, so (y1_{k+1} - y1_k) / dt is exactly the slip rate
it is asked to follow over step k. Bounding it over the final window bounds the slip rate at a
lock-up that comes up to W dt before t_s, and then y1_k <= rho y10 (N - k) dt / horizon there.
The bound is a fraction of the engagement's own mean slip rate y10 / horizon, so the problem
stays positively homogeneous in dGamma_c (the separable table layout relies on it).

Formulation choices (see docs/model-and-problem.md, "The offline problem"):

* Sparse: the states x_1..x_N are variables and the dynamics are equality
  constraints, so the KKT matrix stays banded and the solve time grows
  linearly with N (a condensed formulation has a dense N x N Hessian).
* Gamma_e is constant (its rows of A and B are zero), so it is not a
  variable: it enters the dynamics as the parameter Gamma_e0. Its terminal
  equality is therefore implied and not posed a second time, which would make
  the KKT system singular.
* Scaled: each variable is expressed in a unit of its typical size
  (:class:`Scaling`), so that Clarabel's equilibration starts from entries of
  order one.
* DPP: Gamma_e0 and Gamma_c0 are cvxpy Parameters; the problem is
  canonicalised once and re-solved for every grid point.
* Deviation coordinates: the states are posed as x - x_eq(Gamma_e0) in one
  variable with u, so the cost is a diagonal quadratic form that cvxpy hands
  to Clarabel as P without an auxiliary variable per squared term, and the
  parameters stay in the constraints' right-hand sides.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from gen.config import DrivelineParams
from gen.errors import ToolError
from gen.offline.model import (
    GAMMA_C,
    GAMMA_E,
    THETA,
    Y1,
    Y2,
    discretise_zoh,
    equilibrium,
    initial_state,
    state_space,
)

#: Components of x kept as QP variables (Gamma_e is the constant parameter).
KEPT = (Y1, Y2, THETA, GAMMA_C)
#: Absolute tolerance of the independent verification, in scaled units.
VERIFY_TOL = 1e-6


@dataclass(frozen=True)
class ProblemSpec:
    """Everything the QP needs: model, horizon [s], step dt [s], weights, optional u_max [N m/s]."""

    driveline: DrivelineParams
    horizon: float
    dt: float
    q: tuple[float, ...]
    r: float
    u_max: float | None
    gamma_scale: float  # typical torque [N m], sets the scaling
    window_steps: int = 0  # W: final steps under the slip-rate bound (0: none)
    rate_ratio: float = 0.0  # rho: |y1_{k+1} - y1_k| / dt <= rho y10 / horizon there [1]

    @property
    def N(self) -> int:
        """Number of steps horizon / dt."""
        return round(self.horizon / self.dt)


@dataclass(frozen=True)
class Scaling:
    """Typical magnitudes: y1, y2 [rad/s], theta [rad], Gamma_c [N m], u [N m/s]."""

    x: np.ndarray  # (4,) for KEPT components
    u: float


@dataclass(frozen=True)
class Solution:
    """One solved grid point in SI units; x has all five components of (2)."""

    gamma_e0: float
    gamma_c0: float
    x: np.ndarray  # (N + 1, 5) states x_0 .. x_N
    u: np.ndarray  # (N,) clutch torque rate u_k [N m/s]
    cost: float
    status: str
    solve_time: float  # Clarabel's own solve time [s]

    @property
    def y10(self) -> float:
        """Activation slip y1(t_0) [rad/s]."""
        return float(self.x[0, Y1])


def scaling(spec: ProblemSpec) -> Scaling:
    """Units of the QP variables from the physics, so the scaled entries are of order one.

    A torque offset of ``gamma_scale`` decays over the horizon, so u is of order
    gamma_scale / horizon; it moves the engine against the gearbox-plus-vehicle at
    about gamma_scale / J_e, so the slip is of order gamma_scale horizon / J_e; the
    shaft twist and speed follow from the stiffness and the slipping mode.
    """
    p = spec.driveline
    g = spec.gamma_scale
    theta = g / p.k
    omega_slip = np.sqrt(p.k / p.J_t2)  # slipping mode [rad/s]
    return Scaling(
        x=np.array([g * spec.horizon / p.J_e / 4.0, theta * omega_slip / 4.0, theta, g]),
        u=g / spec.horizon,
    )


def reduced_dynamics(spec: ProblemSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of (2) split as x+ = Ad x + Bd u + Ed Gamma_e0 over the KEPT components."""
    A, B = state_space(spec.driveline)
    Ad, Bd = discretise_zoh(A, B, spec.dt)
    idx = np.array(KEPT)
    return Ad[np.ix_(idx, idx)], Bd[idx, 0], Ad[idx, GAMMA_E]


#: Clarabel's settings for every solve [dimensionless tolerances, iterations].
CLARABEL_OPTS: dict[str, Any] = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 200}


@dataclass(frozen=True)
class _AffineData:
    """The solver's data of :class:`EngagementQP` with b affine in (Gamma_e0, Gamma_c0) [N m]."""

    data: dict[str, Any]
    chain: Any
    inverse: Any
    b0: np.ndarray
    b_e: np.ndarray
    b_c: np.ndarray


def _equal(a: Any, b: Any) -> bool:
    """Two entries of cvxpy's solver data hold the same values (sparse, dense or other)."""
    if isinstance(a, sp.csc_matrix | sp.csc_array) and isinstance(b, sp.csc_matrix | sp.csc_array):
        ca, cb = sp.csr_array(a), sp.csr_array(b)
        ca.sum_duplicates()
        cb.sum_duplicates()
        return ca.shape == cb.shape and all(np.array_equal(x, y) for x, y in (
            (ca.indptr, cb.indptr), (ca.indices, cb.indices), (ca.data, cb.data)))
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and bool(np.array_equal(a, b))
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # no plain equality: taken as different, so cvxpy's own path is used
        return False


class EngagementQP:
    """The problem canonicalised once (DPP); :meth:`solve` re-solves it for one grid point.

    Its solver data are affine in (Gamma_e0, Gamma_c0) (:meth:`_affine_data` checks it), so a solve forms
    the right-hand side b from three vectors and hands it to Clarabel through cvxpy's solving chain
    (``get_problem_data``, ``solve_via_data``, ``unpack_results``), without cvxpy's parameter application.
    """

    def __init__(self, spec: ProblemSpec) -> None:
        self.spec = spec
        self.scale = scaling(spec)
        self.Ad, self.Bd, self.Ed = reduced_dynamics(spec)
        self.gamma_e0 = cp.Parameter(name="gamma_e0")
        self.gamma_c0 = cp.Parameter(name="gamma_c0")
        self.problem, self.xs, self.us = self._build()
        if not self.problem.is_dpp():
            raise ToolError(status=2, tool="cvxpy",
                            problem="the QP is not DPP in (Gamma_e0, Gamma_c0): every grid point would be "
                            "canonicalised anew")
        self._affine = self._affine_data()

    def _build(self) -> tuple[cp.Problem, cp.Expression, cp.Expression]:
        """The problem in one scaled variable z = [vec(x - x_eq), u]: (problem, x scaled, u scaled).

        The states are posed as their deviation from x_eq(Gamma_e0), so the cost is a diagonal quadratic
        form of z alone: cvxpy hands its weights to Clarabel as P, with no auxiliary variable per
        squared term (a square of ``x - x_eq`` would add one per state and step, 4 N of them). The
        parameters then stay in the right-hand sides only, which :meth:`_affine_data` relies on.
        """
        spec, sc = self.spec, self.scale
        N = spec.N
        Sx = sc.x
        n_x = (N + 1) * 4
        z = cp.Variable(n_x + N, name="z_scaled")
        dev = cp.reshape(z[:n_x], (N + 1, 4), order="C")  # x_k - x_eq, scaled
        us = z[n_x:]  # u = su * us
        # Dynamics in scaled units: xs+ = (Sx^-1 Ad Sx) xs + (Sx^-1 Bd su) us + (Sx^-1 Ed) Gamma_e0, and with
        # xs = dev + e Gamma_e0 (e = x_eq per N m, scaled) the deviation moves on by the same matrices plus
        # (Ads e + Eds - e) Gamma_e0, which is zero when x_eq is an equilibrium of (2) (kept, not assumed).
        Ads = (self.Ad * Sx[None, :]) / Sx[:, None]
        Bds = self.Bd * sc.u / Sx
        Eds = self.Ed / Sx
        e = equilibrium(self.spec.driveline, 1.0)[np.array(KEPT)] / Sx
        drift = Ads @ e + Eds - e
        unit0 = initial_state(self.spec.driveline, 0.0, 0.0, 1.0)[np.array(KEPT)] / Sx
        y10 = dev[0, 0] + e[0] * self.gamma_e0  # y1 at t0, free (scaled)
        cons = [
            dev[1:, :] == dev[:-1, :] @ Ads.T + cp.reshape(us, (N, 1), order="C") @ Bds[None, :]
            + np.ones((N, 1)) @ (drift[None, :] * self.gamma_e0),
            dev[0, 1:] == unit0[1:] * self.gamma_c0 - e[1:] * self.gamma_e0,  # y2, theta, Gamma_c at t0
            dev[N, :] == 0.0,  # x_N = x_eq: all but Gamma_e, which is constant by construction
            dev[:, 0] >= -e[0] * self.gamma_e0,  # y1_k >= 0, k = 0..N
            us <= 0.0,
        ]
        if spec.u_max is not None:
            cons.append(us >= -spec.u_max / sc.u)
        if spec.window_steps > 0:
            # |step| <= bound as its two sides: an abs() would add a variable per step.
            step = dev[N - spec.window_steps + 1:, 0] - dev[N - spec.window_steps:N, 0]
            bound = (spec.rate_ratio * spec.dt / spec.horizon) * y10
            cons += [step <= bound, -step <= bound]
        wq = np.array([spec.q[i] for i in KEPT]) * Sx**2  # weights in scaled units
        norm = 1.0 / (spec.horizon * float(np.sum(wq) + spec.r * sc.u**2))
        # sum_{k<N} dt norm (dev_k' diag(wq) dev_k + r su^2 us_k^2); x_N is pinned, so its weight is zero.
        weights = spec.dt * norm * np.concatenate([np.tile(wq, N), np.zeros(4), np.full(N, spec.r * sc.u**2)])
        data = (Ads, Bds, Eds, weights)
        if not all(np.all(np.isfinite(d)) for d in data):
            raise ValueError("the scaled QP data are not all finite numbers")
        cost = cp.quad_form(z, sp.diags_array(weights, format="csc"), assume_PSD=True)
        xs = dev + np.ones((N + 1, 1)) @ cp.reshape(e * self.gamma_e0, (1, 4), order="C")
        return cp.Problem(cp.Minimize(cost), cons), xs, us

    def _data_at(self, gamma_e0: float, gamma_c0: float) -> tuple[dict[str, Any], Any, Any]:
        """cvxpy's Clarabel data of the problem at one parameter point, its solving chain and inverse data."""
        self.gamma_e0.value = gamma_e0
        self.gamma_c0.value = gamma_c0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data, chain, inverse = self.problem.get_problem_data(cp.CLARABEL, solver_opts=CLARABEL_OPTS)
        return data, chain, inverse

    def _affine_data(self) -> _AffineData | None:
        """The solver's data as b = b0 + Gamma_e0 b_e + Gamma_c0 b_c with the rest constant, when it is so.

        The parameters enter the QP only through the constraints' right-hand sides, so cvxpy's parameter
        application (a sparse tensor product per solve) reduces to this sum; it is read off three
        parameter points and checked on a fourth, else every solve goes through cvxpy's own path.
        """
        (d0, chain, inverse), (d1, _, _), (d2, _, _), (d3, _, _) = (
            self._data_at(0.0, 0.0), self._data_at(1.0, 0.0), self._data_at(0.0, 1.0), self._data_at(1.0, 1.0))
        b0, b_e, b_c = d0["b"], d1["b"] - d0["b"], d2["b"] - d0["b"]
        same = all(_equal(d0[k], d[k]) for d in (d1, d2, d3) for k in d0 if k not in ("b", "param_prob"))
        if not same or not np.allclose(d3["b"], b0 + b_e + b_c, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(b0)))):
            return None
        return _AffineData(d0, chain, inverse, b0, b_e, b_c)

    def _solve_affine(self, a: _AffineData, gamma_e0: float, gamma_c0: float) -> None:
        """One Clarabel solve from the affine data, the variables and status set as cvxpy's solve() sets them."""
        data = dict(a.data)
        data["b"] = a.b0 + gamma_e0 * a.b_e + gamma_c0 * a.b_c
        raw = a.chain.solve_via_data(self.problem, data, warm_start=True, verbose=False, solver_opts=CLARABEL_OPTS)
        self.problem.unpack_results(raw, a.chain, a.inverse)

    def solve(self, gamma_e0: float, gamma_c0: float) -> Solution:
        """Solve the QP for one (Gamma_e0, Gamma_c0) [N m]; the status is not checked here."""
        self.gamma_e0.value = gamma_e0
        self.gamma_c0.value = gamma_c0
        try:
            with warnings.catch_warnings():
                # cvxpy warns (on stderr, several lines) about badly scaled data; a failing point is
                # reported on one line by the caller instead, and a good one needs no warning.
                warnings.simplefilter("ignore")
                if self._affine is not None:
                    self._solve_affine(self._affine, gamma_e0, gamma_c0)
                else:
                    self.problem.solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
        except (cp.error.SolverError, ValueError) as exc:
            return self._failed(gamma_e0, gamma_c0, f"solver error: {exc}")
        if self.xs.value is None or self.us.value is None:
            return self._failed(gamma_e0, gamma_c0, str(self.problem.status))
        x = np.zeros((self.spec.N + 1, 5))
        x[:, list(KEPT)] = self.xs.value * self.scale.x[None, :]
        x[:, GAMMA_E] = gamma_e0
        stats = self.problem.solver_stats
        return Solution(
            gamma_e0=gamma_e0,
            gamma_c0=gamma_c0,
            x=x,
            u=np.asarray(self.us.value) * self.scale.u,
            cost=float(self.problem.value),
            status=str(self.problem.status),
            solve_time=float(stats.solve_time or 0.0),
        )

    def _failed(self, gamma_e0: float, gamma_c0: float, status: str) -> Solution:
        n = self.spec.N
        return Solution(gamma_e0, gamma_c0, np.full((n + 1, 5), np.nan), np.full(n, np.nan),
                        float("nan"), status, 0.0)


@functools.lru_cache(maxsize=8)
def _verification_model(p: DrivelineParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the full five-state model (2) at dt [s], which verify() re-simulates: one matrix exponential
    per driveline and step, not one per grid point (read-only, shared by the calls)."""
    A, B = state_space(p)
    Ad, Bd = discretise_zoh(A, B, dt)
    Ad.setflags(write=False)
    Bd.setflags(write=False)
    return Ad, Bd


def verify(spec: ProblemSpec, sol: Solution) -> str | None:
    """Check a solution independently of the solver; None when it holds, else the reason.

    Re-simulates the full five-state ZOH model of (2) from x_0 with the returned u,
    then checks x_0 against x0(y10), x_N against x_eq, y1 >= -tol and u <= tol
    (and u >= -u_max - tol) and the slip-rate bound of the lock-up window, all in the QP's scaled units.
    """
    if sol.status.startswith("solver error"):
        return sol.status
    if sol.status != cp.OPTIMAL:
        return f"solver status {sol.status!r}, expected 'optimal'"
    p = spec.driveline
    sc = scaling(spec)
    full_scale = np.array([sc.x[0], sc.x[1], sc.x[2], sc.x[3], sc.x[3]])
    Ad, Bd = _verification_model(p, spec.dt)
    x0 = initial_state(p, sol.y10, sol.gamma_e0, sol.gamma_c0)
    if np.max(np.abs(sol.x[0] - x0) / full_scale) > VERIFY_TOL:
        return "initial state differs from x0(y10) of section 3.2"
    sim = np.empty_like(sol.x)
    sim[0] = x0
    for k in range(spec.N):
        sim[k + 1] = Ad @ sim[k] + Bd[:, 0] * sol.u[k]
    dyn = float(np.max(np.abs(sim - sol.x) / full_scale[None, :]))
    if dyn > VERIFY_TOL * spec.N:
        return f"dynamics residual {dyn:.2e} (scaled), expected <= {VERIFY_TOL * spec.N:.1e}"
    term = float(np.max(np.abs(sim[-1] - equilibrium(p, sol.gamma_e0)) / full_scale))
    if term > VERIFY_TOL * spec.N:
        return f"terminal residual {term:.2e} (scaled), expected <= {VERIFY_TOL * spec.N:.1e}"
    if np.min(sol.x[:, Y1]) / sc.x[0] < -VERIFY_TOL:
        return f"slip y1 = {np.min(sol.x[:, Y1]):.3g} rad/s < 0"
    if np.max(sol.u) / sc.u > VERIFY_TOL:
        return f"clutch torque rate u = {np.max(sol.u):.3g} N m/s > 0"
    if spec.u_max is not None and np.min(sol.u) / sc.u < -spec.u_max / sc.u - VERIFY_TOL:
        return f"clutch torque rate u = {np.min(sol.u):.3g} N m/s < -u_max"
    if spec.window_steps > 0:
        rate = np.abs(np.diff(sim[spec.N - spec.window_steps:, Y1])) / spec.dt
        bound = spec.rate_ratio * sol.y10 / spec.horizon
        if np.max(rate) > bound + VERIFY_TOL * spec.N * sc.x[0] / spec.dt:
            return f"slip rate {np.max(rate):.3g} rad/s^2 in the lock-up window > {bound:.3g}"
    return None
