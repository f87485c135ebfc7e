"""The offline QP of section 2.2 / 3.2: every grid point solves, verifies and has the structure theory predicts.

Tolerances. Clarabel is run with gap and feasibility tolerances of 1e-10 on a
problem scaled to order one (gen/offline/optimal.py). For a convex QP that bounds the
cost suboptimality, not directly the solution; the cost is strongly convex in u
with modulus about dt / horizon = 1/N, so the worst-case solution error implied
is about sqrt(2 N 1e-10) ~ 1e-4 in scaled units. Interior-point methods converge
superlinearly at the end, so the actual error is orders smaller. We check
structure to REL = 1e-6 of each quantity's range over the grid: two orders
tighter than the worst-case bound, still loose against what the solver really
achieves, and orders below what a real break of the structure produces (a
binding rate limit changes the normalised shapes by more than 1e-2, see below).
Terminal and dynamics checks use an independent scipy ZOH simulation, also
to REL of each state's scale.
"""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers.paper import paper_gamma_cf, paper_x0, paper_x_eq, scipy_zoh, simulate
from scipy.linalg import null_space

from gen.config import Vehicle, load_vehicle, with_overrides
from gen.offline.optimal import CLARABEL_OPTS, EngagementQP, ProblemSpec, Solution, verify
from gen.offline.tables import problem_spec

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = REPO / ".venv" / "bin" / "clutchgen"
REL = 1e-6
Y1, Y2, THETA, GE, GC = range(5)


@dataclasses.dataclass(frozen=True)
class Grid:
    """Every solution of one vehicle's grid, indexed [i, j] like the tables."""

    veh: Vehicle
    spec: ProblemSpec
    ge: np.ndarray
    dg: np.ndarray
    sols: list[list[Solution]]

    def stack(self, f: str) -> np.ndarray:
        """A field of every solution, stacked to (n_e, n_c, ...)."""
        return np.array([[getattr(s, f) for s in row] for row in self.sols])

    @property
    def y10(self) -> np.ndarray:
        return np.array([[s.y10 for s in row] for row in self.sols])


def solve_grid(veh: Vehicle) -> Grid:
    """Solve every grid point with one compiled problem (the sweep itself is tested through the CLI)."""
    spec = problem_spec(veh)
    qp = EngagementQP(spec)
    ge, dg = veh.grid.gamma_e0.values, veh.grid.dgamma_c.values
    p = veh.driveline
    sols = [[qp.solve(float(g), paper_gamma_cf(p, float(g)) + float(d)) for d in dg] for g in ge]
    return Grid(veh, spec, ge, dg, sols)


@pytest.fixture(scope="module")
def grid() -> Grid:
    return solve_grid(load_vehicle(None))


@pytest.fixture(scope="module")
def rate_limited(grid: Grid) -> tuple[float, Grid]:
    """The default grid with a binding rate limit: 90 % of the steepest unconstrained |u|.

    It stays feasible: Gamma_c must fall by dGamma_c in the horizon, so u_max * horizon
    must exceed the largest dGamma_c (40 N m / 0.6 s = 67 N m/s), and it does.
    """
    u_max = 0.9 * float(-grid.stack("u").min())
    assert u_max * grid.spec.horizon > grid.dg.max()
    return u_max, solve_grid(with_overrides(grid.veh, "optimal", u_max=u_max))


def shapes(g: Grid) -> dict[str, np.ndarray]:
    """Deviation trajectories divided by dGamma_c: (n_e, n_c, ...) arrays."""
    x = g.stack("x")  # (n_e, n_c, N + 1, 5)
    gcf = np.array([paper_gamma_cf(g.veh.driveline, float(v)) for v in g.ge])
    d = g.dg[None, :]
    return {
        "y10": g.y10 / d,
        "gamma_c": (x[..., GC] - gcf[:, None, None]) / d[..., None],
        "y1": x[..., Y1] / d[..., None],
        "u": g.stack("u") / d[..., None],
    }


# --------------------------------------------------------------------------- feasibility and verification


def test_problem_is_dpp_and_sized_as_the_paper(grid: Grid) -> None:
    assert grid.spec.N == 60
    assert grid.ge.shape == (9,) and grid.dg.shape == (8,)
    assert EngagementQP(grid.spec).problem.is_dpp()


