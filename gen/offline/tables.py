"""Stage 3: sweep the QP over the grid and store the optimal trajectories as tables.

Table layout (SI units), the paper's Table 1 for the default grid:

* ``t`` (N,): t_k = k dt, k = 0..N-1 [s]
* ``gamma_e0`` (n_e,) and ``dgamma_c`` (n_c,): the grid axes [N m]
* ``y10`` (n_e, n_c): activation slip y1(t_0) [rad/s]
* ``gamma_c_opt`` (n_e, n_c, N): Gamma_c*(t_k) [N m]
* ``y1_opt`` (n_e, n_c, N): y1*(t_k) [rad/s]
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np

from gen.config import Vehicle
from gen.errors import SolveError, UserError
from gen.interrupt import checkpoint
from gen.offline.model import GAMMA_C, Y1, check_discretisable, gamma_cf
from gen.offline.optimal import EngagementQP, ProblemSpec, Solution, verify


@dataclass(frozen=True)
class Tables:
    """The optimal trajectory tables of one vehicle, in SI units."""

    t: np.ndarray
    gamma_e0: np.ndarray
    dgamma_c: np.ndarray
    y10: np.ndarray
    gamma_c_opt: np.ndarray
    y1_opt: np.ndarray
    u_opt: np.ndarray  # (n_e, n_c, N) optimal u_k [N m/s], kept for analysis
    gamma_cf: np.ndarray  # (n_e,) final clutch torque [N m]
    meta: dict[str, str]

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_e, n_c, N)."""
        return self.gamma_c_opt.shape


@dataclass(frozen=True)
class SweepStats:
    """Timing of a sweep: wall time [s], Clarabel solve times [s] per point."""

    wall: float
    solve_times: np.ndarray


def problem_spec(veh: Vehicle) -> ProblemSpec:
    """The QP description of a vehicle (UserError when its model (2) cannot be discretised at dt)."""
    check_discretisable(veh)
    o = veh.optimal
    return ProblemSpec(
        driveline=veh.driveline,
        horizon=o.horizon,
        dt=o.dt,
        q=o.q,
        r=o.r,
        u_max=o.u_max,
        gamma_scale=veh.grid.dgamma_c.max,
        window_steps=o.window_steps,
        rate_ratio=o.lockup_rate_ratio,
    )


def grid_points(veh: Vehicle) -> Iterator[tuple[int, int, float, float]]:
    """(i, j, Gamma_e0, dGamma_c) over the grid, Gamma_e0 outer."""
    for i, ge in enumerate(veh.grid.gamma_e0.values):
        for j, dg in enumerate(veh.grid.dgamma_c.values):
            yield i, j, float(ge), float(dg)


def sweep(
    veh: Vehicle,
    progress: Callable[[int], None] | None = None,
    rebuild: bool = False,
) -> tuple[Tables, SweepStats]:
    """Solve and verify the QP at every grid point; raise SolveError at the first failure.

    ``rebuild`` builds a fresh cvxpy problem at every point (for the benchmark only).
    """
    spec = problem_spec(veh)
    ne, nc, N = veh.grid.gamma_e0.samples, veh.grid.dgamma_c.samples, spec.N
    y10 = np.empty((ne, nc))
    gc = np.empty((ne, nc, N))
    y1 = np.empty((ne, nc, N))
    uu = np.empty((ne, nc, N))
    times = np.empty(ne * nc)
    try:
        # An absurd vehicle overflows numpy's scaling (RuntimeWarning lines on stderr): the finite check
        # of the QP data reports it on the one line below instead.
        with np.errstate(all="ignore"):
            qp = EngagementQP(spec)
    except (ArithmeticError, ValueError) as exc:
        raise UserError(veh.source, "optimal",
                        "expected values for which the QP data are finite numbers "
                        f"({exc.args[-1] if exc.args else type(exc).__name__})") from exc
    start = time.perf_counter()
    for n, (i, j, ge, dg) in enumerate(grid_points(veh)):
        if rebuild:
            qp = EngagementQP(spec)
        checkpoint("compile" if n == 0 else "solve")  # cvxpy compiles the DPP problem at the first solve
        sol = qp.solve(ge, float(gamma_cf(veh.driveline, ge)) + dg)
        _accept(spec, sol, dg)
        y10[i, j] = sol.y10
        gc[i, j] = sol.x[:N, GAMMA_C]
        y1[i, j] = sol.x[:N, Y1]
        uu[i, j] = sol.u
        times[n] = sol.solve_time
        if progress is not None:
            progress(1)
    wall = time.perf_counter() - start
    ge_axis = veh.grid.gamma_e0.values
    tables = Tables(
        t=np.arange(N) * spec.dt,
        gamma_e0=ge_axis,
        dgamma_c=veh.grid.dgamma_c.values,
        y10=y10,
        gamma_c_opt=gc,
        y1_opt=y1,
        u_opt=uu,
        gamma_cf=np.asarray(gamma_cf(veh.driveline, ge_axis)),
        meta=metadata(veh),
    )
    return tables, SweepStats(wall=wall, solve_times=times)


def _accept(spec: ProblemSpec, sol: Solution, dgamma_c: float) -> None:
    reason = verify(spec, sol)
    if reason is not None:
        raise SolveError(sol.gamma_e0, dgamma_c, reason)


def metadata(veh: Vehicle) -> dict[str, str]:
    """Provenance recorded with the tables: vehicle, its SHA-256 and tool versions."""
    from importlib.metadata import version

    return {
        "vehicle": veh.name,
        "vehicle_sha256": veh.sha256,
        "clutchgen": version("clutchgen"),
        "cvxpy": cp.__version__,
        "clarabel": version("clarabel"),
    }


def to_npz_bytes(tab: Tables) -> bytes:
    """The tables as the bytes of an .npz archive (deterministic: no timestamps inside)."""
    buf = io.BytesIO()
    arrays: dict[str, Any] = {
        "t": tab.t,
        "gamma_e0": tab.gamma_e0,
        "dgamma_c": tab.dgamma_c,
        "y10": tab.y10,
        "gamma_c_opt": tab.gamma_c_opt,
        "y1_opt": tab.y1_opt,
        "u_opt": tab.u_opt,
        "gamma_cf": tab.gamma_cf,
    }
    arrays.update({f"meta_{k}": np.array(v) for k, v in tab.meta.items()})
    np.savez(buf, **arrays)
    return buf.getvalue()


def plot_families(tab: Tables, out_dir: Path) -> dict[str, bytes]:
    """PNGs of the y1*(t) and Gamma_c*(t) families (the optimal trajectories of Figure 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: dict[str, bytes] = {}
    mid = len(tab.gamma_e0) // 2
    for name, data, ylabel in (
        ("y1_opt.png", tab.y1_opt, "slip y1* = omega_e - omega_g [rad/s]"),
        ("gamma_c_opt.png", tab.gamma_c_opt, "clutch torque Gamma_c* [N m]"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
        for j, dg in enumerate(tab.dgamma_c):
            ax.plot(tab.t, data[mid, j], label=f"dGamma_c = {dg:g} N m")
        ax.set_xlabel("time since activation t - t0 [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"Optimal trajectories, Gamma_e0 = {tab.gamma_e0[mid]:g} N m ({tab.meta['vehicle']}, "
                     f"SHA-256 {tab.meta['vehicle_sha256'][:16]})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None, "Title": ax.get_title()})
        plt.close(fig)
        files[name] = buf.getvalue()
    return files
