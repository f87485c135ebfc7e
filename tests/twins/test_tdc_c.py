"""The TDC strategy (controller.strategy = 'tdc') in C: bit for bit with its integer twin, in closed loop.

The firmware whose calibration selects the TDC strategy drives the simulated car over every
scenario of the matrix while the integer twin (gen.twins.twin.Twin) is stepped on the exact raw
inputs the C received: every output and the whole state must be the same integers at every task.
Then the float form (gen.twins.friction.FrictionController) is fed the same inputs and must keep
the friction observer's estimates within the bounds the formats set, until the two runs take a
discrete decision a period apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built
from helpers.lockstep import run_both, scripted_launch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.sim.hil import INPUTS, CController
from gen.sim.simulate import SCENARIOS, fleet_of, simulate
from gen.twins.friction import FrictionController
from gen.twins.friction_twin import FrictionTwin
from gen.twins.state import Ctrl, from_c
from gen.twins.twin import Twin

pytestmark = [pytest.mark.slow, pytest.mark.cost(60)]

NAMES = list(SCENARIOS)


class Lockstep:
    """A CController whose every car is shadowed by the integer twin on the raw inputs the C received.

    ``log[i]`` keeps car i's raw inputs per task; ``mismatches`` the first differences found."""

    def __init__(self, ctrl: CController, twin: Twin) -> None:
        self.ctrl, self.twin = ctrl, twin
        self.states: list[Ctrl] = []
        self.log: list[list[dict[str, int]]] = []
        self.mismatches: list[str] = []
        self.gentle_periods: list[int] = []

    def reset(self, n_cars: int) -> None:
        self.ctrl.reset(n_cars)
        self.states = [self.twin.ctrl_init() for _ in range(n_cars)]
        self.log = [[] for _ in range(n_cars)]
        self.mismatches = []
        self.gentle_periods = [0] * n_cars

    def abort(self, cars: np.ndarray | None = None) -> None:
        self.ctrl.abort(cars)
        for i, s in enumerate(self.states):
            if cars is None or bool(cars[i]):
                self.twin.ctrl_abort(s)

    def step(self, *args: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.ctrl.step(*args)
        names = self.ctrl.out_view.dtype.names or ()
        for i, s in enumerate(self.states):
            x = {name: int(self.ctrl.in_view[name][i]) for name in INPUTS}
            self.log[i].append(x)
            got = self.twin.ctrl_step(s, x)
            want = {name: int(self.ctrl.out_view[name][i]) for name in names}
            c_state = from_c(layout.CTRL, self.ctrl.c[i])
            if (got != want or c_state != s) and len(self.mismatches) < 5:
                self.mismatches.append(f"car {i} task {len(self.log[i]) - 1}: C {want} twin {got}")
            self.gentle_periods[i] = s.gentle_k
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.ctrl, name)


@pytest.fixture(scope="module")
def matrix(fw_tdc: Built, fw_root: Any) -> tuple[Lockstep, Any]:
    """Every scenario of the matrix with the TDC firmware, the twin in lockstep."""
    veh = fw_tdc.fw.vehicle
    run = Lockstep(CController(fw_tdc.path, fw_tdc.spec, build_dir=fw_root / "build"), fw_tdc.twin)
    res = simulate(run, veh, fleet_of(veh, [SCENARIOS[n] for n in NAMES]), record=True)
    return run, res


def test_the_tdc_strategy_is_bit_exact_with_its_twin_in_closed_loop(matrix: tuple[Lockstep, Any]) -> None:
    run, res = matrix
    assert not run.mismatches, "\n".join(run.mismatches)
    # The TDC path did run: every launch went through phase 2, and the gentle close ran in some (it is
    # skipped where the slip at the horizon is already under GENTLE_SLIP).
    for i, name in enumerate(NAMES):
        phases = set(res.trace.car(i)["phase"].astype(int))
        assert {Phase.OPEN_LOOP, Phase.OPTIMAL, Phase.LOCKED} <= phases, name
    assert any(n > 0 for n in run.gentle_periods)


STEP_INPUT = st.fixed_dictionaries({"pedal": st.integers(-(2**15), 2**15 - 1),
                                    "engine_speed_can": st.integers(-(2**15), 2**15 - 1),
                                    "engine_torque_can": st.integers(-(2**15), 2**15 - 1),
                                    "gearbox_speed": st.integers(-(2**15), 2**15 - 1),
                                    "engine_frame_counter": st.integers(0, 255)})


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=st.lists(st.tuples(STEP_INPUT, st.integers(1, 80)), min_size=1, max_size=12))
def test_the_tdc_strategy_is_bit_exact_over_random_held_inputs(fw_tdc: Built,
                                                               seq: list[tuple[dict[str, int], int]]) -> None:
    run_both(fw_tdc, [x for x, n in seq for _ in range(n)])


