"""Faults in closed loop (robustness issue): the generated C on the simulated car never loses a launch.

Each fault runs on the plant of gen/sim/plant.py with the CAN view of gen/sim/can.py and
the C controller through cffi, once with each of its strategies (controller.strategy: the paper's and
the TDC one). A launch must lock up without stall, or fall back to the documented conventional strategy
(phase 4 of interface.json) and then lock up; the clutch command must never run away or keep oscillating.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.fwfixtures import Built, build_firmware

from gen.codegen.fixedpoint import q
from gen.codegen.friction_spec import STRATEGIES
from gen.config import Vehicle, load_vehicle, with_overrides
from gen.sim.hil import CController
from gen.sim.simulate import SCENARIOS, fleet_of, simulate

pytestmark = pytest.mark.cost(40)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
BASE = SCENARIOS["nominal_p40"]
FAULTS = {
    # Broadcasts in [0.50, 0.70) s lost: the gearbox unit's engine speed is frozen for 200 ms,
    # inside the optimal phase (which starts at about 0.45 s in this scenario; checked below).
    "speed_frozen_200ms_phase2": replace(BASE, name="speed_frozen_200ms_phase2", frames_lost=(0.50, 0.70)),
    # Broadcasts in [0.25, 1.25) s lost: no frame for 1 s from the open loop on, ten times can.timeout; the
    # controller falls back without engine speed, then finds the frames again.
    "frames_stop_1s_phase1": replace(BASE, name="frames_stop_1s_phase1", frames_lost=(0.25, 1.25)),
    "torque_estimate_plus20": replace(BASE, name="torque_estimate_plus20", torque_bias=0.20),
    "torque_estimate_minus20": replace(BASE, name="torque_estimate_minus20", torque_bias=-0.20),
    "friction_minus30": replace(BASE, name="friction_minus30", friction_factor=0.70),
    # Far from the calibration: a clutch 0.4 x as strong never closes the slip in the open loop (see
    # test_a_clutch_too_weak_for_the_open_loop_times_out_into_the_fallback), at any pedal; one 2 x as
    # strong grabs.
    **{f"friction_x0.4_p{p}": replace(SCENARIOS[f"nominal_p{p}"], name=f"friction_x0.4_p{p}", friction_factor=0.40)
       for p in (20, 40, 60, 100)},
    "friction_x2.0": replace(BASE, name="friction_x2.0", friction_factor=2.00),
    "ballast_400kg_slope_10pct": replace(BASE, name="ballast_400kg_slope_10pct", extra_mass=400.0, slope=0.10),
}


#: What a fault run holds: the results, the fault names in fleet order, and the firmware.
Runs = tuple[Any, list[str], Built]


@pytest.fixture(scope="module", params=STRATEGIES)
def runs(request: pytest.FixtureRequest, fw_root: Path) -> Runs:
    """One vectorised run per strategy: a car per fault, traces recorded."""
    b = build_firmware(fw_root, with_overrides(VEH, "controller", strategy=request.param))
    names = list(FAULTS)
    ctrl = CController(b.path, b.spec, build_dir=b.path.parent / "build")
    res = simulate(ctrl, VEH, fleet_of(VEH, [FAULTS[n] for n in names]), duration=8.0, record=True)
    return res, names, b


def _strategy(runs: Runs) -> str:
    return str(runs[2].fw.vehicle.controller.strategy)


WEAK = [n for n in FAULTS if n.startswith("friction_x0.4")]


@pytest.mark.parametrize("name", WEAK)
def test_a_clutch_too_weak_for_the_open_loop_times_out_into_the_fallback(runs: Runs,
                                                                         name: str) -> None:
    """The open loop asks the engine for Gamma_e and the clutch for Gamma_c,target (the launch tables at the
    pedal). With friction 0.4 x the calibrated one the clutch then transmits 0.4 Gamma_c,target, less than
    Gamma_e: the engine speeds up (to its rev limiter, at most), the slip never falls to y10, and the open
    loop ends by its timeout, open_loop_timeout after it began, in the fallback, which closes the clutch
    until it locks."""
    m, tr = _car(runs, name)
    launch = VEH.launch
    pedal = FAULTS[name].pedal[-1][1]
    gamma_e = float(np.interp(pedal, launch.pedal, launch.engine_torque))
    gamma_c = float(np.interp(pedal, launch.pedal, launch.clutch_torque))
    assert 0.4 * gamma_c < gamma_e  # the premise, from the vehicle file
    t, phase = tr["t"], tr["phase"].astype(int)
    t1, t4 = float(t[np.argmax(phase == 1)]), float(t[np.argmax(phase == 4)])
    assert not np.any(phase == 2)
    assert abs((t4 - t1) - VEH.controller.open_loop_timeout) <= VEH.controller.period + 1e-9, (t1, t4)
    assert m["locked"] and not m["stalled"] and m["t_lock"] > t4


def _phase_sequence(phases: np.ndarray) -> list[int]:
    """The phases a launch went through, in order, each run of equal phases once."""
    return [int(p) for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]


def _car(runs: Runs, name: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    res, names, _ = runs
    i = names.index(name)
    return res.metrics.car(i), res.trace.car(i)


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_never_loses_the_launch(runs: Runs, name: str) -> None:
    m, tr = _car(runs, name)
    assert not m["stalled"] and m["locked"], m
    phases = tr["phase"].astype(int)
    assert phases[-1] == 3, "the launch ends locked"
    # Phases only move forward (0, 1, then 2 or 4, then 3): no re-entry, no oscillation between phases.
    seen = _phase_sequence(phases)
    assert seen in ([0, 1, 2, 3], [0, 1, 4, 3], [0, 1, 2, 4, 3], [0, 1, 3]), seen
    assert m["min_engine_speed"] > VEH.plant.stall_speed
    # The controller sees the engine only up to the interface's largest speed; past it the slip it
    # computes would be wrong (a saturated engine speed less the gearbox speed).
    assert float(np.max(tr["omega_e"])) < VEH.controller.speed_max


@pytest.mark.parametrize("name", list(FAULTS))
def test_clutch_command_never_runs_away_nor_keeps_oscillating(runs: Runs, name: str) -> None:
    _, tr = _car(runs, name)
    cmd, phase = tr["clutch_cmd"], tr["phase"].astype(int)
    T = VEH.controller.period
    lsb = 2.0**-7  # the interface's clutch torque lsb
    assert cmd.min() >= 0.0 and cmd.max() <= VEH.controller.clamp_torque
    per_task = np.diff(cmd[:: round(T / VEH.plant.step)])
    ph_task = phase[:: round(T / VEH.plant.step)][1:]
    # Open loop and fallback move the clutch at the launch rate at most; phase 3 at the close rate: a
    # runaway command would break one of these.
    for ph, rate in ((1, VEH.launch.clutch_rate), (4, VEH.launch.clutch_rate)):
        if np.any(ph_task == ph):
            assert np.max(np.abs(per_task[ph_task == ph])) <= rate * T + lsb
    in_3 = np.flatnonzero(ph_task == 3)
    locked = per_task[in_3]
    assert np.max(np.abs(locked)) <= VEH.controller.close_rate * T + lsb
    # The paper's phase 3 only closes. The TDC strategy's starts with its gentle close, whose lock ramp
    # J_s (a_lock^2 - v^2) / (2 T y) may open the clutch (down to the torque a locked driveline carries),
    # for GENTLE_STEPS periods at most; from then on phase 3 only closes.
    gentle = runs[2].spec["consts"]["GENTLE_STEPS"]["value"] if _strategy(runs) == "tdc" else 0
    opening = in_3[locked < -lsb]
    assert np.all(opening < in_3[0] + gentle), (name, opening[:3], in_3[0], gentle)
    # Once the optimal phase is over nothing oscillates: the locked phase is monotone (above), and the
    # last 0.5 s of the run hold a constant command.
    tail = cmd[-round(0.5 / VEH.plant.step):]
    assert np.ptp(tail) <= lsb or np.all(np.diff(tail) >= -1e-9)


def swings(x: np.ndarray, h: float) -> int:
    """Reversals of x by more than h (hysteresis): each up-then-down or down-then-up counts once."""
    n, ref, d = 0, float(x[0]), 0
    for v in x[1:]:
        if d >= 0 and v < ref - h:
            n, d, ref = n + (d > 0), -1, float(v)
        elif d <= 0 and v > ref + h:
            n, d, ref = n + (d < 0), 1, float(v)
        elif (d > 0 and v > ref) or (d < 0 and v < ref):
            ref = float(v)
    return n


@pytest.mark.parametrize("name", list(FAULTS))
def test_no_oscillation_of_the_clutch_command_in_the_optimal_phase(runs: Runs, name: str) -> None:
    """The optimal trajectory is monotone (u <= 0) and the stabiliser a first-order loop with T_cl = 0.1 s,
    whose closed loop cannot follow much above 1 / (2 pi T_cl) = 1.6 Hz: in the 0.6 s phase a genuine
    correction reverses the command a couple of times. An oscillation at a driveline mode (3.4 or 8.9 Hz)
    would reverse it 4 to 10 times. Fewer than 5 reversals of more than a quarter of the stabiliser's
    authority (5 N m) rules that out."""
    _, tr = _car(runs, name)
    cmd, phase = tr["clutch_cmd"], tr["phase"].astype(int)
    if np.any(phase == 2):
        assert swings(cmd[phase == 2], VEH.stabiliser.limit / 4) < 5


def test_frozen_speed_window_falls_in_the_optimal_phase_then_times_out(runs: Runs) -> None:
    """The 200 ms freeze must hit phase 2, else the scenario would not test what it claims; it is longer
    than can.timeout, so from can.timeout after the last frame received the controller is in phase 4."""
    _, tr = _car(runs, "speed_frozen_200ms_phase2")
    t = np.arange(len(tr["phase"])) * VEH.plant.step
    frozen = (t >= 0.50 + VEH.can.delay) & (t < 0.70 + VEH.can.delay)
    # The CAN engine speed is indeed constant there (no frame reaches the gearbox unit).
    assert np.ptp(tr["engine_speed_can"][frozen]) == 0.0
    last = 0.50 - VEH.can.period + VEH.can.delay  # arrival of the last frame before the loss [s]
    T = VEH.controller.period
    held = frozen & (t < last + VEH.can.timeout - 1e-9)
    timed_out = frozen & (t >= last + VEH.can.timeout + T)
    assert np.all(tr["phase"][held] == 2)
    assert np.all(tr["phase"][timed_out] == 4)


# --------------------------------------------------------------------------- CAN timeout


def _per_task(tr: dict[str, np.ndarray], name: str) -> np.ndarray:
    return tr[name][:: round(VEH.controller.period / VEH.plant.step)]


def _fastest_rate_step() -> float:
    """The largest clutch torque change per period any rate-limited phase may make [N m], from the vehicle
    file: the launch, close, fallback and abort rates times the period, plus one output lsb of rounding."""
    c = VEH.controller
    return max(VEH.launch.clutch_rate, c.close_rate, c.fallback_rate, c.abort_rate) * c.period + 2.0**-7


@pytest.mark.parametrize("name", ["speed_frozen_200ms_phase2", "frames_stop_1s_phase1"])
def test_a_can_timeout_moves_the_clutch_at_a_configured_rate_never_in_a_step(runs: Runs,
                                                                           name: str) -> None:
    """From the loss of the frames to the end of the run, including the switch out of phase 2 and the
    return of the frames, the command moves by at most the fastest configured rate times the period; with
    no frame, the command heads for fallback_ratio x the engine request (below the engine torque)."""
    _, tr = _car(runs, name)
    t = np.arange(len(_per_task(tr, "phase"))) * VEH.controller.period
    cmd, req, phase = _per_task(tr, "clutch_cmd"), _per_task(tr, "engine_cmd"), _per_task(tr, "phase")
    start = FAULTS[name].frames_lost[0] + VEH.can.delay  # no frame reaches the gearbox unit from here [s]
    after = t[1:] >= start
    if _strategy(runs) == "tdc" and np.any(phase == 2):
        # The TDC strategy's first trajectory period (the one after the switch, which keeps the open loop's
        # command) takes the plan tau_a ahead: the command drops by the actuator lag's lead of the ramp, a
        # step of the command that the clutch torque follows through the lag. Not a reaction to the loss.
        after[int(np.argmax(phase == 2))] = False
    assert np.max(np.abs(np.diff(cmd))[after]) <= _fastest_rate_step()
    # The timeout itself: can.timeout after the last frame, phase 4.
    last = start - VEH.can.period
    k = int(np.argmax(t >= last + VEH.can.timeout - 1e-9))
    assert phase[k] == 4 and np.all(phase[k: int(np.argmax(t >= start + 0.19))] == 4)
    # Until the frames return the command converges on fallback_ratio x the request at the launch rate.
    end = FAULTS[name].frames_lost[1] + VEH.can.delay
    stale = (t >= last + VEH.can.timeout + 0.1) & (t < end)
    assert np.all(np.abs(cmd[stale] - VEH.controller.fallback_ratio * req[stale]) <= 2.0**-6)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_frames_that_never_return_end_the_launch_safely(fw_root: Path, strategy: str) -> None:
    """Frames lost for good from inside phase 2: the controller stays in phase 4 with the clutch at
    fallback_ratio x the engine request, below the engine's torque, so the engine never stalls; no step."""
    b = build_firmware(fw_root, with_overrides(VEH, "controller", strategy=strategy))
    sc = replace(BASE, name="frames_stop_forever", frames_lost=(0.50, 100.0))
    ctrl = CController(b.path, b.spec, build_dir=b.path.parent / "build")
    res = simulate(ctrl, VEH, fleet_of(VEH, [sc]), duration=6.0, record=True, stop_when_settled=False)
    m, tr = res.metrics.car(0), res.trace.car(0)
    assert not m["stalled"] and m["min_engine_speed"] > VEH.plant.stall_speed
    cmd, req, phase = _per_task(tr, "clutch_cmd"), _per_task(tr, "engine_cmd"), _per_task(tr, "phase")
    t = np.arange(len(cmd)) * VEH.controller.period
    after = t[1:] >= sc.frames_lost[0] + VEH.can.delay  # from the last frame on
    assert np.max(np.abs(np.diff(cmd))[after]) <= _fastest_rate_step()
    assert phase[-1] == 4
    tail = slice(-round(1.0 / VEH.controller.period), None)
    assert np.all(np.abs(cmd[tail] - VEH.controller.fallback_ratio * req[tail]) <= 2.0**-6)
    assert np.all(cmd[tail] < req[tail])


