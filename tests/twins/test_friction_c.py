"""The friction observer block in C (clutch_friction.c) against its integer twin, and the twin against physics.

Bit for bit: from any state the struct's types hold, under any sequence of periods,
samples, skips and resets, C and twin (gen.twins.twin.FrictionTwin) must hold the same
integers. Then the physics: on an engine that is exactly the observer's model (as in
test_friction_exact.py for the float form), the fixed-point block must find the clutch's
friction factor and the current speed, within bounds set by its formats, and stay within
those bounds of the float observer fed the same sequence.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from helpers.friction_block import Block, block_of
from helpers.fwfixtures import Built
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.codegen import layout
from gen.codegen.fixedpoint import CTYPES
from gen.config import load_vehicle
from gen.offline.friction import friction_schedule
from gen.twins.friction import FrictionObserver
from gen.twins.friction_twin import Friction

pytestmark = pytest.mark.cost(20)

I32 = st.integers(-(2**31), 2**31 - 1)


@pytest.fixture(scope="module")
def block(fw_default: Built) -> Block:
    """The reference firmware's friction block."""
    return block_of(fw_default)


def _state(b: Block, draw: Any) -> tuple[Any, Friction]:
    """Any bit pattern the struct's member types hold, in the C struct and in the twin."""
    n = b.spec["n"]
    vals: dict[str, Any] = {}
    for f in layout.FRICTION.fields:
        lo, hi = CTYPES[f.ctype]
        vals[f.name] = draw(st.lists(st.integers(lo, hi), min_size=n, max_size=n)) if f.length else \
            draw(st.integers(lo, hi))
    c = b.ffi.new("clutch_friction_t *")
    for k, v in vals.items():
        setattr(c, k, v)
    return c, Friction(**vals)


def _same(c: Any, t: Friction) -> bool:
    return all((list(getattr(c, f.name)) if f.length else getattr(c, f.name)) == getattr(t, f.name)
               for f in layout.FRICTION.fields)


OPS = st.one_of(st.tuples(st.just("propagate"), I32, I32), st.tuples(st.just("sample"), I32),
                st.tuples(st.just("skip")), st.tuples(st.just("reset"), I32),
                st.tuples(st.just("propagate_sample"), I32, I32, I32))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), ops=st.lists(OPS, min_size=1, max_size=40))
def test_the_block_is_bit_exact_from_any_state(block: Block, data: st.DataObject, ops: list[tuple[Any, ...]]) -> None:
    c, t = _state(block, data.draw)
    tw, lib = block.twin, block.lib
    for op in ops:
        if op[0] == "propagate":
            lib.clutch_friction_propagate(c, op[1], op[2])
            tw.propagate(t, op[1], op[2])
        elif op[0] == "sample":
            lib.clutch_friction_sample(c, op[1])
            tw.sample(t, op[1])
        elif op[0] == "skip":
            lib.clutch_friction_skip(c)
            tw.skip(t)
        elif op[0] == "propagate_sample":
            # The period and the sample in one pass: what the two calls, in this order, do.
            lib.clutch_friction_propagate_sample(c, op[1], op[2], op[3])
            tw.propagate(t, op[1], op[2])
            tw.sample(t, op[3])
        else:
            lib.clutch_friction_reset(c, op[1])
            tw.reset(t, op[1])
        assert _same(c, t), op


def _launch(block: Block, f_true: float) -> tuple[Any, float, tuple[float, float]]:
    """The engine that is exactly the model (ZOH of the lag, J_e omega' = Gamma_e - f a from 84 rad/s),
    sampled every 15 periods (a revolution near idle) with the true speed of the instant the window's
    length back; the C block and the float observer, both starting 1 rad/s off, fed the same values.
    Returns the C state, the true speed now [rad/s] and the largest differences
    between the C's and the float's f [1] and speed [rad/s] over the launch."""
    veh = load_vehicle()
    n_win = block.spec["n"]
    T, J_e, tau = veh.controller.period, veh.driveline.J_e, veh.plant.actuator_lag
    decay = math.exp(-T / tau)
    q_speed, q_torque = 2 ** block.speed_frac, 2 ** block.torque_frac
    c = block.ffi.new("clutch_friction_t *")
    block.lib.clutch_friction_reset(c, round(85.0 * q_speed))
    obs = FrictionObserver(veh, friction_schedule(veh))
    obs.reset(85.0)
    omega, a, true_speed, worst_f, worst_w = 84.0, 0.0, [], 0.0, 0.0
    for n in range(400):
        command, gamma_e = min(400.0 * n * T, 100.0), 110.0  # [N m]
        int_a = command * T + (a - command) * tau * (1.0 - decay)
        a = a * decay + command * (1.0 - decay)
        omega += (gamma_e * T - f_true * int_a) / J_e
        block.lib.clutch_friction_propagate(c, round(command * q_torque), round(gamma_e * q_torque))
        obs.propagate(command, gamma_e)
        true_speed.append(omega)
        if n % 15 == 0 and n >= n_win:
            block.lib.clutch_friction_sample(c, round(true_speed[-1 - n_win] * q_speed))
            obs.sample(true_speed[-1 - n_win])
        worst_f = max(worst_f, abs(c.f_hat / 2**14 - obs.f))
        worst_w = max(worst_w, abs(c.omega_hat / q_speed - obs.omega))
    return c, omega, (worst_f, worst_w)


