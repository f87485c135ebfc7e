"""ASAM MDF4 logs out (simulate/report --mdf) and in (clutchgen replay), issue 13.

The written log is read back with asammdf and checked against facts from outside the
writer: the A2L (parsed by pya2ldb) for names and units, the sampling periods of the
vehicle file, the plant's slip identity, the CAN view's hold rule and the interface's
raw formats. The replay round trip must give the C's closed-loop outputs bit for bit.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from asammdf import MDF
from helpers.ecu_tools import need_module
from helpers.fwfixtures import Built

from gen.cli import main
from gen.interop.mdf import simulate_recorded, to_bytes
from gen.interop.replay import CAN_TIMEOUT_FRAMES
from gen.sim.simulate import SCENARIOS

pytestmark = [pytest.mark.slow, pytest.mark.cost(70)]


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``clutchgen simulate --mdf`` of a launch whose CAN frames are lost for 100 ms."""
    path = tmp_path_factory.mktemp("mdf") / "launch.mf4"
    assert main(["simulate", "--scenario", "frames_lost_100ms", "--strategy", "optimal", "--mdf", str(path),
                 "--quiet"]) == 0
    return path


@pytest.fixture(scope="module")
def interface(fw_default: Built) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(fw_default.fw.files["interface.json"])
    return doc


@pytest.fixture(scope="module")
def a2l_units(fw_default: Built) -> dict[str, str]:
    """{MEASUREMENT name: unit of its COMPU_METHOD}, as pya2ldb reads clutch.a2l."""
    pya2l = need_module("pya2l", "pya2ldb")
    from pya2l.api import inspect

    session = pya2l.import_a2l(str(fw_default.path / "clutch.a2l"), in_memory=True, progress_bar=False,
                               loglevel="ERROR")
    out = {}
    for row in session.query(inspect.model.Measurement).all():
        m = inspect.Measurement(session, row.name)
        out[str(m.name)] = str(m.compuMethod.unit) if m.compuMethod.conversionType != "TAB_VERB" else ""
    return out


def groups(mdf: Any) -> dict[str, dict[str, Any]]:
    """{acquisition name: {channel: Signal}} of a file."""
    out: dict[str, dict[str, Any]] = {}
    for i, g in enumerate(mdf.groups):
        names = [c.name for c in g.channels if c.name != "time"]
        out[g.channel_group.acq_name] = {n: mdf.get(n, group=i) for n in names}
    return out


def test_log_has_one_group_per_rate(logged: Path, fw_default: Built) -> None:
    veh = fw_default.fw.vehicle
    with MDF(str(logged)) as mdf:
        assert mdf.version.startswith("4.")
        g = groups(mdf)
        comment = mdf.header.comment
    assert set(g) == {"plant step", "controller period", "CAN frames"}
    for name, period in (("plant step", veh.plant.step), ("controller period", veh.controller.period)):
        t = next(iter(g[name].values())).timestamps
        np.testing.assert_allclose(np.diff(t), period, rtol=1e-9, atol=1e-12)
    # CAN frames: every broadcast period except the lost ones, which are absent.
    tc = next(iter(g["CAN frames"].values())).timestamps
    steps = np.round(np.diff(tc) / veh.can.period).astype(int)
    lost = SCENARIOS["frames_lost_100ms"].frames_lost
    assert lost is not None
    assert sorted(set(steps)) == [1, round((lost[1] - lost[0]) / veh.can.period) + 1]
    assert not np.any((tc >= lost[0] - 1e-9) & (tc < lost[1] - 1e-9))
    assert veh.name in comment and veh.sha256 in comment


def test_controller_channels_are_named_as_in_the_a2l(logged: Path, interface: dict[str, Any],
                                                     a2l_units: dict[str, str]) -> None:
    with MDF(str(logged)) as mdf:
        ctrl = groups(mdf)["controller period"]
    assert set(ctrl) == set(a2l_units), "every MEASUREMENT of the A2L, nothing else"
    for name, sig in ctrl.items():
        assert sig.unit == a2l_units[name], name
    # The inputs as the controller saw them and the outputs as it gave them: whole raw values in range.
    for s in interface["inputs"] + interface["outputs"]:
        struct = "clutch_ctrl_in" if s in interface["inputs"] else "clutch_ctrl_out"
        raw = (ctrl[f"{struct}.{s['name']}"].samples.astype(float) - s["offset"]) / s["lsb"]
        assert np.array_equal(raw, np.rint(raw)) and raw.min() >= s["raw_min"] and raw.max() <= s["raw_max"]
    phase = ctrl["clutch_ctrl_out.phase"].samples
    assert np.issubdtype(phase.dtype, np.integer) and {1, 2, 3} <= set(phase.tolist())


