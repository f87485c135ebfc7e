"""Replaying a recorded launch through the generated C (``clutchgen replay``).

The recorded controller inputs (every input of interface.json: the pedal, the CAN engine
speed and torque, the gearbox speed, a frame counter where the interface has one) are read
from an ASAM MDF4 log, converted to the interface's units, resampled to the controller period
and fed through the vehicle's generated clutch_ctrl_step; its outputs are written as MDF4 and
compared, in figures and a table, with the outputs the log recorded, where it has them.

Channel names: an input or output ``x`` is the channel MAP.toml names for it
(``[channels] x = "name in the log"``), else the A2L MEASUREMENT name
(``clutch_ctrl_in.x`` / ``clutch_ctrl_out.x``, as ``--mdf`` writes), else ``x`` itself.

Resampling rule (zero-order hold): the controller runs at t_k = t_0 + k T (T the controller
period, t_0 the latest first sample of the input channels) while t_k is not after the earliest
last sample; each input takes the value of its last sample at or before t_k (times are compared
with a tolerance of 10^-6 T, so a log written on the same grid is read back on it exactly).
The values are then quantised as the cffi build does (:func:`gen.sim.hil.quantise_input`: round
to nearest, ties to even, saturated to the raw range).

Refused, one line each and nothing written: a log asammdf cannot read; a missing channel; a unit
that does not convert (:data:`UNITS`); samples that are not finite; time stamps that do not
increase; a gap between two samples longer than the CAN timeout, :data:`CAN_TIMEOUT_FRAMES`
broadcast periods of ``[can] period``.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gen.config import Vehicle
from gen.errors import UserError
from gen.interop.mdf import a2l_measurements, controller_channel, header_comment, to_bytes

#: Broadcast periods without a sample after which a recorded input counts as lost (the gearbox unit's
#: CAN timeout): 10 periods, 100 ms for the reference's 10 ms frames (the frames_lost_100ms scenario
#: loses 9 frames, the longest gap the controller rides through); a longer gap would be replayed on
#: invented values.
CAN_TIMEOUT_FRAMES = 10
#: Relative tolerance of the zero-order hold's time comparison [1].
HOLD_TOL = 1e-6
#: Units a log may carry: name -> (interface unit, factor to it).
UNITS: dict[str, tuple[str, float]] = {
    "rad/s": ("rad/s", 1.0), "rpm": ("rad/s", math.pi / 30.0), "1/min": ("rad/s", math.pi / 30.0),
    "min-1": ("rad/s", math.pi / 30.0), "N m": ("N m", 1.0), "Nm": ("N m", 1.0), "N*m": ("N m", 1.0),
    "N.m": ("N m", 1.0), "1": ("1", 1.0), "-": ("1", 1.0), "": ("1", 1.0), "%": ("1", 0.01),
}


@dataclass(frozen=True)
class Channel:
    """One channel read from the log: its name there, its time stamps [s] and values in interface units."""

    name: str
    t: np.ndarray
    values: np.ndarray


def _target_unit(sig: dict[str, Any]) -> str:
    return sig["unit"] or "1"


def convert(values: np.ndarray, unit: str, sig: dict[str, Any], where: str, channel: str) -> np.ndarray:
    """``values`` in the log's ``unit`` to the interface unit of ``sig``; UserError when it does not convert."""
    want = _target_unit(sig)
    have = UNITS.get(unit.strip())
    if have is None or have[0] != want:
        raise UserError(where, channel, f"unit {unit!r} does not convert to {sig['unit'] or '1'!r} "
                        f"(known units: {', '.join(repr(u) for u in UNITS)})")
    return values if have[1] == 1.0 else values * have[1]


