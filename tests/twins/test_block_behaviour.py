"""Each block of the generated C on signals whose answer is known, with bounds from the formats.

Unlike the C-against-twin tests, the expected value here comes from outside
the code: the engine's equation of motion for the predictor, the delay the
CAN timing implies for the delay line, the SI tables of the QP sweep at the
grid nodes for the interpolator, and the stabiliser's design law (gain,
sign, limit). The C and the twin are both held to it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built
from hypothesis import given, settings
from hypothesis import strategies as st

from gen.codegen.fixedpoint import q
from gen.twins.state import Observer


def _frac(b: Built, name: str) -> int:
    return int(b.spec["fmt"][name]["frac"])


def _const(b: Built, name: str) -> int:
    return int(b.spec["consts"][name]["value"])


# ------------------------------------------------------------------ predictor


@settings(max_examples=300, deadline=None)
@given(st.floats(60.0, 500.0), st.floats(0.0, 150.0), st.floats(0.0, 150.0))
def test_predictor_recovers_the_current_speed_of_a_known_engine(fw_default: Built, w_then: float, g_e: float,
                                                                g_c: float) -> None:
    """An engine with constant torques: J_e omega' = Gamma_e - Gamma_c, so tau_0 after the observer's
    (delayed) instant the speed is omega + tau_0 (Gamma_e - Gamma_c) / J_e. Given the delayed estimate and
    torque exactly (to their lsb), the prediction must be that speed within the format bound:
    the inputs' rounding (half a speed lsb, gain x one torque lsb for the two torques), the gain's stored
    resolution (half a unit of its last bit, times |Gamma_e - Gamma_c|) and the output's rounding."""
    b = fw_default
    veh = b.fw.vehicle
    fs, ft = _frac(b, "speed"), _frac(b, "torque")
    tau0, J_e = veh.can.delay, veh.driveline.J_e
    w_now = w_then + tau0 * (g_e - g_c) / J_e
    o_c = b.ffi.new("clutch_observer_t *", {"omega_hat": q(w_then, fs), "gamma_c_hat": q(g_c, ft)})
    got_c = b.lib.clutch_predict(o_c, q(g_e, ft))
    got_t = b.twin.predict(Observer(q(w_then, fs), q(g_c, ft)), q(g_e, ft))
    gain = tau0 / J_e
    shift = _const(b, "PRED_GAIN_SHIFT")
    # speed in and out: half an lsb each; the gain's own rounding to the speed format: half an lsb;
    # the two torques: half a torque lsb each, times the gain; the stored gain c / 2^s: half a unit of 2^-s
    # in speed raw per torque raw, i.e. 2^(ft - fs - s - 1) rad/s per N m.
    bound = (3 * 2.0 ** -(fs + 1) + gain * 2.0**-ft + abs(g_e - g_c) * 2.0 ** (ft - fs - shift - 1))
    for got in (got_c, got_t):
        assert abs(got * 2.0**-fs - w_now) <= bound, (got * 2.0**-fs, w_now)


def test_delay_line_returns_the_sample_of_the_derived_age(fw_default: Built) -> None:
    """The torque frame is torque_delay old, the speed tau_0: the line must return, at each push, the torque
    pushed round((tau_0 - torque_delay) / T) periods earlier (0 before it is full)."""
    b = fw_default
    veh = b.fw.vehicle
    D = round((veh.can.delay - veh.can.torque_delay) / veh.controller.period)
    d_c = b.ffi.new("clutch_delay_t *")
    b.lib.clutch_delay_init(d_c)
    d_t = b.twin.delay_init()
    for n in range(1, 5 * D + 3):
        want = n - D if n > D else 0
        assert b.lib.clutch_delay_push(d_c, n) == want, n
        assert b.twin.delay_push(d_t, n) == want, n


# --------------------------------------------------------------- interpolator


def _traj_c(b: Built, ge: float, dg: float, k: int) -> tuple[float, float, float]:
    ft, fs = _frac(b, "torque"), _frac(b, "speed")
    cell = b.ffi.new("clutch_cell_t *")
    b.lib.clutch_interp_cell(q(ge, ft), q(dg, ft), cell)
    gc, y1 = b.ffi.new("int32_t *"), b.ffi.new("int32_t *")
    b.lib.clutch_interp_traj(cell, k, gc, y1)
    return b.lib.clutch_interp_y10(cell) * 2.0**-fs, gc[0] * 2.0**-ft, y1[0] * 2.0**-fs


def _traj_twin(b: Built, ge: float, dg: float, k: int) -> tuple[float, float, float]:
    ft, fs = _frac(b, "torque"), _frac(b, "speed")
    cell = b.twin.interp_cell(q(ge, ft), q(dg, ft))
    gc, y1 = b.twin.interp_traj(cell, k)
    return b.twin.interp_y10(cell) * 2.0**-fs, gc * 2.0**-ft, y1 * 2.0**-fs