def test_the_tdc_strategy_is_bit_exact_over_a_scripted_launch(fw_tdc: Built) -> None:
    outs, _ = run_both(fw_tdc, scripted_launch(fw_tdc))
    assert {0, 1, 2, 3} <= {o["phase"] for o in outs}


def test_the_float_form_follows_the_c_within_the_formats(fw_tdc: Built, matrix: tuple[Lockstep, Any]) -> None:
    """The float candidate fed each car's raw inputs: its f_hat and omega_hat stay within the bounds of
    test_friction_c.py's derivation (the truncated update's dead zone 2^-14 / G[M_LAST] and its effect
    over a sample interval) of the C's, over phases 1 and 2, until a phase differs (a decision taken a
    period apart on a quantity at its threshold). A launch whose start ties (the quantised pedal within
    one lsb of pedal_on, which the C compares in Q15) is a different launch from its first task and is
    left out; every other one is compared through phase 2."""
    run, _ = matrix
    b = fw_tdc
    d, sig = b.fw.design, {s["name"]: s for s in b.spec["inputs"]}
    fr = b.spec["friction"]
    f_bound = 2.0**-14 / (fr["g_f"][-1] / 2**15)
    # A sample interval at most a revolution at the stall guard, at the clamp torque.
    interval = 2 * np.pi / d.stall_guard * d.clamp_torque / d.J_e
    w_bound = f_bound * interval / (fr["k_w"][-1] / 2**15)
    fs = b.spec["fmt"]["speed"]["frac"]
    whole = 0
    for i, name in enumerate(NAMES):
        ref = FrictionController(b.fw.vehicle, b.fw.tables, d)
        c = b.ffi.new("clutch_ctrl_t *")
        b.lib.clutch_ctrl_init(c)
        inp, out = b.ffi.new("clutch_ctrl_in_t *"), b.ffi.new("clutch_ctrl_out_t *")
        last, tie = Phase.IDLE, False
        for x in run.log[i]:
            for k, v in x.items():
                setattr(inp, k, v)
            b.lib.clutch_ctrl_step(c, inp, out)
            o = ref.step(*(x[n] * sig[n]["lsb"] for n in INPUTS))
            if o["phase"] != out.phase:
                tie = last == Phase.IDLE and abs(x["pedal"] * sig["pedal"]["lsb"] - d.pedal_on) <= sig["pedal"]["lsb"]
                assert tie or last == Phase.LOCKED, (name, last, int(out.phase), int(o["phase"]))
                break
            if out.phase in (Phase.OPEN_LOOP, Phase.OPTIMAL):
                assert abs(c.fric.f_hat / 2**14 - ref.friction.f) <= f_bound, name
                assert abs(c.fric.omega_hat / 2**fs - ref.friction.omega) <= w_bound, name
            last = Phase(out.phase)
        whole += not tie
    assert whole >= len(NAMES) // 2


# --------------------------------------------------------------------------- the friction observer's error bound


class SampleLog(FrictionTwin):
    """The friction block's twin, keeping per task its window increments and per sample what it saw.

    ``periods[k]`` = (du, ds) [Q fs] of task k's propagation; ``samples`` = (task, w_j, f, omega_meas,
    gated, K, G, b, clamped) with w_j the estimate at the sample's instant before the update and f f_hat before
    it (integers of the C's formats), ``resets`` the tasks of a restart."""

    def __init__(self, spec: Any) -> None:
        super().__init__(spec)
        self.task = -1
        self.periods: dict[int, tuple[int, int]] = {}
        self.samples: list[tuple[int, int, int, int, bool, int, int, int, bool]] = []
        self.resets: list[int] = []

    def propagate(self, fr: Any, command: int, gamma_e_bar: int) -> None:
        h = fr.head if fr.head < self.n else 0
        super().propagate(fr, command, gamma_e_bar)
        self.periods[self.task] = (fr.win_u[h], fr.win_s[h])

    def reset(self, fr: Any, omega_meas: int) -> None:
        super().reset(fr, omega_meas)
        self.resets.append(self.task)

    def sample(self, fr: Any, omega_meas: int) -> None:
        c = self.c
        at = self.at_instant(fr)
        super().sample(fr, omega_meas)
        clamped = fr.f_hat in (c["FRIC_F_MIN"], c["FRIC_F_MAX"]) and at.moves
        self.samples.append((self.task, at.w_j, at.f, omega_meas, not at.moves, self.k_w[at.m], self.g_f[at.m],
                             at.b, clamped))


