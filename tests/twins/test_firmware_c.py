"""The generated C against its integer twin (bit for bit) and the twin against the float reference.

The C is compiled once per session through cffi (tests/fwfixtures.py). Every
block is driven with hypothesis-generated raw inputs, range edges included,
and long random sequences; C and twin must produce the same integers and the
same state. The twin is then compared with the float reference within bounds
derived here from the formats (quantisation, rounding and coefficient errors).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built
from helpers.lockstep import fresh_frames, py_cell, raw_of, run_both, scripted_launch, set_inputs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.twins.reference import FloatCell, FloatInterp, FloatObserver, observer_step, predict, stab
from gen.twins.state import Cell, Observer

I32 = st.integers(-(2**31), 2**31 - 1)
U16 = st.integers(0, 2**16 - 1)
I16 = st.integers(-(2**15), 2**15 - 1)
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])



def edgy(lo: int, hi: int, *edges: int) -> st.SearchStrategy[int]:
    """Integers in [lo, hi], with the type limits and the given edges (and their neighbours) favoured."""
    picks = sorted({v for e in (lo, hi, *edges) for v in (e - 1, e, e + 1) if lo <= v <= hi})
    return st.one_of(st.integers(lo, hi), st.sampled_from(picks))


# ------------------------------------------------------------------ converters


def c_cell(b: Built, cell: Cell) -> Any:
    c = b.ffi.new("clutch_cell_t *")
    c.ie, c.ic, c.we, c.wc, c.dg, c.gcf = cell.ie, cell.ic, cell.we, cell.wc, cell.dg, cell.gcf
    return c


# ------------------------------------------------------------- bit exactness


@SETTINGS
@given(data=st.data())
def test_interp_cell_is_bit_exact(fw_default: Built, data: st.DataObject) -> None:
    b, c = fw_default, fw_default.spec["consts"]
    ge = data.draw(edgy(-(2**31), 2**31 - 1, c["GE_MIN"]["value"], c["GE_MAX"]["value"]))
    dg = data.draw(edgy(-(2**31), 2**31 - 1, c["DG_MIN"]["value"], c["DG_MAX"]["value"]))
    cell = b.ffi.new("clutch_cell_t *")
    b.lib.clutch_interp_cell(ge, dg, cell)
    assert py_cell(cell) == b.twin.interp_cell(ge, dg)


@SETTINGS
@given(ie=U16, ic=U16, we=edgy(-(2**31), 2**31 - 1, 0, 32768), wc=edgy(-(2**31), 2**31 - 1, 0, 32768),
       dg=I32, gcf=I32, k=U16)
def test_table_lookup_is_bit_exact_from_any_cell(fw_default: Built, ie: int, ic: int, we: int, wc: int,
                                                 dg: int, gcf: int, k: int) -> None:
    b = fw_default
    cell = Cell(ie, ic, we, wc, dg, gcf)
    cc = c_cell(b, cell)
    assert b.lib.clutch_interp_y10(cc) == b.twin.interp_y10(cell)
    g = b.ffi.new("int32_t *")
    y = b.ffi.new("int32_t *")
    b.lib.clutch_interp_traj(cc, k, g, y)
    assert (g[0], y[0]) == b.twin.interp_traj(cell, k)


@SETTINGS
@given(w0=I32, g0=I32, seq=st.lists(st.tuples(I32, I32), min_size=1, max_size=60))
def test_observer_and_predictor_are_bit_exact(fw_default: Built, w0: int, g0: int,
                                              seq: list[tuple[int, int]]) -> None:
    b = fw_default
    o = b.ffi.new("clutch_observer_t *")
    o.omega_hat, o.gamma_c_hat = w0, g0
    t = Observer(w0, g0)
    for w, g in seq:
        assert b.lib.clutch_predict(o, g) == b.twin.predict(t, g)
        b.lib.clutch_observer_step(o, w, g)
        b.twin.observer_step(t, w, g)
        assert (o.omega_hat, o.gamma_c_hat) == (t.omega_hat, t.gamma_c_hat)


@SETTINGS
@given(head=U16, line=st.lists(I16, min_size=1, max_size=1), seq=st.lists(I16, min_size=1, max_size=40))
def test_delay_line_is_bit_exact_from_any_head(fw_default: Built, head: int, line: list[int],
                                               seq: list[int]) -> None:
    b = fw_default
    d = b.ffi.new("clutch_delay_t *")
    b.lib.clutch_delay_init(d)
    t = b.twin.delay_init()
    d.head, t.head = head, head
    for x in seq:
        assert b.lib.clutch_delay_push(d, x) == b.twin.delay_push(t, x)
        assert (list(d.line), d.head) == (t.line, t.head)


@SETTINGS
@given(y1=I32, y1_ref=I32)
def test_stabiliser_is_bit_exact(fw_default: Built, y1: int, y1_ref: int) -> None:
    assert fw_default.lib.clutch_stab(y1, y1_ref) == fw_default.twin.stab(y1, y1_ref)


STEP_INPUT = st.fixed_dictionaries({"pedal": I16, "engine_speed_can": I16,
                                    "engine_torque_can": I16, "gearbox_speed": I16,
                                    "engine_frame_counter": st.integers(0, 255)})


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=st.lists(st.tuples(STEP_INPUT, st.integers(1, 80)), min_size=1, max_size=12))
def test_controller_is_bit_exact_over_random_held_inputs(fw_default: Built,
                                                         seq: list[tuple[dict[str, int], int]]) -> None:
    """Arbitrary raw inputs, each held for a random number of periods (stale CAN, sudden jumps)."""
    steps = [x for x, n in seq for _ in range(n)]
    run_both(fw_default, steps)


def test_controller_is_bit_exact_over_a_launch_through_every_phase(fw_default: Built) -> None:
    outs, _ = run_both(fw_default, scripted_launch(fw_default))
    phases = [o["phase"] for o in outs]
    assert {0, 1, 2, 3} <= set(phases), "the scripted launch must exercise every phase"
    # Phases only move forward in a launch: 0 -> 1 -> 2 -> 3.
    assert phases == sorted(phases)


def test_outputs_stay_inside_the_declared_ranges(fw_default: Built) -> None:
    rng = np.random.default_rng(7)
    steps = [{**{k: int(v) for k, v in zip(("pedal", "engine_speed_can", "engine_torque_can", "gearbox_speed"),
                                           rng.integers(-(2**15), 2**15, 4), strict=False)},
              "engine_frame_counter": int(rng.integers(0, 256))} for _ in range(3000)]
    steps += scripted_launch(fw_default)
    outs, _ = run_both(fw_default, steps)
    for sg in fw_default.spec["outputs"]:
        vals = [o[sg["name"]] for o in outs]
        assert sg["raw_min"] <= min(vals) and max(vals) <= sg["raw_max"], sg["name"]


def test_init_rearms_exactly_like_a_fresh_instance(fw_default: Built) -> None:
    b = fw_default
    rng = np.random.default_rng(3)
    launch = scripted_launch(b)
    fresh, _ = run_both(b, launch)
    c = b.ffi.new("clutch_ctrl_t *")
    b.lib.clutch_ctrl_init(c)
    inp, out = b.ffi.new("clutch_ctrl_in_t *"), b.ffi.new("clutch_ctrl_out_t *")
    for _ in range(700):
        inp.pedal, inp.engine_speed_can, inp.engine_torque_can, inp.gearbox_speed = (
            int(v) for v in rng.integers(-(2**15), 2**15, 4))
        inp.engine_frame_counter = int(rng.integers(0, 256))
        b.lib.clutch_ctrl_step(c, inp, out)
    b.lib.clutch_ctrl_init(c)
    again = []
    for x in launch:
        set_inputs(inp, x)
        b.lib.clutch_ctrl_step(c, inp, out)
        again.append({k: getattr(out, k) for k in fresh[0]})
    assert again == fresh


# ---------------------------------------------------------------- supervisor


def test_pedal_moves_the_reference_in_phase_1_but_not_in_phase_2(fw_default: Built) -> None:
    b = fw_default
    launch = scripted_launch(b, pedal=0.5, n=900)
    outs, _ = run_both(b, launch)
    k2 = next(i for i, o in enumerate(outs) if o["phase"] == 2)
    k3 = next(i for i, o in enumerate(outs) if o["phase"] == 3)
    held = outs[k2]["engine_torque_cmd"]
    changed = [dict(x) for x in launch]
    for x in changed[k2 + 5:]:
        x["pedal"] = raw_of(b, "pedal", 0.9)
    outs2, _ = run_both(b, changed)
    assert all(o["engine_torque_cmd"] == held for o in outs2[k2:k3])  # Gamma_e0 held in phase 2
    early = [dict(x) for x in launch]
    for x in early[50:k2 - 20]:
        x["pedal"] = raw_of(b, "pedal", 0.9)
    outs3, _ = run_both(b, early)
    assert outs3[60]["phase"] == 1 and outs3[60]["engine_torque_cmd"] > outs[60]["engine_torque_cmd"]
    # Locked: the clutch closes at close_rate to the clamp torque and stays there.
    lsb = b.spec["outputs"][0]["lsb"]
    clamp = round(b.spec["design"]["clamp_torque"] / lsb)
    closing = np.array([o["clutch_torque_cmd"] for o in outs[k3:]])
    assert np.max(np.diff(closing)) * lsb <= b.spec["design"]["close_rate"] * b.spec["period_s"] + lsb
    assert outs[-1]["clutch_torque_cmd"] == clamp and outs[-1]["phase"] == 3


def test_phase_2_lasts_the_horizon(fw_default: Built) -> None:
    outs, _ = run_both(fw_default, scripted_launch(fw_default))
    # The switch period, then one period per trajectory sample over the horizon.
    n2 = sum(o["phase"] == 2 for o in outs)
    assert n2 == fw_default.spec["design"]["horizon_steps"] + 1


# ------------------------------------------------------- twin against float


def test_corner_weights_partition_one_within_half_an_lsb_of_the_products(fw_default: Built) -> None:
    """The bilinear's Q14 corner weights (the twin's, bit-exact with the C through the interpolation tests):
    each in 0 .. 1, summing to 1 exactly, and w[3] within half an lsb of the exact product e c of the Q14
    axis weights, e and c the Q15 weights less their dropped lsb (so that a constant table interpolates to
    itself and the error bound of test_interpolator_twin_within_format_bound_of_float holds)."""
    one = 2**14
    edges = [0, 1, 2, 3, 16383, 16384, 16385, 32765, 32766, 32767, 32768]
    rng = np.random.default_rng(5)
    pairs = [(a, c) for a in edges for c in edges] + [tuple(p) for p in rng.integers(0, 2**15 + 1, (20000, 2))]
    for we, wc in pairs:
        w = fw_default.twin._corner_weights(int(we), int(wc))
        assert all(0 <= x <= one for x in w) and sum(w) == one, (we, wc, w)
        e, c = Fraction(int(we) // 2), Fraction(int(wc) // 2)
        assert abs(w[3] - e * c / one) <= Fraction(1, 2), (we, wc, w)
        assert (w[2] + w[3], w[1] + w[3]) == (e, c), (we, wc, w)  # the rows and columns keep the axis weights


def _phys(b: Built, raw: int, kind: str) -> float:
    return raw * 2.0 ** -b.spec["fmt"][kind]["frac"]


def _axis_pos_error(b: Built, name: str, span: float, f_in: int) -> float:
    """Largest error of a Q15 axis position [cells * 2^15]: rounding and the reciprocal's rounding."""
    c = b.spec["consts"]
    s = c[f"{name}_SHIFT"]["value"]
    d_max = span * 2.0**f_in
    return 0.5 + 0.5 * d_max / 2.0**s + 1e-9


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ge=st.floats(20.0, 130.0), dg=st.floats(0.0, 45.0), k=st.integers(0, 130))
def test_interpolator_twin_within_format_bound_of_float(fw_default: Built, ge: float, dg: float, k: int) -> None:
    b = fw_default
    tab, d = b.fw.tables, b.fw.design
    ft, fs = b.spec["fmt"]["torque"]["frac"], b.spec["fmt"]["speed"]["frac"]
    ge_q, dg_q = round(ge * 2**ft), round(dg * 2**ft)
    cell = b.twin.interp_cell(ge_q, dg_q)
    fref = FloatInterp(tab, d)
    fcell = fref.cell(ge_q / 2**ft, dg_q / 2**ft)
    g_t, y_t = b.twin.interp_traj(cell, k)
    g_f, y_f = fref.traj(fcell, k)
    y10_t, y10_f = b.twin.interp_y10(cell), fref.y10(fcell)
    ax = b.spec["axes"]
    pe = _axis_pos_error(b, "GE_INV", ax["gamma_e0"]["max"] - ax["gamma_e0"]["min"], ft) / 2**15
    pc = _axis_pos_error(b, "DG_INV", ax["dgamma_c"]["max"] - ax["dgamma_c"]["min"], ft) / 2**15
    pt = _axis_pos_error(b, "T_STEP", d.horizon_steps, 0) / 2**15

    def bound(v: np.ndarray, name: str, frac_int: int) -> float:
        """Half a stored lsb; half an internal lsb for the corner sum's rounding shift (none when the sum is in
        the internal format) and for the lerp along t; the axis positions' errors, each axis weight's Q15 to
        Q14 truncation (2^-15 of a cell) included, times the largest step along that axis; and the corner
        weight w[3]'s rounding (half of 2^-14), which moves the value by 2^-15 times the mixed difference
        v00 - v01 - v10 + v11."""
        lsb = b.spec["tables"][name]["lsb"]
        steps = [np.max(np.abs(np.diff(v, axis=a))) for a in range(v.ndim)]
        pos = [pe + 2.0**-15, pc + 2.0**-15, pt][: v.ndim]
        mixed = np.max(np.abs(np.diff(np.diff(v, axis=0), axis=1)))
        stages = (b.spec["tables"][name]["corner_shift"] > 0) + (v.ndim == 3)
        return (lsb / 2 + stages * 0.5 * 2.0**-frac_int + sum(s * p for s, p in zip(steps, pos, strict=False))
                + mixed * 2.0**-15 + 1e-9)

    assert abs(_phys(b, g_t, "torque") - g_f) <= bound(tab.gamma_c_opt, "gamma_c_opt", ft)
    assert abs(_phys(b, y_t, "speed") - y_f) <= bound(tab.y1_opt, "y1_opt", fs)
    assert abs(_phys(b, y10_t, "speed") - y10_f) <= bound(tab.y10, "y10", fs)


