"""The FMI 2.0 co-simulation FMU of the generated C (issue 13).

Checked with fmpy, an independent FMI implementation: the archive validates, fmpy
simulates it with input signals, and its outputs equal the cffi build's on the same
physical inputs, step by step, bit for bit. The conversion rule (round to nearest,
ties to even, saturate) is checked against Python's own integer rounding.
"""

from __future__ import annotations

import ctypes
import json
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)
from fmpy.validation import validate_fmu
from helpers.fwfixtures import Built

from gen.interop.fmu import build_fmu
from gen.sim.hil import INPUTS, CController
from gen.sim.simulate import run_scenario

pytestmark = pytest.mark.slow

FMI_ERROR, FMI_WARNING, FMI_OK = 3, 1, 0
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fmu_path(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fmu") / "clutch_ctrl.fmu"
    path.write_bytes(build_fmu(fw_default.fw.files))
    return path


@pytest.fixture(scope="module")
def unzipped(fmu_path: Path) -> Path:
    return Path(extract(str(fmu_path)))


@pytest.fixture(scope="module")
def interface(fw_default: Built) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(fw_default.fw.files["interface.json"])
    return doc


@pytest.fixture(scope="module")
def launch_inputs(fw_default: Built) -> dict[str, np.ndarray]:
    """A closed-loop launch of the C (pedal 60 %), its inputs sampled at every controller task, unquantised."""
    ctrl = CController(fw_default.path, fw_default.spec)
    res = run_scenario(ctrl, fw_default.fw.vehicle, "nominal_p60", record=True, duration=2.5)
    assert res.trace is not None
    task = round(fw_default.fw.vehicle.controller.period / fw_default.fw.vehicle.plant.step)
    car = res.trace.car(0)
    return {"pedal": car["pedal"][::task], "engine_speed_can": car["engine_speed_can"][::task],
            "engine_torque_can": car["engine_torque_can"][::task], "gearbox_speed": car["omega_g"][::task],
            "engine_frame_counter": car["engine_frame_counter"][::task]}


def cffi_outputs(fw: Built, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The cffi build stepped on ``inputs``: every output after each step, physical."""
    ctrl = CController(fw.path, fw.spec)
    ctrl.reset(1)
    n = len(inputs["pedal"])
    rows = []
    for k in range(n):
        ctrl.step(*(np.array([inputs[name][k]]) for name in INPUTS))
        rows.append({name: float(v[0]) for name, v in ctrl.outputs.items()})
    return {name: np.array([r[name] for r in rows]) for name in rows[0]}


class Slave:
    """One FMU instance driven directly, with its logger's messages collected."""

    def __init__(self, unzipped: Path, name: str = "car") -> None:
        md = read_model_description(str(unzipped))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def log(env: Any, inst: Any, status: int, category: Any, message: bytes) -> None:
            self.messages.append((status, message.decode()))

        self._cb = fmi2CallbackFunctions()
        self._keep = fmi2CallbackLoggerTYPE(log)
        self._cb.logger = self._keep
        libc = ctypes.CDLL(None)
        libc.calloc.restype = ctypes.c_void_p
        libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
        libc.free.argtypes = [ctypes.c_void_p]
        self._alloc = fmi2CallbackAllocateMemoryTYPE(lambda n, s: libc.calloc(n, s))
        self._free = fmi2CallbackFreeMemoryTYPE(lambda p: libc.free(p))
        self._cb.allocateMemory = self._alloc
        self._cb.freeMemory = self._free
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipped),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self._cb)
        self.start()

    def start(self) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0
        self.k = 0

    def set(self, name: str, value: float) -> int:
        """fmi2SetReal / fmi2SetInteger of one input; the status, without fmpy's exception on errors."""
        vr = (fmi2ValueReference * 1)(self.vr[name])
        return self._raw("fmi2SetReal" if self.types[name] == "Real" else "fmi2SetInteger", vr, value)

    def _raw(self, fname: str, vr: Any, value: float) -> int:
        f = self.fmu._functions[fname]
        if fname == "fmi2SetReal":
            return int(f(self.fmu.component, vr, 1, (fmi2Real * 1)(value)))
        return int(f(self.fmu.component, vr, 1, (ctypes.c_int * 1)(int(value))))

    def get(self, name: str) -> float:
        if self.types[name] == "Real":
            return float(self.fmu.getReal([self.vr[name]])[0])
        return float(self.fmu.getInteger([self.vr[name]])[0])

    def step(self, period: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.k * period, communicationStepSize=period)
        self.k += 1

    def do_step_status(self, t: float, h: float) -> int:
        return int(self.fmu._functions["fmi2DoStep"](self.fmu.component, t, h, 1))

    def close(self) -> None:
        self.fmu.freeInstance()