def _friction_runs(b: Built, run: Lockstep, res: Any) -> list[dict[str, Any]]:
    """Per launch (the samples after a car's last restart), from the twin replayed on the C's raw inputs
    and the plant's truth: the errors before each sample x_j = (omega_e(t_j) - omega_hat(t_j), f - f_hat),
    the disturbances, and the realised gains of the error recursion."""
    fs_bits = b.spec["fmt"]["speed"]["frac"]
    n = b.spec["friction"]["n"]
    veh = b.fw.vehicle
    sub = round(b.spec["period_s"] / veh.plant.step)
    fleet = fleet_of(veh, [SCENARIOS[name] for name in NAMES])
    out = []
    for i, name in enumerate(NAMES):
        tw = Twin(b.spec)
        log = SampleLog(b.spec)
        tw.fr = log
        s = tw.ctrl_init()
        for k, x in enumerate(run.log[i]):
            log.task = k
            tw.ctrl_step(s, x)
        start = max(log.resets, default=-1)
        smp = [e for e in log.samples if e[0] > start]
        tr = res.trace.car(i)
        f_true = float(fleet.plant.friction_scale[i])
        omega = tr["omega_e"]
        if len(smp) < 4:
            continue
        to_s = 2.0**-fs_bits
        rows = []
        for k, w_j, f, meas, gated, kw, gf, bb, clamped in smp:
            t_idx = (k - n) * sub  # the sample's instant t_j = t_k - n T on the plant grid
            kk, gg = (1.0, 0.0) if gated else (kw / 2**15, gf / 2**15)
            rows.append({"task": k, "x": np.array([omega[t_idx] - w_j * to_s, f_true - f / 2**14]),
                         "eps": meas * to_s - omega[t_idx], "K": kk, "g": gg / (bb * to_s) if not gated else 0.0,
                         "omega": omega[t_idx], "clamped": clamped})
        # Between samples j and j + 1: the periods (k_j - n, k_{j+1} - n] on the instants' axis.
        for j in range(len(rows) - 1):
            span = range(rows[j]["task"] - n + 1, rows[j + 1]["task"] - n + 1)
            u = sum(log.periods[k][0] for k in span) * to_s
            beta = sum(log.periods[k][1] for k in span) * to_s
            # The model's error over the span: the true speed change less the observer's model of it
            # under the true friction factor, int (Gamma_e - Gamma_e_bar) / J_e - f (Gamma_act - a_hat) / J_e.
            rows[j]["beta"] = beta
            rows[j]["d"] = (rows[j + 1]["omega"] - rows[j]["omega"]) - (u - f_true * beta)
        out.append({"name": name, "rows": rows})
    return out