def _gain_error(b: Built, name: str, coef: float, f_in: int, f_out: int) -> float:
    """|stored gain - coef| in units of out per in."""
    c = b.spec["consts"]
    stored = c[name]["value"] * 2.0 ** -(f_out - f_in + c[f"{name}_SHIFT"]["value"])
    return abs(stored - coef)


def test_observer_twin_within_format_bound_of_float(fw_default: Built) -> None:
    """Local error per period from rounding and coefficient quantisation, propagated by exp(F T)."""
    b = fw_default
    d = b.fw.design
    M = d.observer.M
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    rng = np.random.default_rng(11)
    n = 3000
    w_meas = np.clip(300 + np.cumsum(rng.normal(0, 3, n)), 0, 800)
    g_meas = np.clip(60 + np.cumsum(rng.normal(0, 1, n)), -200, 200)
    # Both start at the first measurement, so that the estimate stays inside the
    # state range and the saturation (which the float reference lacks) never acts.
    w0, g0 = round(w_meas[0] * 2**fs), round(g_meas[0] * 2**ft)
    t, f = Observer(w0, g0), FloatObserver(w0 / 2**fs, g0 / 2**ft)
    err = np.zeros((n, 2))
    max_innov = np.zeros(2)
    for i in range(n):
        wq, gq = round(w_meas[i] * 2**fs), round(g_meas[i] * 2**ft)
        max_innov = np.maximum(max_innov, [abs(wq / 2**fs - f.omega_hat), abs(gq / 2**ft - f.gamma_c_hat)])
        b.twin.observer_step(t, wq, gq)
        observer_step(d, f, wq / 2**fs, gq / 2**ft)
        err[i] = [t.omega_hat / 2**fs - f.omega_hat, t.gamma_c_hat / 2**ft - f.gamma_c_hat]
    dM = np.array([[_gain_error(b, "OBS_M11", M[0, 0], fs, fs), _gain_error(b, "OBS_M12", M[0, 1], ft, fs)],
                   [_gain_error(b, "OBS_M21", M[1, 0], fs, ft), _gain_error(b, "OBS_M22", M[1, 1], ft, ft)]])
    rounding = np.array([2 * 0.5 * 2.0**-fs, 2 * 0.5 * 2.0**-ft])
    local = rounding + dM @ (max_innov + np.max(np.abs(err), axis=0))
    Phi = np.eye(2) - M
    gain = np.zeros((2, 2))
    P = np.eye(2)
    for _ in range(5000):
        gain += np.abs(P)
        P = P @ Phi
    bound = gain @ local
    assert np.all(np.max(np.abs(err), axis=0) <= bound), (np.max(np.abs(err), axis=0), bound)


