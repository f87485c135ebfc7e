"""Campaign specs (issue 14): the example, the draws of a chunk, and every malformed spec as one line, exit 2."""

from __future__ import annotations

import json
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from helpers.campaigns import manual_small, partitions, small_spec, write_spec
from helpers.terminal import run_on_a_terminal

from gen.campaign.chunks import chunk_draw
from gen.campaign.runner import jobs
from gen.campaign.spec import EXAMPLE, parse_spec
from gen.cli import main
from gen.config import load_vehicle
from gen.sim.montecarlo import DISPERSION, DRAWN, draw

pytestmark = pytest.mark.cost(40)  # scheduling only: tests/helpers/schedule.py

VEH = load_vehicle()
CLUTCHGEN = Path(sys.executable).parent / "clutchgen"


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    out = capsys.readouterr()
    return status, out.out, out.err


def test_example_is_printed_parses_and_has_two_variants(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run_cli(capsys, "campaign", "--example")
    assert status == 0 and err == "" and out == EXAMPLE
    spec = parse_spec(out, "example.toml")
    assert [v.name for v in spec.variants] == ["reference", "heavy"]
    heavy = spec.variants[1].vehicle
    # The override is a consistent car: J_v = (m r^2 + I_w) / i^2 with the heavier mass.
    p = heavy.plant
    assert heavy.driveline.J_v == pytest.approx((p.mass * p.wheel_radius**2 + p.wheel_inertia) / p.ratio**2, rel=1e-3)
    assert heavy.plant.mass == VEH.plant.mass + 200.0
    # Every documented key of the example is the value it states (the dispersion of issue 4 plus wear and slope).
    d = spec.dispersion
    assert d.friction_factor == DISPERSION.friction_factor and d.can_delay == (0.030, 0.050)
    assert d.clutch_wear == (0.0, 1.0) and d.slope == (0.0, 0.05) and d.wear_torque_loss == 0.15
    assert spec.with_cars(7).cars == 7 and spec.with_cars(7).n_chunks() == 1


def test_a_chunk_is_drawn_from_seed_variant_and_index_only() -> None:
    """Chunk c of variant v: default_rng(SeedSequence(seed, spawn_key=(crc32(v), c))), quantities in order."""
    spec = small_spec()
    heavy = jobs(small_spec(manual_small()))[1]
    dr = chunk_draw(heavy, 1)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(zlib.crc32(b"heavy"), 1)))
    for name in DRAWN:
        lo, hi = getattr(spec.dispersion, name)
        assert np.array_equal(getattr(dr, name), rng.uniform(lo, hi, 3)), name
    # Neither the other variants nor the number of cars (past this chunk) change it.
    only_heavy = ('[campaign]\nseed = 11\ncars = 60\nchunk_cars = 3\nstrategies = ["manual"]\n'
                  '[dispersion]\nclutch_wear = [0.0, 1.0]\nslope = [0.0, 0.05]\n[[variant]]\nname = "heavy"\n'
                  '[variant.overrides.plant]\nmass = 1375.0\n[variant.overrides.driveline]\nJ_v = 0.6063\n')
    alone = jobs(small_spec(only_heavy))
    assert [j.name for j in alone] == ["heavy"]
    assert np.array_equal(chunk_draw(alone[0], 1).pedal, dr.pedal)
    assert not np.array_equal(chunk_draw(heavy, 0).pedal, dr.pedal)
    # Clutch wear takes up to wear_torque_loss of the torque per command at the end of the facing life.
    assert np.array_equal(dr.clutch_friction, dr.friction_factor * (1.0 - 0.15 * dr.clutch_wear))


def test_montecarlo_draws_are_those_of_issue_4() -> None:
    """The new quantities are drawn after the six of issue 4, whose values therefore stay as they were."""
    dr = draw(5, seed=3)
    rng = np.random.default_rng(3)
    for name in DRAWN[:6]:
        lo, hi = getattr(DISPERSION, name)
        assert np.array_equal(getattr(dr, name), rng.uniform(lo, hi, 5)), name
    assert not dr.clutch_wear.any() and not dr.slope.any()
    assert np.array_equal(dr.clutch_friction, dr.friction_factor)


