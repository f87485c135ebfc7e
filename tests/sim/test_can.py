"""The CAN view of section 3.3 (gen/sim/can.py): per-revolution updates, delay on the frame grid, losses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from gen.config import load_vehicle
from gen.sim.baselines import ManualController
from gen.sim.can import TWO_PI, CanBus, can_params, tdc_crossings
from gen.sim.simulate import run_scenario

VEH = load_vehicle()
DT = VEH.plant.step
P = round(VEH.can.period / DT)  # 20 steps between frames
D = round(VEH.can.delay / DT)  # 80 steps of delay

# A synthetic engine: omega(t) = W0 + A sin(F t), crank(t) its exact integral.
W0, A, F = 100.0, 40.0, 5.0


def omega(t: np.ndarray | float) -> np.ndarray:
    return W0 + A * np.sin(F * np.asarray(t))


def crank(t: np.ndarray | float) -> np.ndarray:
    return W0 * np.asarray(t) - (A / F) * (np.cos(F * np.asarray(t)) - 1.0)


def drive(bus: CanBus, n_steps: int, torque: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Drive the bus with the synthetic engine for n_steps; record register and received values per step."""
    n = bus.params.n_cars
    active = np.ones(n, dtype=bool)
    rec: dict[str, list[np.ndarray]] = {"register": [], "speed_rx": [], "torque_rx": [], "updates": []}
    for s in range(n_steps):
        bus.tick(s, np.full(n, np.nan) if torque is None else np.full(n, torque[s]))
        for name in rec:
            rec[name].append(np.array(getattr(bus, name), dtype=float))
        t0, t1 = s * DT, (s + 1) * DT
        bus.ecu_update(s + 1, np.full(n, crank(t0)), np.full(n, crank(t1)), np.full(n, omega(t0)),
                       np.full(n, omega(t1)), active)
    return {name: np.array(v) for name, v in rec.items()}


def test_tdc_crossing_fraction():
    crossed, frac = tdc_crossings(np.array([6.0, 1.0]), np.array([6.5, 1.5]))
    assert list(crossed) == [True, False]
    assert frac[0] == pytest.approx((TWO_PI - 6.0) / 0.5)


def test_register_updates_once_per_revolution_at_top_dead_centre():
    """As many updates as whole turns of the integrated crank; each at the exact TDC time, with
    the engine speed of that instant (linear interpolation within a step: error ~ dt^2)."""
    bus = CanBus(can_params(VEH), DT, np.array([W0]))
    n_steps = round(2.0 / DT)
    rec = drive(bus, n_steps)
    turns = int(np.floor(crank(n_steps * DT) / TWO_PI))
    assert bus.updates[0] == turns
    counts = np.append(rec["updates"][:, 0], bus.updates[0])
    assert set(np.diff(counts)) <= {0, 1}
    changed = np.flatnonzero(np.diff(counts) > 0)  # the plant step s -> s + 1 passed TDC
    assert len(changed) == turns
    for n, s in enumerate(changed[:20], start=1):
        t_tdc = brentq(lambda t, n=n: crank(t) - n * TWO_PI, 0.0, 2.0, xtol=1e-14)
        assert s * DT <= t_tdc <= (s + 1) * DT
        assert rec["register"][s + 1, 0] == pytest.approx(omega(t_tdc), abs=1e-4)


def test_gearbox_unit_sees_each_frame_exactly_delay_late_on_the_period_grid():
    """At step s the gearbox unit holds the register broadcast at step P floor((s - D) / P)."""
    bus = CanBus(can_params(VEH), DT, np.array([W0]))
    rec = drive(bus, round(1.5 / DT))
    reg, rx = rec["register"][:, 0], rec["speed_rx"][:, 0]
    steps = np.arange(len(rx))
    sent = P * ((steps - D) // P)
    late = steps >= D
    assert np.array_equal(rx[late], reg[sent[late]])
    assert np.all(rx[~late] == W0)  # before the first frame arrives: the idle value


def test_per_car_delays_are_vectorised():
    """Two cars with 30 ms and 50 ms of delay, one bus: each obeys its own delay."""
    delays = np.array([0.030, 0.050])
    bus = CanBus(can_params(VEH, 2, delay=delays), DT, np.full(2, W0))
    rec = drive(bus, round(1.0 / DT))
    steps = np.arange(rec["speed_rx"].shape[0])
    for i, d in enumerate(np.rint(delays / DT).astype(int)):
        late = steps >= d
        sent = P * ((steps[late] - d) // P)
        assert np.array_equal(rec["speed_rx"][late, i], rec["register"][sent, i])


@pytest.mark.parametrize("torque_delay", [0.0, 0.020])
def test_torque_estimate_is_biased_and_held_on_the_frame_grid(torque_delay):
    """The estimate (1 + bias) Gamma_e of the broadcast instant, torque_delay late (eq. (5): 0)."""
    n_steps = round(1.0 / DT)
    torque = 50.0 + 20.0 * np.sin(7.0 * np.arange(n_steps) * DT)
    bus = CanBus(can_params(VEH, torque_bias=-0.1, torque_delay=torque_delay), DT, np.array([W0]))
    rx = drive(bus, n_steps, torque)["torque_rx"][:, 0]
    d = round(torque_delay / DT)
    steps = np.arange(d, n_steps)
    assert np.allclose(rx[steps], 0.9 * torque[P * ((steps - d) // P)], rtol=1e-15, atol=0)


def test_torque_estimate_noise_has_the_stated_spread():
    bus = CanBus(can_params(VEH, torque_noise=2.0, seed=3), DT, np.array([W0]))
    rx = drive(bus, round(4.0 / DT), np.full(round(4.0 / DT), 60.0))["torque_rx"][::P, 0]
    assert rx.mean() == pytest.approx(60.0, abs=0.5) and rx.std() == pytest.approx(2.0, rel=0.2)


def test_lost_frames_leave_the_last_value_held():
    """Frames broadcast in [0.30, 0.40) s are lost: from 0.34 s to 0.44 s the gearbox unit keeps
    the frame of 0.29 s; at 0.44 s the frame of 0.40 s arrives."""
    lost = (0.30, 0.40)
    bus = CanBus(can_params(VEH, frames_lost=lost), DT, np.array([W0]))
    rec = drive(bus, round(1.0 / DT))
    reg, rx = rec["register"][:, 0], rec["speed_rx"][:, 0]
    a, b = round(lost[0] / DT), round(lost[1] / DT)
    assert np.all(rx[a + D : b + D] == reg[a - P])
    assert rx[b + D] == reg[b]
    assert np.any(reg[a:b] != reg[a - P])  # the register did move meanwhile: the hold is visible


def test_can_speed_in_a_launch_is_a_delayed_tdc_sample():
    """In a simulated launch the CAN engine speed at t is an engine speed of
    [t - delay - period - one revolution, t - delay]: its age is the delay plus the frame
    period plus at most one revolution."""
    res = run_scenario(ManualController(VEH), VEH, "nominal_p40", record=True)
    tr = res.trace.car(0)
    w, can = tr["omega_e"], tr["engine_speed_can"]
    rev = round(TWO_PI / w.min() / DT) + 1
    for s in range(D + P + rev, len(w), 7):
        window = w[s - D - P - rev : s - D + 1]
        assert window.min() - 1e-9 <= can[s] <= window.max() + 1e-9
