"""Implausible vehicles are caught, one car has one source, commands read only their sections."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers.fwfixtures import Built

from gen.config import SCHEMA, load_vehicle, schema_markdown
from gen.config.plausible import PLAUSIBLE, table_bytes
from gen.errors import UserError

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = REPO / ".venv" / "bin" / "clutchgen"
#: Keys that are no physical quantity: weights of the cost, a tolerance, choices and a name.
NOT_PHYSICAL = {"optimal.q", "optimal.r", "fixedpoint.separable_tol"}


def clutchgen(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(CLUTCHGEN), *args], capture_output=True, text=True, timeout=600, check=False,
                          cwd=cwd)


def car(tmp_path: Path, text: str, name: str = "car") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def test_every_physical_key_has_a_plausible_range_and_the_table_shows_it() -> None:
    table = schema_markdown()
    for section, keys in SCHEMA.items():
        for key, spec in keys.items():
            path = f"{section}.{key}"
            if spec.kind in ("float", "float?", "float*", "floats", "axis") and path not in NOT_PHYSICAL:
                assert path in PLAUSIBLE, f"{path} [{spec.unit}] has no plausible range"
                lo, hi = PLAUSIBLE[path]
                row = next(r for r in table.splitlines() if r.startswith(f"| `[{section}]` | `{key}` |"))
                assert f"plausible {lo:g} .. {hi:g}" in row, row
    assert set(PLAUSIBLE) <= {f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys}


def test_the_reference_car_is_plausible_and_every_default_too() -> None:
    veh = load_vehicle(None)
    for path, (lo, hi) in PLAUSIBLE.items():
        section, key = path.split(".")
        value = veh.raw[section][key]
        if value is None:
            continue
        values = [value["min"], value["max"]] if isinstance(value, dict) else np.ravel([value]).tolist()
        assert all(lo <= v <= hi for v in values), (path, value)


def test_engine_inertia_in_g_m2_is_refused_with_a_unit_hint(tmp_path: Path) -> None:
    """J_e = 160 (g m^2 typed for kg m^2): refused on one line, the range and the factor 1000 named."""
    vehicle = car(tmp_path, "[driveline]\nJ_e = 160\n")
    for command in (["tables", "--out", str(tmp_path / "t.npz")], ["firmware", "--out", str(tmp_path / "fw")]):
        res = clutchgen(*command, "--vehicle", str(vehicle))
        assert res.returncode == 2 and res.stdout == "", res
        (line,) = res.stderr.splitlines()
        assert f"{vehicle}: driveline.J_e: expected a plausible value" in line
        assert "0.05 .. 1.5 kg m^2" in line and "got 160" in line and "160 / 1000 = 0.16 is in range" in line
        assert not (tmp_path / "t.npz").exists() and not (tmp_path / "fw").exists()


def test_a_hint_only_where_a_factor_of_1000_brings_the_value_in(tmp_path: Path) -> None:
    with pytest.raises(UserError) as exc:
        load_vehicle(car(tmp_path, "[plant]\nmass = 1.2\n"))  # tonnes typed for kg
    assert "1.2 x 1000 = 1200 is in range" in exc.value.line()
    with pytest.raises(UserError) as exc:
        load_vehicle(car(tmp_path, "[driveline]\nJ_e = 5\n", "five"))  # no factor of 1000 helps
    assert "1000" not in exc.value.line()


def test_plausibility_off_accepts_an_unusual_vehicle(tmp_path: Path) -> None:
    veh = load_vehicle(car(tmp_path, '[vehicle]\nplausibility = "off"\n[driveline]\nJ_e = 2.5\n'))
    assert veh.driveline.J_e == 2.5


def test_flash_budget_refuses_a_large_grid_before_solving(tmp_path: Path) -> None:
    """A 100 x 100 grid of 60 steps needs 100 * 100 * (1 + 2 * 60) 16-bit words: refused with that size."""
    vehicle = car(tmp_path, "[grid]\ngamma_e0 = { min = 30.0, max = 120.0, samples = 100 }\n"
                            "dgamma_c = { min = 5.0, max = 40.0, samples = 100 }\n")
    res = subprocess.run([str(CLUTCHGEN), "firmware", "--vehicle", str(vehicle), "--out", str(tmp_path / "fw")],
                         capture_output=True, text=True, timeout=60, check=False,
                         env={**os.environ, "CLUTCHGEN_CHECKPOINTS": "1"})
    assert res.returncode == 2
    assert "checkpoint compile" not in res.stderr  # nothing was solved
    assert f"take {100 * 100 * 121 * 2} bytes" in res.stderr and "flash_budget = 64 KiB" in res.stderr
    assert not (tmp_path / "fw").exists()


@pytest.mark.parametrize(("word_length", "layout"), [(16, "full"), (32, "full"), (16, "separable")])
def test_predicted_table_bytes_are_the_quantised_tables(fw_default: Built, word_length: int, layout: str) -> None:
    """The budget's size, known before solving, is what the quantiser then stores."""
    from gen.codegen.quantise import quantise_tables

    tab = fw_default.fw.tables
    qt = quantise_tables(tab, word_length, layout, 1.0, "test")
    ne, nc, n = tab.shape
    assert table_bytes(ne, nc, n, word_length, layout) == qt.nbytes


