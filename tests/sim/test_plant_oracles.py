"""The plant's dry-friction lock against a hold torque computed by hand from equation (1).

Locked, engine and gearbox turn as one body J_e + J_g driven by Gamma_e and
held back by the shaft torque S = k theta + beta (w_g - w_v): their common
acceleration is a = (Gamma_e - S) / (J_e + J_g), and the gearbox side needs
J_g a = Gamma_c - S from the clutch. A stuck clutch passes at most
static_ratio x friction_scale x its actuator torque (the vehicle file's
[plant] keys, read here from the file, not from the plant's parameters).
"""

from __future__ import annotations

import numpy as np
import pytest

from gen.config import load_vehicle
from gen.sim import plant as pl

VEH = load_vehicle()
DT = VEH.plant.step


def _locked(p: pl.PlantParams, speed: float, engine: float, actuator: float) -> pl.PlantState:
    s = pl.initial_state(p)
    s.x[pl.W_E] = s.x[pl.W_G] = s.x[pl.W_V] = speed
    s.x[pl.GE] = engine
    s.x[pl.GC] = actuator
    s.x[pl.THETA] = 0.0  # shaft untwisted: S = 0 at the first step
    s.locked[:] = True
    return s


def hand_hold_torque(engine: float) -> float:
    """Gamma_c = S + J_g (Gamma_e - S) / (J_e + J_g) with S = 0."""
    d = VEH.driveline
    return d.J_g * engine / (d.J_e + d.J_g)


@pytest.mark.parametrize("margin,holds", [(1.05, True), (0.95, False)])
def test_stuck_clutch_holds_up_to_the_static_capacity(margin: float, holds: bool) -> None:
    """The actuator torque is set so that static_ratio x friction_scale x GC is margin x the hand-computed
    hold torque: above it the clutch stays locked, below it breaks away in the first step. With
    static_ratio > margin^-1 the dynamic capacity alone (GC) would not hold in either case, so a plant that
    ignored the static ratio fails the first case."""
    pv = VEH.plant
    assert pv.static_ratio * 0.95 > 1.05  # the test discriminates the static from the dynamic capacity
    p = pl.plant_params(VEH)
    engine = 150.0
    need = hand_hold_torque(engine)
    actuator = margin * need / (pv.static_ratio * pv.friction_scale)
    assert actuator < need  # dynamic friction alone would slip
    s = _locked(p, 150.0, engine, actuator)
    s2, info = pl.step(s, p, np.full(1, actuator), np.full(1, engine), DT)
    assert bool(s2.locked[0]) == holds
    assert bool(info.unlocked_now[0]) == (not holds)