@SETTINGS
@given(w=st.floats(-1000, 1000), g=st.floats(-300, 300), ge=st.floats(-250, 250), y1=st.floats(-1500, 1500),
       y1r=st.floats(-100, 200))
def test_predictor_and_stabiliser_twins_within_format_bound(fw_default: Built, w: float, g: float, ge: float,
                                                            y1: float, y1r: float) -> None:
    b = fw_default
    d = b.fw.design
    fs, ft = b.spec["fmt"]["speed"]["frac"], b.spec["fmt"]["torque"]["frac"]
    wq, gq, geq = round(w * 2**fs), round(g * 2**ft), round(ge * 2**ft)
    p_t = b.twin.predict(Observer(wq, gq), geq) / 2**fs
    p_f = predict(d, FloatObserver(wq / 2**fs, gq / 2**ft), geq / 2**ft)
    e_g = abs(geq - gq) / 2**ft
    assert abs(p_t - p_f) <= 0.5 * 2.0**-fs + _gain_error(b, "PRED_GAIN", d.pred_gain, ft, fs) * e_g + 1e-9
    y1q, y1rq = round(y1 * 2**fs), round(y1r * 2**fs)
    s_t = b.twin.stab(y1q, y1rq) / 2**ft
    s_f = stab(d, y1q / 2**fs, y1rq / 2**fs)
    e = abs(y1q - y1rq) / 2**fs
    assert abs(s_t - s_f) <= 0.5 * 2.0**-ft + _gain_error(b, "STAB_KP", d.kp, fs, ft) * e + 1e-9