# --------------------------------------------------------------------------- k_corr at its bounds

#: Clutch friction over the controller's torque model (command to N m) that puts 1 / f outside
#: [k_corr_min, k_corr_max] = [0.5, 2] of the reference vehicle: a clutch 0.4 x and one 2.5 x as strong.
OFF_MODEL = (0.4, 2.5)
PEDALS = (20, 40, 60, 80, 100)


def _calibrated_on(f: float, strategy: str) -> Vehicle:
    """The reference vehicle with its launch calibrated on a clutch f x as strong as the controller's torque
    model: the launch tables' clutch torques and their rate are commands, so a calibrator who tunes the open
    loop on that car for the reference's short slip writes 1 / f x the reference's values. For f < 1 the
    clutch torque that holds the engine once locked (controller.clamp_torque, with the interface range that
    carries it) is a command as well and grows the same way."""
    s = 1.0 / f
    veh = with_overrides(VEH, "controller", strategy=strategy)
    if s > 1.0:
        veh = with_overrides(veh, "controller", torque_max=VEH.controller.torque_max * s,
                             clamp_torque=VEH.controller.clamp_torque * s)
    return with_overrides(veh, "launch", clutch_torque=[c * s for c in VEH.launch.clutch_torque],
                          clutch_rate=VEH.launch.clutch_rate * s)