def _bounds(block: Block) -> tuple[float, float]:
    """What the formats leave [1, rad/s]. The update's step G e / b is truncated to Q14, so once the
    error is small f stops moving while G[m] |f - f_true| < 2^-14: a dead zone of 2^-14 / G[M_LAST].
    That bias in f leaves the speed off by about its effect over one sample interval (15 periods at
    the final 100 N m, 15 T 100 / J_e per unit f), which each sample corrects by the fraction
    K_w[M_LAST]; plus three roundings a period of the speed format over the 400 periods."""
    veh = load_vehicle()
    g_last = block.spec["g_f"][-1] / 2**15
    k_last = block.spec["k_w"][-1] / 2**15
    f_bound = 2.0**-14 / g_last
    interval = 15 * veh.controller.period * 100.0 / veh.driveline.J_e
    return f_bound, f_bound * interval / k_last + 400 * 3 * 2.0**-block.speed_frac


@pytest.mark.parametrize("f_true", [0.8, 1.15])
def test_the_block_recovers_a_model_exact_engine_as_the_float_observer_does(block: Block, f_true: float) -> None:
    c, omega, (worst_f, worst_w) = _launch(block, f_true)
    f_c, w_c = c.f_hat / 2**14, c.omega_hat / 2**block.speed_frac
    f_bound, w_bound = _bounds(block)
    assert c.m == block.twin.c["FRIC_M_LAST"]  # the schedule ran to its end
    assert abs(f_c - f_true) <= f_bound
    assert abs(w_c - omega) <= w_bound
    # At every period, the transient included (a correction not carried forward is seconds off here).
    assert worst_f <= f_bound
    assert worst_w <= w_bound


def test_f_is_held_under_the_smallest_torque_and_after_a_skip(block: Block) -> None:
    """Under FRIC_A_MIN a sample says nothing of f; after lost frames the next sample only sets the speed."""
    lib, c = block.lib, block.ffi.new("clutch_friction_t *")
    q_torque, q_speed = 2 ** block.torque_frac, 2 ** block.speed_frac
    a_min = block.twin.c["FRIC_A_MIN"] / q_torque
    lib.clutch_friction_reset(c, round(90.0 * q_speed))
    for n in range(60):
        lib.clutch_friction_propagate(c, round(0.9 * a_min * q_torque), round(20.0 * q_torque))
        if n % 10 == 9:
            lib.clutch_friction_sample(c, round((90.0 - n) * q_speed))  # far off the model: a large error
    assert c.f_hat == block.twin.c["FRIC_ONE"] and c.m == 0
    for _ in range(60):  # a torque well above the threshold: now f moves ...
        lib.clutch_friction_propagate(c, round(80.0 * q_torque), round(20.0 * q_torque))
    lib.clutch_friction_sample(c, round(60.0 * q_speed))
    assert c.m == 1 and c.f_hat != block.twin.c["FRIC_ONE"]
    f_before = c.f_hat
    lib.clutch_friction_skip(c)  # ... but not after lost frames
    lib.clutch_friction_propagate(c, round(80.0 * q_torque), round(20.0 * q_torque))
    lib.clutch_friction_sample(c, round(50.0 * q_speed))
    assert (c.f_hat, c.m) == (f_before, 1)
    # The speed takes the whole innovation: the estimate at the sample's instant is the sample.
    w_j = c.omega_hat - c.sum_u + (c.f_hat * c.sum_s) / 2**14
    assert abs(w_j - round(50.0 * q_speed)) <= 2


@pytest.mark.parametrize("f0", ["FRIC_F_MIN", "FRIC_ONE", "FRIC_F_MAX"])
def test_a_step_past_the_quotient_bits_lands_f_where_the_exact_update_does(block: Block, f0: str) -> None:
    """f_new = clamp(f - sign(e) floor(|G e| / (2 b)), f_min, f_max) in exact integers, also where the quotient
    needs more bits than the long division's FRIC_STEP_BITS (its saturation then changes nothing)."""
    lib, c_of = block.lib, block.twin.c
    bits, g = c_of["FRIC_STEP_BITS"], block.spec["g_f"][0]
    w, big_e = round(100.0 * 2**block.speed_frac), round(5.0 * 2**block.speed_frac)
    n = block.spec["n"]
    for sign in (1, -1):
        for q_target in (2**bits - 2, 2**bits - 1, 2**bits, 2**bits + 5, 2**(bits + 2)):
            b = max(1, g * big_e // (2 * q_target))
            c = block.ffi.new("clutch_friction_t *")
            lib.clutch_friction_reset(c, w)
            c.f_hat, c.a_mask, c.b_valid, c.b_acc, c.m = c_of[f0], (1 << (n + 1)) - 1, 1, b, 0
            lib.clutch_friction_sample(c, w + sign * big_e)
            q = (g * big_e) // (2 * b)
            want = min(max(c_of[f0] - sign * q, c_of["FRIC_F_MIN"]), c_of["FRIC_F_MAX"])
            assert c.f_hat == want, (sign, q_target, q)
