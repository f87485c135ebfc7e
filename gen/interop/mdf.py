"""ASAM MDF 4.10 measurement files of a launch, written and read with asammdf.

A launch file has one channel group per rate:

* ``plant step`` (``plant.step``): every channel of :data:`gen.sim.simulate.TRACE_CHANNELS`, the plant's
  truth, named ``plant.<channel>``;
* ``controller period`` (``controller.period``): the controller's inputs as it saw them and all its outputs
  (the phase, y1* as ``slip_ref``, the observer's estimates), named and with units as the MEASUREMENTs
  of the firmware's clutch.a2l (``clutch_ctrl_in.pedal``, ...); a signal the A2L does not list keeps
  its interface name;
* ``CAN frames`` (``can.period``): per frame received, at its broadcast time, the engine speed and the
  torque estimate it carried and its index since the start (``can.engine_speed``, ``can.engine_torque``,
  ``can.frame_index``).

The header comment names the vehicle and its file's SHA-256. Every time stamp inside the file (the
header's start time, the one file-history entry) is fixed, so the same launch gives the same bytes.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from gen.interop.record import Launch
from gen.sim.simulate import TRACE_CHANNELS

#: The MDF version written.
MDF_VERSION = "4.10"
#: The start time recorded in every file (the files describe simulated, not dated, launches).
START_TIME = datetime(1980, 1, 1, tzinfo=UTC)
#: Prefixes of the plant-step and CAN channels (the controller's are the A2L names).
PLANT_PREFIX, CAN_PREFIX = "plant.", "can."
#: Units and descriptions of the CAN group's channels.
CAN_CHANNELS: dict[str, tuple[str, str]] = {
    "engine_speed": ("rad/s", "engine speed carried by the frame (the ECU register at broadcast)"),
    "engine_torque": ("N m", "engine torque estimate carried by the frame"),
    "frame_index": ("", "frames broadcast since the start, this one excluded"),
}

_MEASUREMENT = re.compile(r'/begin MEASUREMENT (\S+) "(?:[^"\\]|\\.)*" \S+ (\S+)')
_COMPU = re.compile(r'/begin COMPU_METHOD (\S+) "(?:[^"\\]|\\.)*" \S+ "[^"]*" "([^"]*)"')
_UNIT = re.compile(r"\[([^\]]*)\]")


@dataclass(frozen=True)
class Measurement:
    """One A2L MEASUREMENT: its name (``clutch_ctrl_in.pedal``) and its COMPU_METHOD's unit."""

    name: str
    unit: str


def a2l_measurements(a2l: str) -> dict[str, Measurement]:
    """The MEASUREMENTs of an A2L text by signal name (the part after the struct instance's dot)."""
    units = dict(_COMPU.findall(a2l))
    out = {}
    for name, compu in _MEASUREMENT.findall(a2l):
        out[name.rsplit(".", 1)[-1]] = Measurement(name, units.get(compu, ""))
    return out


def trace_unit(channel: str) -> str:
    """The unit of a trace channel, from its description's brackets ('' when it has none)."""
    m = _UNIT.search(TRACE_CHANNELS.get(channel, ""))
    return m.group(1) if m else ""


def controller_channel(name: str, a2l: Mapping[str, Measurement], fallback_unit: str = "") -> tuple[str, str]:
    """(channel name, unit) of a controller signal: the A2L's where it is a MEASUREMENT."""
    m = a2l.get(name)
    return (m.name, m.unit) if m is not None else (name, fallback_unit)


def header_comment(vehicle_name: str, sha256: str, what: str) -> str:
    """The header comment: what the file holds, the vehicle and its SHA-256."""
    return f"{what}; vehicle {vehicle_name}, vehicle file SHA-256 {sha256}; written by clutchgen {version('clutchgen')}"


def _samples(name: str, values: np.ndarray, integer: bool) -> np.ndarray:
    if integer:
        return np.asarray(np.rint(values), dtype=np.int64)
    return np.asarray(values, dtype=np.float64)


def to_bytes(groups: list[tuple[str, str, np.ndarray, list[tuple[str, np.ndarray, str, str]]]],
             comment: str) -> bytes:
    """An MDF4 file of ``groups`` [(acquisition name, comment, time [s], [(channel, samples, unit, comment)])]."""
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import FileHistory

    mdf = MDF(version=MDF_VERSION)
    mdf.header.comment = comment
    mdf.header.start_time = START_TIME
    fh = FileHistory()
    fh.abs_time = int(START_TIME.timestamp()) * 10**9
    fh.tz_offset = 0
    fh.daylight_save_time = 0
    fh.comment = (f"<FHcomment><TX>created</TX><tool_id>clutchgen</tool_id><tool_vendor>clutchgen</tool_vendor>"
                  f"<tool_version>{version('clutchgen')}</tool_version></FHcomment>")
    mdf.file_history = [fh]
    for acq, gcomment, t, channels in groups:
        signals = [Signal(samples=s, timestamps=np.asarray(t, dtype=np.float64), name=n, unit=u, comment=c)
                   for n, s, u, c in channels]
        mdf.append(signals, acq_name=acq, comment=gcomment)
    with tempfile.TemporaryDirectory(prefix="clutchgen-mdf-") as tmp:
        path = Path(tmp) / "launch.mf4"
        mdf.save(path, overwrite=True, compression=2, add_history_block=False)
        mdf.close()
        return path.read_bytes()


