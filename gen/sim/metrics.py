"""Launch metrics per car, gathered online while a simulation runs (vectorised across cars).

Definitions (SI units):

* ``t_engage`` [s]: first time the clutch transmits more than ``engage_torque``
  (1 N m by default); ``t_lock`` [s]: the last slip-to-lock transition (the slip
  crossing zero, interpolated within the plant step); ``slip_time`` = t_lock - t_engage.
* ``dissipated_energy`` [J]: integral of Gamma_c y1 (the clutch's friction work).
* ``slip_rate_at_lock`` [rad/s^2]: dy1/dt at the start of the plant step in which the
  slip reached zero (negative when closing; a lurch-free lock-up has it near 0).
* In the ``window`` (1 s) after lock-up: ``peak_jerk`` [m/s^3], the largest |jerk|
  of the car (time derivative of its acceleration, from the model's derivatives, no
  numerical differentiation); ``oscillation`` [rad/s], peak-to-peak of
  y2 = omega_g - omega_v (zero mean once the shaft has settled); ``shaft_oscillation``
  [N m], peak-to-peak of the shaft torque. ``window_complete`` tells whether the run
  covered the whole window.
* ``min_engine_speed`` [rad/s]; ``locked`` (locked at the end), ``stalled``;
  ``max_phase``: the highest controller phase seen.
* Optional, from controller hooks: ``y1_rms`` [rad/s], the RMS of y1 - y1_ref over the
  controller tasks in phase 2 where the controller's ``y1_ref`` is finite;
  ``t_activation`` [s] (the controller's, time since reset), the predicted
  synchronisation ``t_sync_predicted = t_activation + horizon`` and
  ``sync_error = t_lock - t_sync_predicted`` [s]. NaN where absent.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, cast

import numpy as np

from gen.codegen.layout import Phase
from gen.sim.plant import W_G, W_V, PlantState, StepInfo

#: Clutch torque above which the clutch counts as transmitting [N m].
ENGAGE_TORQUE = 1.0
#: Length of the comfort window after lock-up [s].
WINDOW = 1.0
#: Controller phase of the optimal trajectory (where y1_ref is compared).


@dataclass(frozen=True)
class Metrics:
    """Per-car launch metrics, each an array (n_cars,); see the module docstring for units."""

    t_engage: np.ndarray
    t_lock: np.ndarray
    slip_time: np.ndarray
    dissipated_energy: np.ndarray
    slip_rate_at_lock: np.ndarray
    peak_jerk: np.ndarray
    oscillation: np.ndarray
    shaft_oscillation: np.ndarray
    min_engine_speed: np.ndarray
    locked: np.ndarray
    stalled: np.ndarray
    lockups: np.ndarray
    max_phase: np.ndarray
    window_complete: np.ndarray
    y1_rms: np.ndarray
    t_activation: np.ndarray
    t_sync_predicted: np.ndarray
    sync_error: np.ndarray

    @property
    def n_cars(self) -> int:
        """Number of cars."""
        return int(self.t_engage.shape[0])

    def car(self, i: int) -> dict[str, Any]:
        """Car i's metrics as plain Python values (float, bool or int)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)[i]
            out[f.name] = v.item()
        return out

    @property
    def success(self) -> np.ndarray:
        """Locked up without stall (the Monte Carlo yield's criterion)."""
        return cast(np.ndarray, self.locked & ~self.stalled)