def test_j_v_alone_gives_tables_and_firmware_and_says_what_it_derived(tmp_path: Path) -> None:
    """A heavier car given by J_v = 0.69 only: the plant's mass follows, (J_v i^2 - I_w) / r^2."""
    vehicle = car(tmp_path, "[driveline]\nJ_v = 0.69\n", "heavy")
    mass = (0.69 * 14.0**2 - 3.2) / 0.29**2  # the plant's default ratio, wheel inertia and radius
    res = clutchgen("tables", "--vehicle", str(vehicle), "--out", str(tmp_path / "t.npz"))
    assert res.returncode == 0, res.stderr
    assert f"plant.mass = {mass:.1f} kg derived from driveline.J_v = 0.69" in res.stdout
    res = clutchgen("firmware", "--vehicle", str(vehicle), "--out", str(tmp_path / "fw"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "fw" / "clutch_ctrl.c").is_file()
    veh = load_vehicle(vehicle)
    assert veh.plant.mass == pytest.approx(mass) and veh.driveline.J_v == 0.69


def test_plant_alone_gives_j_v(tmp_path: Path) -> None:
    veh = load_vehicle(car(tmp_path, "[plant]\nmass = 1500.0\nratio = 13.0\n"))
    assert veh.driveline.J_v == pytest.approx((1500.0 * 0.29**2 + 3.2) / 13.0**2)
    assert any("driveline.J_v" in n and "derived" in n for n in veh.notes)


def test_both_given_and_disagreeing_is_still_an_error(tmp_path: Path) -> None:
    with pytest.raises(UserError) as exc:
        load_vehicle(car(tmp_path, "[driveline]\nJ_v = 0.69\n[plant]\nmass = 1175.0\n"))
    assert exc.value.key == "driveline.J_v"


def test_offline_commands_never_refuse_a_simulator_key(tmp_path: Path) -> None:
    """plant.step = 10 ms is wrong for the simulator only: tables and firmware go on, simulate refuses."""
    from gen.config import FIRMWARE_SECTIONS, TABLES_SECTIONS

    vehicle = car(tmp_path, "[plant]\nstep = 0.01\n[standard]\nclutch_rate = -1.0\n")
    assert load_vehicle(vehicle, TABLES_SECTIONS).optimal.N == 60
    assert load_vehicle(vehicle, FIRMWARE_SECTIONS).plant.step == 0.01
    with pytest.raises(UserError) as exc:
        load_vehicle(vehicle)
    assert exc.value.key == "standard.clutch_rate"


def test_utf8_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf[vehicle]\nname = \"with a BOM\"\n")
    assert load_vehicle(p).name == "with a BOM"