def test_plant_and_can_views_are_consistent(logged: Path, interface: dict[str, Any], fw_default: Built) -> None:
    veh = fw_default.fw.vehicle
    with MDF(str(logged)) as mdf:
        g = groups(mdf)
    plant, can, ctrl = g["plant step"], g["CAN frames"], g["controller period"]
    assert {"plant.omega_e", "plant.omega_g", "plant.slip", "plant.clutch_torque", "plant.vehicle_speed"} <= set(plant)
    np.testing.assert_array_equal(plant["plant.slip"].samples,
                                  plant["plant.omega_e"].samples - plant["plant.omega_g"].samples)
    assert plant["plant.omega_e"].unit == "rad/s" and plant["plant.vehicle_speed"].unit == "m/s"
    # What the controller saw of the engine speed is the last frame received (broadcast + CAN delay), quantised.
    lsb = next(s["lsb"] for s in interface["inputs"] if s["name"] == "engine_speed_can")
    rx = can["can.engine_speed"].timestamps + veh.can.delay
    t = ctrl["clutch_ctrl_in.engine_speed_can"].timestamps
    seen = ctrl["clutch_ctrl_in.engine_speed_can"].samples
    idx = np.searchsorted(rx, t + 1e-9, side="right") - 1
    ok = idx >= 0
    assert ok.sum() > 0.9 * len(t)
    np.testing.assert_array_equal(seen[ok], np.rint(can["can.engine_speed"].samples[idx[ok]] / lsb) * lsb)


def test_log_byte_identical_on_two_runs(logged: Path, fw_default: Built) -> None:
    _, again = simulate_recorded(fw_default.fw.vehicle, "frames_lost_100ms", "optimal")
    assert again == logged.read_bytes()


def _replay(log: Path, out: Path, *extra: str) -> int:
    return main(["replay", str(log), "--out", str(out), "--quiet", *extra])


def _outputs(path: Path) -> dict[str, np.ndarray]:
    with MDF(str(path)) as mdf:
        ctrl = groups(mdf)["controller period"]
    return {k: v.samples.astype(float) for k, v in ctrl.items()}


def test_round_trip_gives_the_c_outputs_bit_for_bit(logged: Path, tmp_path: Path, interface: dict[str, Any]) -> None:
    assert _replay(logged, tmp_path / "r") == 0
    assert {p.name for p in (tmp_path / "r").rglob("*") if p.is_file()} >= {"replay.mf4", "replay.md",
                                                                          "fig_speeds.png", "fig_torques.png"}
    got, rec = _outputs(tmp_path / "r" / "replay.mf4"), _outputs(logged)
    for s in interface["outputs"]:
        name = f"clutch_ctrl_out.{s['name']}"
        assert len(got[name]) == len(rec[name])
        np.testing.assert_array_equal(got[name], rec[name], err_msg=name)
    n = len(rec["clutch_ctrl_out.phase"])
    assert (tmp_path / "r" / "replay.md").read_text().count(f"{n} of {n}") == len(interface["outputs"])


def _rewrite(src: Path, dst: Path, rename: dict[str, tuple[str, str, float]] | None = None,
             t_of: Any = None, only: set[str] | None = None) -> None:
    """The controller group of ``src`` as a new log: channels renamed / rescaled, times remapped, some dropped."""
    with MDF(str(src)) as mdf:
        ctrl = groups(mdf)["controller period"]
    t = next(iter(ctrl.values())).timestamps
    chans = []
    for name, sig in ctrl.items():
        if only is not None and name not in only:
            continue
        new, unit, scale = (rename or {}).get(name, (name, sig.unit, 1.0))
        chans.append((new, sig.samples.astype(float) * scale, unit, ""))
    tt = t if t_of is None else t_of(t)
    dst.write_bytes(to_bytes([("log", "", tt, chans)], "a log"))


def test_map_and_units(logged: Path, tmp_path: Path) -> None:
    """A log in the test bench's own names and units (rpm, %) replays through a MAP.toml to the same outputs."""
    log = tmp_path / "bench.mf4"
    _rewrite(logged, log, {
        "clutch_ctrl_in.pedal": ("APP_Pos", "%", 100.0),
        "clutch_ctrl_in.engine_speed_can": ("EngSpd", "rpm", 30.0 / math.pi),
        "clutch_ctrl_in.engine_torque_can": ("EngTrq", "Nm", 1.0),
        "clutch_ctrl_in.gearbox_speed": ("GbxInSpd", "rpm", 30.0 / math.pi),
        "clutch_ctrl_out.clutch_torque_cmd": ("ClTrqReq", "Nm", 1.0),
    })
    (tmp_path / "map.toml").write_text('[channels]\npedal = "APP_Pos"\nengine_speed_can = "EngSpd"\n'
                                       'engine_torque_can = "EngTrq"\ngearbox_speed = "GbxInSpd"\n'
                                       'clutch_torque_cmd = "ClTrqReq"\n')
    assert _replay(log, tmp_path / "r", "--map", str(tmp_path / "map.toml")) == 0
    got, rec = _outputs(tmp_path / "r" / "replay.mf4"), _outputs(logged)
    for name in rec:
        if name.startswith("clutch_ctrl_out."):
            np.testing.assert_array_equal(got[name], rec[name], err_msg=name)
    assert "`ClTrqReq`" in (tmp_path / "r" / "replay.md").read_text()


