"""An independently written plant, CAN bus and closed-loop driver for the generated clutch firmware.

Written from the paper (Dolcini, Canudas de Wit, Bechart, eq. (1) and section 3.3) and the
vehicle file's keys alone (docs/configuration.md), by an author who did not read the project's
own simulator (gen/sim/plant.py, can.py, simulate.py, metrics.py): the "plant you did not write"
against which a controller change must hold. tests/sim/test_independent_plant.py runs it.

Model (every quantity SI, every inertia, speed and torque referred to the gearbox input shaft)
--------------------------------------------------------------------------------------------
States while slipping: engine speed w_e [rad/s], disc/gearbox-input speed w_g [rad/s], vehicle
speed w_v [rad/s], shaft torsion theta [rad], engine torque Gamma_e [N m], clutch actuator
torque a [N m], crank angle phi [rad] and the engine impulse I = integral Gamma_e dt [N m s]::

    J_e dw_e/dt = Gamma_e - Gamma_c
    J_g dw_g/dt = Gamma_c - T_s,           T_s = k theta + beta (w_g - w_v)   (shaft torque)
    J_v dw_v/dt = T_s                       (0 while w_v <= 0 and T_s < 0: no rolling back)
    dtheta/dt   = w_g - w_v
    dGamma_e/dt = (sat_[0, Gamma_max](request + idle_gain max(w_idle - w_e, 0)
                                      - rev_limit_gain max(w_e - w_rev, 0)) - Gamma_e) / engine_lag
    da/dt       = (max(clutch_cmd, 0) - a) / actuator_lag
    dphi/dt     = w_e,   dI/dt = Gamma_e

with the dry-friction clutch torque Gamma_c = s friction_scale a, s = +1 or -1 the direction of
the slip y1 = w_e - w_g (a mode variable, so the friction torque never chatters at y1 = 0), and
J_v = (mass wheel_radius^2 + wheel_inertia) / ratio^2 from [plant] (so a ballast changes it).

Locked (stuck) model: engine and disc share one speed w_c [rad/s] and the combined inertia
J_e + J_g::

    (J_e + J_g) dw_c/dt = Gamma_e - T_s,    T_s = k theta + beta (w_c - w_v)

and the same vehicle, shaft, engine, actuator, crank and impulse equations. The torque the clutch
must carry to hold engine and disc together (from J_e dw_c/dt = Gamma_e - Gamma_c) is
Gamma_hold = (J_g Gamma_e + J_e T_s) / (J_e + J_g) [N m].

Lock-up handling: the state dimension switches (8 states slipping, 7 locked). Slipping, a
terminal event locates y1 = 0 (crossing against s); there, if |Gamma_hold| <=
static_ratio friction_scale a the clutch sticks: the model switches to the locked one with
w_c = (J_e w_e + J_g w_g) / (J_e + J_g) (momentum preserving; w_e = w_g at the root to the
solver's tolerance); otherwise s flips and slipping goes on the other way. Locked, a terminal event
locates static_ratio friction_scale a - |Gamma_hold| = 0 (break-away); the slipping model then
restarts with w_e = w_g = w_c and s = sign(Gamma_hold). A terminal event at w_e = stall_speed ends
the launch (stall). Flat road, no rolling resistance, no aerodynamic drag.

Integrator: scipy.integrate.solve_ivp, DOP853 (explicit Runge-Kutta 8(5,3), adaptive step,
rtol 1e-9, atol 1e-9 on every state), restarted at every controller task and CAN broadcast
instant (the inputs are piecewise constant between them) and at every mode switch, with event
location (root finding on the dense output) for slip zero crossings, break-away, stall and the
crank's top dead centres (sin(phi / 2) = 0, non-terminal). The signals of the records are read
from the dense output at most 0.25 ms apart within each piece, and at its end (every task, broadcast
and terminal event).

How it differs in construction from a fixed-step simulator: no fixed step at all; mode switches
happen at the located instants (not at the end of a step, with an interpolated fraction), the locked
model is a different ODE with fewer states rather than a merge of two speeds, and the top dead centres
(when the engine ECU samples its speed) are located by root finding rather than interpolated within a
step. The jerk is d/dt of the vehicle acceleration from the right-hand side, (k y2 + beta dy2/dt) / J_v
times wheel_radius / ratio.

The stick-slip logic needs static_ratio >= 1 (a clutch that sticks holds at least what it transmits
slipping): PlantParams.from_vehicle refuses less.

CAN (engine ECU -> gearbox unit): the ECU writes the instantaneous engine speed into its register at
every top dead centre (phi a multiple of 2 pi; phi = 0 at t = 0, so the register starts at w_e(0)).
Frame j is broadcast at t_b = j can.period (j = 0, 1, ...), carries the register, the alive counter
(j + 1) mod 16 and the ECU's engine torque estimate, equal to the true Gamma_e at t_b + can.delay -
can.torque_delay (the [can] key torque_delay is the age of the estimate when received: 0 for the
reference, as paper eq. (5)), and reaches the gearbox unit at t_b + can.delay [s]; a task at or after
that instant sees it. Before any frame the unit holds idle values: speed idle_speed, torque 0 N m,
counter 0. The gearbox speed input is w_g (w_c when locked) at the task instant.

Controller: any gen.sim.hil controller (the firmware's C, or the float reference), stepped every
controller.period [s] at t_k = k period; its commands are held over [t_k, t_k + period). Start:
car at rest (w_g = w_v = theta = 0), engine at idle speed with Gamma_e = 0 N m (the governor's
balance with an open clutch), actuator 0 N m. Pedal [1]: 0 until 0.1 s, linear to its level at
0.2 s, then held.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from gen.codegen.layout import Phase
from gen.config import Vehicle

Array = npt.NDArray[np.float64]

# Slipping state indices.
S_WE, S_WG, S_WV, S_TH, S_GE, S_A, S_PHI, S_IMP = range(8)
# Locked state indices.
L_WC, L_WV, L_TH, L_GE, L_A, L_PHI, L_IMP = range(7)

RTOL = 1e-9
ATOL = 1e-9
SAMPLE_DT = 0.00025  # spacing of the recorded dense-output samples [s]
TIME_EPS = 1e-9  # tolerance when comparing event times [s]


@dataclass(frozen=True)
class PlantParams:
    """Plant parameters, SI, referred to the gearbox input.

    J_e, J_g, J_v [kg m^2]; k [N m/rad]; beta [N m s/rad]; wheel_radius [m]; ratio,
    friction_scale, static_ratio [1]; actuator_lag, engine_lag [s]; idle_speed, stall_speed,
    rev_limit [rad/s]; idle_gain, rev_limit_gain [N m s/rad]; engine_max_torque [N m].
    """

    J_e: float
    J_g: float
    J_v: float
    k: float
    beta: float
    wheel_radius: float
    ratio: float
    friction_scale: float
    static_ratio: float
    actuator_lag: float
    engine_lag: float
    idle_speed: float
    idle_gain: float
    stall_speed: float
    rev_limit: float
    rev_limit_gain: float
    engine_max_torque: float

    @classmethod
    def from_vehicle(cls, veh: Vehicle) -> PlantParams:
        """The plant of a vehicle: J_v [kg m^2] from (mass r^2 + wheel_inertia) / ratio^2, the rest as read."""
        p, d = veh.plant, veh.driveline
        if p.static_ratio < 1.0:
            raise ValueError(f"static_ratio = {p.static_ratio}: this plant needs at least 1")
        J_v = (p.mass * p.wheel_radius**2 + p.wheel_inertia) / p.ratio**2
        return cls(J_e=d.J_e, J_g=d.J_g, J_v=J_v, k=d.k, beta=d.beta, wheel_radius=p.wheel_radius,
                   ratio=p.ratio, friction_scale=p.friction_scale, static_ratio=p.static_ratio,
                   actuator_lag=p.actuator_lag, engine_lag=p.engine_lag, idle_speed=p.idle_speed,
                   idle_gain=p.idle_gain, stall_speed=p.stall_speed, rev_limit=p.rev_limit,
                   rev_limit_gain=p.rev_limit_gain, engine_max_torque=p.engine_max_torque)

    @property
    def car_per_shaft(self) -> float:
        """Car speed [m/s] per gearbox-input-referred vehicle speed w_v [rad/s]: wheel_radius / ratio [m/rad]."""
        return self.wheel_radius / self.ratio


# --------------------------------------------------------------------------- right-hand sides


def engine_target(par: PlantParams, w_e: float, request: float) -> float:
    """The engine torque the lag tends to [N m]: request [N m] plus idle governor minus rev limiter, saturated."""
    raw = (request + par.idle_gain * max(par.idle_speed - w_e, 0.0)
           - par.rev_limit_gain * max(w_e - par.rev_limit, 0.0))
    return min(max(raw, 0.0), par.engine_max_torque)


def vehicle_accel(par: PlantParams, shaft_torque: float, w_v: float) -> float:
    """dw_v/dt [rad/s^2] from the shaft torque [N m]; the car cannot roll back (held at w_v <= 0 rad/s)."""
    if w_v <= 0.0 and shaft_torque < 0.0:
        return 0.0
    return shaft_torque / par.J_v


def slip_rhs(par: PlantParams, y: Array, s: float, clutch_cmd: float, request: float) -> Array:
    """d/dt of the slipping state [w_e, w_g, w_v, theta, Gamma_e, a, phi, I] (SI); s = slip direction."""
    w_e, w_g, w_v, th, ge, a = y[S_WE], y[S_WG], y[S_WV], y[S_TH], y[S_GE], y[S_A]
    gc = s * par.friction_scale * a
    ts = par.k * th + par.beta * (w_g - w_v)
    dy = np.empty(8)
    dy[S_WE] = (ge - gc) / par.J_e
    dy[S_WG] = (gc - ts) / par.J_g
    dy[S_WV] = vehicle_accel(par, ts, w_v)
    dy[S_TH] = w_g - w_v
    dy[S_GE] = (engine_target(par, w_e, request) - ge) / par.engine_lag
    dy[S_A] = (max(clutch_cmd, 0.0) - a) / par.actuator_lag
    dy[S_PHI] = w_e
    dy[S_IMP] = ge
    return dy


def locked_rhs(par: PlantParams, y: Array, clutch_cmd: float, request: float) -> Array:
    """d/dt of the locked state [w_c, w_v, theta, Gamma_e, a, phi, I] (SI)."""
    w_c, w_v, th, ge, a = y[L_WC], y[L_WV], y[L_TH], y[L_GE], y[L_A]
    ts = par.k * th + par.beta * (w_c - w_v)
    dy = np.empty(7)
    dy[L_WC] = (ge - ts) / (par.J_e + par.J_g)
    dy[L_WV] = vehicle_accel(par, ts, w_v)
    dy[L_TH] = w_c - w_v
    dy[L_GE] = (engine_target(par, w_c, request) - ge) / par.engine_lag
    dy[L_A] = (max(clutch_cmd, 0.0) - a) / par.actuator_lag
    dy[L_PHI] = w_c
    dy[L_IMP] = ge
    return dy


def holding_torque(par: PlantParams, y: Array) -> float:
    """Clutch torque [N m] that keeps engine and disc together in the locked state y."""
    ts = par.k * y[L_TH] + par.beta * (y[L_WC] - y[L_WV])
    return float((par.J_g * y[L_GE] + par.J_e * ts) / (par.J_e + par.J_g))


def holding_torque_of_slip_state(par: PlantParams, y: Array) -> float:
    """Gamma_hold [N m] evaluated on a slipping state at y1 = 0 (disc speed taken as w_g)."""
    ts = par.k * y[S_TH] + par.beta * (y[S_WG] - y[S_WV])
    return float((par.J_g * y[S_GE] + par.J_e * ts) / (par.J_e + par.J_g))


def capacity(par: PlantParams, a: float) -> float:
    """Static (sticking) capacity static_ratio friction_scale a [N m]."""
    return par.static_ratio * par.friction_scale * max(a, 0.0)


def slip_to_locked(par: PlantParams, y: Array) -> Array:
    """The locked state at a lock-up: w_c the momentum-weighted mean of w_e and w_g [rad/s]."""
    w_c = (par.J_e * y[S_WE] + par.J_g * y[S_WG]) / (par.J_e + par.J_g)
    return np.array([w_c, y[S_WV], y[S_TH], y[S_GE], y[S_A], y[S_PHI], y[S_IMP]], dtype=float)


def locked_to_slip(y: Array) -> Array:
    """The slipping state at a break-away: w_e = w_g = w_c [rad/s]."""
    return np.array([y[L_WC], y[L_WC], y[L_WV], y[L_TH], y[L_GE], y[L_A], y[L_PHI], y[L_IMP]], dtype=float)


# --------------------------------------------------------------------------- derived signals


@dataclass
class Samples:
    """Dense record of the plant: time [s], speeds [rad/s], torsion [rad], torques (gamma_e, gamma_c the
    transmitted clutch torque, actuator a) [N m], impulse [N m s], car acceleration [m/s^2], jerk [m/s^3]."""

    t: list[float] = field(default_factory=list)
    w_e: list[float] = field(default_factory=list)
    w_g: list[float] = field(default_factory=list)
    w_v: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)
    gamma_e: list[float] = field(default_factory=list)
    gamma_c: list[float] = field(default_factory=list)
    actuator: list[float] = field(default_factory=list)
    impulse: list[float] = field(default_factory=list)
    accel: list[float] = field(default_factory=list)
    jerk: list[float] = field(default_factory=list)
    locked: list[bool] = field(default_factory=list)
    held: list[bool] = field(default_factory=list)

    def array(self, name: str) -> Array:
        """One signal as a float array (SI, see the class docstring)."""
        return np.asarray(getattr(self, name), dtype=float)


def record_states(par: PlantParams, out: Samples, t: Array, Y: Array, locked: bool, s: float) -> None:
    """Append the signals of the states Y (one column per time of t [s]) to ``out``.

    Vectorised over the columns; the car's jerk is d/dt of its acceleration, from the right-hand
    side: (k (w_g - w_v) + beta (dw_g/dt - dw_v/dt)) / J_v wheel_radius / ratio [m/s^3].
    """
    if locked:
        w_e = w_g = Y[L_WC]
        w_v, th, ge, act, imp = Y[L_WV], Y[L_TH], Y[L_GE], Y[L_A], Y[L_IMP]
        ts = par.k * th + par.beta * (w_g - w_v)
        dw_g = (ge - ts) / (par.J_e + par.J_g)
        gc = (par.J_g * ge + par.J_e * ts) / (par.J_e + par.J_g)
    else:
        w_e, w_g = Y[S_WE], Y[S_WG]
        w_v, th, ge, act, imp = Y[S_WV], Y[S_TH], Y[S_GE], Y[S_A], Y[S_IMP]
        ts = par.k * th + par.beta * (w_g - w_v)
        gc = s * par.friction_scale * Y[S_A]
        dw_g = (gc - ts) / par.J_g
    held = (w_v <= 0.0) & (ts < 0.0)
    dw_v = np.where(held, 0.0, ts / par.J_v)
    ddw_v = np.where(held, 0.0, (par.k * (w_g - w_v) + par.beta * (dw_g - dw_v)) / par.J_v)
    out.t.extend(t.tolist())
    out.w_e.extend(w_e.tolist())
    out.w_g.extend(w_g.tolist())
    out.w_v.extend(w_v.tolist())
    out.theta.extend(th.tolist())
    out.gamma_e.extend(ge.tolist())
    out.gamma_c.extend(np.broadcast_to(gc, t.shape).tolist())
    out.actuator.extend(act.tolist())
    out.impulse.extend(imp.tolist())
    out.accel.extend((dw_v * par.car_per_shaft).tolist())
    out.jerk.extend((ddw_v * par.car_per_shaft).tolist())
    out.locked.extend([locked] * len(t))
    out.held.extend((held & (t > 0.0)).tolist())


def record_state(par: PlantParams, out: Samples, t: float, y: Array, locked: bool, s: float) -> None:
    """Append the signals of one state y at time t [s] to ``out``."""
    record_states(par, out, np.array([t]), y.reshape(-1, 1), locked, s)


# --------------------------------------------------------------------------- the plant with events


class _Event:
    """A solve_ivp event: g(t, y) with the attributes solve_ivp reads (terminal, direction)."""

    def __init__(self, fun: Callable[[float, Array], float], terminal: bool, direction: float) -> None:
        self.fun = fun
        self.terminal = terminal
        self.direction = direction

    def __call__(self, t: float, y: Array) -> float:
        return float(self.fun(t, y))


@dataclass
class LockEvent:
    """A plant lock-up: instant [s], dy1/dt of the slipping model there [rad/s^2], holding torque and capacity [N m]."""

    t: float
    dy1_dt: float
    hold_torque: float
    capacity: float


class IndependentPlant:
    """Engine, dry clutch, shaft and car of eq. (1) with stick-slip, integrated by solve_ivp with events."""

    def __init__(self, par: PlantParams) -> None:
        self.par = par
        self.t = 0.0
        # Car at rest, clutch open, engine at idle with the torque that balances it (0 N m, open clutch).
        self.y: Array = np.array([par.idle_speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=float)
        self.locked = False
        self.s = 1.0
        self.stalled = False
        self.tdc_register = par.idle_speed  # engine speed written at the last top dead centre [rad/s]
        self.tdc_count = 0  # top dead centres passed (t = 0 is number 0)
        self.locks: list[LockEvent] = []
        self.breakaways: list[float] = []
        self.slip_reversals: list[float] = []
        self.samples = Samples()
        record_state(par, self.samples, 0.0, self.y, False, 1.0)

    # ----------------------------------------------------------------- accessors

    @property
    def engine_speed(self) -> float:
        """w_e [rad/s]."""
        return float(self.y[L_WC] if self.locked else self.y[S_WE])

    @property
    def gearbox_speed(self) -> float:
        """w_g [rad/s] (the disc side; w_c when locked)."""
        return float(self.y[L_WC] if self.locked else self.y[S_WG])

    @property
    def engine_torque(self) -> float:
        """Gamma_e [N m]."""
        return float(self.y[L_GE] if self.locked else self.y[S_GE])

    # ----------------------------------------------------------------- integration

    def _tdc(self, y_phi: float, t: float, w_e: float) -> None:
        n = round(y_phi / (2.0 * math.pi))
        if n > self.tdc_count:
            self.tdc_count = n
            self.tdc_register = w_e

    def _model(self, clutch_cmd: float, request: float) -> tuple[Callable[[float, Array], Array], list[_Event]]:
        """Right-hand side and events of the current mode: [slip or break-away, stall, top dead centre]."""
        par = self.par
        if self.locked:
            def locked_fun(_t: float, y: Array) -> Array:
                return locked_rhs(par, y, clutch_cmd, request)
            return locked_fun, [
                _Event(lambda _t, y: capacity(par, y[L_A]) - abs(holding_torque(par, y)), True, -1.0),
                _Event(lambda _t, y: y[L_WC] - par.stall_speed, True, -1.0),
                _Event(lambda _t, y: math.sin(0.5 * y[L_PHI]), False, 0.0),
            ]
        s = self.s

        def slip_fun(_t: float, y: Array) -> Array:
            return slip_rhs(par, y, s, clutch_cmd, request)
        return slip_fun, [
            _Event(lambda _t, y: y[S_WE] - y[S_WG], True, -s),
            _Event(lambda _t, y: y[S_WE] - par.stall_speed, True, -1.0),
            _Event(lambda _t, y: math.sin(0.5 * y[S_PHI]), False, 0.0),
        ]

    def advance(self, t1: float, clutch_cmd: float, request: float) -> None:
        """Integrate to t1 [s] with the clutch command and engine request [N m] held."""
        par = self.par
        guard = 0
        while self.t < t1 - TIME_EPS and not self.stalled:
            guard += 1
            if guard > 200:
                raise RuntimeError(f"mode switching does not progress at t = {self.t:.6f} s")
            fun, events = self._model(clutch_cmd, request)
            i_we, i_phi = (L_WC, L_PHI) if self.locked else (S_WE, S_PHI)
            sol = solve_ivp(fun, (self.t, t1), self.y, method="DOP853", rtol=RTOL, atol=ATOL,
                            events=events, dense_output=True)
            if sol.status < 0:
                raise RuntimeError(f"solve_ivp failed at t = {self.t:.6f} s: {sol.message}")
            t_end = float(sol.t[-1])
            y_end = np.asarray(sol.y[:, -1], dtype=float)
            if sol.t_events is None or sol.y_events is None or sol.sol is None:
                raise RuntimeError("solve_ivp returned no events or dense output")
            # Top dead centres (non-terminal events), in time order.
            for te, ye in zip(sol.t_events[2], sol.y_events[2], strict=True):
                self._tdc(float(ye[i_phi]), float(te), float(ye[i_we]))
            # Dense samples of this piece (the end point included).
            n = max(1, math.ceil((t_end - self.t) / SAMPLE_DT))
            times = np.linspace(self.t, t_end, n + 1)[1:]
            record_states(par, self.samples, times, np.asarray(sol.sol(times), dtype=float), self.locked, self.s)
            self.t, self.y = t_end, y_end
            if sol.status == 1:
                if len(sol.t_events[1]):
                    self.stalled = True
                elif self.locked:
                    # Break-away: the holding torque exceeds the static capacity.
                    hold = holding_torque(par, self.y)
                    self.breakaways.append(self.t)
                    self.y = locked_to_slip(self.y)
                    self.locked = False
                    self.s = 1.0 if hold > 0.0 else -1.0
                else:
                    hold = holding_torque_of_slip_state(par, self.y)
                    cap = capacity(par, float(self.y[S_A]))
                    if abs(hold) <= cap:
                        dy = slip_rhs(par, self.y, self.s, clutch_cmd, request)
                        self.locks.append(LockEvent(self.t, float(dy[S_WE] - dy[S_WG]), hold, cap))
                        self.y = slip_to_locked(par, self.y)
                        self.locked = True
                    else:
                        self.slip_reversals.append(self.t)
                        self.s = -self.s
                record_state(par, self.samples, self.t, self.y, self.locked, self.s)


# --------------------------------------------------------------------------- CAN


@dataclass(frozen=True)
class Frame:
    """An engine frame: broadcast [s], reception [s], speed register [rad/s], alive counter (0..15)."""

    t_broadcast: float
    t_receive: float
    speed: float
    counter: int


@dataclass
class CanBus:
    """Engine ECU -> gearbox unit: periodic frames of the TDC speed register, delayed; torque read at reception.

    ``period``, ``delay`` and ``torque_delay`` [s] as in [can]; the gearbox unit's held values
    start at the idle speed [rad/s], 0 N m and counter 0.
    """

    period: float
    delay: float
    torque_delay: float
    speed: float
    torque: float = 0.0
    counter: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    pending: list[Frame] = field(default_factory=list)

    def broadcast(self, t: float, register: float) -> None:
        """The ECU sends frame number ``frames_sent`` at t [s] with the speed register [rad/s]."""
        self.frames_sent += 1
        self.pending.append(Frame(t, t + self.delay, register, self.frames_sent % 16))

    def deliver(self, t: float, torque_at: Callable[[float], float]) -> None:
        """Frames due by t [s] reach the unit; ``torque_at(t)`` gives the true engine torque [N m] at t."""
        while self.pending and self.pending[0].t_receive <= t + TIME_EPS:
            f = self.pending.pop(0)
            self.speed, self.counter = f.speed, f.counter
            self.torque = float(torque_at(f.t_receive - self.torque_delay))
            self.frames_received += 1


# --------------------------------------------------------------------------- closed loop


class StepController(Protocol):
    """What the driver needs of gen.sim.hil's controllers."""

    outputs: dict[str, Array]

    def reset(self, n_cars: int) -> None: ...

    def step(self, pedal: Array, engine_speed_can: Array, engine_torque_can: Array, gearbox_speed: Array,
             engine_frame_counter: Array) -> tuple[Array, Array, Array]: ...


