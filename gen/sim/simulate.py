"""Standing-start simulator: plant, CAN view and a controller, vectorised across cars.

The loop (one plant step ``plant.step`` at a time, step index s, time t = s * step):

1. the CAN bus broadcasts on its period grid and delivers the frames due at t;
2. every ``controller.period`` the controller task runs on the pedal, the CAN engine
   speed and torque estimate, and the directly measured gearbox speed; its commands
   are held (zero-order hold) until the next task;
3. the plant advances one step under the held commands; the engine ECU writes its
   register if the crank passed top dead centre.

A controller is anything with the :class:`Controller` methods: the generated C
(wrapped with cffi), the Python reference, the baselines of :mod:`gen.sim.baselines`.

Scenarios of issue 4 are in :data:`SCENARIOS`. Time line of every scenario: the
pedal is at rest until ``PRESS_START`` (0.1 s) and pressed linearly to its level by
``PRESS_END`` (0.2 s); the launch (phase 1) starts when it passes ``controller.pedal_on``.
The robustness scenarios use ``BASE_PEDAL`` (40 %). With the reference vehicle and its
launch tables the optimal phase 2 then runs from about 0.4 s to 1.0 s (activation
slip y10 ~ 54 rad/s), so the time-triggered events are placed as follows:

=====================  ==================================================================
``nominal_p20..p100``  flat road, pedal at 20, 40, 60, 80, 100 %
``ballast_400kg``      +400 kg: J_v from (m r^2 + I_w) / i^2 with m = 1575 kg
``friction_minus20``   clutch friction x 0.8 (``friction_factor``)
``friction_plus20``    clutch friction x 1.2
``torque_bias_*10``    engine torque estimate x 0.9 / x 1.1
``frames_lost_100ms``  the 9 frames broadcast in [0.25, 0.335) s lost: no frame reaches the
                       gearbox unit for 100 ms (0.28 to 0.38 s), just before activation: the
                       CAN timeout (``can.timeout``, 0.1 s) is reached but not passed
``pedal_change_phase1``  pedal 40 % -> 70 % over [0.25, 0.35] s
``pedal_change_phase2``  pedal 40 % -> 70 % over [0.70, 0.80] s, mid phase 2
``slope_5pct``         5 % uphill (load m g r sin(atan 0.05) / i = 11.9 N m), hill holder
=====================  ==================================================================
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np

from gen.config import Vehicle
from gen.sim import plant as pl
from gen.sim.can import CanBus, CanParams, can_params
from gen.sim.metrics import WINDOW, Metrics, MetricsRecorder

#: Controller phases: idle (pedal up), open-loop launch tables, optimal trajectory, locked.
#: Pedal press of every scenario: at rest until PRESS_START, at its level from PRESS_END [s].
PRESS_START, PRESS_END = 0.10, 0.20


@runtime_checkable
class Controller(Protocol):
    """The clutch controller task, for ``n_cars`` cars at once, in SI units.

    ``step`` is called every ``controller.period`` with arrays (n_cars,): the pedal
    position [0..1], the engine speed [rad/s] and engine torque estimate [N m] as last
    received over CAN, the gearbox input speed [rad/s] and the alive counter (0..15) of the
    engine frame last received. It returns the clutch torque command [N m], the engine
    torque request [N m] and the phase (0 idle, 1 open loop, 2 optimal, 3 locked,
    4 fallback, 5 aborted), each an array (n_cars,).

    Optional hooks read after every task, when present: ``y1_ref`` (n_cars,), the
    reference slip y1*(t) [rad/s] (NaN outside phase 2); ``t_activation`` (n_cars,), the
    time [s] since ``reset`` at which phase 2 started (NaN before).
    """

    def reset(self, n_cars: int) -> None:
        """Start ``n_cars`` launches from rest."""
        ...

    def step(self, pedal: np.ndarray, engine_speed_can: np.ndarray, engine_torque_can: np.ndarray,
             gearbox_speed: np.ndarray, engine_frame_counter: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One task: (clutch torque command [N m], engine torque request [N m], phase)."""
        ...