def test_the_solver_gets_the_problem_without_auxiliary_variables(grid: Grid) -> None:
    """What reaches Clarabel is the QP as counted from its statement, nothing more: the four kept states at
    k = 0..N and u_0..u_{N-1} as variables; as equalities the dynamics (4 N), x_0's y2, theta and Gamma_c (3)
    and x_N = x_eq (4); as inequalities y1_k >= 0 (N + 1), u_k <= 0 (N) and both sides of the W window
    steps (2 W). A cost posed as squares of affine terms would add a variable and an equality per term."""
    spec = grid.spec
    n, w = spec.N, spec.window_steps
    assert w > 0  # the default problem carries the flat lock-up
    data, _, _ = EngagementQP(spec)._data_at(float(grid.ge[0]), paper_gamma_cf(grid.veh.driveline, float(grid.ge[0])))
    assert data["A"].shape == (4 * n + 3 + 4 + (n + 1) + n + 2 * w, 4 * (n + 1) + n)
    assert data["dims"].zero == 4 * n + 3 + 4


def test_the_affine_data_path_solves_what_cvxpy_solves(grid: Grid) -> None:
    """The parameters enter the QP's constraint right-hand sides only, so its solver data are affine in them and
    EngagementQP solves from that sum; at the grid's corners and its middle, cvxpy's own solve() of the same
    problem (its parameter application) gives the same trajectory and cost."""
    qp = EngagementQP(grid.spec)
    assert qp._affine is not None  # the default problem takes the affine path
    p = grid.veh.driveline
    for g, d in ((grid.ge[0], grid.dg[0]), (grid.ge[-1], grid.dg[-1]), (grid.ge[4], grid.dg[3]),
                 (grid.ge[0], grid.dg[-1])):
        gc = paper_gamma_cf(p, float(g)) + float(d)
        fast = qp.solve(float(g), gc)
        qp.gamma_e0.value, qp.gamma_c0.value = float(g), gc
        qp.problem.solve(solver="CLARABEL", **CLARABEL_OPTS)
        assert qp.xs.value is not None and qp.us.value is not None
        scale = qp.scale
        np.testing.assert_allclose(fast.x[:, [Y1, Y2, THETA, GC]], qp.xs.value * scale.x[None, :], rtol=1e-9,
                                   atol=1e-9 * float(np.max(np.abs(fast.x))))
        np.testing.assert_allclose(fast.u, np.asarray(qp.us.value) * scale.u, rtol=1e-9,
                                   atol=1e-9 * float(np.max(np.abs(fast.u))))
        assert fast.cost == pytest.approx(float(qp.problem.value), rel=1e-9)


def test_every_default_grid_point_solves_and_verifies(grid: Grid) -> None:
    for row in grid.sols:
        for s in row:
            assert s.status == "optimal", (s.gamma_e0, s.gamma_c0, s.status)
            assert verify(grid.spec, s) is None


def test_solutions_obey_the_dynamics_simulated_independently(grid: Grid) -> None:
    p, dt = grid.veh.driveline, grid.spec.dt
    scale = np.array([grid.y10.max(), grid.y10.max(), paper_x_eq(p, grid.ge.max())[THETA], 1.0, grid.dg.max()])
    for row in grid.sols:
        for s in row:
            sim = simulate(p, dt, paper_x0(p, s.y10, s.gamma_e0, s.gamma_c0), s.u)
            assert np.max(np.abs(sim - s.x) / scale) < REL


def test_initial_and_terminal_conditions(grid: Grid) -> None:
    """x_0 = x0(y10) of section 3.2 and x_N = x_eq of (3), in y1, y2, theta, Gamma_c (Gamma_e is constant)."""
    p, dt = grid.veh.driveline, grid.spec.dt
    y_scale, th_scale, g_scale = grid.y10.max(), paper_x_eq(p, grid.ge.max())[THETA], grid.dg.max()
    for row in grid.sols:
        for s in row:
            x0 = paper_x0(p, s.y10, s.gamma_e0, s.gamma_c0)
            assert s.x[0, Y2] == pytest.approx(0.0, abs=REL * y_scale)
            assert s.x[0, THETA] == pytest.approx(x0[THETA], abs=REL * th_scale)
            assert s.x[0, GC] == pytest.approx(s.gamma_c0, abs=REL * g_scale)
            xN = simulate(p, dt, x0, s.u)[-1]
            eq = paper_x_eq(p, s.gamma_e0)
            assert xN[Y1] == pytest.approx(0.0, abs=REL * y_scale)
            assert xN[Y2] == pytest.approx(0.0, abs=REL * y_scale)
            assert xN[THETA] == pytest.approx(eq[THETA], abs=REL * th_scale)
            assert xN[GC] == pytest.approx(eq[GC], abs=REL * g_scale)
            assert np.all(s.x[:, GE] == s.gamma_e0)