def pedal_profile(t: float, level: float) -> float:
    """Pedal position [1] at t [s]: 0 until 0.1 s, linear to ``level`` at 0.2 s, then held."""
    if t <= 0.1:
        return 0.0
    if t >= 0.2:
        return level
    return level * (t - 0.1) / 0.1


@dataclass
class TaskRecord:
    """Per controller task: time [s], inputs (pedal [1], CAN speed [rad/s], CAN torque [N m], gearbox
    speed [rad/s], counter), commands [N m], phase and the firmware's other outputs (physical units)."""

    t: list[float] = field(default_factory=list)
    pedal: list[float] = field(default_factory=list)
    speed_can: list[float] = field(default_factory=list)
    torque_can: list[float] = field(default_factory=list)
    gearbox_speed: list[float] = field(default_factory=list)
    counter: list[int] = field(default_factory=list)
    clutch_cmd: list[float] = field(default_factory=list)
    engine_cmd: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    request_active: list[float] = field(default_factory=list)
    speed_pred: list[float] = field(default_factory=list)
    clutch_est: list[float] = field(default_factory=list)
    slip_ref: list[float] = field(default_factory=list)


@dataclass
class LaunchResult:
    """One launch on the independent plant; times [s], speeds [rad/s], dy1/dt [rad/s^2], jerk [m/s^3]."""

    pedal: float
    t_lock: float | None
    dy1_dt_lock: float | None
    phases: tuple[int, ...]
    min_engine_speed: float
    peak_jerk: float
    peak_jerk_after_lock: float | None
    stalled: bool
    t_phase3: float | None
    t_activation: float | None
    predicted_sync: float | None
    locks: list[LockEvent]
    breakaways: list[float]
    slip_reversals: list[float]
    samples: Samples
    tasks: TaskRecord
    frames_received: int
    t_end: float


