"""The clutch's friction far from its calibration: k_corr driven to both of its bounds in closed loop.

With the real friction 0.4 (2.5) times the calibrated one, the clutch torque the observer sees at the
switch is about 0.4 (2.5) times the command, so command / estimate lies outside [k_corr_min,
k_corr_max] = [0.5, 2] and is clamped. The launch must still end locked, without stall, and the car
that went through phase 2 holds k_corr at the bound.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
from helpers.fwfixtures import Built

from gen.config import load_vehicle
from gen.sim.hil import CController
from gen.sim.simulate import SCENARIOS, fleet_of, simulate

VEH = load_vehicle()
BASE = SCENARIOS["nominal_p40"]
CASES = {"friction_x0.4": ("k_corr_max", 0.4), "friction_x2.5": ("k_corr_min", 2.5)}


@pytest.fixture(scope="module")
def runs(fw_default: Built) -> dict[str, tuple[dict[str, Any], Any, int]]:
    names = list(CASES)
    ctrl = CController(fw_default.path, fw_default.spec, build_dir=fw_default.path.parent / "build")
    fleet = fleet_of(VEH, [replace(BASE, name=n, friction_factor=CASES[n][1]) for n in names])
    res = simulate(ctrl, VEH, fleet, duration=8.0, record=True)
    return {n: (res.metrics.car(i), res.trace.car(i), int(ctrl.c[i].k_corr)) for i, n in enumerate(names)}


@pytest.mark.parametrize("name", list(CASES))
def test_far_off_friction_still_locks_with_k_corr_at_its_bound(runs: dict[str, Any], name: str) -> None:
    m, tr, k_corr = runs[name]
    assert not m["stalled"] and m["locked"], m
    assert 2 in set(tr["phase"].astype(int).tolist()), "the optimal phase (and so k_corr) was not reached"
    assert k_corr == round(getattr(VEH.stabiliser, CASES[name][0]) * 2**14)