def test_inequalities_hold(grid: Grid) -> None:
    x, u = grid.stack("x"), grid.stack("u")
    assert x[..., Y1].min() >= -REL * grid.y10.max()
    assert u.max() <= REL * grid.dg.max() / grid.spec.horizon
    # u <= 0 and Gamma_c(t_N) = Gamma_cf: the clutch torque falls by exactly dGamma_c.
    fall = -u.sum(axis=2) * grid.spec.dt
    np.testing.assert_allclose(fall, np.broadcast_to(grid.dg, fall.shape), rtol=0, atol=REL * grid.dg.max())


def test_activation_slip_is_positive(grid: Grid) -> None:
    # Gamma_c0 > Gamma_cf: the engine must still be faster than the gearbox to synchronise with u <= 0.
    assert np.all(grid.y10 > 0.0)


# --------------------------------------------------------------------------- structure: homogeneity in dGamma_c


def test_y10_independent_of_gamma_e0_and_proportional_to_dgamma_c(grid: Grid) -> None:
    r = shapes(grid)["y10"]
    assert np.max(np.abs(r - r[0, 0])) <= REL * np.max(np.abs(r))


@pytest.mark.parametrize("name", ["gamma_c", "y1", "u"])
def test_trajectories_are_one_shape_times_dgamma_c(grid: Grid, name: str) -> None:
    s = shapes(grid)[name]
    assert np.max(np.abs(s - s[0, 0])) <= REL * np.max(np.abs(s)), name


def test_rate_limit_holds_and_binds(rate_limited: tuple[float, Grid]) -> None:
    u_max, g = rate_limited
    u = g.stack("u")
    for row in g.sols:
        for s in row:
            assert verify(g.spec, s) is None
    assert u.min() >= -u_max * (1 + REL)
    # It binds at the largest offset, and not at the smallest.
    assert u[:, -1].min() == pytest.approx(-u_max, rel=REL)
    assert u[:, 0].min() > -0.5 * u_max


def test_rate_limit_breaks_homogeneity_but_not_gamma_e0_independence(grid: Grid,
                                                                     rate_limited: tuple[float, Grid]) -> None:
    _, g = rate_limited
    r = shapes(g)["y10"]
    # u_max constrains u only, so in deviation coordinates the problem still ignores Gamma_e0 ...
    assert np.max(np.abs(r - r[0:1, :])) <= REL * np.max(np.abs(r))
    # ... but it is no longer homogeneous: the normalised activation slip grows with dGamma_c.
    assert r[0, -1] > r[0, 0] * (1 + 1e-2)
    # Where the limit does not bind the solution is the unconstrained one.
    np.testing.assert_allclose(r[:, 0], shapes(grid)["y10"][:, 0], rtol=REL)


def test_a_non_binding_rate_limit_changes_nothing(grid: Grid) -> None:
    loose = solve_grid(with_overrides(grid.veh, "optimal", u_max=10.0 * float(-grid.stack("u").min())))
    np.testing.assert_allclose(loose.y10, grid.y10, rtol=REL)


# --------------------------------------------------------------------------- the flat lock-up


@pytest.fixture(scope="module")
def flat(grid: Grid) -> Grid:
    """The reference car with an 80 ms flat lock-up window (and the default lockup_rate_ratio)."""
    return solve_grid(with_overrides(grid.veh, "optimal", lockup_window=0.08))


def test_flat_lockup_bounds_the_planned_slip_rate_at_every_grid_point(flat: Grid) -> None:
    """Over the window's last W steps, each ending at y1_N = 0 (equation (3)), the slip the controller is
    asked to follow falls no faster than rho y10 / horizon (linear between samples, so the step's difference
    over dt is its slip rate), and so stays under rho y10 (t_s - t) / horizon."""
    grid = flat
    o = grid.veh.optimal
    W = grid.spec.window_steps
    assert W * o.dt >= o.lockup_window - 1e-12 and W >= 1
    y = grid.stack("x")[..., -(W + 1):, Y1]
    assert np.max(np.abs(y[..., -1])) <= REL * grid.y10.max()  # zero slip at t_s
    bound = o.lockup_rate_ratio * grid.y10 / o.horizon  # (n_e, n_c) rad/s^2
    rate = np.abs(np.diff(y, axis=-1)) / o.dt
    assert np.all(rate <= bound[..., None] * (1 + REL) + REL * grid.y10.max() / o.dt)
    left = bound[..., None] * o.dt * np.arange(W, -1, -1)
    assert np.all(y <= left * (1 + REL) + REL * grid.y10.max())