def _compress(values: list[int]) -> tuple[int, ...]:
    out: list[int] = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return tuple(out)


def run_launch(veh: Vehicle, controller: StepController, pedal_level: float, t_min: float = 3.0,
               after_lock: float = 1.0, t_max: float = 5.0, par: PlantParams | None = None,
               torque_delay: float | None = None, tdc_sampling: bool = True) -> LaunchResult:
    """Launch the car at ``pedal_level`` [1] on the independent plant.

    Runs at least ``t_min`` [s] and on to ``after_lock`` [s] after the plant's first lock-up; without a
    lock-up, to ``t_max`` [s]; never past ``t_max`` nor past a stall. ``torque_delay`` [s] overrides
    [can] torque_delay (the age of the torque estimate at reception; can.delay: sampled at broadcast).
    ``tdc_sampling`` False broadcasts the instantaneous engine speed instead of the register written
    at the last top dead centre (a diagnostic, not the specified ECU).
    """
    par = par if par is not None else PlantParams.from_vehicle(veh)
    plant = IndependentPlant(par)
    bus = CanBus(period=veh.can.period, delay=veh.can.delay,
                 torque_delay=veh.can.torque_delay if torque_delay is None else torque_delay, speed=par.idle_speed)
    controller.reset(1)
    task_dt = veh.controller.period
    rec = TaskRecord()
    clutch_cmd = engine_cmd = 0.0
    k_task = j_frame = 0

    def torque_at(t: float) -> float:
        if abs(t - plant.t) <= TIME_EPS:
            return plant.engine_torque
        return float(np.interp(t, plant.samples.t, plant.samples.gamma_e))

    def t_stop() -> float:
        if plant.locks:
            return min(t_max, max(t_min, plant.locks[0].t + after_lock))
        return t_max

    while not plant.stalled and plant.t < t_stop() - TIME_EPS:
        t = plant.t
        t_task, t_frame = k_task * task_dt, j_frame * bus.period
        if abs(t_frame - t) <= TIME_EPS:
            bus.broadcast(t, plant.tdc_register if tdc_sampling else plant.engine_speed)
            j_frame += 1
        bus.deliver(t, torque_at)
        if abs(t_task - t) <= TIME_EPS:
            pedal = pedal_profile(t, pedal_level)
            w_g = plant.gearbox_speed
            one = np.ones(1)
            c, e, ph = controller.step(one * pedal, one * bus.speed, one * bus.torque, one * w_g,
                                       one * bus.counter)
            clutch_cmd, engine_cmd = float(c[0]), float(e[0])
            o = controller.outputs
            rec.t.append(t)
            rec.pedal.append(pedal)
            rec.speed_can.append(bus.speed)
            rec.torque_can.append(bus.torque)
            rec.gearbox_speed.append(w_g)
            rec.counter.append(bus.counter)
            rec.clutch_cmd.append(clutch_cmd)
            rec.engine_cmd.append(engine_cmd)
            rec.phase.append(int(ph[0]))
            rec.request_active.append(float(o["engine_torque_request_active"][0]))
            rec.speed_pred.append(float(o["engine_speed_pred"][0]))
            rec.clutch_est.append(float(o["clutch_torque_est"][0]))
            rec.slip_ref.append(float(o["slip_ref"][0]))
            k_task += 1
        t_next = min(k_task * task_dt, j_frame * bus.period, t_stop())
        plant.advance(t_next, clutch_cmd, engine_cmd)

    smp = plant.samples
    jerk = smp.array("jerk")
    ts = smp.array("t")
    t_lock = plant.locks[0].t if plant.locks else None
    after = None
    if t_lock is not None:
        window = (ts >= t_lock) & (ts <= t_lock + after_lock)
        after = float(np.max(np.abs(jerk[window]))) if window.any() else None
    t_phase3 = next((tt for tt, ph in zip(rec.t, rec.phase, strict=True) if ph == Phase.LOCKED), None)
    t_switch = next((tt for tt, ph in zip(rec.t, rec.phase, strict=True) if ph == Phase.OPTIMAL), None)
    # The trajectory's t = 0 is the task after the switch to phase 2; it plans lock-up a horizon later.
    t_activation = None if t_switch is None else t_switch + task_dt
    predicted = None if t_activation is None else t_activation + veh.optimal.horizon
    return LaunchResult(
        pedal=pedal_level, t_lock=t_lock, dy1_dt_lock=plant.locks[0].dy1_dt if plant.locks else None,
        phases=_compress(rec.phase), min_engine_speed=float(np.min(smp.array("w_e"))),
        peak_jerk=float(np.max(np.abs(jerk))), peak_jerk_after_lock=after, stalled=plant.stalled,
        t_phase3=t_phase3, t_activation=t_activation, predicted_sync=predicted, locks=plant.locks,
        breakaways=plant.breakaways, slip_reversals=plant.slip_reversals,
        samples=smp, tasks=rec, frames_received=bus.frames_received, t_end=plant.t)


