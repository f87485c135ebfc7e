"""C and twin driven side by side.

The scripted launch and the state comparison shared by the twin, fuzz and build tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gen.codegen import layout
from gen.twins.twin import Cell, Ctrl, from_c
from helpers.fwfixtures import Built


def py_cell(c: Any) -> Cell:
    """The twin's cell of a C clutch_cell_t."""
    return from_c(layout.CELL, c)  # type: ignore[no-any-return]


def c_ctrl_state(c: Any) -> Ctrl:
    """The twin's state of a C clutch_ctrl_t."""
    return from_c(layout.CTRL, c)  # type: ignore[no-any-return]


def run_both(b: Built, steps: list[dict[str, int]]) -> tuple[list[dict[str, int]], list[dict[str, int]]]:
    """Drive C and twin from fresh states with the same raw inputs; compare state after every step."""
    lib, ffi, tw = b.lib, b.ffi, b.twin
    c = ffi.new("clutch_ctrl_t *")
    lib.clutch_ctrl_init(c)
    s = tw.ctrl_init()
    inp = ffi.new("clutch_ctrl_in_t *")
    out = ffi.new("clutch_ctrl_out_t *")
    outs_c, outs_t = [], []
    for n, x in enumerate(steps):
        inp.pedal, inp.engine_speed_can = x["pedal"], x["engine_speed_can"]
        inp.engine_torque_can, inp.gearbox_speed = x["engine_torque_can"], x["gearbox_speed"]
        lib.clutch_ctrl_step(c, inp, out)
        oc = {o.name: getattr(out, o.name) for o in layout.OUTPUTS}
        ot = tw.ctrl_step(s, x)
        assert oc == ot, f"step {n}: C {oc} != twin {ot}"
        assert c_ctrl_state(c) == s, f"step {n}: state differs"
        outs_c.append(oc)
        outs_t.append(ot)
    return outs_c, outs_t


def raw_of(b: Built, name: str, value: float) -> int:
    """The raw integer of an input signal's physical value, saturated at its raw range."""
    sg = next(s for s in b.spec["inputs"] if s["name"] == name)
    return int(np.clip(round(value / sg["lsb"]), sg["raw_min"], sg["raw_max"]))


def scripted_launch(b: Built, pedal: float = 0.5, n: int = 500) -> list[dict[str, int]]:
    """Inputs of a plausible launch without a plant: idle, pedal, slip closing to zero, then locked."""
    steps = []
    T = b.spec["period_s"]
    for k in range(n):
        t = k * T
        p = pedal if t >= 0.2 else 0.0
        w_g = max(0.0, 120.0 * (t - 0.3))
        w_e = max(w_g, 84.0 + 150.0 * max(0.0, t - 0.2) - 260.0 * max(0.0, t - 0.4) ** 1.3) if t < 2.0 else w_g
        steps.append({"pedal": raw_of(b, "pedal", p), "engine_speed_can": raw_of(b, "engine_speed_can", w_e),
                      "engine_torque_can": raw_of(b, "engine_torque_can", 70.0 * (t >= 0.2)),
                      "gearbox_speed": raw_of(b, "gearbox_speed", w_g)})
    return steps
