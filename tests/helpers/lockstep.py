"""C and twin driven side by side.

The scripted launch and the state comparison shared by the twin, fuzz and build tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gen.codegen import layout
from gen.twins.state import Cell, Ctrl, flatten, from_c
from helpers.fwfixtures import Built


def py_cell(c: Any) -> Cell:
    """The twin's cell of a C clutch_cell_t."""
    return from_c(layout.CELL, c)  # type: ignore[no-any-return]


def c_ctrl_state(c: Any) -> Ctrl:
    """The twin's state of a C clutch_ctrl_t."""
    return from_c(layout.CTRL, c)  # type: ignore[no-any-return]


def c_ctrl_of(b: Built, s: Ctrl) -> Any:
    """A C clutch_ctrl_t holding the twin state s, member by member (layout.leaves' order is flatten's)."""
    c = b.ffi.new("clutch_ctrl_t *")
    values = iter(flatten(s))
    for leaf in layout.leaves(layout.CTRL):
        *outer, name = leaf.path.split(".")
        obj = c
        for part in outer:
            obj = getattr(obj, part)
        if leaf.field.length is None:
            setattr(obj, name, next(values))
        else:
            arr = getattr(obj, name)
            for i in range(len(arr)):
                arr[i] = next(values)
    return c


def set_inputs(inp: Any, x: dict[str, int]) -> None:
    """Every input of a C clutch_ctrl_in_t from the raw values of x (layout.INPUTS' names)."""
    for sg in layout.INPUTS:
        setattr(inp, sg.name, x[sg.name])


def run_both(b: Built, steps: list[dict[str, int]]) -> tuple[list[dict[str, int]], list[dict[str, int]]]:
    """Drive C and twin from fresh states with the same raw inputs; compare state after every step.

    A step whose dict has a true ``abort`` calls clutch_ctrl_abort (and the twin's) before it."""
    lib, ffi, tw = b.lib, b.ffi, b.twin
    c = ffi.new("clutch_ctrl_t *")
    lib.clutch_ctrl_init(c)
    s = tw.ctrl_init()
    inp = ffi.new("clutch_ctrl_in_t *")
    out = ffi.new("clutch_ctrl_out_t *")
    outs_c, outs_t = [], []
    for n, x in enumerate(steps):
        set_inputs(inp, x)
        if x.get("abort"):
            lib.clutch_ctrl_abort(c)
            tw.ctrl_abort(s)
        lib.clutch_ctrl_step(c, inp, out)
        oc = {o.name: getattr(out, o.name) for o in layout.OUTPUTS}
        ot = tw.ctrl_step(s, x)
        assert oc == ot, f"step {n}: C {oc} != twin {ot}"
        assert c_ctrl_state(c) == s, f"step {n}: state differs"
        outs_c.append(oc)
        outs_t.append(ot)
    return outs_c, outs_t


def fresh_frames(b: Built, steps: list[dict[str, int]], start: int = 0) -> list[dict[str, int]]:
    """steps with the alive counter of a frame arriving every CAN period (can.period of the vehicle),
    counting from start: the CAN values are then always fresh."""
    every = round(b.spec["design"]["can_period"] / b.spec["period_s"])
    return [{**x, "engine_frame_counter": (start + k // every) % 16} for k, x in enumerate(steps)]


def raw_of(b: Built, name: str, value: float) -> int:
    """The raw integer of an input signal's physical value, saturated at its raw range."""
    sg = next(s for s in b.spec["inputs"] if s["name"] == name)
    return int(np.clip(round(value / sg["lsb"]), sg["raw_min"], sg["raw_max"]))


def scripted_launch(b: Built, pedal: float = 0.5, n: int = 500) -> list[dict[str, int]]:
    """Inputs of a plausible launch without a plant: idle, pedal, slip closing to zero, then locked.

    The engine frames come every CAN period (can.period of the vehicle), each with the next alive
    counter value; between frames the CAN values are held."""
    steps: list[dict[str, int]] = []
    T = b.spec["period_s"]
    every = round(b.spec["design"]["can_period"] / T)
    for k in range(n):
        t = k * T
        p = pedal if t >= 0.2 else 0.0
        w_g = max(0.0, 120.0 * (t - 0.3))
        w_e = max(w_g, 84.0 + 150.0 * max(0.0, t - 0.2) - 260.0 * max(0.0, t - 0.4) ** 1.3) if t < 2.0 else w_g
        frame = {"engine_speed_can": raw_of(b, "engine_speed_can", w_e),
                 "engine_torque_can": raw_of(b, "engine_torque_can", 70.0 * (t >= 0.2)),
                 "engine_frame_counter": (k // every) % 16}
        if k % every and steps:
            frame = {name: steps[-1][name] for name in frame}
        steps.append({"pedal": raw_of(b, "pedal", p), "gearbox_speed": raw_of(b, "gearbox_speed", w_g), **frame})
    return steps