def generated_controller(veh: Vehicle) -> StepController:
    """The firmware's C generated for ``veh``, compiled and wrapped by gen.sim.hil.controller_for (for the
    reference car it is the committed firmware/: tests/codegen's staleness test keeps them equal)."""
    from gen.sim.hil import controller_for

    controller, _fw = controller_for(veh, "c")
    return controller


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def table(results: list[LaunchResult]) -> str:
    """Markdown table of launches: lock-up [s], dy1/dt there [rad/s^2], lowest engine speed [rad/s], peak jerk
    in the second after lock-up and over the whole launch [m/s^3], phases, and lock-up minus the planned
    t_0 + horizon [s]."""
    rows = ["| pedal | lock-up [s] | dy1/dt at lock-up [rad/s^2] | min w_e [rad/s] | peak jerk 1 s after lock-up "
            "[m/s^3] | peak jerk over the launch [m/s^3] | phases | lock-up - (t_0 + horizon) [s] |",
            "|" + " --- |" * 8]
    for r in results:
        sync = None if r.t_lock is None or r.predicted_sync is None else r.t_lock - r.predicted_sync
        rows.append(f"| {r.pedal * 100:.0f} % | {_f(r.t_lock, '.3f')} | {_f(r.dy1_dt_lock, '.1f')} "
                    f"| {r.min_engine_speed:.1f} | {_f(r.peak_jerk_after_lock, '.2f')} | {r.peak_jerk:.2f} "
                    f"| {', '.join(map(str, r.phases))} | {_f(sync, '+.3f')} |")
    return "\n".join(rows)


if __name__ == "__main__":  # cd tests && ../.venv/bin/python -m helpers.independent_plant
    from gen.config import load_vehicle

    _veh = load_vehicle()
    _ctl = generated_controller(_veh)
    print(table([run_launch(_veh, _ctl, level) for level in (0.2, 0.4, 0.6, 0.8, 1.0)]))
