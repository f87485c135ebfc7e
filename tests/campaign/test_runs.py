"""Campaigns on Dask (issue 14): the same Parquet whatever the cluster, a lost worker, an interrupted run resumed.

Every run here is the small campaign of helpers.campaigns (two variants, four chunks of
three cars, two strategies); the reference is the synchronous scheduler (no cluster).
Clusters have at most two workers. Nothing waits on time: the worker is killed, and the
run interrupted, from the callback that reports a written partition.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers.campaigns import partitions, same_contents, small_spec, summary, write_spec

from gen.campaign import store
from gen.campaign.chunks import COLUMNS, STATUSES, ChunkResult
from gen.campaign.runner import CampaignRun, run_campaign
from gen.campaign.spec import parse_spec
from gen.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.cost(210)]

SIZES = {"reference": 2, "heavy": 2}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, CampaignRun]:
    """The small campaign with no cluster (Dask's synchronous scheduler, in this process)."""
    out = tmp_path_factory.mktemp("sync") / "campaign"
    return out, run_campaign(small_spec(), out, scheduler="synchronous")


def test_every_car_and_strategy_is_a_row_of_its_chunk(reference: tuple[Path, CampaignRun]) -> None:
    out, run = reference
    assert run.computed == [(v, i) for v in SIZES for i in range(2)]  # in chunk order, without a cluster
    table = store.read_all(out, SIZES)
    assert tuple(table.column_names) == COLUMNS and table.num_rows == 2 * 6 * 2
    keys = set(zip(*(table.column(c).to_pylist() for c in ("variant", "strategy", "car")), strict=True))
    assert keys == {(v, s, c) for v in SIZES for s in ("optimal", "standard") for c in range(6)}
    for path in sorted((out / "data").rglob("*.parquet")):
        part = pq.read_table(path)
        chunk = int(path.stem.split("-")[1])
        assert set(part.column("chunk").to_pylist()) == {chunk}
        assert set(part.column("car").to_pylist()) == set(range(3 * chunk, 3 * chunk + 3))
        assert {part.column("variant")[0].as_py()} == {path.parent.name.split("=")[1]}
    # The summary restates the rows: yield and percentiles over the successful cars (numpy's linear percentile).
    doc = json.loads((out / "summary" / "summary.json").read_text())
    rows = table.to_pylist()
    for rec in doc["summary"]:
        mine = [r for r in rows if r["variant"] == rec["variant"] and r["strategy"] == rec["strategy"]]
        ok = [r for r in mine if r["status"] == "locked"]
        assert rec["cars"] == 6 and rec["succeeded"] == len(ok) and rec["yield"] == len(ok) / 6
        assert rec["not_locked"] == sum(r["status"] == "not_locked" for r in mine)
        if ok:
            slip = [r["slip_time_s"] for r in ok]
            assert rec["slip_time_s"]["p50"] == pytest.approx(float(np.median(slip)), rel=1e-12)
            energy = [r["dissipated_energy_j"] / 1e3 for r in ok]
            assert rec["dissipated_energy_kj"]["p95"] == pytest.approx(float(np.percentile(energy, 95)), rel=1e-12)
    assert {(r["variant"], r["strategy"]) for r in doc["summary"]} == {(v, s) for v in SIZES
                                                                       for s in ("optimal", "standard")}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_local_cluster_gives_the_synchronous_parquet(tmp_path: Path, reference: tuple[Path, CampaignRun],
                                                       workers: int) -> None:
    ref, _ = reference
    run = run_campaign(small_spec(), tmp_path / "campaign", workers=workers)
    assert run.workers == workers and sorted(run.computed) == sorted((v, i) for v in SIZES for i in range(2))
    # Identical Parquet files, hence identical contents, and the same summary.
    assert partitions(tmp_path / "campaign") == partitions(ref)
    assert same_contents(store.read_all(tmp_path / "campaign", SIZES), store.read_all(ref, SIZES))
    assert summary(tmp_path / "campaign") == summary(ref)
    # Each worker process compiled a variant's C at most once, whatever number of its chunks it ran.
    assert len(run.builds) == len(set(run.builds))
    pids = {pid for _, pid in run.places.values()}
    assert len(pids) == workers
    assert len(run.builds) <= workers * len(SIZES)
    if workers == 1:
        assert len(run.builds) == len(SIZES) < len(run.computed)


def test_a_worker_killed_mid_campaign_is_replaced_and_the_result_is_identical(
        tmp_path: Path, reference: tuple[Path, CampaignRun]) -> None:
    ref, _ = reference
    killed: list[int] = []

    def kill_after_first(res: ChunkResult, client: Any) -> None:
        if not killed:
            assert len(store.finished(tmp_path / "campaign", SIZES)) == 1  # three chunks still to come
            killed.append(res.pid)
            os.kill(res.pid, signal.SIGKILL)  # a worker process of the cluster this test started

    run = run_campaign(small_spec(), tmp_path / "campaign", workers=2, on_chunk=kill_after_first)
    assert killed and len(run.computed) == 4
    after = run.computed[1:]
    assert all(run.places[c][1] != killed[0] for c in after)  # the lost worker computed nothing more
    assert partitions(tmp_path / "campaign") == partitions(ref)
    assert summary(tmp_path / "campaign") == summary(ref)


class UserInterruptError(Exception):
    """Stands for the user's Ctrl-C in the middle of a run."""


def test_an_interrupted_campaign_resumed_equals_an_uninterrupted_one_and_recomputes_nothing_finished(
        tmp_path: Path, reference: tuple[Path, CampaignRun], capsys: pytest.CaptureFixture[str]) -> None:
    ref, _ = reference
    spec_file = write_spec(tmp_path)
    out = tmp_path / "campaign"

    def stop_after_two(res: ChunkResult, client: Any) -> None:
        if len(store.finished(out, SIZES)) >= 2:
            raise UserInterruptError

    with pytest.raises(UserInterruptError):
        run_campaign(parse_spec(spec_file.read_text(), str(spec_file), spec_file), out, workers=1,
                     on_chunk=stop_after_two)
    done = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "data").rglob("*.parquet")}
    assert len(done) == 2 and not (out / "summary").exists()  # no summary until the campaign is complete
    status, text, err = _cli(capsys, "campaign", str(spec_file), "--out", str(out), "--resume",
                             "--scheduler", "synchronous")
    assert status == 0 and err == "" and "2 chunks computed (12 launches)" in text and "2 already done" in text
    # The finished partitions were neither rewritten nor replaced (same inode, same modification time).
    assert {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in done} == done
    assert partitions(out) == partitions(ref)
    assert summary(out) == summary(ref)


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    got = capsys.readouterr()
    return status, got.out, got.err