def _node_bound(b: Built, name: str, values: Any) -> float:
    """Half an lsb of the stored table, plus what a Q15 weight one unit off the node can move the result:
    the axis reciprocals are rounded, so a node may be reached as the neighbour cell at weight 1 - 2^-15
    (the largest neighbouring difference of the SI table times 2^-15, per interpolated axis)."""
    import numpy as np

    lsb = float(b.spec["tables"][name]["lsb"])
    v = np.asarray(values)
    steps = [float(np.max(np.abs(np.diff(v, axis=ax)))) for ax in range(v.ndim) if v.shape[ax] > 1]
    return lsb / 2 + sum(steps) * 2.0**-15 + 2.0**-_frac(b, "speed")


@pytest.mark.parametrize("i,j", [(0, 0), (0, 7), (8, 0), (8, 7), (4, 3), (2, 5)])
def test_interpolator_reproduces_the_sweep_at_grid_nodes(fw_default: Built, i: int, j: int) -> None:
    """At a grid node and a table sample (k periods with k T / dt whole), the interpolated y10, Gamma_c* and
    y1* are the QP sweep's SI values to within the node bound."""
    b = fw_default
    tb = b.fw.tables
    ge, dg = float(tb.gamma_e0[i]), float(tb.dgamma_c[j])
    per_cell = round(1 / b.fw.design.t_step_cells)  # periods per table sample
    for n in (0, 1, 7, 20, len(tb.t) // 2, len(tb.t) - 1):
        k = n * per_cell
        for y10, gc, y1 in (_traj_c(b, ge, dg, k), _traj_twin(b, ge, dg, k)):
            assert abs(y10 - tb.y10[i, j]) <= _node_bound(b, "y10", tb.y10)
            assert abs(gc - tb.gamma_c_opt[i, j, n]) <= _node_bound(b, "gamma_c_opt", tb.gamma_c_opt[:, :, n])
            assert abs(y1 - tb.y1_opt[i, j, n]) <= _node_bound(b, "y1_opt", tb.y1_opt[:, :, n])


def _last_step_bounds(b: Built, ge: float) -> tuple[float, float]:
    """What the format allows over the last step: the node bound of the sample at t_{N-1}, a torque / speed
    lsb for each of the two lerp roundings, and for Gamma_cf its CF_RATIO product (half a torque lsb on the
    clamped Gamma_e0 plus the ratio's stored resolution times Gamma_e0)."""
    tb = b.fw.tables
    ft, fs = _frac(b, "torque"), _frac(b, "speed")
    n = len(tb.t) - 1
    ratio_err = abs(ge) * 2.0 ** -(_const(b, "CF_RATIO_SHIFT") + 1)
    bg = _node_bound(b, "gamma_c_opt", tb.gamma_c_opt[:, :, n]) + 3 * 2.0**-ft + ratio_err
    by = _node_bound(b, "y1_opt", tb.y1_opt[:, :, n]) + 3 * 2.0**-fs
    return bg, by


@pytest.mark.parametrize("layout", ["full", "separable"])
@pytest.mark.parametrize("i,j", [(0, 0), (8, 7), (4, 3)])
def test_interpolator_moves_to_the_equilibrium_over_the_last_step(fw_root: Any, fw_default: Built, layout: str,
                                                                  i: int, j: int) -> None:
    """Over [t_{N-1}, t_s) the reference runs linearly from the last table sample to the end of the problem,
    the lurch-free equilibrium (3): y1* = 0 and Gamma_c* = Gamma_cf = (J_g + J_v) Gamma_e0 / (J_e + J_g +
    J_v), reached at t_s and held after it (never the t_{N-1} sample held over the last step)."""
    from helpers.fwfixtures import build_firmware

    b = fw_default if layout == "full" else build_firmware(fw_root, table_layout="separable")
    tb = b.fw.tables
    p = b.fw.vehicle.driveline
    ge, dg = float(tb.gamma_e0[i]), float(tb.dgamma_c[j])
    g_cf = (p.J_g + p.J_v) * ge / (p.J_e + p.J_g + p.J_v)
    per_cell = round(1 / b.fw.design.t_step_cells)
    n = len(tb.t) - 1
    g_last, y_last = float(tb.gamma_c_opt[i, j, n]), float(tb.y1_opt[i, j, n])
    if layout == "full":
        bg, by = _last_step_bounds(b, ge)
    else:  # half an lsb of each shape times dGamma_c, the fit's worst deviation (relative to the largest
        # Gamma_c* - Gamma_cf and y1*), the roundings of the two lerps and shifts, and Gamma_cf's product
        rel, t = float(b.spec["separable_error"]), b.spec["tables"]
        ft, fs = _frac(b, "torque"), _frac(b, "speed")
        ratio_err = abs(ge) * 2.0 ** -(_const(b, "CF_RATIO_SHIFT") + 1)
        bg = (float(t["s_c"]["lsb"]) * dg + rel * float(np.max(tb.gamma_c_opt - tb.gamma_cf[:, None, None]))
              + 3 * 2.0**-ft + ratio_err)
        by = float(t["s_y1"]["lsb"]) * dg + rel * float(np.max(tb.y1_opt)) + 3 * 2.0**-fs
    for m in range(per_cell + 3):  # the whole step, t_s and two periods past it
        w = min(m / per_cell, 1.0)
        for f in (_traj_c, _traj_twin):
            _, gc, y1 = f(b, ge, dg, n * per_cell + m)
            assert abs(gc - (g_last + (g_cf - g_last) * w)) <= bg, (m, gc)
            assert abs(y1 - y_last * (1 - w)) <= by, (m, y1)
    for f in (_traj_c, _traj_twin):  # at t_s, exactly the equilibrium's zero slip
        assert f(b, ge, dg, (n + 1) * per_cell)[2] == 0.0


def test_float_reference_moves_to_the_equilibrium_over_the_last_step(fw_default: Built) -> None:
    """The float reference interpolator has the same last step, exactly: y1* = y1_{N-1} (1 - w) and
    Gamma_c* = Gamma_c,{N-1} + (Gamma_cf - Gamma_c,{N-1}) w at w = (t - t_{N-1}) / dt, between grid nodes too."""
    from gen.twins.reference import FloatInterp

    b = fw_default
    tb = b.fw.tables
    p = b.fw.vehicle.driveline
    interp = FloatInterp(tb, b.fw.design)
    per_cell = round(1 / b.fw.design.t_step_cells)
    n = len(tb.t) - 1
    ge, dg = 57.0, 21.0  # inside a cell: corners weighted as trilinear interpolation does
    cell = interp.cell(ge, dg)
    g_cf = (p.J_g + p.J_v) * ge / (p.J_e + p.J_g + p.J_v)
    g_last, y_last = interp.traj(cell, n * per_cell)
    for m in range(per_cell + 2):
        w = min(m / per_cell, 1.0)
        gc, y1 = interp.traj(cell, n * per_cell + m)
        assert gc == pytest.approx(g_last + (g_cf - g_last) * w, abs=1e-9)
        assert y1 == pytest.approx(y_last * (1 - w), abs=1e-12)


@pytest.mark.parametrize("ge_off,dg_off", [(-25.0, 0.0), (40.0, 0.0), (0.0, -4.0), (0.0, 30.0), (60.0, 60.0),
                                           (-29.0, -4.9)])
def test_interpolator_clamps_beyond_the_grid(fw_default: Built, ge_off: float, dg_off: float) -> None:
    """Outside the grid the tables are clamped to their edge, never 0: a point beyond an edge gives the same
    values as its projection onto the grid."""
    b = fw_default
    tb = b.fw.tables
    lo_e, hi_e = float(tb.gamma_e0[0]), float(tb.gamma_e0[-1])
    lo_c, hi_c = float(tb.dgamma_c[0]), float(tb.dgamma_c[-1])
    ge = (lo_e if ge_off < 0 else hi_e) + ge_off if ge_off else (lo_e + hi_e) / 2
    dg = (lo_c if dg_off < 0 else hi_c) + dg_off if dg_off else (lo_c + hi_c) / 2
    proj = (min(max(ge, lo_e), hi_e), min(max(dg, lo_c), hi_c))
    for k in (0, 30, 119, 400):
        for f in (_traj_c, _traj_twin):
            assert f(b, ge, dg, k) == f(b, *proj, k)
        y10, gc, _ = _traj_c(b, ge, dg, k)
        assert y10 > 1.0 and gc > 1.0  # an edge value of the tables, never zero


# ----------------------------------------------------------------- stabiliser


@pytest.mark.parametrize("e", [0.25, 1.0, 4.0, -1.0, -7.5])
def test_stabiliser_gain_and_sign_on_a_slip_error(fw_default: Built, e: float) -> None:
    """Gamma_stab = (J_s / T_cl) (y1 - y1*): a slip above its reference asks for more clutch torque (which
    lowers the slip, y1' = Gamma_e / J_e - Gamma_c / J_s), in proportion, within the formats' resolution."""
    b = fw_default
    veh = b.fw.vehicle
    p = veh.driveline
    fs, ft = _frac(b, "speed"), _frac(b, "torque")
    J_s = 1.0 / (1.0 / p.J_e + 1.0 / (p.J_g + p.J_v))
    kp = J_s / veh.stabiliser.time_constant
    y_ref = 20.0
    want = kp * e
    for got in (b.lib.clutch_stab(q(y_ref + e, fs), q(y_ref, fs)), b.twin.stab(q(y_ref + e, fs), q(y_ref, fs))):
        assert got * 2.0**-ft == pytest.approx(want, abs=kp * 2.0**-fs + 2.0**-ft + abs(e) * 2.0**-20)
        assert (got > 0) == (e > 0)


def test_stabiliser_saturates_at_its_limit(fw_default: Built) -> None:
    """Beyond limit / K_p of error the correction stays at +-limit [N m]."""
    b = fw_default
    veh = b.fw.vehicle
    fs, ft = _frac(b, "speed"), _frac(b, "torque")
    limit = veh.stabiliser.limit
    for e in (100.0, -100.0):
        for got in (b.lib.clutch_stab(q(50.0 + e, fs), q(50.0, fs)), b.twin.stab(q(50.0 + e, fs), q(50.0, fs))):
            assert got * 2.0**-ft == pytest.approx(limit if e > 0 else -limit, abs=2.0**-ft)
