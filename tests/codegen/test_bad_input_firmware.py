"""Bad input on the firmware and simulation paths: one line naming file and key, exit 2, nothing written.

The malformed files of tests/config/bad_vehicles go through `clutchgen tables`; these are values that parse
and solve but that the controller, its fixed-point formats or the simulator cannot honour.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]

CASES = {
    "stab_limit_beyond_torque_range": ("[stabiliser]\nlimit = 1e12\n", "stabiliser.limit"),
    "stab_faster_than_sampling": ("[stabiliser]\ntime_constant = 1e-12\n", "stabiliser.time_constant"),
    "clutch_rate_beyond_range": ("[launch]\nclutch_rate = 1e12\n", "launch.clutch_rate"),
    "close_rate_below_one_lsb": ("[controller]\nclose_rate = 1e-9\n", "controller.close_rate"),
    "speed_range_below_idle": ("[controller]\nspeed_max = 50.0\n", "controller.stall_guard"),
    "speed_range_tiny": ("[controller]\nspeed_max = 1e-3\n", "controller.stall_guard"),
    "torque_range_huge": ("[controller]\ntorque_max = 1e9\n", "controller.torque_max"),
    # 1 / (axis step) = 8e30 cells per N m: no shift of an int32_t gain holds it (was misnamed speed_max).
    "grid_step_tiny": ("[vehicle]\nplausibility = \"off\"\n[grid]\ngamma_e0 = { min = 1e-30, max = 2e-30, "
                       "samples = 9 }\n", "grid.gamma_e0"),
    # A subnormal axis step: its reciprocal is infinite, no gain at all (was a bare OverflowError's text, no key).
    "grid_step_subnormal": ("[vehicle]\nplausibility = \"off\"\n[grid]\ngamma_e0 = { min = 1e-310, max = 2e-310, "
                            "samples = 9 }\n", "grid.gamma_e0"),
    # A subnormal axis: the QP's scaling divides by it (numpy's warnings must not reach stderr).
    "grid_subnormal": ("[vehicle]\nplausibility = \"off\"\n[grid]\ndgamma_c = { min = 1e-310, max = 2e-310, "
                       "samples = 8 }\n", "optimal"),
    "grid_beyond_torque_range": ("[grid]\ngamma_e0 = { min = 30.0, max = 300.0, samples = 9 }\n", "grid"),
    "clamp_not_above_engine": ("[controller]\nclamp_torque = 150.0\n", "controller.clamp_torque"),
    "model_and_plant_disagree": ("[driveline]\nJ_v = 0.8\n[plant]\nmass = 1175.0\n", "driveline.J_v"),
}
#: Values only the simulator cannot honour: `simulate` refuses them (`firmware` does not read them).
SIM_CASES = {
    "plant_step_too_long": ("[plant]\nstep = 0.001\n", "plant.step"),
    "standard_rate_below_one_lsb": ("[standard]\nclutch_rate = 1e-9\n", "standard.clutch_rate"),
}


@pytest.mark.parametrize("name", list(SIM_CASES))
def test_simulate_refuses_values_the_simulator_cannot_honour(tmp_path: Path, name: str) -> None:
    text, key = SIM_CASES[name]
    vehicle = tmp_path / f"{name}.toml"
    vehicle.write_text(text)
    out = tmp_path / "png"
    res = subprocess.run([*CLUTCHGEN, "simulate", "--scenario", "nominal_p40", "--strategy", "standard",
                          "--vehicle", str(vehicle), "--plot", str(out)], capture_output=True, text=True, cwd=REPO,
                         check=False)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{vehicle}: {key}: expected" in lines[0], res.stderr
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_firmware_refuses_values_it_cannot_honour(tmp_path: Path, name: str) -> None:
    text, key = CASES[name]
    vehicle = tmp_path / f"{name}.toml"
    vehicle.write_text(text)
    out = tmp_path / "fw"
    res = subprocess.run([*CLUTCHGEN, "firmware", "--vehicle", str(vehicle), "--out", str(out)],
                         capture_output=True, text=True, cwd=REPO, check=False)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert f"{vehicle}: {key}: expected" in lines[0], lines[0]
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--seed", "-1"], ["--duration", "inf"], ["--duration", "nan"], ["--n", "0"]])
def test_montecarlo_refuses_bad_options(tmp_path: Path, args: list[str]) -> None:
    out = tmp_path / "mc"
    res = subprocess.run([*CLUTCHGEN, "montecarlo", *args, "--out", str(out)], capture_output=True, text=True,
                         cwd=REPO, check=False)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert args[0] in res.stderr and "Traceback" not in res.stderr and not out.exists()