def test_resampling_is_a_zero_order_hold(logged: Path, tmp_path: Path, fw_default: Built) -> None:
    """Inputs logged every 1 ms (each value held) replay as the 5 ms log; a 2 ms late log by one period less."""
    period = fw_default.fw.vehicle.controller.period
    with MDF(str(logged)) as mdf:
        ctrl = groups(mdf)["controller period"]
    t = next(iter(ctrl.values())).timestamps
    k = 5
    fine_t = (t[:, None] + np.arange(k)[None, :] * period / k).ravel()
    chans = [(n, np.repeat(s.samples.astype(float), k), s.unit, "") for n, s in ctrl.items()
             if n.startswith("clutch_ctrl_in.")]
    (tmp_path / "fine.mf4").write_bytes(to_bytes([("log", "", fine_t, chans)], "fine"))
    assert _replay(tmp_path / "fine.mf4", tmp_path / "r") == 0
    got = _outputs(tmp_path / "r" / "replay.mf4")
    rec = {k2: v.samples.astype(float) for k2, v in ctrl.items()}
    for name in rec:
        if name.startswith("clutch_ctrl_out."):
            np.testing.assert_array_equal(got[name][: len(rec[name])], rec[name], err_msg=name)
    # Every input sample 0.4 periods late: the grid starts at the first sample and holds each value
    # for one period, so the outputs are the same sequence.
    _rewrite(logged, tmp_path / "late.mf4", t_of=lambda tt: tt + 0.4 * period,
             only={n for n in ctrl if n.startswith("clutch_ctrl_in.")})
    assert _replay(tmp_path / "late.mf4", tmp_path / "r2") == 0
    got2 = _outputs(tmp_path / "r2" / "replay.mf4")
    np.testing.assert_array_equal(got2["clutch_ctrl_out.clutch_torque_cmd"], rec["clutch_ctrl_out.clutch_torque_cmd"])


def _bad(tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    out = tmp_path / "out"
    assert _replay(log, out, *extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists(), "nothing written"
    return err


def test_bad_logs_are_one_line_errors(logged: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      fw_default: Built) -> None:
    inputs = {"clutch_ctrl_in.pedal", "clutch_ctrl_in.engine_speed_can", "clutch_ctrl_in.engine_torque_can",
              "clutch_ctrl_in.gearbox_speed", "clutch_ctrl_in.engine_frame_counter"}
    # a missing channel
    _rewrite(logged, tmp_path / "a.mf4", only=inputs - {"clutch_ctrl_in.gearbox_speed"})
    err = _bad(tmp_path, tmp_path / "a.mf4", capsys)
    assert "a.mf4" in err and "gearbox_speed" in err and "expected a channel" in err
    # a unit that does not convert
    _rewrite(logged, tmp_path / "b.mf4", {"clutch_ctrl_in.engine_speed_can": ("clutch_ctrl_in.engine_speed_can",
                                                                              "degC", 1.0)}, only=inputs)
    err = _bad(tmp_path, tmp_path / "b.mf4", capsys)
    assert "b.mf4" in err and "engine_speed_can" in err and "'degC'" in err and "does not convert" in err
    # time not increasing
    def swap(t: np.ndarray) -> np.ndarray:
        t = t.copy()
        t[10], t[11] = t[11], t[10]
        return t
    _rewrite(logged, tmp_path / "c.mf4", t_of=swap, only=inputs)
    err = _bad(tmp_path, tmp_path / "c.mf4", capsys)
    assert "c.mf4" in err and "increasing" in err
    # a gap longer than the CAN timeout
    timeout = CAN_TIMEOUT_FRAMES * fw_default.fw.vehicle.can.period
    _rewrite(logged, tmp_path / "d.mf4", t_of=lambda t: np.where(t > 0.5, t + timeout, t), only=inputs)
    err = _bad(tmp_path, tmp_path / "d.mf4", capsys)
    assert "d.mf4" in err and "gap" in err and "CAN timeout" in err
    # within the timeout it is accepted
    _rewrite(logged, tmp_path / "e.mf4", t_of=lambda t: np.where(t > 0.5, t + 0.5 * timeout, t), only=inputs)
    assert _replay(tmp_path / "e.mf4", tmp_path / "ok") == 0
    # not an MDF file at all, and a map naming no interface signal
    (tmp_path / "f.mf4").write_bytes(b"not a measurement file\n")
    err = _bad(tmp_path, tmp_path / "f.mf4", capsys)
    assert "f.mf4" in err and "MDF" in err
    (tmp_path / "map.toml").write_text('[channels]\nthrottle = "APP"\n')
    err = _bad(tmp_path, logged, capsys, "--map", str(tmp_path / "map.toml"))
    assert "map.toml" in err and "channels.throttle" in err


def test_replay_cli_in_a_fresh_process(logged: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mf4"
    bad.write_bytes(b"")
    done = subprocess.run([sys.executable, "-m", "gen.cli", "replay", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert not (tmp_path / "o").exists()