def launch_mdf(launch: Launch, interface: dict[str, Any], a2l_text: str) -> bytes:
    """The MDF4 file of one launch (see the module docstring for its groups and names)."""
    veh = launch.vehicle
    a2l = a2l_measurements(a2l_text)
    sigs = {s["name"]: s for s in interface["inputs"] + interface["outputs"]}
    plant = [(PLANT_PREFIX + k, _samples(k, v, False), trace_unit(k), TRACE_CHANNELS.get(k, k))
             for k, v in launch.plant.items()]
    ctrl = []
    for k, v in launch.ctrl.items():
        sig = sigs.get(k)
        name, unit = controller_channel(k, a2l, sig["unit"] if sig is not None else "")
        integer = sig is not None and float(sig["lsb"]) == 1.0 and float(sig["offset"]) == 0.0
        ctrl.append((name, _samples(k, v, integer), unit, sig["doc"] if sig is not None else k))
    can = [(CAN_PREFIX + k, _samples(k, v, k == "frame_index"), CAN_CHANNELS[k][0], CAN_CHANNELS[k][1])
           for k, v in launch.can.items()]
    groups = [
        ("plant step", f"plant truth every plant step, {veh.plant.step * 1e3:g} ms", launch.plant_t, plant),
        ("controller period", f"controller inputs and outputs every {veh.controller.period * 1e3:g} ms",
         launch.ctrl_t, ctrl),
        ("CAN frames", f"frames received by the gearbox unit, broadcast every {veh.can.period * 1e3:g} ms",
         launch.can_t, can),
    ]
    what = f"simulated launch, scenario {launch.scenario}, strategy {launch.strategy}"
    return to_bytes(groups, header_comment(veh.name, veh.sha256, what))


def launch_files(launches: list[Launch], interface: dict[str, Any], a2l_text: str) -> dict[str, bytes]:
    """``<scenario>_<strategy>.mf4`` for every launch, in memory."""
    return {f"{ln.scenario}_{ln.strategy}.mf4": launch_mdf(ln, interface, a2l_text) for ln in launches}


def firmware_texts(veh: Any, fw: Any) -> tuple[dict[str, Any], str]:
    """(interface.json, clutch.a2l) of the firmware a run used, generating it when the run had none."""
    import json

    if fw is None:
        from gen.codegen.firmware import generate

        fw = generate(veh)
    return json.loads(fw.files["interface.json"]), fw.files["clutch.a2l"].decode()


def simulate_recorded(veh: Any, scenario: str, strategy: str, controller: str = "c",
                      plot: bool = False) -> tuple[Any, bytes]:
    """:func:`gen.sim.report.simulate_one` with the launch of ``strategy`` also as an MDF4 file."""
    from gen.interop.record import record_matrix
    from gen.sim.report import STRATEGIES, SingleRun, figures_of
    from gen.sim.simulate import SCENARIOS

    sc = SCENARIOS[scenario]
    strategies = STRATEGIES if plot else (strategy,)
    run, launches = record_matrix(veh, [sc], strategies=strategies, controller=controller)
    figs = figures_of(run, sc.name) if plot else {}
    single = SingleRun(sc, strategy, controller, run.metrics(strategy, sc.name), run.walls[strategy], figs, veh)
    interface, a2l = firmware_texts(veh, run.firmware)
    launch = next(ln for ln in launches if ln.strategy == strategy)
    return single, launch_mdf(launch, interface, a2l)


def matrix_logs(veh: Any, controller: str = "c", progress: Any = None,
                strategies: Any = None) -> tuple[Any, dict[str, bytes]]:
    """:func:`gen.sim.report.run_matrix` over every scenario and strategy (those of
    :data:`gen.sim.simulate.STRATEGIES` unless given), and every launch as MDF4."""
    from gen.interop.record import record_matrix
    from gen.sim.simulate import SCENARIOS, STRATEGIES

    run, launches = record_matrix(veh, tuple(SCENARIOS.values()), controller=controller, progress=progress,
                                  strategies=STRATEGIES if strategies is None else strategies)
    interface, a2l = firmware_texts(veh, run.firmware)
    return run, launch_files(launches, interface, a2l)