def test_float_cell_agrees_with_paper_grid(fw_default: Built) -> None:
    """A grid node maps to its own cell with weight 0 (or the last cell with weight 1)."""
    tab = fw_default.fw.tables
    fref = FloatInterp(tab, fw_default.fw.design)
    for i, ge in enumerate(tab.gamma_e0):
        c: FloatCell = fref.cell(float(ge), float(tab.dgamma_c[0]))
        assert (c.ie, c.we) == ((i, 0.0) if i < len(tab.gamma_e0) - 1 else (i - 1, 1.0))
        assert math.isclose(fref.y10(c), tab.y10[i, 0])


def _held(b: Built, n: int, pedal: float, w_e: float, w_g: float, torque: float = 70.0) -> list[dict[str, int]]:
    """n periods of constant values, the engine frames fresh (the counter moves every CAN period)."""
    return fresh_frames(b, [{"pedal": raw_of(b, "pedal", pedal), "engine_speed_can": raw_of(b, "engine_speed_can", w_e),
                             "engine_torque_can": raw_of(b, "engine_torque_can", torque),
                             "gearbox_speed": raw_of(b, "gearbox_speed", w_g)}] * n)


def test_fallback_on_the_stall_guard_and_on_the_open_loop_timeout(fw_paper: Built) -> None:
    """With the paper's strategy, whose slip is the observer's on the CAN speed held here; the TDC strategy
    would run its model between samples that a held speed never gives (tests/twins/test_tdc_c.py)."""
    b = fw_paper
    d, T = b.spec["design"], b.spec["period_s"]
    lsb = b.spec["outputs"][0]["lsb"]
    # Engine speed under the stall guard during the open loop: phase 4 at once, and the clutch torque
    # heads for fallback_ratio x the engine torque (below the engine's: the engine speeds up).
    idle = _held(b, 100, 0.0, 84.0, 0.0)
    outs, _ = run_both(b, idle + _held(b, 400, 0.5, d["stall_guard"] - 8.0, 0.0))
    assert outs[100]["phase"] == 1 and outs[-1]["phase"] == 4
    engine = outs[-1]["engine_torque_cmd"] * lsb
    assert abs(outs[-1]["clutch_torque_cmd"] * lsb - d["fallback_ratio"] * engine) <= 2 * lsb
    # A slip that never closes: after open_loop_timeout the fallback takes over and, the engine well
    # above the guard, closes the clutch at fallback_rate; when the slip closes, the clutch locks.
    n_open = round(d["open_loop_timeout"] / T)
    steps = idle + _held(b, n_open + 200, 0.5, 150.0, 0.0) + _held(b, 50, 0.5, 100.0, 100.0)
    outs, _ = run_both(b, steps)
    phases = [o["phase"] for o in outs]
    first4 = phases.index(4)
    assert abs((first4 - 100) * T - d["open_loop_timeout"]) <= 2 * T
    assert 2 not in phases and phases[-1] == 3
    rise = (outs[first4 + 150]["clutch_torque_cmd"] - outs[first4]["clutch_torque_cmd"]) * lsb
    assert abs(rise - 150 * T * d["fallback_rate"]) <= 150 * lsb
    # In the hysteresis band between the guard and guard + margin the command is held.
    band = _held(b, 300, 0.5, d["stall_guard"] - 8.0, 0.0) + _held(b, 100, 0.5, d["stall_guard"] + 8.0, 0.0)
    outs, _ = run_both(b, idle + band)
    held = [o["clutch_torque_cmd"] for o in outs[-60:]]
    assert outs[-1]["phase"] == 4 and max(held) == min(held)