def test_flat_lockup_binds_and_the_paper_problem_is_a_zero_window(grid: Grid, flat: Grid) -> None:
    """lockup_window = 0 (the default with the paper's strategy) is the paper's problem: its optimum approaches
    y1 = 0 faster than the window's bound at the largest offset (so the bound binds there), and the
    homogeneity in dGamma_c holds for both."""
    paper = solve_grid(with_overrides(grid.veh, "controller", strategy="paper"))
    grid = flat
    assert paper.spec.window_steps == 0
    o = grid.veh.optimal
    W = grid.spec.window_steps
    y = paper.stack("x")[..., -(W + 1):, Y1]
    rate = np.abs(np.diff(y, axis=-1)) / o.dt
    assert np.max(rate[:, -1]) > 1.2 * o.lockup_rate_ratio * float(paper.y10[0, -1]) / o.horizon
    assert float(np.sum(grid.stack("cost"))) > float(np.sum(paper.stack("cost")))
    for g in (grid, paper):
        sy = shapes(g)["y1"]
        assert np.max(np.abs(sy - sy[0, 0])) <= REL * np.max(np.abs(sy))


# --------------------------------------------------------------------------- verify rejects what is wrong


@pytest.fixture(scope="module")
def point(grid: Grid) -> Solution:
    return grid.sols[0][0]  # Gamma_e0 = 30 N m, dGamma_c = 5 N m


def resimulated(spec: ProblemSpec, s: Solution, y10: float, u: np.ndarray) -> Solution:
    """A solution whose states are consistent with (y10, u) under the model."""
    p = spec.driveline
    x = simulate(p, spec.dt, paper_x0(p, y10, s.gamma_e0, s.gamma_c0), u)
    return dataclasses.replace(s, x=x, u=u)


def null_space_move(spec: ProblemSpec, s: Solution, k: int, target_u: float) -> Solution:
    """Move u_k to target_u while keeping x_N = x_eq: a step in the null space of the terminal map."""
    p, N = spec.driveline, spec.N
    Ad, Bd = scipy_zoh(p, spec.dt)
    M = np.zeros((5, N + 1))  # d x_N / d (y10, u_0 .. u_{N-1})
    M[:, 0] = np.linalg.matrix_power(Ad, N)[:, Y1]
    for i in range(N):
        M[:, i + 1] = np.linalg.matrix_power(Ad, N - 1 - i) @ Bd
    Z = null_space(M[[Y1, Y2, THETA, GC]])
    e = np.zeros(N + 1)
    e[k + 1] = 1.0
    d = Z @ (Z.T @ e)
    d *= (target_u - s.u[k]) / d[k + 1]
    return resimulated(spec, s, s.y10 + d[0], s.u + d[1:])


def test_verify_accepts_the_untouched_solution(grid: Grid, point: Solution) -> None:
    assert verify(grid.spec, point) is None


def test_verify_rejects_a_bad_status(grid: Grid, point: Solution) -> None:
    reason = verify(grid.spec, dataclasses.replace(point, status="infeasible"))
    assert reason is not None and "infeasible" in reason


def test_verify_rejects_perturbed_u(grid: Grid, point: Solution) -> None:
    u = point.u.copy()
    u[10] -= 5.0
    reason = verify(grid.spec, dataclasses.replace(point, u=u))
    assert reason is not None and "dynamics" in reason


def test_verify_rejects_a_consistent_trajectory_that_misses_x_eq(grid: Grid, point: Solution) -> None:
    u = point.u.copy()
    u[10] -= 5.0
    reason = verify(grid.spec, resimulated(grid.spec, point, point.y10, u))
    assert reason is not None and "terminal" in reason


@pytest.mark.parametrize("field,delta", [("gamma_c0", 1.0), ("gamma_e0", 1.0)])
def test_verify_rejects_a_wrong_x0(grid: Grid, point: Solution, field: str, delta: float) -> None:
    wrong = dataclasses.replace(point, **{field: getattr(point, field) + delta})
    reason = verify(grid.spec, wrong)
    assert reason is not None


def test_verify_rejects_a_twisted_initial_shaft(grid: Grid, point: Solution) -> None:
    x = point.x.copy()
    x[0, THETA] += 0.01  # no longer quasi-static
    reason = verify(grid.spec, dataclasses.replace(point, x=x))
    assert reason is not None and "initial" in reason


