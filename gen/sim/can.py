"""What the gearbox unit sees of the engine over CAN (paper, section 3.3), vectorised across cars.

* The engine ECU measures the engine speed by counting teeth and writes it to
  its CAN register once per crankshaft revolution, when the crank angle passes
  top dead centre (a multiple of 2 pi; the crank starts at TDC). The value
  written is the engine speed at that instant (linearly interpolated within
  the plant step), plus optional Gaussian noise ``speed_noise``.
* Every ``period`` the ECU broadcasts one frame holding the register, updated
  or not, its engine torque estimate ``G(Gamma_e) = (1 + torque_bias)
  Gamma_e + noise`` (standard deviation ``torque_noise``) and its 4-bit alive
  counter, incremented with each frame (frame j, broadcast at j period, carries
  j mod 16); the counter arrives with the frame's speed, so a lost frame skips it.
* The gearbox unit sees a frame's speed ``delay`` after it was broadcast and
  its torque estimate ``torque_delay`` after (eq. (5): 0). Frames broadcast
  within ``[loss_start, loss_end)`` are lost; the gearbox unit keeps the last
  value it received.

Times are counted in whole plant steps: ``period`` and each car's delays are
rounded to the nearest plant step. Before the first frame arrives the gearbox
unit holds the idle values of the frames sent before the launch; those frames
(broadcast at negative times, holding the idle values) arrive like any other,
so the counter runs on from before the start without a skip.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from gen.config import Vehicle

TWO_PI = 2.0 * np.pi
#: The engine frames' alive counter counts modulo 16 (4 bits, as the AUTOSAR E2E profiles' counters).
COUNTER_MODULO = 16


@dataclass(frozen=True)
class CanParams:
    """CAN view parameters. ``period`` [s] is shared; the rest are arrays (n_cars,).

    ``delay`` and ``torque_delay`` [s]; ``torque_bias`` [1] (relative error of the
    ECU's estimate); ``torque_noise`` [N m] and ``speed_noise`` [rad/s] standard
    deviations; ``loss_start`` and ``loss_end`` [s] bound the broadcast times of lost
    frames (equal values: none lost); ``seed`` seeds the noise.
    """

    period: float
    delay: np.ndarray
    torque_delay: np.ndarray
    torque_bias: np.ndarray
    torque_noise: np.ndarray
    speed_noise: np.ndarray
    loss_start: np.ndarray
    loss_end: np.ndarray
    seed: int = 0

    @property
    def n_cars(self) -> int:
        """Number of cars."""
        return int(self.delay.shape[0])

    def car(self, i: int) -> CanParams:
        """The parameters of car i alone, as a 1-car set."""
        arrays = {f.name: getattr(self, f.name)[i : i + 1] for f in fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray)}
        return replace(self, **arrays)


def can_params(
    veh: Vehicle,
    n_cars: int = 1,
    *,
    delay: Any = None,
    torque_delay: Any = None,
    torque_bias: Any = 0.0,
    torque_noise: Any = 0.0,
    speed_noise: Any = 0.0,
    frames_lost: tuple[float, float] | None = None,
    seed: int = 0,
) -> CanParams:
    """CAN parameters for ``n_cars`` cars from the vehicle's ``[can]`` section, each scalar or (n_cars,).

    ``delay`` / ``torque_delay`` default to ``can.delay`` / ``can.torque_delay`` [s];
    ``frames_lost = (start, end)`` [s] loses the frames broadcast in that interval.
    """
    shape = (n_cars,)

    def full(v: Any) -> np.ndarray:
        return np.broadcast_to(np.asarray(v, dtype=float), shape).copy()

    lost = (0.0, 0.0) if frames_lost is None else frames_lost
    return CanParams(
        period=float(veh.can.period),
        delay=full(veh.can.delay if delay is None else delay),
        torque_delay=full(veh.can.torque_delay if torque_delay is None else torque_delay),
        torque_bias=full(torque_bias),
        torque_noise=full(torque_noise),
        speed_noise=full(speed_noise),
        loss_start=full(lost[0]),
        loss_end=full(lost[1]),
        seed=seed,
    )


def steps_of(duration: Any, step: float) -> np.ndarray:
    """A duration [s] as a whole number of plant steps (rounded), as int64."""
    return np.rint(np.asarray(duration, dtype=float) / step).astype(np.int64)


def tdc_crossings(crank_old: np.ndarray, crank_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which cars' crank passed top dead centre over a step, and where in the step (0..1).

    A crossing is the crank angle [rad] passing a multiple of 2 pi; at most one per
    step (the engine would need 2 pi / step rad/s, 12,566 rad/s at 0.5 ms, for two).
    """
    rev_old = np.floor(crank_old / TWO_PI)
    rev_new = np.floor(crank_new / TWO_PI)
    crossed = rev_new > rev_old
    span = np.where(crossed, crank_new - crank_old, 1.0)
    frac = np.where(crossed, (rev_new * TWO_PI - crank_old) / span, 0.0)
    return crossed, np.clip(frac, 0.0, 1.0)


class CanBus:
    """Engine ECU register, broadcast frames and the gearbox unit's received values, per car.

    Drive it once per plant step ``s`` (time ``s * step``): :meth:`ecu_update` after the
    plant has moved the crank from step ``s - 1`` to ``s``, then :meth:`tick` to
    broadcast (on the period grid) and deliver the frames due at step ``s``.
    """

    def __init__(self, params: CanParams, step: float, idle_speed: np.ndarray,
                 idle_torque: np.ndarray | None = None) -> None:
        n = params.n_cars
        self.params = params
        self.step_s = float(step)
        self.period_steps = int(steps_of(params.period, step))
        if self.period_steps < 1:
            raise ValueError(f"CAN period {params.period} s is shorter than the plant step {step} s")
        self.delay_steps = steps_of(params.delay, step)
        self.torque_delay_steps = steps_of(params.torque_delay, step)
        longest = int(max(self.delay_steps.max(initial=0), self.torque_delay_steps.max(initial=0)))
        self.ring = longest // self.period_steps + 2
        self._rng = np.random.default_rng(params.seed)
        self._cars = np.arange(n)
        torque0 = np.zeros(n) if idle_torque is None else np.asarray(idle_torque, dtype=float)
        #: ECU register: the engine speed at the last TDC [rad/s].
        self.register = np.asarray(idle_speed, dtype=float).copy()
        #: Number of register updates (TDC passages) so far.
        self.updates = np.zeros(n, dtype=np.int64)
        #: Time of the last register update [s] (0: the start, taken as TDC).
        self.last_update = np.zeros(n)
        self._speed_ring = np.tile(self.register, (self.ring, 1))
        self._torque_ring = np.tile(torque0, (self.ring, 1))
        self._lost_ring = np.zeros((self.ring, n), dtype=bool)
        # Alive counter of each frame in the ring: those broadcast before the start first.
        self._counter_ring = np.zeros((self.ring, n), dtype=np.int64)
        for j in range(-self.ring, 0):
            self._counter_ring[j % self.ring] = j % COUNTER_MODULO
        #: Alive counter of the frame whose speed the gearbox unit holds (0..15): the last one due before 0.
        self.counter_rx = ((-self.delay_steps - 1) // self.period_steps) % COUNTER_MODULO
        #: Engine speed the gearbox unit holds [rad/s].
        self.speed_rx = self.register.copy()
        #: Engine torque estimate the gearbox unit holds [N m].
        self.torque_rx = torque0.copy()
        #: Broadcast time of the frame whose speed the gearbox unit holds [s] (negative: before start).
        self.speed_rx_sent = -params.delay.copy()

    def ecu_update(self, s: int, crank_old: np.ndarray, crank_new: np.ndarray, omega_old: np.ndarray,
                   omega_new: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Write the TDC engine speed [rad/s] into the register of cars whose crank passed TDC.

        ``s`` is the step index at the end of the plant step; ``active`` masks cars still
        running. Returns the mask of updated cars.
        """
        crossed, frac = tdc_crossings(crank_old, crank_new)
        crossed &= active
        speed = omega_old + frac * (omega_new - omega_old)
        if np.any(self.params.speed_noise > 0.0):
            speed = speed + self.params.speed_noise * self._rng.standard_normal(speed.shape)
        self.register = np.where(crossed, speed, self.register)
        self.updates += crossed
        self.last_update = np.where(crossed, (s - 1 + frac) * self.step_s, self.last_update)
        return crossed

    def tick(self, s: int, engine_torque: np.ndarray) -> None:
        """Broadcast at step s if on the period grid, then deliver the frames due at step s.

        ``engine_torque`` is the engine's actual torque at that time [N m].
        """
        p = self.params
        if s % self.period_steps == 0:
            j = (s // self.period_steps) % self.ring
            t = s * self.step_s
            estimate = (1.0 + p.torque_bias) * engine_torque
            if np.any(p.torque_noise > 0.0):
                estimate = estimate + p.torque_noise * self._rng.standard_normal(estimate.shape)
            self._speed_ring[j] = self.register
            self._torque_ring[j] = estimate
            self._lost_ring[j] = (t >= p.loss_start) & (t < p.loss_end)
            self._counter_ring[j] = (s // self.period_steps) % COUNTER_MODULO
        got, sent = self._deliver(s, self.delay_steps, ((self._speed_ring, self.speed_rx),
                                                        (self._counter_ring, self.counter_rx)))
        self.speed_rx_sent = np.where(got, sent * self.step_s, self.speed_rx_sent)
        self._deliver(s, self.torque_delay_steps, ((self._torque_ring, self.torque_rx),))

    def _deliver(self, s: int, delay: np.ndarray,
                 pairs: tuple[tuple[np.ndarray, np.ndarray], ...]) -> tuple[np.ndarray, np.ndarray]:
        """Copy into each ``held`` of (ring, held) (in place) the frames broadcast ``delay`` steps before step s.

        Frames broadcast before the start (negative times) hold the idle values they were filled with.
        """
        sent = s - delay
        due = sent % self.period_steps == 0
        if not due.any():
            return due, sent
        j = (sent // self.period_steps) % self.ring
        got = due & ~self._lost_ring[j, self._cars]
        for ring, held in pairs:
            held[:] = np.where(got, ring[j, self._cars], held)
        return got, sent