def test_releasing_the_pedal_in_the_open_loop_reopens_the_clutch(fw_default: Built) -> None:
    b = fw_default
    steps = _held(b, 100, 0.0, 84.0, 0.0) + _held(b, 40, 0.5, 120.0, 10.0) + _held(b, 200, 0.0, 120.0, 10.0)
    outs, _ = run_both(b, steps)
    assert outs[120]["phase"] == 1 and outs[-1]["phase"] == 0 and outs[-1]["clutch_torque_cmd"] == 0


VARIANTS = [{"table_layout": "separable"}, {"word_length": 32}, {"word_length": 32, "table_layout": "separable"}]


@pytest.mark.slow
@pytest.mark.parametrize("opts", VARIANTS, ids=["separable", "32bit", "32bit-separable"])
def test_other_layouts_are_bit_exact_with_their_twin(fw_root: Any, opts: dict[str, Any]) -> None:
    """The separable interpolator and the 32-bit tables: C == twin from arbitrary cells, over random held
    inputs and through a launch."""
    from helpers.fwfixtures import build_firmware

    b = build_firmware(fw_root, **opts)
    rng = np.random.default_rng(17)
    g, y = b.ffi.new("int32_t *"), b.ffi.new("int32_t *")
    for _ in range(3000):
        ie, ic, k = (int(v) for v in rng.integers(0, 2**16, 3))
        we, wc, dg, gcf = (int(v) for v in rng.integers(-(2**31), 2**31, 4))
        if rng.random() < 0.5:  # half of them inside the grid
            cell = b.twin.interp_cell(int(rng.integers(0, 2**28)), int(rng.integers(0, 2**27)))
            k = int(rng.integers(0, 130))
        else:
            cell = Cell(ie, ic, we, wc, dg, gcf)
        cc = c_cell(b, cell)
        assert b.lib.clutch_interp_y10(cc) == b.twin.interp_y10(cell)
        b.lib.clutch_interp_traj(cc, k, g, y)
        assert (g[0], y[0]) == b.twin.interp_traj(cell, k)
    held = [{**{k: int(v) for k, v in zip(("pedal", "engine_speed_can", "engine_torque_can", "gearbox_speed"),
                                          rng.integers(-(2**15), 2**15, 4), strict=True)},
             "engine_frame_counter": int(rng.integers(0, 256))}
            for _ in range(60) for _ in range(int(rng.integers(1, 40)))]
    run_both(b, held)
    outs, _ = run_both(b, scripted_launch(b))
    assert {0, 1, 2, 3} <= {o["phase"] for o in outs}