def _error_map(rows: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linear maps from x_0 (before sample 0), eps_0 .. eps_{J-1} and d_0 .. d_{J-1} to the stacked
    errors x_1 .. x_J before each sample: at sample j x+ = U_j x + V_j eps_j, U_j = [[1 - K, 0], [g, 1]],
    V_j = [-K, g] (g = G / b), and over the span to the next x = P_j x+ + [d_j, 0], P_j = [[1, -beta], [0, 1]]."""
    J = len(rows) - 1
    U = [np.array([[1.0 - r["K"], 0.0], [r["g"], 1.0]]) for r in rows[:J]]
    V = [np.array([-r["K"], r["g"]]) for r in rows[:J]]
    P = [np.array([[1.0, -r["beta"]], [0.0, 1.0]]) for r in rows[:J]]

    def carried(x: np.ndarray, first: int) -> np.ndarray:
        """x = x_{first} (before its sample) carried, without inputs, to x_{first+1} .. x_J, stacked."""
        col = np.zeros((2 * J, *x.shape[1:]))
        for j in range(first, J):
            x = P[j] @ (U[j] @ x)
            col[2 * j:2 * j + 2] = x
        return col

    M0 = carried(np.eye(2), 0)
    Me, Md = np.zeros((2 * J, J)), np.zeros((2 * J, J))
    for i in range(J):
        for M, x in ((Me, P[i] @ V[i]), (Md, np.array([1.0, 0.0]))):
            M[2 * i:2 * i + 2, i] = x
            if i + 1 < J:
                M[2 * i + 2:, i] = carried(x, i + 1)[2 * i + 2:]
    return M0, Me, Md


def test_friction_observer_error_within_the_l2_bound_of_the_run_disturbances(fw_tdc: Built,
                                                                             matrix: tuple[Lockstep, Any]) -> None:
    """Theorem 1's check for the friction observer, on every launch of the matrix in closed loop.

    At the instants t_j of its samples the observer's error x_j = (omega_e(t_j) - omega_hat(t_j),
    f - f_hat) obeys, exactly in real arithmetic (derived from J_e omega_e' = Gamma_e - f Gamma_act and the
    block's own update, docs/design-notes.md),
      x_j+ = [[1 - K_j, 0], [g_j, 1]] x_j + [-K_j, g_j] eps_j,     g_j = G_j / b_j,
      x_{j+1} = [[1, -beta_j], [0, 1]] x_j+ + [d_j, 0],
    eps_j = omega_meas - omega_e(t_j) the sample's error (TDC timing, lost frames, resolution), beta_j =
    int a_hat / J_e over the span (b_{j+1}), d_j = int (Gamma_e - Gamma_e_bar) / J_e - f int (Gamma_act -
    a_hat) / J_e the model's error with the true f (from the plant: the true speed change less the
    block's increments U - f beta), and K = 1, g = 0 at a speed-only sample. So the stacked errors are
    X = M0 x_0 + Me eps + Md d, and ||X||_2 <= ||M0 x_0|| + ||Me||_2 ||eps||_2 + ||Md||_2 ||d||_2 per
    component, with the realised gains of the run. What the C adds, each period's rounding and f_hat's
    clamp, is checked step by step against the formats: f to 2^-14 (the update's truncation), the
    speed to that times beta_j plus four Q fs rounding steps; a clamp of f_hat to its range is a
    projection towards the true f, which the bound then carries as the residual it leaves.
    """
    run, res = matrix
    b = fw_tdc
    fs_lsb = 2.0 ** -b.spec["fmt"]["speed"]["frac"]
    launches = _friction_runs(b, run, res)
    assert len(launches) >= len(NAMES) - 2, [x["name"] for x in launches]
    ratios, gains = [], []
    for L in launches:
        rows, name = L["rows"], L["name"]
        J = len(rows) - 1
        # One step at a time from the actual error: the residual is what the formats round.
        for j in range(J):
            r, q = rows[j], rows[j + 1]
            plus = np.array([[1.0 - r["K"], 0.0], [r["g"], 1.0]]) @ r["x"] + np.array([-r["K"], r["g"]]) * r["eps"]
            nxt = np.array([[1.0, -r["beta"]], [0.0, 1.0]]) @ plus + np.array([r["d"], 0.0])
            res_w, res_f = q["x"] - nxt
            clamped = r["clamped"]
            assert clamped or abs(res_f) <= 2.0**-14 + 1e-12, (name, j, res_f)
            assert clamped or abs(res_w) <= abs(r["beta"]) * 2.0**-14 + 4 * fs_lsb, (name, j, res_w, r["beta"])
        M0, Me, Md = _error_map(rows)
        eps = np.array([r["eps"] for r in rows[:J]])
        d = np.array([r["d"] for r in rows[:J]])
        X = np.concatenate([r["x"] for r in rows[1:]])
        resid = X - (M0 @ rows[0]["x"] + Me @ eps + Md @ d)
        for c in (0, 1):  # speed [rad/s], then friction factor [1]
            sel = slice(c, None, 2)
            lhs = float(np.linalg.norm(X[sel]))
            bound = (float(np.linalg.norm(M0[sel] @ rows[0]["x"])) + np.linalg.norm(Me[sel], 2) * np.linalg.norm(eps)
                     + np.linalg.norm(Md[sel], 2) * np.linalg.norm(d) + float(np.linalg.norm(resid[sel])))
            assert lhs <= bound * (1 + 1e-9), (name, c, lhs, bound)
            ratios.append(bound / max(lhs, 1e-12))
            gains.append((np.linalg.norm(Me[sel], 2), np.linalg.norm(Md[sel], 2)))
    g = np.array(gains).reshape(-1, 2, 2)  # launch, component, (eps, d)
    print(f"\nbound / error {min(ratios):.1f} .. {max(ratios):.1f}; realised l2 gains, median over the launches: "
          f"speed from eps {np.median(g[:, 0, 0]):.2f}, from d {np.median(g[:, 0, 1]):.2f}; "
          f"f from eps {np.median(g[:, 1, 0]):.4f} per rad/s, from d {np.median(g[:, 1, 1]):.4f} per rad/s")
    assert max(ratios) < 30.0