# --------------------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Scenario:
    """One standing start: the driver's pedal and the conditions.

    ``pedal``: (time [s], position [0..1]) breakpoints, linear in between and held
    outside; ``extra_mass`` ballast [kg]; ``friction_factor`` real clutch friction over
    the vehicle's ``plant.friction_scale`` [1]; ``torque_bias`` relative error of the
    engine ECU's torque estimate [1]; ``torque_noise`` its noise [N m]; ``speed_noise``
    the noise of the ECU's engine speed value [rad/s]; ``frames_lost``
    (start, end) broadcast times of lost CAN frames [s]; ``slope`` road grade, rise over
    run [1]; ``duration`` longest simulated time [s]; ``seed`` of the noise.
    """

    name: str
    description: str
    pedal: tuple[tuple[float, float], ...]
    extra_mass: float = 0.0
    friction_factor: float = 1.0
    torque_bias: float = 0.0
    torque_noise: float = 0.0
    speed_noise: float = 0.0
    frames_lost: tuple[float, float] | None = None
    slope: float = 0.0
    duration: float = 6.0
    seed: int = 0

    def pedal_at(self, t: float) -> float:
        """Pedal position at time t [s]."""
        times, values = zip(*self.pedal, strict=True)
        return float(np.interp(t, times, values))


def press(level: float) -> tuple[tuple[float, float], ...]:
    """The standard pedal press: 0 until PRESS_START, ``level`` from PRESS_END on."""
    return ((0.0, 0.0), (PRESS_START, 0.0), (PRESS_END, level))


def press_then_change(level: float, at: float, new_level: float, ramp: float = 0.1) -> tuple[tuple[float, float], ...]:
    """The standard press to ``level``, then a move to ``new_level`` from time ``at`` over ``ramp`` [s]."""
    return (*press(level), (at, level), (at + ramp, new_level))


#: Pedal level of the robustness scenarios [1].
BASE_PEDAL = 0.4
#: Pedal levels of the nominal scenarios [1].
NOMINAL_PEDALS = (0.2, 0.4, 0.6, 0.8, 1.0)
#: Time of the pedal change of ``pedal_change_phase1`` and ``pedal_change_phase2`` [s].
CHANGE_PHASE1, CHANGE_PHASE2 = 0.25, 0.70
#: Broadcast times of the frames lost in ``frames_lost_100ms`` [s]: the 9 frames 0.25 .. 0.33 s, so that
#: no frame arrives for 100 ms, the default CAN timeout, which the controller rides through.
FRAMES_LOST = (0.25, 0.335)


def _scenarios() -> dict[str, Scenario]:
    base = press(BASE_PEDAL)
    out = {
        f"nominal_p{round(100 * lv)}": Scenario(f"nominal_p{round(100 * lv)}", f"flat road, pedal at {lv:.0%}",
                                                press(lv))
        for lv in NOMINAL_PEDALS
    }
    more = [
        Scenario("ballast_400kg", "400 kg of ballast (the paper's robustness test)", base, extra_mass=400.0),
        Scenario("friction_minus20", "clutch friction coefficient 20 % below calibration", base,
                 friction_factor=0.8),
        Scenario("friction_plus20", "clutch friction coefficient 20 % above calibration", base,
                 friction_factor=1.2),
        Scenario("torque_bias_minus10", "engine torque estimate 10 % low", base, torque_bias=-0.10),
        Scenario("torque_bias_plus10", "engine torque estimate 10 % high", base, torque_bias=+0.10),
        Scenario("frames_lost_100ms", f"CAN frames broadcast in [{FRAMES_LOST[0]}, {FRAMES_LOST[1]}) s lost "
                 "(phase 1)", base, frames_lost=FRAMES_LOST),
        Scenario("pedal_change_phase1", f"pedal {BASE_PEDAL:.0%} to 70 % at {CHANGE_PHASE1} s (phase 1)",
                 press_then_change(BASE_PEDAL, CHANGE_PHASE1, 0.7)),
        Scenario("pedal_change_phase2", f"pedal {BASE_PEDAL:.0%} to 70 % at {CHANGE_PHASE2} s (phase 2)",
                 press_then_change(BASE_PEDAL, CHANGE_PHASE2, 0.7)),
        Scenario("slope_5pct", "5 % uphill, hill holder until the car pulls", base, slope=0.05),
    ]
    out.update({s.name: s for s in more})
    return out