def test_verify_rejects_negative_slip(grid: Grid, point: Solution) -> None:
    # The mirror image about x_eq obeys the dynamics and reaches x_eq (the model is linear and
    # x0(0, Gamma_e0, Gamma_cf) = x_eq), starting from y10 < 0: only the inequalities are broken.
    p = grid.veh.driveline
    eq = paper_x_eq(p, point.gamma_e0)
    mirror = dataclasses.replace(point, x=2 * eq - point.x, u=-point.u,
                                 gamma_c0=2 * paper_gamma_cf(p, point.gamma_e0) - point.gamma_c0)
    reason = verify(grid.spec, mirror)
    assert reason is not None and "y1" in reason


def test_verify_rejects_a_positive_rate(grid: Grid, point: Solution) -> None:
    k = int(np.argmax(point.u))
    moved = null_space_move(grid.spec, point, k, target_u=1.0)
    # Preconditions: the move is otherwise admissible.
    assert moved.u[k] == pytest.approx(1.0)
    assert moved.x[:, Y1].min() >= -REL * point.y10
    reason = verify(grid.spec, moved)
    assert reason is not None and "u = " in reason and "> 0" in reason


def test_verify_rejects_a_rate_beyond_u_max(grid: Grid, point: Solution) -> None:
    steepest = float(-point.u.min())
    spec = dataclasses.replace(grid.spec, u_max=0.5 * steepest)
    reason = verify(spec, point)
    assert reason is not None and "u_max" in reason


# --------------------------------------------------------------------------- through the CLI


def run_tables(vehicle: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(CLUTCHGEN), "tables", "--vehicle", str(vehicle), "--out", str(out)],
                          capture_output=True, text=True, timeout=300, check=False)


def test_infeasible_vehicle_names_the_grid_point_and_writes_nothing(tmp_path: Path) -> None:
    # Gamma_c must fall by dGamma_c >= 5 N m in 0.6 s: impossible with |u| <= 1 N m/s, so the
    # very first grid point (Gamma_e0 = 30 N m, dGamma_c = 5 N m) fails.
    vehicle = tmp_path / "slow_actuator.toml"
    # 1 N m/s is no real actuator (plausible from 10 N m/s): the file says so to reach the QP.
    vehicle.write_text("[vehicle]\nplausibility = \"off\"\n[optimal]\nu_max = 1.0\n", encoding="utf-8")
    out = tmp_path / "tables.npz"
    proc = run_tables(vehicle, out)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Gamma_e0 = 30 N m" in lines[0] and "dGamma_c = 5 N m" in lines[0]
    assert "infeasible" in lines[0]
    assert not out.exists()


@pytest.mark.slow
def test_infeasibility_starts_where_the_rate_limit_says(tmp_path: Path) -> None:
    # u_max = 10 N m/s over 0.6 s lets Gamma_c fall by at most 6 N m: dGamma_c = 10 N m cannot work.
    vehicle = tmp_path / "slowish.toml"
    vehicle.write_text("[optimal]\nu_max = 10.0\n", encoding="utf-8")
    out = tmp_path / "tables.npz"
    proc = run_tables(vehicle, out)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert "Gamma_e0 = 30 N m" in line
    failing = float(line.split("dGamma_c = ")[1].split(" N m")[0])
    assert failing <= 10.0  # the first offset above u_max * horizon = 6 N m, or earlier
    assert not out.exists()


@pytest.mark.slow
def test_another_grid_horizon_and_step(tmp_path: Path) -> None:
    vehicle = tmp_path / "short.toml"
    vehicle.write_text(
        "[vehicle]\nname = \"short\"\n"
        "[optimal]\nhorizon = 0.4\ndt = 0.005\n"
        "[grid]\ngamma_e0 = { min = 40.0, max = 100.0, samples = 3 }\n"
        "dgamma_c = { min = 10.0, max = 25.0, samples = 4 }\n",
        encoding="utf-8",
    )
    out = tmp_path / "short.npz"
    proc = run_tables(vehicle, out)
    assert proc.returncode == 0, proc.stderr
    with np.load(out) as z:
        N = 80  # 0.4 s / 5 ms
        assert z["t"].shape == (N,)
        np.testing.assert_allclose(z["t"], 0.005 * np.arange(N), rtol=0, atol=1e-15)
        np.testing.assert_allclose(z["gamma_e0"], [40.0, 70.0, 100.0])
        np.testing.assert_allclose(z["dgamma_c"], [10.0, 15.0, 20.0, 25.0])
        assert z["y10"].shape == (3, 4)
        assert z["gamma_c_opt"].shape == (3, 4, N) and z["y1_opt"].shape == (3, 4, N)
        assert str(z["meta_vehicle"]) == "short"
        # The structure holds here too.
        r = z["y10"] / z["dgamma_c"][None, :]
        assert np.max(np.abs(r - r[0, 0])) <= REL * r.max()
