"""The simulator's command line: ``clutchgen simulate``, ``montecarlo`` and ``report`` (issue 4)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.terminal import run_on_a_terminal

from gen.cli import main
from gen.config import load_vehicle
from gen.sim import montecarlo as mc
from gen.sim.report import METRIC_UNITS, STRATEGIES, other_strategy
from gen.sim.simulate import SCENARIOS

pytestmark = pytest.mark.cost(230)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
CLUTCHGEN = Path(sys.executable).parent / "clutchgen"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_chunks(data: bytes) -> list[bytes]:
    """The chunk types of a PNG file, in order."""
    assert data.startswith(PNG_SIGNATURE)
    pos, kinds = 8, []
    while pos < len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        kinds.append(data[pos + 4:pos + 8])
        pos += 12 + length
    return kinds


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    out = capsys.readouterr()
    return status, out.out, out.err


# --------------------------------------------------------------------------- simulate


def test_simulate_prints_every_metric_with_its_unit(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run_cli(capsys, "simulate", "--scenario", "nominal_p40", "--strategy", "manual")
    assert status == 0 and err == ""
    assert "strategy manual" in out and ": locked;" in out
    for name, unit in METRIC_UNITS.items():
        line = next(x for x in out.splitlines() if x.split()[:1] == [name])
        if unit != "-":
            assert line.endswith(unit), line


@pytest.mark.slow
def test_simulate_json_of_the_optimal_c_controller(capsys: pytest.CaptureFixture[str]) -> None:
    """The JSON carries every metric; the predicted synchronisation is activation + horizon (section 3.4)."""
    status, out, _ = run_cli(capsys, "simulate", "--scenario", "nominal_p60", "--strategy", "optimal", "--json")
    assert status == 0
    doc = json.loads(out)
    assert doc["scenario"] == "nominal_p60" and doc["strategy"] == "optimal" and doc["controller"] == "c"
    assert doc["vehicle"] == {"name": VEH.name, "sha256": VEH.sha256}
    m = doc["metrics"]
    assert set(m) == set(METRIC_UNITS) == set(doc["units"])
    assert m["locked"] is True and m["stalled"] is False and m["max_phase"] >= 3
    assert m["t_sync_predicted"] == pytest.approx(m["t_activation"] + VEH.optimal.horizon)
    assert m["slip_time"] == pytest.approx(m["t_lock"] - m["t_engage"])


@pytest.mark.slow
def test_simulate_python_controller_runs_the_same_launch(capsys: pytest.CaptureFixture[str]) -> None:
    """The float reference and the C launch the nominal car alike: the activation instants (decided on
    the same plant within the formats' rounding) are at most one task apart."""
    runs = {}
    for kind in ("c", "python"):
        status, out, _ = run_cli(capsys, "simulate", "--scenario", "nominal_p40", "--strategy", "optimal",
                                 "--controller", kind, "--json")
        assert status == 0
        runs[kind] = json.loads(out)["metrics"]
    assert abs(runs["c"]["t_activation"] - runs["python"]["t_activation"]) <= VEH.controller.period + 1e-9
    assert runs["python"]["locked"] and not runs["python"]["stalled"]


@pytest.mark.parametrize(("option", "value", "names"), [
    ("--scenario", "nominal_p50", list(SCENARIOS)),
    ("--strategy", "automatic", list(STRATEGIES)),
    ("--controller", "fpga", ["c", "python"]),
])
def test_simulate_refuses_unknown_names_in_one_line_listing_the_valid_ones(
        capsys: pytest.CaptureFixture[str], option: str, value: str, names: list[str]) -> None:
    args = {"--scenario": "nominal_p40", "--strategy": "manual", "--controller": "c"}
    args[option] = value
    status, out, err = run_cli(capsys, "simulate", *[x for kv in args.items() for x in kv])
    assert status == 2 and out == ""
    assert len(err.splitlines()) == 1 and option in err and repr(value) in err
    for name in names:
        assert re.search(rf"\b{name}\b", err), name


@pytest.mark.slow
def test_simulate_plot_writes_the_five_figures_deterministically(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Figures 1 to 5 as PNG, without a tIME chunk or a Software tag; rendering the same run again gives
    the same bytes (the simulation itself is deterministic: no noise in this scenario)."""
    from gen.sim.report import figures_of, run_matrix

    out = tmp_path / "plots"
    status, _, _ = run_cli(capsys, "simulate", "--scenario", "ballast_400kg", "--strategy", "optimal",
                           "--plot", str(out))
    assert status == 0
    got = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != "manifest.json"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["files"]) == sorted(got) and manifest["vehicle"]["sha256"] == VEH.sha256
    assert sorted(got) == [
        "fig1_speeds_optimal_vs_standard.png", "fig2_engine_speed_estimate.png", "fig3_optimal_phase_detail.png",
        "fig4_slip_vs_optimal_trajectory.png", "fig5_torques.png"]
    run = run_matrix(VEH, [SCENARIOS["ballast_400kg"]])
    assert figures_of(run, "ballast_400kg") == got  # a second simulation and rendering, in this process
    for data in got.values():
        kinds = png_chunks(data)
        assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"tIME" not in kinds
        assert b"Software" not in data and b"matplotlib" not in data
        # The title (and the PNG's Title text) names the vehicle and its SHA-256.
        assert f"{VEH.name}, SHA-256 {VEH.sha256[:16]}".encode() in data


def test_simulate_plot_into_a_missing_folder_is_refused_before_any_work(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    status, _, err = run_cli(capsys, "simulate", "--scenario", "nominal_p40", "--strategy", "manual",
                             "--plot", str(tmp_path / "no" / "such"))
    assert status == 2 and len(err.splitlines()) == 1 and "--plot" in err
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- Monte Carlo


def test_dispersion_draw_covers_the_documented_ranges() -> None:
    """Each quantity uniform over its range: all inside, and the sample spread close to the range's
    (for n = 4000 uniform samples the min and max are within range / 400 of the ends with probability
    1 - 2 e^-10)."""
    dr = mc.draw(4000, seed=7)
    d = mc.DISPERSION
    for name, (lo, hi) in [("extra_mass", d.extra_mass), ("friction_factor", d.friction_factor),
                           ("stiffness_factor", d.stiffness_factor), ("torque_bias", d.torque_bias),
                           ("can_delay", d.can_delay), ("pedal", d.pedal)]:
        v = getattr(dr, name)
        assert np.all((v >= lo) & (v <= hi)), name
        assert v.min() - lo < (hi - lo) / 400 and hi - v.max() < (hi - lo) / 400, name
    assert (d.extra_mass, d.friction_factor, d.stiffness_factor) == ((0.0, 400.0), (0.75, 1.25), (0.85, 1.15))
    assert (d.torque_bias, d.can_delay) == ((-0.10, 0.10), (0.030, 0.050))
    assert np.array_equal(mc.draw(50, seed=7).pedal, mc.draw(50, seed=7).pedal)
    assert not np.array_equal(mc.draw(50, seed=7).pedal, mc.draw(50, seed=8).pedal)


def test_fleet_of_a_draw_applies_every_dispersed_quantity() -> None:
    from gen.sim.plant import vehicle_inertia

    dr = mc.draw(6, seed=1)
    fleet = mc.fleet_of_draw(VEH, dr)
    pv = VEH.plant
    assert np.allclose(fleet.plant.J_v, vehicle_inertia(pv.mass + dr.extra_mass, pv.wheel_radius,
                                                        pv.wheel_inertia, pv.ratio), rtol=1e-12)
    assert np.allclose(fleet.plant.friction_scale, pv.friction_scale * dr.friction_factor)
    assert np.allclose(fleet.plant.k, VEH.driveline.k * dr.stiffness_factor)
    assert np.allclose(fleet.can.torque_bias, dr.torque_bias) and np.allclose(fleet.can.delay, dr.can_delay)
    assert np.allclose(fleet.pedal_values[-1], dr.pedal)


@pytest.mark.slow
def test_montecarlo_writes_its_outputs_and_is_reproducible(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = []
    for k in range(2):
        out = tmp_path / f"mc{k}"
        # 2.5 s of launch: the accounting is what is tested here, a car not locked by then counts as failed.
        status, text, err = run_cli(capsys, "montecarlo", "--n", "8", "--seed", "5", "--duration", "2.5",
                                    "--out", str(out))
        assert status == 0 and err == ""
        assert "| optimal |" in text and "| standard |" in text and "| manual |" in text
        files.append(out)
    a, b = files
    assert sorted(p.name for p in a.iterdir()) == ["cars.csv", "histograms.png", "manifest.json", "montecarlo.md",
                                                  "summary.json"]
    veh = load_vehicle(None)
    assert f"SHA-256 `{veh.sha256}`" in (a / "montecarlo.md").read_text()
    assert json.loads((a / "summary.json").read_text())["vehicle"] == {"name": veh.name, "sha256": veh.sha256}
    assert (a / "cars.csv").read_text().splitlines()[1].endswith(f",{veh.name},{veh.sha256}")
    assert (a / "cars.csv").read_bytes() == (b / "cars.csv").read_bytes()
    assert (a / "histograms.png").read_bytes() == (b / "histograms.png").read_bytes()
    doc = json.loads((a / "summary.json").read_text())
    assert doc["n"] == 8 and doc["seed"] == 5
    for name in STRATEGIES:
        s = doc["strategies"][name]
        assert s["yield"] == pytest.approx(s["succeeded"] / 8)
        assert s["succeeded"] + s["stalled"] + s["not_locked"] == 8
        p = s["peak_jerk_m_s3"]
        assert p["p5"] <= p["p50"] <= p["p95"]
    rows = (a / "cars.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[0].startswith("car,extra_mass_kg,")


def test_montecarlo_refuses_a_non_positive_count_or_duration(capsys: pytest.CaptureFixture[str]) -> None:
    from gen.cli.pipeline import DURATION_S

    status, _, err = run_cli(capsys, "montecarlo", "--n", "0")
    assert status == 2 and len(err.splitlines()) == 1 and "--n" in err
    status, _, err = run_cli(capsys, "montecarlo", "--duration", "0")
    assert status == 2 and len(err.splitlines()) == 1 and "--duration" in err
    assert DURATION_S == mc.DURATION  # the parser's default is the module's


@pytest.mark.slow
def test_montecarlo_progress_bar_on_a_terminal_only() -> None:
    # 0.5 s launches: the bar counts cars, whatever their launches give
    status, err = run_on_a_terminal(CLUTCHGEN, "montecarlo", "--n", "3", "--duration", "0.5")
    assert status == 0 and "3 cars" in err and "/3" in err
    status, err = run_on_a_terminal(CLUTCHGEN, "montecarlo", "--n", "3", "--duration", "0.5", "--quiet")
    assert status == 0 and err == ""


# --------------------------------------------------------------------------- report


@pytest.mark.slow
def test_report_writes_the_matrix_table_and_every_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One Markdown table, a row per scenario and strategy (14 x 4: the optimal strategy under both
    controller.strategy values, the standard and the manual), and the five figures of every scenario for
    each controller.strategy;
    no progress bar without a terminal; with --mdf, an MDF4 log of every launch (one run of the matrix for
    both: the logs' own contents are tests/interop/test_logs.py's)."""
    from asammdf import MDF

    veh = load_vehicle()
    own, other = veh.controller.strategy, other_strategy(veh)
    assert {own, other} == {"paper", "tdc"}
    out, logs = tmp_path / "report", tmp_path / "logs"
    status, text, err = run_cli(capsys, "report", "--out", str(out), "--mdf", str(logs))
    assert status == 0 and err == ""
    assert "wrote" in text
    md = (out / "report.md").read_text()
    assert " s wall" not in md  # no wall time inside: the same vehicle gives the same report
    rows = [x for x in md.splitlines()
            if re.match(r"\| `\w+` \| (optimal \((paper|tdc)\)|standard|manual) \|", x)]
    assert len(rows) == len(SCENARIOS) * (len(STRATEGIES) + 1)
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", md)
    # The five figures of each scenario for the optimal strategy under each controller.strategy: the
    # vehicle's in figures/<scenario>/, the other's in figures/<scenario>/optimal-<other>/.
    assert len(links) == 2 * 5 * len(SCENARIOS)
    assert sum(f"/optimal-{other}/fig4_slip_vs_optimal_trajectory.png" in x for x in links) == len(SCENARIOS)
    for link in links:
        assert (out / link).read_bytes().startswith(PNG_SIGNATURE), link
    nominal_figs = md.split("### `nominal_p40`", 1)[1].split("\n### ", 1)[0]
    assert "#### optimal (paper)" in nominal_figs and "#### optimal (tdc)" in nominal_figs
    # Every optimal row is locked (the physics tests in test_hil.py say why); its sync error is a number.
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        if cells[1].startswith("optimal"):
            assert cells[2] == "locked" and re.fullmatch(r"[+-]\d+", cells[-1]), row
    # Issue 9's targets: 5 per nominal launch, 3 per other scenario, each row a measured figure, a bound and
    # whether it is met (tests/sim/test_targets.py checks the figures).
    # One table for each controller.strategy.
    section = md.split("## Lock-up targets", 1)[1].split("\n## ", 1)[0]
    parts = section.split("\n### ")[1:]
    assert [p.split("\n", 1)[0] for p in parts] == [f"optimal ({own})", f"optimal ({other})"]
    nominal = sum(s.startswith("nominal_") for s in SCENARIOS)
    for part in parts:
        trows = [x for x in part.splitlines() if re.match(r"\| \w+ \| .+ \| (<=|>=) [-+.\de]+ \S+ \| (yes|no) \|$", x)]
        assert len(trows) == 5 * nominal + 3 * (len(SCENARIOS) - nominal)
        met = sum(x.endswith("| yes |") for x in trows)
        assert f"Lock-up targets of issue 9: {met} of {len(trows)} met." in part
    names = sorted(p.name for p in logs.iterdir() if p.name != "manifest.json")  # the folder's list, see gen.output
    assert names == sorted(f"{sc}_{st}.mf4" for sc in SCENARIOS for st in (*STRATEGIES, f"optimal-{other}"))
    with MDF(str(logs / "nominal_p40_standard.mf4")) as mdf:
        assert "nominal_p40" in mdf.header.comment and "standard" in mdf.header.comment
        assert {g.channel_group.acq_name for g in mdf.groups} == {"plant step", "controller period", "CAN frames"}