def run_slave(s: Slave, inputs: dict[str, np.ndarray], outputs: list[str], period: float) -> dict[str, np.ndarray]:
    n = len(next(iter(inputs.values())))
    rows: dict[str, list[float]] = {name: [] for name in outputs}
    for k in range(n):
        for name, v in inputs.items():
            assert s.set(name, float(v[k])) in (FMI_OK, FMI_WARNING)
        s.step(period)
        for name in outputs:
            rows[name].append(s.get(name))
    return {name: np.array(v) for name, v in rows.items()}


def test_validates_and_declares_the_interface(fmu_path: Path, interface: dict[str, Any], fw_default: Built) -> None:
    assert validate_fmu(str(fmu_path)) == []
    md = read_model_description(str(fmu_path))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    assert float(md.defaultExperiment.stepSize) == interface["period_s"]
    assert not md.coSimulation.canHandleVariableCommunicationStepSize
    sigs = interface["inputs"] + interface["outputs"]
    assert [v.name for v in md.modelVariables] == [s["name"] for s in sigs]
    # SI base units of the physical quantities, written out here from their definitions.
    si = {"rad/s": {"rad": 1, "s": -1}, "N m": {"kg": 1, "m": 2, "s": -2}, "1": {}}
    units = {u.name: u for u in md.unitDefinitions}
    for v, s in zip(md.modelVariables, sigs, strict=True):
        assert v.causality == ("input" if s in interface["inputs"] else "output")
        assert v.description and s["doc"] in v.description
        if s["lsb"] == 1 and s["offset"] == 0:
            assert v.type == "Integer"
            assert (int(v.min), int(v.max)) == (s["raw_min"], s["raw_max"])
        else:
            assert v.type == "Real" and v.unit == s["unit"]
            assert float(v.min) == s["min"] and float(v.max) == s["max"]
            base = units[s["unit"]].baseUnit
            got = {k: getattr(base, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad") if getattr(base, k)}
            assert got == si[s["unit"]]
    assert any(v.type == "Integer" and v.name == "phase" for v in md.modelVariables)


def test_archive_holds_the_unchanged_sources_and_a_binary(fmu_path: Path, fw_default: Built) -> None:
    with zipfile.ZipFile(fmu_path) as zf:
        names = set(zf.namelist())
        for name, data in fw_default.fw.files.items():
            if name.endswith((".c", ".h")):
                assert zf.read(f"sources/{name}") == data
        assert "sources/fmu_clutch.c" in names and "binaries/linux64/clutch_ctrl.so" in names
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        # The FMI headers come from fmpy at build time; neither the archive nor the repository copies them.
        assert not any(n.rsplit("/", 1)[-1].startswith("fmi2") for n in names)
    copies = [p for folder in ("gen", "templates", "tests", "firmware") for p in (REPO / folder).rglob("fmi2*.h")]
    assert copies == []


def test_byte_identical_on_two_runs(fw_default: Built, fmu_path: Path) -> None:
    assert build_fmu(fw_default.fw.files) == fmu_path.read_bytes()


def test_fmpy_simulation_equals_the_cffi_build_bit_for_bit(fmu_path: Path, fw_default: Built,
                                                           interface: dict[str, Any],
                                                           launch_inputs: dict[str, np.ndarray]) -> None:
    period = interface["period_s"]
    n = len(launch_inputs["pedal"])
    names = [s["name"] for s in interface["inputs"]]
    assert set(names) == set(launch_inputs)
    signals = np.zeros(n, dtype=[("time", np.float64)] + [(name, np.float64) for name in names])
    signals["time"] = np.arange(n) * period
    for name in names:
        signals[name] = launch_inputs[name]
    outputs = [s["name"] for s in interface["outputs"]]
    res = simulate_fmu(str(fmu_path), start_time=0.0, stop_time=(n - 1) * period + period, output_interval=period,
                       input=signals, output=outputs, fmi_type="CoSimulation")
    ref = cffi_outputs(fw_default, launch_inputs)
    assert set(ref["phase"]) >= {1, 2, 3}, "the launch must cover the open-loop, optimal and locked phases"
    # fmpy records the outputs before the first step, then after each one.
    assert len(res) == n + 1
    for name in outputs:
        got = np.asarray(res[name][1:], dtype=np.float64)
        np.testing.assert_array_equal(got, ref[name], err_msg=name)


def test_inputs_round_to_nearest_ties_to_even(unzipped: Path, interface: dict[str, Any]) -> None:
    s = Slave(unzipped)
    try:
        for sig in interface["inputs"]:
            lsb, lo, hi = sig["lsb"], sig["raw_min"], sig["raw_max"]
            if s.types[sig["name"]] == "Integer":  # the frame counter: whole numbers only, nothing to round
                for v in (lo, lo + 1, hi - 1, hi):
                    assert s.set(sig["name"], v) == FMI_OK and s.get(sig["name"]) == v
                continue
            for raw2 in (2 * lo + 1, 2 * lo + 3, 2 * lo + 2, 2 * hi - 1, 2 * hi - 3, 2 * lo + 7):
                x = raw2 / 2  # an exact tie when raw2 is odd
                assert s.set(sig["name"], x * lsb + sig["offset"]) == FMI_OK
                assert s.get(sig["name"]) == round(x) * lsb + sig["offset"], (sig["name"], x)
    finally:
        s.close()


def test_out_of_range_input_saturates_with_a_warning(unzipped: Path, interface: dict[str, Any]) -> None:
    s = Slave(unzipped)
    try:
        for sig in interface["inputs"]:
            if s.types[sig["name"]] == "Integer":  # fmi2Integer: no infinity, no NaN; past the range saturates
                for value, bound in ((sig["max"] + 10, sig["max"]), (sig["min"] - 10, sig["min"])):
                    s.messages.clear()
                    assert s.set(sig["name"], value) == FMI_WARNING and s.get(sig["name"]) == bound
                    assert s.messages and "saturated" in s.messages[-1][1] and sig["name"] in s.messages[-1][1]
                assert s.set(sig["name"], sig["min"]) == FMI_OK
                continue
            for value, bound in ((sig["max"] + 10 * sig["lsb"], sig["max"]), (sig["min"] - 10 * sig["lsb"], sig["min"]),
                                 (float("inf"), sig["max"]), (-1e300, sig["min"])):
                s.messages.clear()
                assert s.set(sig["name"], value) == FMI_WARNING
                assert s.get(sig["name"]) == bound
                assert s.messages and s.messages[-1][0] == FMI_WARNING and "saturated" in s.messages[-1][1]
                assert sig["name"] in s.messages[-1][1]
            s.messages.clear()
            assert s.set(sig["name"], float("nan")) == FMI_ERROR
            assert s.get(sig["name"]) == sig["min"], "a refused NaN leaves the input as it was"
            assert "NaN" in s.messages[-1][1]
    finally:
        s.close()


def test_wrong_step_size_is_an_error_through_the_logger(unzipped: Path, interface: dict[str, Any],
                                                         launch_inputs: dict[str, np.ndarray]) -> None:
    period = interface["period_s"]
    outputs = [o["name"] for o in interface["outputs"]]
    first = {k: v[:40] for k, v in launch_inputs.items()}
    ref = Slave(unzipped, "ref")
    s = Slave(unzipped, "wrong")
    try:
        for h in (2 * period, period / 2, 0.0, -period):
            s.messages.clear()
            assert s.do_step_status(0.0, h) == FMI_ERROR
            assert s.messages and s.messages[-1][0] == FMI_ERROR
            text = s.messages[-1][1]
            assert "communication step size" in text and "expected the controller period" in text
        with pytest.raises(FMICallException):
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=2 * period)
        # The refused steps did nothing: the instance still runs as a fresh one does.
        a, b = run_slave(s, first, outputs, period), run_slave(ref, first, outputs, period)
        for name in outputs:
            np.testing.assert_array_equal(a[name], b[name])
    finally:
        s.close()
        ref.close()


def test_two_instances_are_independent(unzipped: Path, fw_default: Built, interface: dict[str, Any],
                                       launch_inputs: dict[str, np.ndarray]) -> None:
    period = interface["period_s"]
    outputs = [o["name"] for o in interface["outputs"]]
    n = 200
    a_in = {k: v[:n] for k, v in launch_inputs.items()}
    b_in = {k: (np.full(n, 0.8) if k == "pedal" else v[:n] if k == "engine_frame_counter" else v[:n] * 0.9)
            for k, v in launch_inputs.items()}
    a, b = Slave(unzipped, "a"), Slave(unzipped, "b")
    try:
        rows_a: dict[str, list[float]] = {o: [] for o in outputs}
        rows_b: dict[str, list[float]] = {o: [] for o in outputs}
        for k in range(n):  # interleaved
            for s, ins, rows in ((a, a_in, rows_a), (b, b_in, rows_b)):
                for name, v in ins.items():
                    s.set(name, float(v[k]))
                s.step(period)
                for o in outputs:
                    rows[o].append(s.get(o))
    finally:
        a.close()
        b.close()
    ref_a, ref_b = cffi_outputs(fw_default, a_in), cffi_outputs(fw_default, b_in)
    for o in outputs:
        np.testing.assert_array_equal(np.array(rows_a[o]), ref_a[o], err_msg=o)
        np.testing.assert_array_equal(np.array(rows_b[o]), ref_b[o], err_msg=o)
    assert not np.array_equal(ref_a["clutch_torque_cmd"], ref_b["clutch_torque_cmd"])


def test_reset_and_terminate(unzipped: Path, interface: dict[str, Any], launch_inputs: dict[str, np.ndarray]) -> None:
    period = interface["period_s"]
    outputs = [o["name"] for o in interface["outputs"]]
    part = {k: v[:150] for k, v in launch_inputs.items()}
    s = Slave(unzipped)
    try:
        first = run_slave(s, part, outputs, period)
        assert max(first["phase"]) >= 1
        s.fmu.terminate()
        s.messages.clear()
        assert s.do_step_status(s.k * period, period) == FMI_ERROR and "step mode" in s.messages[-1][1]
        s.fmu.reset()
        # After fmi2Reset the outputs are back at their start values and a new run repeats the first.
        assert s.get("phase") == 0 and s.get("clutch_torque_cmd") == 0.0
        s.start()
        again = run_slave(s, part, outputs, period)
        for name in outputs:
            np.testing.assert_array_equal(again[name], first[name])
    finally:
        s.close()


def test_cli_reference_and_variant(tmp_path: Path) -> None:
    ref = (REPO / "gen" / "config" / "reference.toml").read_text()
    variant = ref.replace('name = "reference"', 'name = "variant"').replace(
        "period = 0.005", "period = 0.010") + "\n[fixedpoint]\nword_length = 32\n"
    (tmp_path / "variant.toml").write_text(variant)
    for vehicle, period in ((None, 0.005), (tmp_path / "variant.toml", 0.010)):
        out = tmp_path / f"{'ref' if vehicle is None else 'variant'}.fmu"
        cmd = [sys.executable, "-m", "gen.cli", "fmu", "--out", str(out), "--quiet"]
        if vehicle is not None:
            cmd += ["--vehicle", str(vehicle)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        assert validate_fmu(str(out)) == []
        md = read_model_description(str(out))
        assert float(md.defaultExperiment.stepSize) == period
        n = 40
        sig = np.zeros(n, dtype=[("time", np.float64), ("pedal", np.float64), ("engine_speed_can", np.float64),
                                 ("engine_torque_can", np.float64), ("gearbox_speed", np.float64),
                                 ("engine_frame_counter", np.int32)])
        sig["time"] = np.arange(n) * period
        sig["engine_frame_counter"] = np.arange(n) % 16  # a fresh frame every period: no CAN timeout
        sig["pedal"] = np.linspace(0.0, 0.5, n)
        sig["engine_speed_can"] = 84.0
        sig["engine_torque_can"] = 20.0
        res = simulate_fmu(str(out), stop_time=n * period, output_interval=period, input=sig,
                           output=["phase", "clutch_torque_cmd"], fmi_type="CoSimulation")
        started = [int(p) for p in res["phase"] if p != 0]
        # The pedal press starts the launch: its first phase after idle is the open loop. (What follows
        # depends on the strategy: the scripted engine speed never changes, so the TDC strategy's friction
        # observer takes no sample and its model alone may end the launch in the fallback.)
        assert len(res) == n + 1 and res["phase"][0] == 0 and started and started[0] == 1, list(res["phase"])


def test_cli_bad_destination(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "gen.cli", "fmu", "--out", str(tmp_path / "no" / "x.fmu")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "--out" in done.stderr
    assert not (tmp_path / "no").exists()


def test_an_integer_input_flows_through(fw_default: Built, tmp_path: Path) -> None:
    """An interface input whose raw value is its value (a frame counter) becomes an FMI Integer input.

    The interface and the header are extended here as a controller with such an input would be;
    the wrapper is rendered from interface.json alone, so it follows.
    """
    files = dict(fw_default.fw.files)
    doc = json.loads(files["interface.json"])
    doc["inputs"].append({"name": "frame_counter", "ctype": "uint8_t", "frac": 0, "lsb": 1, "offset": 0,
                          "unit": "", "min": 0, "max": 255, "raw_min": 0, "raw_max": 255,
                          "doc": "rolling counter of the engine frames"})
    files["interface.json"] = json.dumps(doc).encode()
    header = files["clutch_ctrl.h"].decode()
    assert "} clutch_ctrl_in_t;" in header
    files["clutch_ctrl.h"] = header.replace("} clutch_ctrl_in_t;", "    uint8_t frame_counter;\n} clutch_ctrl_in_t;",
                                            1).encode()
    path = tmp_path / "counter.fmu"
    path.write_bytes(build_fmu(files))
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    var = {v.name: v for v in md.modelVariables}["frame_counter"]
    assert (var.causality, var.type, int(var.min), int(var.max)) == ("input", "Integer", 0, 255)
    s = Slave(Path(extract(str(path))))
    try:
        assert s.set("frame_counter", 7) == FMI_OK and s.get("frame_counter") == 7
        assert s.set("frame_counter", 300) == FMI_WARNING and s.get("frame_counter") == 255
        assert "saturated" in s.messages[-1][1]
        assert s.set("frame_counter", -5) == FMI_WARNING and s.get("frame_counter") == 0
        s.step(doc["period_s"])
    finally:
        s.close()
