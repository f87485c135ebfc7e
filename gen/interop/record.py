"""Recording a launch at every rate it has: the plant step, the controller period and the CAN frames.

:class:`RecordingController` wraps any :class:`gen.sim.simulate.Controller` and keeps,
after every task, the inputs the controller saw (``inputs`` of the generated C's
wrapper, i.e. the quantised values, where it has them; else the arguments, named
after the ``step`` parameters) and every output it exposes (``outputs``; else the
three values ``step`` returns). It changes nothing: the simulation is the same with
or without it. The CAN frames are reconstructed from the plant-step trace and the
fleet's CAN parameters (:func:`can_frames`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gen.config import Vehicle
from gen.sim.report import STRATEGIES, MatrixRun, make_controller
from gen.sim.simulate import Controller, Fleet, Scenario, SimResult, fleet_of, simulate

#: Output names of a controller that exposes no ``outputs`` dict (the three values ``step`` returns).
STEP_RETURNS = ("clutch_torque_cmd", "engine_torque_cmd", "phase")


class RecordingController:
    """A controller that records every task's inputs and outputs, for every car, in physical units."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.arg_names = list(inspect.signature(inner.step).parameters)
        self.inputs: list[dict[str, np.ndarray]] = []
        self.outputs: list[dict[str, np.ndarray]] = []

    def __getattr__(self, name: str) -> Any:
        # The simulator's optional hooks (y1_ref, t_activation, ...) are the inner controller's.
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, n_cars: int) -> None:
        """Reset the inner controller and forget what was recorded."""
        self.inner.reset(n_cars)
        self.inputs, self.outputs = [], []

    def step(self, *args: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One task of the inner controller, recorded."""
        out = self.inner.step(*args)
        seen = getattr(self.inner, "inputs", None)
        named = dict(zip(self.arg_names, args, strict=False))
        self.inputs.append({k: np.array(v, dtype=float) for k, v in (seen or named).items()})
        outs = getattr(self.inner, "outputs", None) or dict(zip(STEP_RETURNS, out, strict=True))
        self.outputs.append({k: np.array(v, dtype=float) for k, v in outs.items()})
        return out


@dataclass(frozen=True)
class Launch:
    """One car's launch at every rate, SI units.

    ``plant_t`` (n,) [s] and ``plant`` {trace channel: (n,)}; ``ctrl_t`` (K,) [s] and ``ctrl``
    {controller input or output name: (K,)}; ``can_t`` (F,) broadcast times [s] and ``can``
    {"engine_speed", "engine_torque", "frame_index": (F,)} of the frames the gearbox unit received.
    """

    vehicle: Vehicle
    scenario: str
    strategy: str
    plant_t: np.ndarray
    plant: dict[str, np.ndarray]
    ctrl_t: np.ndarray
    ctrl: dict[str, np.ndarray]
    can_t: np.ndarray
    can: dict[str, np.ndarray]


def can_frames(veh: Vehicle, fleet: Fleet, car: int, trace_t: np.ndarray,
               speed_rx: np.ndarray, torque_rx: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The frames broadcast every ``can.period`` that reached the gearbox unit, with the values they carried.

    Frame j is broadcast at step j P (P = period / plant step, rounded as :mod:`gen.sim.can` does); its
    speed arrives ``delay`` later and its torque ``torque_delay`` later, where the received values
    (``speed_rx``, ``torque_rx``, one per plant step) are read. Lost frames and frames whose values
    arrive after the trace ends are left out.
    """
    dt = float(veh.plant.step)
    p = fleet.can.car(car)
    period = int(np.rint(p.period / dt))
    d_speed = int(np.rint(p.delay[0] / dt))
    d_torque = int(np.rint(p.torque_delay[0] / dt))
    n = len(trace_t)
    j = np.arange((n + period - 1) // period)
    sent = j * period
    keep = ~((sent * dt >= p.loss_start[0]) & (sent * dt < p.loss_end[0])) & (sent + max(d_speed, d_torque) < n)
    j, sent = j[keep], sent[keep]
    return sent * dt, {"engine_speed": speed_rx[sent + d_speed], "engine_torque": torque_rx[sent + d_torque],
                       "frame_index": j.astype(float)}


def launches_of(veh: Vehicle, fleet: Fleet, scenarios: Sequence[Scenario], strategy: str, result: SimResult,
                rec: RecordingController) -> list[Launch]:
    """Every car of one recorded fleet run as a :class:`Launch` (car i = scenario i)."""
    if result.trace is None:
        raise ValueError("the run was not recorded (record=True)")
    dt = float(veh.plant.step)
    task = round(veh.controller.period / dt)
    ctrl_t = np.arange(len(rec.outputs)) * task * dt
    out = []
    for i, sc in enumerate(scenarios):
        car = result.trace.car(i)
        t = car.pop("t")
        ctrl = {k: np.array([row[k][i] for row in rec.inputs]) for k in (rec.inputs[0] if rec.inputs else {})}
        ctrl.update({k: np.array([row[k][i] for row in rec.outputs]) for k in (rec.outputs[0] if rec.outputs else {})})
        can_t, can = can_frames(veh, fleet, i, t, car["engine_speed_can"], car["engine_torque_can"])
        out.append(Launch(veh, sc.name, strategy, t, car, ctrl_t, ctrl, can_t, can))
    return out


def record_matrix(veh: Vehicle, scenarios: Sequence[Scenario], *, strategies: Sequence[str] = STRATEGIES,
                  controller: str = "c", duration: float | None = None,
                  progress: Callable[[int], None] | None = None) -> tuple[MatrixRun, list[Launch]]:
    """:func:`gen.sim.report.run_matrix` with every task recorded: the same run, and every launch of it."""
    import time

    scs = tuple(scenarios)
    fleet = fleet_of(veh, scs)
    span = max(s.duration for s in scs) if duration is None else duration
    results: dict[str, SimResult] = {}
    walls: dict[str, float] = {}
    launches: list[Launch] = []
    fw = None
    for name in strategies:
        ctrl, fw = make_controller(veh, name, controller, fw)
        rec = RecordingController(ctrl)
        start = time.perf_counter()
        results[name] = simulate(rec, veh, fleet, duration=span, record=True)
        walls[name] = time.perf_counter() - start
        launches += launches_of(veh, fleet, scs, name, results[name], rec)
        if progress is not None:
            progress(1)
    return MatrixRun(veh, scs, results, walls, fw, controller), launches