BAD_SPECS = [
    ("[campaign]\nseed = 1\n[[variant]]\nname = 'a'\n[extra]\nx = 1\n", "extra: unknown section"),
    ("[campaign]\nsede = 1\n[[variant]]\nname = 'a'\n", "campaign.sede: unknown key"),
    ("[campaign]\ncars = 0\n[[variant]]\nname = 'a'\n", "campaign.cars: expected an integer in 1 .."),
    ("[campaign]\ncars = 'ten'\n[[variant]]\nname = 'a'\n", "campaign.cars: expected an integer"),
    ("[campaign]\nseed = -1\n[[variant]]\nname = 'a'\n", "campaign.seed: expected an integer in 0 .."),
    ("[campaign]\nstrategies = ['optimal', 'fast']\n[[variant]]\nname = 'a'\n", "campaign.strategies: expected"),
    ("[campaign]\nstrategies = []\n[[variant]]\nname = 'a'\n", "campaign.strategies: expected"),
    ("[campaign]\nduration = 0\n[[variant]]\nname = 'a'\n", "campaign.duration: expected a time in (0, 60] s"),
    ("[dispersion]\npedal = [0.9, 0.2]\n[[variant]]\nname = 'a'\n", "dispersion.pedal: expected low <= high"),
    ("[dispersion]\npedal = [0.2, 1.2]\n[[variant]]\nname = 'a'\n", "dispersion.pedal: expected values <= 1"),
    ("[dispersion]\ncan_delay = [0.03]\n[[variant]]\nname = 'a'\n", "dispersion.can_delay: expected [low, high] [s]"),
    ("[dispersion]\nextra_mass = [0, 'x']\n[[variant]]\nname = 'a'\n", "dispersion.extra_mass[1]: expected a number"),
    ("[dispersion]\nfriction_factor = [0.0, 1.0]\n[[variant]]\nname = 'a'\n", "dispersion.friction_factor: expected"),
    ("[dispersion]\nwear = [0, 1]\n[[variant]]\nname = 'a'\n", "dispersion.wear: unknown key"),
    ("[dispersion]\nwear_torque_loss = 1.0\n[[variant]]\nname = 'a'\n", "dispersion.wear_torque_loss: expected"),
    ("[campaign]\nseed = 1\n", "variant: expected at least one [[variant]] table"),
    ("[[variant]]\nname = 'a b'\n", "variant[0].name: expected a name"),
    ("[[variant]]\nname = 'a'\n[[variant]]\nname = 'a'\n", "variant[1].name: expected distinct variant names"),
    ("[[variant]]\nname = 'a'\ncolour = 'red'\n", "variant[0].colour: unknown key"),
    ("[[variant]]\nname = 'a'\n[variant.overrides.engine]\nx = 1\n", "variant[0].overrides.engine: unknown section"),
    # A variant's vehicle is validated as a vehicle file: the error names the spec, the variant and the key.
    ("[[variant]]\nname = 'a'\n[variant.overrides.plant]\nmass = 1375.0\n",
     "(variant[0] 'a'): driveline.J_v: expected"),
    ("[[variant]]\nname = 'a'\n[variant.overrides.plant]\nmas = 1.0\n", "(variant[0] 'a'): plant.mas: unknown key"),
    ("[[variant]]\nname = 'a'\nvehicle = 'missing.toml'\n", "missing.toml: expected a readable vehicle file"),
    ("[campaign\nseed = 1\n", "expected valid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD_SPECS, ids=[m for _, m in BAD_SPECS])
def test_malformed_specs_are_one_line_errors_and_write_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                              text: str, message: str) -> None:
    spec = write_spec(tmp_path, text)
    out = tmp_path / "out"
    status, stdout, err = run_cli(capsys, "campaign", str(spec), "--out", str(out), "--scheduler", "synchronous")
    assert status == 2 and stdout == ""
    assert err.count("\n") == 1 and err.startswith("clutchgen: error: ") and message in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


def test_bad_options_and_bad_folders_are_refused_before_any_work(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_spec(tmp_path, manual_small())
    cases = [
        (["--out", str(tmp_path / "o"), "--cars", "0"], "--cars: expected a number of cars in 1 .."),
        (["--out", str(tmp_path / "o"), "--workers", "0"], "--workers: expected a number of workers >= 1"),
        (["--out", str(tmp_path / "o"), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers: sizes"),
        (["--out", str(tmp_path / "no" / "o")], "--out: expected an existing folder"),
        (["--out", str(spec)], "--out: expected a folder, found a file"),
        ([], "SPEC: expected SPEC.toml and --out DIR"),
    ]
    for extra, message in cases:
        status, _, err = run_cli(capsys, "campaign", str(spec), *extra)
        assert status == 2 and message in err and err.count("\n") == 1, (extra, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]
    # A folder of someone else's files is never written into; it stays exactly as it was.
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    status, _, err = run_cli(capsys, "campaign", str(spec), "--out", str(foreign))
    assert status == 2 and "holds other files, which clutchgen does not overwrite" in err
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"] and (foreign / "notes.txt").read_text() == "keep me"


def test_an_existing_campaign_is_continued_only_with_resume_and_only_if_the_same(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One chunk of one car with the manual strategy (no firmware) to make the folder, then the refusals."""
    text = manual_small(0.5)
    spec = write_spec(tmp_path, text)
    out = tmp_path / "out"
    status, _, err = run_cli(capsys, "campaign", str(spec), "--out", str(out), "--cars", "1", "--scheduler",
                             "synchronous", "--quiet")
    assert status == 0 and err == ""
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    marker = json.loads((out / "campaign.json").read_text())
    assert marker["campaign"]["cars"] == 1 and set(marker["firmware_sha256"]) == {"reference", "heavy"}
    status, _, err = run_cli(capsys, "campaign", str(spec), "--out", str(out), "--cars", "1", "--scheduler",
                             "synchronous")
    assert status == 2 and "holds a campaign already: pass --resume" in err
    status, _, err = run_cli(capsys, "campaign", str(spec), "--out", str(out), "--cars", "2", "--resume",
                             "--scheduler", "synchronous")
    assert status == 2 and "--resume: holds another campaign" in err
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    # The same campaign resumed: every chunk is finished, nothing is recomputed, the data stays as it was.
    status, text_out, err = run_cli(capsys, "campaign", str(spec), "--out", str(out), "--cars", "1", "--resume",
                                    "--scheduler", "synchronous")
    assert status == 0 and "0 chunks computed" in text_out and "2 already done" in text_out
    assert {p: m for p, m in before.items() if "data" in p.parts} == {
        p: p.stat().st_mtime_ns for p in out.rglob("*") if "data" in p.parts}


def test_a_progress_bar_over_chunks_on_a_terminal_only(tmp_path: Path) -> None:
    text = manual_small(0.3)
    spec = write_spec(tmp_path, text)
    args = [str(spec), "--cars", "2", "--scheduler", "synchronous"]
    status, err = run_on_a_terminal(CLUTCHGEN, "campaign", *args, "--out", str(tmp_path / "a"))
    assert status == 0 and "campaign" in err and "/2" in err and "chunk" in err, err  # 2 variants x 1 chunk of 3
    status, err = run_on_a_terminal(CLUTCHGEN, "campaign", *args, "--out", str(tmp_path / "b"), "--quiet")
    assert status == 0 and err == ""
    assert partitions(tmp_path / "a") == partitions(tmp_path / "b")


def test_an_unreachable_scheduler_is_a_one_line_error_and_writes_nothing(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Port 1 of this host has no scheduler (connections are refused); the folder is made only once one answers."""
    spec = write_spec(tmp_path, manual_small())
    status, _, err = run_cli(capsys, "campaign", str(spec), "--out", str(tmp_path / "o"), "--scheduler",
                             "tcp://127.0.0.1:1")
    assert status == 2 and "--scheduler: expected a reachable Dask scheduler at 'tcp://127.0.0.1:1'" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]