#: The scenario matrix of issue 4, by name.
SCENARIOS: dict[str, Scenario] = _scenarios()
#: Strategy names, in the order of every table (section 1 and 4 of the paper).
STRATEGIES: tuple[str, ...] = ("optimal", "standard", "manual")
#: Controller implementations of the optimal strategy: the generated fixed-point C and the float reference,
#: each of the vehicle file's controller.strategy ('paper' or 'tdc').
CONTROLLERS: tuple[str, ...] = ("c", "python")
#: What each controller is, as a report names it.
CONTROLLER_NAMES: dict[str, str] = {"c": "generated fixed-point C", "python": "float reference controller"}
#: The command-line help of ``--controller``.
CONTROLLER_HELP = ("c: the generated fixed point, default; python: the float reference; each of the vehicle "
                   "file's controller.strategy")


# --------------------------------------------------------------------------- fleets


@dataclass(frozen=True)
class Fleet:
    """Every car of one run: plant and CAN parameters and the pedal profiles.

    ``pedal_times`` (m,) [s], shared; ``pedal_values`` (m, n_cars) [0..1].
    """

    plant: pl.PlantParams
    can: CanParams
    pedal_times: np.ndarray
    pedal_values: np.ndarray

    @property
    def n_cars(self) -> int:
        """Number of cars."""
        return self.plant.n_cars

    def pedal_at(self, t: float) -> np.ndarray:
        """Every car's pedal position at time t [s], linear between breakpoints, held outside."""
        times = self.pedal_times
        j = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
        span = times[j + 1] - times[j]
        f = float(np.clip((t - times[j]) / span, 0.0, 1.0)) if span > 0.0 else 1.0
        return cast(np.ndarray, self.pedal_values[j] * (1.0 - f) + self.pedal_values[j + 1] * f)

    def car(self, i: int) -> Fleet:
        """Car i alone."""
        return Fleet(self.plant.car(i), self.can.car(i), self.pedal_times, self.pedal_values[:, i : i + 1])


def fleet_for(veh: Vehicle, scenario: Scenario, n_cars: int = 1) -> Fleet:
    """``n_cars`` identical cars of a vehicle in one scenario."""
    return fleet_of(veh, [scenario] * n_cars)


def fleet_of(veh: Vehicle, scenarios: Sequence[Scenario]) -> Fleet:
    """One car per scenario, so that a whole scenario matrix runs as one vectorised simulation.

    The pedal profiles are sampled at the union of their breakpoints, which keeps each
    piecewise-linear profile exact. The noise seed is the first scenario's.
    """
    if not scenarios:
        raise ValueError("fleet_of: expected at least one scenario")
    n = len(scenarios)
    times = np.unique(np.concatenate([[t for t, _ in sc.pedal] for sc in scenarios]))
    values = np.stack([np.interp(times, [t for t, _ in sc.pedal], [p for _, p in sc.pedal]) for sc in scenarios],
                      axis=1)

    def col(name: str) -> np.ndarray:
        return np.array([getattr(sc, name) for sc in scenarios], dtype=float)

    lost = np.array([sc.frames_lost or (0.0, 0.0) for sc in scenarios], dtype=float)
    can = can_params(veh, n, torque_bias=col("torque_bias"), torque_noise=col("torque_noise"),
                     speed_noise=col("speed_noise"), seed=scenarios[0].seed)
    return Fleet(
        plant=pl.plant_params(veh, n, extra_mass=col("extra_mass"), slope=col("slope"),
                              friction_factor=col("friction_factor")),
        can=replace(can, loss_start=lost[:, 0].copy(), loss_end=lost[:, 1].copy()),
        pedal_times=times,
        pedal_values=values,
    )


# --------------------------------------------------------------------------- traces


