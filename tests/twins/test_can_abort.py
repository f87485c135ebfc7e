"""Issue 11, part 1: engine frame freshness, CAN timeout, abort and the engine request, C against twin.

The facts checked come from the interface's definition (the 4-bit alive counter counts modulo 16; a skip
of d means d - 1 frames lost; the timeout and the abort rate are the vehicle file's), not from a run.
"""

from __future__ import annotations

import itertools

from helpers.fwfixtures import Built
from helpers.lockstep import fresh_frames, raw_of, run_both, scripted_launch

from gen.codegen.fixedpoint import q
from gen.codegen.layout import Phase


def _lsb(b: Built, name: str) -> float:
    return float(next(s for s in b.spec["outputs"] if s["name"] == name)["lsb"])


def test_counter_skips_count_the_lost_frames_and_wrap_modulo_16(fw_default: Built) -> None:
    b = fw_default
    launch = scripted_launch(b, n=400)
    # Moves by +1 (none lost), +3 (2 lost), 0 (no frame), +1, and 6 -> 4, that is +14 modulo 16 (13 lost).
    counters = [0, 1, 2, 5, 5, 6, 4, 4, 4, 5]
    steps = [{**x, "engine_frame_counter": counters[k] if k < len(counters) else 5} for k, x in enumerate(launch[:12])]
    outs, _ = run_both(b, steps)
    lost = [o["can_frames_lost"] for o in outs]
    assert lost[:10] == [0, 0, 0, 2, 2, 2, 15, 15, 15, 15]


def test_a_held_counter_holds_the_values_of_the_last_fresh_frame(fw_default: Built) -> None:
    b = fw_default
    base = fresh_frames(b, [{"pedal": 0, "engine_speed_can": raw_of(b, "engine_speed_can", 84.0),
                             "engine_torque_can": raw_of(b, "engine_torque_can", 10.0), "gearbox_speed": 0}] * 40)
    # The speed input jumps while the counter stays put: the observer must not see it.
    jump = [{**base[-1], "engine_speed_can": raw_of(b, "engine_speed_can", 300.0)}] * 5
    outs, _ = run_both(b, base + jump)
    pred = [o["engine_speed_pred"] for o in outs]
    assert pred[40:] == [pred[39]] * 5


def test_timeout_after_can_timeout_without_a_fresh_frame_goes_to_the_fallback_at_the_launch_rate(
        fw_default: Built) -> None:
    b = fw_default
    d, T = b.spec["design"], b.spec["period_s"]
    launch = scripted_launch(b, n=900)
    outs, _ = run_both(b, launch)
    k2 = next(i for i, o in enumerate(outs) if o["phase"] == Phase.OPTIMAL) + 10
    n_to = d["can_timeout_steps"]
    frozen = launch[:k2] + [{**x, "engine_frame_counter": launch[k2 - 1]["engine_frame_counter"]}
                            for x in launch[k2:]]
    outs, _ = run_both(b, frozen)
    # The last fresh frame is at or before k2 - 1; the phase stays 2 for fewer than timeout periods after it.
    counter = [step["engine_frame_counter"] for step in launch]
    last = max(i for i in range(k2) if i == 0 or counter[i] != counter[i - 1])
    assert all(o["phase"] == Phase.OPTIMAL for o in outs[k2:last + n_to])
    assert all(o["phase"] == Phase.FALLBACK for o in outs[last + n_to:])
    lsb = _lsb(b, "clutch_torque_cmd")
    rate_raw = d["clutch_rate"] * T / lsb
    cmds = [o["clutch_torque_cmd"] for o in outs[last + n_to - 1:]]
    assert max(abs(a - c) for a, c in itertools.pairwise(cmds)) <= rate_raw + 1
    # No lock-up is taken from the timed-out slip, even though the scripted slip closes.
    assert Phase.LOCKED not in {o["phase"] for o in outs[last + n_to:]}
    # Frames back: the fallback goes on and, on the slip closing, locks up.
    back = frozen[:k2 + 200] + fresh_frames(b, launch[k2 + 200:], start=3)
    outs, _ = run_both(b, back)
    assert outs[-1]["phase"] == Phase.LOCKED


def test_abort_opens_the_clutch_at_exactly_the_abort_rate_and_stays_aborted(fw_default: Built) -> None:
    b = fw_default
    d, T = b.spec["design"], b.spec["period_s"]
    launch = scripted_launch(b, n=900)
    outs, _ = run_both(b, launch)
    k3 = next(i for i, o in enumerate(outs) if o["phase"] == Phase.LOCKED) + 40
    steps = [*launch[:k3], {**launch[k3], "abort": 1}, *launch[k3 + 1:]]
    outs, _ = run_both(b, steps)
    lsb = _lsb(b, "clutch_torque_cmd")
    cmds = [o["clutch_torque_cmd"] * lsb for o in outs[k3 - 1:]]
    assert all(o["phase"] == Phase.ABORTED and o["engine_torque_request_active"] == 0 for o in outs[k3:])
    # ABORT_STEP = abort_rate x T in the internal torque format; at the interface: that, within one lsb.
    drops = [a - c for a, c in itertools.pairwise(cmds)]
    falling = [x for x, c in zip(drops, cmds[1:], strict=True) if c > 0.0]
    assert falling and all(abs(x - d["abort_rate"] * T) <= lsb for x in falling)
    assert cmds[-1] == 0.0 and min(drops) >= 0.0
    ft = b.spec["fmt"]["torque"]["frac"]
    assert b.spec["consts"]["ABORT_STEP"]["value"] == q(d["abort_rate"] * T, ft)
    # Re-arming leaves the aborted phase.
    c = b.ffi.new("clutch_ctrl_t *")
    b.lib.clutch_ctrl_init(c)
    b.lib.clutch_ctrl_abort(c)
    assert c.phase == Phase.ABORTED
    b.lib.clutch_ctrl_init(c)
    assert c.phase == Phase.IDLE


def test_engine_request_active_truth_table(fw_default: Built) -> None:
    """0 in idle, in locked with the pedal released and when aborted; 1 otherwise (layout.OUTPUTS' doc)."""
    b = fw_default
    tw = b.twin
    on = tw.c["PEDAL_ON"]
    for phase, pedal in itertools.product(Phase, (0, on - 1, on, 2**15 - 1)):
        want = 0 if phase in (Phase.IDLE, Phase.ABORTED) or (phase == Phase.LOCKED and pedal < on) else 1
        assert tw.request_active(phase, pedal) == want, (phase, pedal)
    launch = scripted_launch(b, n=900)
    released = [*launch, *({**x, "pedal": 0} for x in launch[-100:])]
    outs, _ = run_both(b, released)
    for o, x in zip(outs, released, strict=True):
        p = o["phase"]
        want = 0 if p in (Phase.IDLE, Phase.ABORTED) or (p == Phase.LOCKED and x["pedal"] < on) else 1
        assert o["engine_torque_request_active"] == want
    assert {o["engine_torque_request_active"] for o in outs} == {0, 1}
