"""Host-in-the-loop controllers: the generated C through cffi, the float reference and its friction variant.

Both implement :class:`gen.sim.simulate.Controller` for a fleet of cars. The C one
quantises every input exactly as ``interface.json`` says (round to the nearest
raw value, saturate to [raw_min, raw_max]) and converts the raw outputs back
with their lsb; one batched C call steps every car.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from pathlib import Path
from typing import cast

import numpy as np

from gen.codegen import layout
from gen.codegen.firmware import Firmware, generate
from gen.codegen.layout import Phase
from gen.codegen.spectypes import Signal, Spec
from gen.config import Vehicle
from gen.errors import UserError
from gen.offline.design import ControllerDesign
from gen.offline.tables import Tables
from gen.output import write_tree_atomic
from gen.twins.build import load
from gen.twins.friction import FrictionController
from gen.twins.reference import ReferenceController

INPUTS = tuple(s.name for s in layout.INPUTS)
#: The numpy type of each C integer type of the interface.
NP_TYPES: dict[str, type[np.generic]] = {"int16_t": np.int16, "uint8_t": np.uint8, "uint16_t": np.uint16}


def quantise_input(sig: Signal, value: np.ndarray) -> np.ndarray:
    """Physical value to raw, rounded to nearest, saturated to the declared raw range."""
    raw = np.rint((np.asarray(value, dtype=float) - sig["offset"]) / sig["lsb"])
    return cast(np.ndarray, np.clip(np.nan_to_num(raw), sig["raw_min"], sig["raw_max"]).astype(np.int64))


class _FleetHooks:
    """What the simulator reads after every task: all outputs, y1*(t) and the activation time."""

    period: float
    steps: int
    t_activation: np.ndarray
    y1_ref: np.ndarray
    outputs: dict[str, np.ndarray]

    def _record(self, phys: dict[str, np.ndarray],
                phase: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.outputs = phys
        just = (phase == Phase.OPTIMAL) & np.isnan(self.t_activation)
        # The switch happens in this period; the trajectory's t = 0 is the next one.
        self.t_activation[just] = (self.steps + 1) * self.period
        # y1*(t) exists from t_0 on: the switch period itself carries no trajectory sample (its slip_ref
        # output is 0, which is not a reference and must not enter the tracking error).
        started = (phase == Phase.OPTIMAL) & (self.steps * self.period >= self.t_activation - 0.5 * self.period)
        self.y1_ref = np.where(started, phys["slip_ref"], np.nan)
        self.steps += 1
        return phys["clutch_torque_cmd"], phys["engine_torque_cmd"], phase


class CController(_FleetHooks):
    """The generated clutch_ctrl_step, one instance per car, stepped in one batched call."""

    def __init__(self, fw_dir: str | Path, spec: Spec, build_dir: str | Path | None = None) -> None:
        self.fw_dir = Path(fw_dir)
        self.ffi, self.lib = load(fw_dir, build_dir=build_dir)
        self.spec = spec
        self.sig = {s["name"]: s for s in spec["inputs"] + spec["outputs"]}
        self.period = float(spec["period_s"])
        self.n = 0
        self.reset(1)

    def reset(self, n_cars: int) -> None:
        """Fresh instances (clutch_ctrl_init) for n_cars cars."""
        ffi = self.ffi
        self.n = n_cars
        self.c = ffi.new("clutch_ctrl_t[]", n_cars)
        self.inp = ffi.new("clutch_ctrl_in_t[]", n_cars)
        self.out = ffi.new("clutch_ctrl_out_t[]", n_cars)
        for i in range(n_cars):
            self.lib.clutch_ctrl_init(self.c + i)
        in_dtype = self._dtype("clutch_ctrl_in_t", [(name, NP_TYPES[self.sig[name]["ctype"]]) for name in INPUTS])
        out_names = [s["name"] for s in self.spec["outputs"]]
        out_dtype = self._dtype("clutch_ctrl_out_t", [(name, NP_TYPES[self.sig[name]["ctype"]]) for name in out_names])
        if [s["name"] for s in self.spec["inputs"]] != list(INPUTS):
            raise UserError(str(self.fw_dir / "clutch_ctrl.h"), "clutch_ctrl_in_t",
                            f"expected the inputs {', '.join(INPUTS)}, got "
                            f"{', '.join(s['name'] for s in self.spec['inputs'])}")
        self.in_view = np.frombuffer(ffi.buffer(self.inp), dtype=in_dtype)
        self.out_view = np.frombuffer(ffi.buffer(self.out), dtype=out_dtype)
        self.steps = 0
        self.t_activation = np.full(n_cars, np.nan)
        self.y1_ref = np.full(n_cars, np.nan)
        self.outputs: dict[str, np.ndarray] = {}
        self.inputs: dict[str, np.ndarray] = {}

    def _dtype(self, struct: str, fields: list[tuple[str, type[np.generic]]]) -> np.dtype[np.void]:
        """The numpy view of a C struct: its members at the offsets cffi reports."""
        return np.dtype({"names": [f[0] for f in fields], "formats": [f[1] for f in fields],
                         "offsets": [self.ffi.offsetof(struct, f[0]) for f in fields],
                         "itemsize": self.ffi.sizeof(struct)})

    def abort(self, cars: np.ndarray | None = None) -> None:
        """clutch_ctrl_abort on every car, or on the cars of the boolean mask ``cars``."""
        for i in range(self.n):
            if cars is None or bool(cars[i]):
                self.lib.clutch_ctrl_abort(self.c + i)

    def observer_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Every car's observer state after the last step: (omega_hat(t - tau_0) [rad/s], Gamma_c_hat [N m]).

        Read from the C struct (``obs.omega_hat`` in the speed format, ``obs.gamma_c_hat`` in the
        torque format of ``spec["fmt"]``).
        """
        fs, ft = self.spec["fmt"]["speed"]["frac"], self.spec["fmt"]["torque"]["frac"]
        w = np.array([self.c[i].obs.omega_hat for i in range(self.n)], dtype=float) * 2.0**-fs
        g = np.array([self.c[i].obs.gamma_c_hat for i in range(self.n)], dtype=float) * 2.0**-ft
        return w, g

    def step(self, pedal: np.ndarray, engine_speed_can: np.ndarray, engine_torque_can: np.ndarray,
             gearbox_speed: np.ndarray, engine_frame_counter: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One period for every car: physical inputs in, physical commands and phase out.

        Afterwards ``inputs`` holds the physical values of the quantised inputs the C saw.
        """
        values = (pedal, engine_speed_can, engine_torque_can, gearbox_speed, engine_frame_counter)
        for name, value in zip(INPUTS, values, strict=True):
            self.in_view[name] = quantise_input(self.sig[name], np.broadcast_to(value, (self.n,)))
        self.inputs = {name: self.in_view[name].astype(float) * self.sig[name]["lsb"] + self.sig[name]["offset"]
                       for name in INPUTS}
        self.lib.clutch_ctrl_step_batch(self.n, self.c, self.inp, self.out)
        phys = {name: self.out_view[name].astype(float) * self.sig[name]["lsb"] + self.sig[name]["offset"]
                for name in self.out_view.dtype.names or ()}
        return self._record(phys, self.out_view["phase"].astype(np.int64))


class PythonController(_FleetHooks):
    """The float reference controller (gen.twins.reference), one instance per car."""

    def __init__(self, veh: Vehicle, tables: Tables, design: ControllerDesign) -> None:
        self.veh, self.tables, self.design = veh, tables, design
        self.period = design.period
        self.reset(1)

    def reset(self, n_cars: int) -> None:
        """Fresh float controllers for n_cars cars."""
        self.n = n_cars
        # The float form of the vehicle file's controller.strategy.
        kind = FrictionController if self.design.strategy == "tdc" else ReferenceController
        self.cars = [kind(self.veh, self.tables, self.design) for _ in range(n_cars)]
        self.steps = 0
        self.t_activation = np.full(n_cars, np.nan)
        self.y1_ref = np.full(n_cars, np.nan)
        self.outputs: dict[str, np.ndarray] = {}

    def abort(self, cars: np.ndarray | None = None) -> None:
        """clutch_ctrl_abort on every car, or on the cars of the boolean mask ``cars``."""
        for i, car in enumerate(self.cars):
            if cars is None or bool(cars[i]):
                car.abort()

    def step(self, pedal: np.ndarray, engine_speed_can: np.ndarray, engine_torque_can: np.ndarray,
             gearbox_speed: np.ndarray, engine_frame_counter: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One period for every car."""
        args = [np.broadcast_to(np.asarray(v, dtype=float), (self.n,))
                for v in (pedal, engine_speed_can, engine_torque_can, gearbox_speed, engine_frame_counter)]
        outs = [car.step(*(float(a[i]) for a in args)) for i, car in enumerate(self.cars)]
        phys = {k: np.array([o[k] for o in outs], dtype=float) for k in outs[0]}
        return self._record(phys, phys["phase"].astype(np.int64))


#: Where :func:`controller_for` keeps generated firmware folders (one per content hash).
FIRMWARE_CACHE = Path(tempfile.gettempdir()) / "clutchgen-fw"


def firmware_dir(files: dict[str, bytes], cache_dir: str | Path | None = None) -> Path:
    """A folder holding exactly ``files``, reused when a folder of the same content exists.

    The folder name is the SHA-256 of the files (names and bytes), so two vehicles never
    share one and an unchanged firmware is neither rewritten nor (by gen.twins.build) recompiled.
    """
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    root = Path(cache_dir) if cache_dir is not None else FIRMWARE_CACHE
    root.mkdir(parents=True, exist_ok=True)
    path = root / h.hexdigest()[:16]
    if not path.is_dir():
        # Staged in a folder of this process's own and renamed in one step: a process sharing the
        # cache sees no folder or a whole one. When another wrote it meanwhile, theirs is kept
        # (the same content, by its name) and ours dropped.
        stage = Path(tempfile.mkdtemp(prefix=f".{path.name}-", dir=root))
        try:
            write_tree_atomic(stage / "firmware", files)
            try:
                (stage / "firmware").rename(path)
            except OSError:
                if not path.is_dir():
                    raise
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return path


def controller_for(veh: Vehicle, kind: str = "c", fw: Firmware | None = None,
                   cache_dir: str | Path | None = None) -> tuple[CController | PythonController, Firmware]:
    """The optimal controller of a vehicle: ``"c"`` (generated, compiled, cached) or ``"python"`` (float),
    each of the vehicle file's ``controller.strategy``.

    Generates the firmware (the QP sweep, well under a second for the reference grid) unless
    ``fw`` is given; the C is compiled once per firmware content (gen.twins.build's cache).
    """
    fw = fw if fw is not None else generate(veh)
    if kind == "python":
        return PythonController(fw.vehicle, fw.tables, fw.design), fw
    if kind != "c":
        raise ValueError(f"controller kind {kind!r}: expected 'c' or 'python'")
    path = firmware_dir(fw.files, cache_dir)
    build = None if cache_dir is None else Path(cache_dir) / "build"
    return CController(path, fw.spec, build_dir=build), fw