#: Recorded channels, each (n_samples, n_cars), sampled at every plant step (SI units).
TRACE_CHANNELS: dict[str, str] = {
    "pedal": "pedal position the controller saw [1]",
    "omega_e": "engine speed [rad/s]",
    "omega_g": "gearbox input speed [rad/s]",
    "omega_v": "vehicle speed referred to the gearbox input [rad/s]",
    "theta": "shaft torsion [rad]",
    "slip": "clutch slip y1 = omega_e - omega_g [rad/s]",
    "clutch_torque": "torque the clutch transmits [N m]",
    "clutch_actuator": "clutch actuator torque (lagged command) [N m]",
    "clutch_cmd": "clutch torque command [N m]",
    "engine_torque": "engine torque [N m]",
    "engine_cmd": "engine torque request [N m]",
    "engine_torque_can": "engine torque estimate received over CAN [N m]",
    "engine_speed_can": "engine speed received over CAN [rad/s]",
    "engine_frame_counter": "alive counter of the engine frame received over CAN (0..15)",
    "shaft_torque": "shaft torque k theta + beta y2 [N m]",
    "vehicle_speed": "car speed [m/s]",
    "accel": "car acceleration [m/s^2]",
    "jerk": "car jerk [m/s^3]",
    "phase": "controller phase",
    "locked": "clutch locked (1) or slipping (0)",
    "y1_ref": "controller's reference slip y1*(t) [rad/s] (NaN when absent)",
    "engine_speed_pred": "controller's delay-free engine speed estimate omega_hat(t) [rad/s] (NaN when absent)",
    "clutch_torque_est": "controller's observer clutch torque estimate Gamma_c_hat(t - tau_0) [N m] (NaN when absent)",
}

#: Controller outputs recorded when the controller exposes them in its ``outputs`` dict.
CONTROLLER_CHANNELS = ("engine_speed_pred", "clutch_torque_est")


@dataclass(frozen=True)
class Trace:
    """Recorded time series: ``t`` (n_samples,) [s] and each of :data:`TRACE_CHANNELS` (n_samples, n_cars)."""

    t: np.ndarray
    channels: dict[str, np.ndarray] = field(repr=False)

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return cast(np.ndarray, self.__dict__["channels"][name])
        except KeyError as exc:
            raise AttributeError(name) from exc

    def car(self, i: int) -> dict[str, np.ndarray]:
        """Car i's channels as 1-D arrays, with ``t``."""
        out = {name: v[:, i] for name, v in self.channels.items()}
        out["t"] = self.t
        return out


class _TraceRecorder:
    def __init__(self, n_steps: int, n_cars: int) -> None:
        self.t = np.zeros(n_steps)
        self.data = {name: np.full((n_steps, n_cars), np.nan) for name in TRACE_CHANNELS}
        self.n = 0

    def add(self, t: float, **values: Any) -> None:
        k = self.n
        self.t[k] = t
        for name, v in values.items():
            self.data[name][k] = v
        self.n += 1

    def finish(self) -> Trace:
        return Trace(self.t[: self.n].copy(), {name: v[: self.n].copy() for name, v in self.data.items()})


# --------------------------------------------------------------------------- loop


@dataclass(frozen=True)
class SimResult:
    """Outcome of one run: metrics per car, the energy budget, the final time [s], the trace if recorded."""

    metrics: Metrics
    energy: pl.EnergyBudget
    t_end: float
    final: pl.PlantState
    trace: Trace | None = None


def _f(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=float)