def load_map(path: str | Path | None, names: set[str]) -> dict[str, str]:
    """MAP.toml's ``[channels]`` table {interface signal: log channel}; {} without a map."""
    if path is None:
        return {}
    where = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise UserError(where, "", f"expected a readable TOML file ({exc.strerror or exc})") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(where, "", f"expected valid TOML ({exc})") from exc
    extra = sorted(set(doc) - {"channels"})
    if extra:
        raise UserError(where, extra[0], "expected only a [channels] table")
    table = doc.get("channels", {})
    if not isinstance(table, dict):
        raise UserError(where, "channels", "expected a table of signal = \"channel name\"")
    for key, value in table.items():
        if key not in names:
            raise UserError(where, f"channels.{key}", f"expected an interface signal ({', '.join(sorted(names))})")
        if not isinstance(value, str) or not value:
            raise UserError(where, f"channels.{key}", "expected the channel name as a non-empty string")
    return dict(table)


def _candidates(name: str, mapping: dict[str, str], a2l: dict[str, Any]) -> list[str]:
    if name in mapping:
        return [mapping[name]]
    return list(dict.fromkeys([controller_channel(name, a2l)[0], name]))


def read_channel(mdf: Any, where: str, sig: dict[str, Any], names: list[str], timeout: float,
                 required: bool) -> Channel | None:
    """The first of ``names`` the log has, checked and converted; None (or UserError if required) when absent."""
    present = [n for n in names if n in mdf.channels_db]
    if not present:
        if not required:
            return None
        raise UserError(where, sig["name"], f"expected a channel {' or '.join(repr(n) for n in names)} "
                        "(name it in --map MAP.toml)")
    name = present[0]
    if len(mdf.channels_db[name]) > 1:
        raise UserError(where, name, f"expected one channel of this name, found {len(mdf.channels_db[name])}")
    s = mdf.get(name, raw=False)
    t = np.asarray(s.timestamps, dtype=np.float64)
    try:
        v = np.asarray(s.samples, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise UserError(where, name, "expected numeric samples") from exc
    if t.size == 0:
        raise UserError(where, name, "expected at least one sample")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise UserError(where, name, "expected finite time stamps and samples")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        i = int(np.flatnonzero(steps <= 0.0)[0])
        raise UserError(where, name, f"expected increasing time stamps, got {t[i + 1]:.6g} s after {t[i]:.6g} s")
    if steps.size and float(steps.max()) > timeout:
        i = int(np.argmax(steps))
        raise UserError(where, name, f"expected no gap longer than the CAN timeout {timeout:g} s, got "
                        f"{steps[i]:.6g} s after t = {t[i]:.6g} s")
    return Channel(name, t, convert(v, str(s.unit or ""), sig, where, name))


def hold(ch: Channel, grid: np.ndarray, period: float) -> np.ndarray:
    """Zero-order hold of a channel on ``grid``: its last sample at or before each time."""
    idx = np.searchsorted(ch.t, grid + HOLD_TOL * period, side="right") - 1
    return ch.values[np.clip(idx, 0, None)]


@dataclass(frozen=True)
class Replay:
    """A replayed log: the grid [s], the inputs fed and the outputs of the C (interface units), the recorded ones."""

    t: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    recorded: dict[str, np.ndarray]
    channels: dict[str, str]


def run_c(fw_files: dict[str, bytes], interface: dict[str, Any],
          inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Step the generated C once per grid time on ``inputs`` (interface units); its outputs in interface units."""
    from gen.sim.hil import firmware_dir, quantise_input
    from gen.twins.build import load

    ffi, lib = load(firmware_dir(fw_files))
    c = ffi.new("clutch_ctrl_t *")
    inp = ffi.new("clutch_ctrl_in_t *")
    out = ffi.new("clutch_ctrl_out_t *")
    lib.clutch_ctrl_init(c)
    raw_in = {s["name"]: quantise_input(s, inputs[s["name"]]) for s in interface["inputs"]}
    n = len(next(iter(raw_in.values())))
    raw_out = {s["name"]: np.zeros(n, dtype=np.int64) for s in interface["outputs"]}
    for k in range(n):
        for name, raw in raw_in.items():
            setattr(inp, name, int(raw[k]))
        lib.clutch_ctrl_step(c, inp, out)
        for name, arr in raw_out.items():
            arr[k] = getattr(out, name)
    return {s["name"]: raw_out[s["name"]].astype(float) * s["lsb"] + s["offset"] for s in interface["outputs"]}


def open_log(log: str | Path) -> Any:
    """The log opened with asammdf (the caller closes it); UserError when it is not an MDF file."""
    from asammdf import MDF

    if not Path(log).is_file():
        raise UserError(str(log), "", "expected an ASAM MDF4 log file")
    try:
        return MDF(str(log))
    except Exception as exc:  # asammdf raises many kinds on a file that is not MDF
        raise UserError(str(log), "", f"expected an ASAM MDF file that asammdf reads ({type(exc).__name__})") from exc


def check_log(log: str | Path) -> None:
    """Refuse a log asammdf cannot open, before the firmware is generated."""
    open_log(log).close()


def replay(log: str | Path, veh: Vehicle, fw_files: dict[str, bytes], map_path: str | Path | None = None) -> Replay:
    """Read, check and resample the log, and run it through the C (UserError on a bad log or map)."""
    where = str(log)
    interface = json.loads(fw_files["interface.json"])
    a2l = a2l_measurements(fw_files["clutch.a2l"].decode())
    names = {s["name"] for s in interface["inputs"] + interface["outputs"]}
    mapping = load_map(map_path, names)
    mdf = open_log(log)
    try:
        period = float(interface["period_s"])
        timeout = CAN_TIMEOUT_FRAMES * float(veh.can.period)
        ins = {s["name"]: read_channel(mdf, where, s, _candidates(s["name"], mapping, a2l), timeout, True)
               for s in interface["inputs"]}
        recs = {s["name"]: read_channel(mdf, where, s, _candidates(s["name"], mapping, a2l), math.inf, False)
                for s in interface["outputs"]}
    finally:
        mdf.close()
    chans = {k: v for k, v in ins.items() if v is not None}
    t0 = max(float(ch.t[0]) for ch in chans.values())
    t1 = min(float(ch.t[-1]) for ch in chans.values())
    if t1 < t0:
        raise UserError(where, "", f"expected input channels that overlap in time (none does: {t0:g} s > {t1:g} s)")
    grid = t0 + np.arange(math.floor((t1 - t0) / period + HOLD_TOL) + 1) * period
    inputs = {k: hold(ch, grid, period) for k, ch in chans.items()}
    outputs = run_c(fw_files, interface, inputs)
    recorded = {k: hold(ch, grid, period) for k, ch in recs.items() if ch is not None}
    used = {k: ch.name for k, ch in {**chans, **{k: v for k, v in recs.items() if v is not None}}.items()}
    return Replay(grid, inputs, outputs, recorded, used)


def replay_mdf(r: Replay, veh: Vehicle, fw_files: dict[str, bytes], log_name: str) -> bytes:
    """The replayed inputs and outputs as MDF4, one controller-period group, A2L names and units."""
    interface = json.loads(fw_files["interface.json"])
    a2l = a2l_measurements(fw_files["clutch.a2l"].decode())
    channels = []
    for s in interface["inputs"] + interface["outputs"]:
        values = r.inputs.get(s["name"], r.outputs.get(s["name"]))
        if values is None:
            continue
        name, unit = controller_channel(s["name"], a2l, s["unit"])
        integer = float(s["lsb"]) == 1.0 and float(s["offset"]) == 0.0
        data = np.asarray(np.rint(values), dtype=np.int64) if integer else np.asarray(values, dtype=np.float64)
        channels.append((name, data, unit, s["doc"]))
    groups = [("controller period", f"replayed through the generated C every {veh.controller.period * 1e3:g} ms",
               r.t, channels)]
    return to_bytes(groups, header_comment(veh.name, veh.sha256, f"replay of {log_name}"))


#: Figures of a replay, in the paper's style: (file, title, unit of the signals it shows, y label).
FIGURES: tuple[tuple[str, str, str, str], ...] = (
    ("fig_speeds.png", "speeds: inputs and the predictor's estimate (cf. Figure 2)", "rad/s", "speed [rad/s]"),
    ("fig_torques.png", "torques: commands, estimate and the engine's (cf. Figure 5)", "N m", "torque [N m]"),
    ("fig_phase.png", "phase of the launch", "", "phase"),
)


def replay_figures(r: Replay, interface: dict[str, Any], title: str) -> dict[str, bytes]:
    """One figure per unit: the replayed outputs (solid), the recorded ones (dashed), the inputs (dotted)."""
    from gen.sim.figures import _figure, png

    sigs = interface["inputs"] + interface["outputs"]
    files = {}
    for fname, what, unit, ylabel in FIGURES:
        shown = [s for s in sigs if (s["unit"] or "") == unit]
        if not shown:
            continue
        fig, (ax,) = _figure()
        for i, s in enumerate(shown):
            name, color = s["name"], f"C{i % 10}"
            if name in r.inputs:
                ax.step(r.t, r.inputs[name], where="post", color=color, linestyle=":", label=f"{name} (input)")
                continue
            ax.step(r.t, r.outputs[name], where="post", color=color, label=f"{name} replayed")
            if name in r.recorded:
                ax.step(r.t, r.recorded[name], where="post", color=color, linestyle="--", linewidth=0.9,
                        label=f"{name} recorded")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{what} {title}".rstrip(), fontsize=10)
        ax.grid(True, linewidth=0.4, alpha=0.6)
        ax.legend(fontsize=7, loc="best")
        files[f"figures/{fname}"] = png(fig)
    return files


def comparison_markdown(r: Replay, interface: dict[str, Any], log_name: str, veh: Vehicle) -> str:
    """replay.md: what was read from where, and each output against its recording."""
    lines = [f"# Replay of `{log_name}` through the generated C", "",
             f"Vehicle {veh.name} (vehicle file SHA-256 `{veh.sha256}`); {len(r.t)} controller periods of "
             f"{float(interface['period_s']) * 1e3:g} ms from t = {r.t[0]:.6g} s to {r.t[-1]:.6g} s "
             "(zero-order hold onto the period grid).", "",
             "| signal | log channel | role | samples equal to the recording | largest difference |",
             "| --- | --- | --- | --- | --- |"]
    for s in interface["inputs"]:
        lines.append(f"| `{s['name']}` | `{r.channels[s['name']]}` | input | - | - |")
    for s in interface["outputs"]:
        name = s["name"]
        if name not in r.recorded:
            lines.append(f"| `{name}` | (not in the log) | output | - | - |")
            continue
        diff = np.abs(r.outputs[name] - r.recorded[name])
        largest = f"{float(diff.max()):.6g}" + (f" {s['unit']}" if s["unit"] else "")
        lines.append(f"| `{name}` | `{r.channels[name]}` | output | {int(np.sum(diff == 0.0))} of {len(diff)} | "
                     f"{largest} |")
    lines += ["", "Figures: " + ", ".join(f"[{f}](figures/{f})" for f, *_ in FIGURES), ""]
    return "\n".join(lines)


def replay_files(log: str | Path, veh: Vehicle, fw_files: dict[str, bytes],
                 map_path: str | Path | None = None) -> tuple[Replay, dict[str, bytes]]:
    """Everything ``clutchgen replay`` writes, in memory: replay.mf4, replay.md and the figures."""
    interface = json.loads(fw_files["interface.json"])
    r = replay(log, veh, fw_files, map_path)
    name = Path(log).name
    files = {"replay.mf4": replay_mdf(r, veh, fw_files, name)}
    files.update(replay_figures(r, interface, f"({name})"))
    files["replay.md"] = comparison_markdown(r, interface, name, veh).encode()
    return r, files
