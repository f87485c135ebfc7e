"""The strategies the paper compares against (section 1 and Figure 4), as :class:`~gen.sim.simulate.Controller`.

Both read the ``[launch]`` tables of the vehicle over the pedal breakpoints with
``np.interp`` (held constant outside them) and share one life cycle per car:

* phase 0 (idle): pedal below ``controller.pedal_on``: clutch open, no engine
  torque request (the engine's idle governor holds the idle speed);
* phase 1 (open loop): engine torque request ``Gamma_driver`` = the
  ``launch.engine_torque`` table at the pedal; the clutch command moves towards
  its target at a rate (both ways, so a pedal change moves the set point
  smoothly): ``standard.clutch_rate`` for the standard strategy's comfort
  calibration, ``launch.clutch_rate`` for the manual driver;
* phase 3 (locked): once the slip judged from the CAN engine speed and the
  gearbox speed, ``engine_speed_can - gearbox_speed``, is at most ``lock_slip``,
  the clutch closes at ``controller.close_rate`` to ``controller.clamp_torque``.

They differ in the phase-1 clutch target:

* ``standard`` (conventional AMT, section 1): ``Gamma_c = ratio * Gamma_driver``,
  close to the engine torque (``ratio`` = 1 by default): the engine speed stays
  nearly flat and the gearbox catches up with it: smooth, but a long slip;
* ``manual`` (a manual-transmission driver, phase 1 only with no partial
  reopening: the dashed line of Figure 4): the ``launch.clutch_torque`` table,
  above the engine torque, held until lock-up: a short slip ending with a
  steep slip derivative.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np

from gen.codegen.layout import Phase
from gen.config import Vehicle
from gen.sim.simulate import Controller

#: Slip under which the baselines take the clutch as synchronised [rad/s].
LOCK_SLIP = 0.0


class OpenLoopLaunch:
    """Open-loop launch-table controller; subclasses choose the phase-1 clutch target [N m]."""

    def __init__(self, veh: Vehicle, *, lock_slip: float = LOCK_SLIP) -> None:
        la, c = veh.launch, veh.controller
        self.period = float(c.period)
        self.pedal_on = float(c.pedal_on)
        self.clamp_torque = float(c.clamp_torque)
        self.close_rate = float(c.close_rate)
        self.clutch_rate = float(la.clutch_rate)
        self.lock_slip = float(lock_slip)
        self.pedal_points = np.asarray(la.pedal, dtype=float)
        self.engine_table = np.asarray(la.engine_torque, dtype=float)
        self.clutch_table = np.asarray(la.clutch_torque, dtype=float)
        self.reset(1)

    def reset(self, n_cars: int) -> None:
        """Every car idle with the clutch open."""
        self.phase = np.full(n_cars, Phase.IDLE, dtype=np.int64)
        self.clutch = np.zeros(n_cars)

    def engine_torque(self, pedal: np.ndarray) -> np.ndarray:
        """Gamma_driver: the launch.engine_torque table at the pedal [N m]."""
        return cast(np.ndarray, np.interp(pedal, self.pedal_points, self.engine_table))

    def clutch_target(self, pedal: np.ndarray) -> np.ndarray:
        """Phase-1 clutch torque target [N m]."""
        raise NotImplementedError

    def step(self, pedal: np.ndarray, engine_speed_can: np.ndarray, engine_torque_can: np.ndarray,
             gearbox_speed: np.ndarray, engine_frame_counter: np.ndarray | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One task (see :class:`~gen.sim.simulate.Controller`); the torque estimate and frame counter are unused."""
        pedal = np.asarray(pedal, dtype=float)
        phase = self.phase
        phase = np.where((phase == Phase.IDLE) & (pedal >= self.pedal_on), Phase.OPEN_LOOP, phase)
        synced = (engine_speed_can - gearbox_speed) <= self.lock_slip
        phase = np.where((phase == Phase.OPEN_LOOP) & synced, Phase.LOCKED, phase)
        ramp = self.clutch_rate * self.period
        towards = self.clutch + np.clip(self.clutch_target(pedal) - self.clutch, -ramp, ramp)
        closing = np.minimum(self.clutch + self.close_rate * self.period,
                             np.maximum(self.clamp_torque, self.clutch))
        clutch = np.select([phase == Phase.OPEN_LOOP, phase == Phase.LOCKED], [towards, closing], 0.0)
        engine = np.where(phase == Phase.IDLE, 0.0, self.engine_torque(pedal))
        self.phase, self.clutch = phase, clutch
        return clutch.copy(), engine, phase.copy()


class StandardController(OpenLoopLaunch):
    """Conventional AMT launch: clutch torque close to the engine torque, ``ratio * Gamma_driver``."""

    def __init__(self, veh: Vehicle, *, ratio: float = 1.0, lock_slip: float = LOCK_SLIP) -> None:
        self.ratio = float(ratio)
        super().__init__(veh, lock_slip=lock_slip)
        # Section 1: the conventional tables are calibrated for comfort, not for a short slip.
        self.clutch_rate = float(veh.standard.clutch_rate)

    def clutch_target(self, pedal: np.ndarray) -> np.ndarray:
        """ratio x the engine torque table at the pedal [N m]."""
        return self.ratio * self.engine_torque(pedal)


class ManualController(OpenLoopLaunch):
    """Manual-transmission driver: phase 1 only, the launch.clutch_torque table held until lock-up."""

    def clutch_target(self, pedal: np.ndarray) -> np.ndarray:
        """The launch.clutch_torque table at the pedal [N m]."""
        return cast(np.ndarray, np.interp(pedal, self.pedal_points, self.clutch_table))


#: Baseline strategies by name: each builds a controller for a vehicle.
BASELINES: dict[str, Callable[[Vehicle], Controller]] = {
    "standard": StandardController,
    "manual": ManualController,
}