def simulate(
    controller: Controller,
    veh: Vehicle,
    fleet: Fleet,
    *,
    duration: float = 6.0,
    record: bool = False,
    stop_when_settled: bool = True,
    window: float = WINDOW,
) -> SimResult:
    """Launch every car of ``fleet`` with ``controller`` for at most ``duration`` [s].

    With ``stop_when_settled`` the run ends at the first controller task at which every
    car has stalled or stayed locked for ``window`` [s]. ``record`` keeps a
    :class:`Trace` of every car at every plant step (memory: 8 bytes x 22 channels x
    steps x cars).
    """
    dt = float(veh.plant.step)
    task = round(veh.controller.period / dt)
    n_steps = round(duration / dt)
    p, n = fleet.plant, fleet.n_cars
    state = pl.initial_state(p)
    start = state.copy()
    bus = CanBus(fleet.can, dt, p.idle_speed)
    controller.reset(n)
    rec = MetricsRecorder(n, window)
    trace = _TraceRecorder(n_steps, n) if record else None
    zeros = np.zeros(n)
    cc, ec, phase, pedal = zeros, zeros, np.zeros(n, dtype=np.int64), zeros
    y1_ref: np.ndarray | None = None
    extra: dict[str, Any] = {}
    s = 0
    for s in range(n_steps):
        t = s * dt
        bus.tick(s, state.x[pl.GE])
        if s % task == 0:
            if stop_when_settled and s > 0 and rec.settled(t, state.stalled, state.locked):
                break
            pedal = fleet.pedal_at(t)
            out = controller.step(pedal.copy(), bus.speed_rx.copy(), bus.torque_rx.copy(), state.omega_g.copy(),
                                  bus.counter_rx.copy())
            cc, ec, phase = _f(out[0]), _f(out[1]), np.asarray(out[2]).astype(np.int64)
            ref = getattr(controller, "y1_ref", None)
            y1_ref = None if ref is None else _f(ref)
            if trace is not None:
                outs = getattr(controller, "outputs", None) or {}
                extra = {name: _f(outs[name]).copy() for name in CONTROLLER_CHANNELS if name in outs}
            rec.on_task(phase, state.slip, y1_ref)
        new, info = pl.step(state, p, cc, ec, dt)
        rec.on_step(t, dt, state, new, info)
        if trace is not None:
            _record(trace, t, state, info, p, bus, pedal, cc, ec, phase, y1_ref, extra)
        bus.ecu_update(s + 1, state.x[pl.CRANK], new.x[pl.CRANK], state.omega_e, new.omega_e, ~state.stalled)
        state = new
    else:
        s = n_steps
    t_end = s * dt
    t_act = getattr(controller, "t_activation", None)
    metrics = rec.finish(t_end, state, state.x[pl.E_CLUTCH] - start.x[pl.E_CLUTCH],
                         t_activation=None if t_act is None else _f(t_act), horizon=veh.optimal.horizon)
    return SimResult(metrics, pl.energy_budget(state, start, p), t_end, state,
                     None if trace is None else trace.finish())


def _record(trace: _TraceRecorder, t: float, s: pl.PlantState, info: pl.StepInfo, p: pl.PlantParams,
            bus: CanBus, pedal: np.ndarray, cc: np.ndarray, ec: np.ndarray, phase: np.ndarray,
            y1_ref: np.ndarray | None, extra: dict[str, Any]) -> None:
    x = s.x
    trace.add(
        t,
        pedal=pedal,
        omega_e=x[pl.W_E],
        omega_g=x[pl.W_G],
        omega_v=x[pl.W_V],
        theta=x[pl.THETA],
        slip=x[pl.W_E] - x[pl.W_G],
        clutch_torque=info.clutch_torque,
        clutch_actuator=x[pl.GC],
        clutch_cmd=cc,
        engine_torque=x[pl.GE],
        engine_cmd=ec,
        engine_torque_can=bus.torque_rx,
        engine_speed_can=bus.speed_rx,
        engine_frame_counter=bus.counter_rx,
        shaft_torque=info.shaft,
        vehicle_speed=x[pl.W_V] * p.speed_factor,
        accel=info.accel,
        jerk=info.jerk,
        phase=phase,
        locked=s.locked,
        y1_ref=np.nan if y1_ref is None else y1_ref,
        **{name: extra.get(name, np.nan) for name in CONTROLLER_CHANNELS},
    )


def run_scenario(controller: Controller, veh: Vehicle, scenario: str | Scenario, n_cars: int = 1,
                 **kwargs: Any) -> SimResult:
    """Simulate ``n_cars`` identical cars in a scenario (a name of :data:`SCENARIOS` or a Scenario)."""
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    kwargs.setdefault("duration", sc.duration)
    return simulate(controller, veh, fleet_for(veh, sc, n_cars), **kwargs)


__all__ = [
    "CONTROLLERS", "CONTROLLER_CHANNELS", "CONTROLLER_HELP", "CONTROLLER_NAMES", "SCENARIOS",
    "TRACE_CHANNELS",
    "Controller", "Fleet", "Scenario", "SimResult", "Trace", "fleet_for", "run_scenario", "simulate",
]