class MetricsRecorder:
    """Accumulates :class:`Metrics` from each plant step and each controller task."""

    def __init__(self, n_cars: int, window: float = WINDOW, engage_torque: float = ENGAGE_TORQUE) -> None:
        self.window = float(window)
        self.engage_torque = float(engage_torque)
        nan = np.full(n_cars, np.nan)
        self.t_engage = nan.copy()
        self.t_lock = nan.copy()
        self.slip_rate_at_lock = nan.copy()
        self.peak_jerk = nan.copy()
        self._y2 = (nan.copy(), nan.copy())
        self._shaft = (nan.copy(), nan.copy())
        self.min_engine_speed = np.full(n_cars, np.inf)
        self.lockups = np.zeros(n_cars, dtype=np.int64)
        self.max_phase = np.zeros(n_cars, dtype=np.int64)
        self._err2 = np.zeros(n_cars)
        self._count = np.zeros(n_cars, dtype=np.int64)

    def on_step(self, t: float, dt: float, before: PlantState, after: PlantState, info: StepInfo) -> None:
        """Take one plant step from time t [s] to t + dt: ``before``/``after`` states, its ``info``."""
        running = ~before.stalled
        start = np.isnan(self.t_engage) & (np.abs(info.clutch_torque) > self.engage_torque) & running
        self.t_engage = np.where(start, t, self.t_engage)
        self.min_engine_speed = np.where(running, np.minimum(self.min_engine_speed, before.omega_e),
                                         self.min_engine_speed)
        self._window(t, before, info)
        ev = info.locked_now
        if ev.any():
            self.t_lock = np.where(ev, t + info.lock_fraction * dt, self.t_lock)
            self.slip_rate_at_lock = np.where(ev, info.slip_rate, self.slip_rate_at_lock)
            self.peak_jerk = np.where(ev, 0.0, self.peak_jerk)
            self._y2 = _restart(ev, self._y2)
            self._shaft = _restart(ev, self._shaft)
            self.lockups += ev
        self.min_engine_speed = np.where(after.stalled & ~before.stalled,
                                         np.minimum(self.min_engine_speed, after.omega_e), self.min_engine_speed)

    def _window(self, t: float, before: PlantState, info: StepInfo) -> None:
        """Update the post-lock-up comfort measures with the values at time t."""
        inside = before.locked & ~before.stalled & (t - self.t_lock <= self.window)
        if not inside.any():
            return
        y2 = before.x[W_G] - before.x[W_V]
        self.peak_jerk = np.where(inside, np.fmax(self.peak_jerk, np.abs(info.jerk)), self.peak_jerk)
        hi, lo = self._y2
        self._y2 = (np.where(inside, np.maximum(hi, y2), hi), np.where(inside, np.minimum(lo, y2), lo))
        hi, lo = self._shaft
        self._shaft = (np.where(inside, np.maximum(hi, info.shaft), hi),
                       np.where(inside, np.minimum(lo, info.shaft), lo))

    def on_task(self, phase: np.ndarray, y1: np.ndarray, y1_ref: np.ndarray | None) -> None:
        """Take one controller task: its phase output, the true slip y1 [rad/s], its optional y1_ref."""
        self.max_phase = np.maximum(self.max_phase, np.asarray(phase, dtype=np.int64))
        if y1_ref is None:
            return
        ref = np.asarray(y1_ref, dtype=float)
        use = (np.asarray(phase) == Phase.OPTIMAL) & np.isfinite(ref)
        self._err2 += np.where(use, (y1 - np.where(use, ref, 0.0)) ** 2, 0.0)
        self._count += use

    def settled(self, t: float, stalled: np.ndarray, locked: np.ndarray) -> bool:
        """Whether every car has stalled or stayed locked for a whole window by time t [s]."""
        done = stalled | (locked & (t - self.t_lock >= self.window))
        return bool(done.all())

    def finish(self, t_end: float, state: PlantState, dissipated: np.ndarray, *,
               t_activation: np.ndarray | None = None, horizon: float = np.nan) -> Metrics:
        """The metrics at the end time t_end [s] of the run, with the final plant state."""
        n = state.locked.shape[0]
        nan = np.full(n, np.nan)
        has = self._count > 0
        rms = np.where(has, np.sqrt(self._err2 / np.where(has, self._count, 1)), np.nan)
        t_act = nan if t_activation is None else np.asarray(t_activation, dtype=float)
        predicted = t_act + horizon
        return Metrics(
            t_engage=self.t_engage.copy(),
            t_lock=self.t_lock.copy(),
            slip_time=self.t_lock - self.t_engage,
            dissipated_energy=np.asarray(dissipated, dtype=float).copy(),
            slip_rate_at_lock=self.slip_rate_at_lock.copy(),
            peak_jerk=self.peak_jerk.copy(),
            oscillation=_span(self._y2),
            shaft_oscillation=_span(self._shaft),
            min_engine_speed=self.min_engine_speed.copy(),
            locked=state.locked.copy(),
            stalled=state.stalled.copy(),
            lockups=self.lockups.copy(),
            max_phase=self.max_phase.copy(),
            window_complete=(t_end - self.t_lock) >= self.window,
            y1_rms=rms,
            t_activation=t_act,
            t_sync_predicted=predicted,
            sync_error=self.t_lock - predicted,
        )


def _restart(ev: np.ndarray, pair: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A running (max, min) pair restarted (empty) where ``ev``."""
    return np.where(ev, -np.inf, pair[0]), np.where(ev, np.inf, pair[1])


def _span(pair: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Peak-to-peak max - min of a running pair; NaN where it holds no sample."""
    span = pair[0] - pair[1]
    return np.where(np.isfinite(span), span, np.nan)