#: Two variants made to fail with the manual strategy (phase 1 only, never reopening), 400 kg up a 30 % grade:
#: "worn" transmits 2 % of the calibrated torque, "grabby" three times it.
FAILING = """\
[campaign]
seed = 5
cars = 3
chunk_cars = 2
strategies = ["manual"]
duration = 2.0
[dispersion]
extra_mass = [400.0, 400.0]
friction_factor = [1.0, 1.0]
pedal = [0.2, 0.3]
slope = [0.3, 0.3]
[[variant]]
name = "worn"
[variant.overrides.vehicle]
plausibility = "off"          # a clutch worn to 2 % of its friction is no plausible car: on purpose
[variant.overrides.plant]
friction_scale = 0.02
[[variant]]
name = "grabby"
[variant.overrides.plant]
friction_scale = 3.0
"""


def test_stalled_and_unlocked_launches_are_recorded_never_dropped(tmp_path: Path) -> None:
    spec = small_spec(FAILING)
    out = tmp_path / "campaign"
    run_campaign(spec, out, scheduler="synchronous")
    t = store.read_all(out, {"worn": 2, "grabby": 2})
    assert t.num_rows == 6  # every car, failed or not
    rows = {(r["variant"], r["car"]): r for r in t.to_pylist()}
    assert set(rows) == {(v, c) for v in ("worn", "grabby") for c in range(3)}
    veh = spec.variants[0].vehicle
    p = veh.plant
    for r in rows.values():
        assert r["status"] in STATUSES and r["success"] == (r["status"] == "locked")
        # The plant's definition of a stall: the engine fell below plant.stall_speed.
        assert (r["status"] == "stalled") == (r["min_engine_speed_rad_s"] < p.stall_speed)
        if not r["success"]:
            assert np.isnan(r["slip_time_s"]) or r["status"] == "not_locked"
    # The worn clutch holds at most 0.02 x static_ratio x the largest command (controller.torque_max): far less
    # than the grade's load m g r sin(atan 0.3) / i, so the car never moves and its gearbox, on the shaft alone,
    # cannot reach the running engine's speed (above stall_speed): no lock-up, and no stall (little drag).
    load = (p.mass + 400.0) * 9.80665 * p.wheel_radius * np.sin(np.arctan(0.3)) / p.ratio
    assert 0.02 * p.static_ratio * veh.controller.torque_max < load / 10
    assert [rows[("worn", c)]["status"] for c in range(3)] == ["not_locked"] * 3
    # Three times the calibrated torque, never reopened, drags the engine under its stall speed.
    assert [rows[("grabby", c)]["status"] for c in range(3)] == ["stalled"] * 3
    doc = json.loads((out / "summary" / "summary.json").read_text())
    counts = {(r["variant"], r["strategy"]): (r["cars"], r["succeeded"], r["stalled"], r["not_locked"])
              for r in doc["summary"]}
    assert counts == {("worn", "manual"): (3, 0, 0, 3), ("grabby", "manual"): (3, 0, 3, 0)}
    md = (out / "summary" / "summary.md").read_text()
    assert "| worn | manual | 0.0 % (0/3) | 0 | 3 |" in md and "| grabby | manual | 0.0 % (0/3) | 3 | 0 |" in md
    assert (out / "summary" / "worst.csv").read_text().count("\n") == 1 + 6