@pytest.fixture(scope="module", params=[(f, s) for s in STRATEGIES for f in OFF_MODEL],
                ids=lambda p: f"{p[1]}-friction_x{p[0]}")
def off_model(request: pytest.FixtureRequest, fw_root: Path) -> tuple[float, Vehicle, Any, CController]:
    """One vectorised run per friction and strategy: a car per pedal, on the vehicle calibrated on that clutch."""
    f = float(request.param[0])
    veh = _calibrated_on(f, request.param[1])
    b = build_firmware(fw_root, veh)
    ctrl = CController(b.path, b.spec, build_dir=b.path.parent / "build")
    fleet = fleet_of(veh, [replace(SCENARIOS[f"nominal_p{p}"], name=f"friction_x{f}_p{p}", friction_factor=f)
                           for p in PEDALS])
    return f, veh, simulate(ctrl, veh, fleet, duration=4.0, record=True), ctrl


@pytest.mark.slow  # two firmware variants
@pytest.mark.parametrize("i", range(len(PEDALS)), ids=[f"p{p}" for p in PEDALS])
def test_a_clutch_far_from_the_torque_model_locks_with_k_corr_at_its_bound(
        off_model: tuple[float, Vehicle, Any, CController], i: int) -> None:
    """With the open loop calibrated on the car, phase 1 transmits what it does on the reference car, so the
    slip falls to y10 as it does there. The paper's observer has then followed the clutch torque, f times the
    command, and k_corr = command / Gamma_c_hat is about 1 / f: 2.5 or 0.4, beyond k_corr_max = 2 or
    k_corr_min = 0.5; the C holds k_corr at that bound (Q14). The TDC strategy's friction observer estimates
    f itself, within [1 / k_corr_max, 1 / k_corr_min] (its format's range): the true f lies beyond that bound
    by a factor 1.25, so the estimate ends pressed against it (within 2 %, under a tenth of the gap), and
    k_corr is its reciprocal floor(2^28 / f_hat) (Q14). Either way the launch runs the optimal phase with the
    clutch 0.8 or 1.25 x the planned torque, then locks in phase 3: no fallback, no stall, the engine inside
    the speeds the interface carries."""
    f, veh, res, ctrl = off_model
    st = veh.stabiliser
    assert 1.0 / f > st.k_corr_max or 1.0 / f < st.k_corr_min  # the premise, from the vehicle file
    m, tr = res.metrics.car(i), res.trace.car(i)
    seen = _phase_sequence(tr["phase"].astype(int))
    assert seen == [0, 1, 2, 3], seen
    bound = st.k_corr_max if 1.0 / f > st.k_corr_max else st.k_corr_min
    if veh.controller.strategy == "paper":
        assert int(ctrl.c[i].k_corr) == q(bound, 14)
    else:
        f_hat = int(ctrl.c[i].fric.f_hat)
        assert abs(f_hat / 2**14 - 1.0 / bound) <= 0.02 / bound, (f_hat, 1.0 / bound)
        assert int(ctrl.c[i].k_corr) == min(max(2**28 // f_hat, q(st.k_corr_min, 14)), q(st.k_corr_max, 14))
    assert m["locked"] and not m["stalled"]
    assert m["min_engine_speed"] > veh.plant.stall_speed
    assert float(np.max(tr["omega_e"])) < veh.controller.speed_max
