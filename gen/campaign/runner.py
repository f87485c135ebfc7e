"""Running a campaign on dask.distributed: a LocalCluster sized to the machine, or an existing scheduler.

The client generates each variant's firmware once, checks the output folder (and
marks it as a campaign's once the cluster is reached), ships one
:class:`~gen.campaign.chunks.VariantJob` per variant as the result of a task of its
own, submits one task per chunk not yet in the folder and writes each partition as
its chunk completes, in whatever order that is. Dask reschedules the chunks of a
lost worker. The job is a task's result and not scattered data because the
scheduler can recompute a lost result from the task, which holds the job, while
scattered data lost with its last holder is gone for good (and the scheduler's
memory manager may drop a broadcast's extra copies at any time), and every chunk
that needs it is cancelled. An interrupted run leaves every finished partition in
place for ``--resume``. The summary is built from the partitions alone, so a resumed campaign
and an uninterrupted one end with the same files.

``scheduler="synchronous"`` runs every chunk in this process with Dask's synchronous
scheduler, in chunk order: the reference the cluster runs are compared with.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gen.campaign import store
from gen.campaign.chunks import ChunkResult, VariantJob, firmware_sha256, run_chunk
from gen.campaign.spec import CampaignSpec, Variant
from gen.codegen.firmware import Firmware, generate
from gen.errors import UserError

SYNCHRONOUS = "synchronous"

#: Firmware generated in this process, by the variant vehicle's identity (generated once per variant).
_FIRMWARE: dict[str, Firmware] = {}


@dataclass
class CampaignRun:
    """What one run did: the chunks it computed (in completion order) and skipped, and the workers' work.

    ``builds``: (host, pid, variant) of every C compilation a worker did for a chunk;
    ``places``: (host, pid) that computed each chunk; ``chunk_seconds``,
    ``chunk_cpu_seconds``: each computed chunk's wall and CPU time inside its task [s];
    ``wall_s``: the whole run [s], from the folder checked to the summary written;
    ``cluster_s``: starting or joining the cluster [s]; ``compute_s``: from the first task
    submitted to the last partition written [s]; ``workers``: the cluster's size when the
    tasks were submitted (1 for the synchronous scheduler).
    """

    out: Path
    computed: list[tuple[str, int]] = field(default_factory=list)
    skipped: set[tuple[str, int]] = field(default_factory=set)
    builds: list[tuple[str, int, str]] = field(default_factory=list)
    chunk_seconds: list[float] = field(default_factory=list)
    chunk_cpu_seconds: list[float] = field(default_factory=list)
    places: dict[tuple[str, int], tuple[str, int]] = field(default_factory=dict)
    wall_s: float = 0.0
    cluster_s: float = 0.0
    compute_s: float = 0.0
    workers: int = 0


def _firmware(v: Variant) -> Firmware:
    key = json.dumps(v.vehicle.raw, sort_keys=True)
    if key not in _FIRMWARE:
        _FIRMWARE[key] = generate(v.vehicle)
    return _FIRMWARE[key]


def jobs(spec: CampaignSpec) -> list[VariantJob]:
    """One job per variant, with its firmware (generated once per variant) when a strategy is optimal."""
    out = []
    for v in spec.variants:
        files: dict[str, bytes] = {}
        fw_spec, sha = None, ""
        if "optimal" in spec.strategies:
            fw = _firmware(v)
            files = {k: b for k, b in fw.files.items() if k.endswith((".c", ".h"))}
            fw_spec, sha = fw.spec, firmware_sha256(fw.files)
        out.append(VariantJob(v.name, v.vehicle, files, fw_spec, sha, spec.seed, spec.cars, spec.chunk_cars,
                              spec.strategies, spec.duration, spec.dispersion))
    return out


def identity(spec: CampaignSpec, js: list[VariantJob]) -> dict[str, Any]:
    """campaign.json: the spec's identity and each variant's firmware hash."""
    return {"campaign": spec.identity(), "spec_sha256": spec.sha256(),
            "firmware_sha256": {j.name: j.fw_sha256 for j in js}}


def default_workers() -> int:
    """Workers of the default LocalCluster: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


OnChunk = Callable[[ChunkResult, Any], None]


def run_campaign(spec: CampaignSpec, out: Path, *, scheduler: str | None = None, workers: int | None = None,
                 resume: bool = False, progress: Callable[[int], None] | None = None,
                 on_start: Callable[[int, int], None] | None = None, on_chunk: OnChunk | None = None,
                 summarise: bool = True) -> CampaignRun:
    """Run (or continue) the campaign into ``out``.

    ``scheduler``: None for a LocalCluster of ``workers`` processes (default: one per
    core), ``"synchronous"`` for no cluster, else a scheduler address. ``on_start(total,
    done)`` is called once the folder is checked; ``progress(1)`` and ``on_chunk(result,
    client)`` after each partition is written (``client`` is None without a cluster).
    """
    if workers is not None and workers < 1:
        raise UserError("clutchgen campaign", "--workers", f"expected a number of workers >= 1, got {workers}")
    if workers is not None and scheduler is not None:
        raise UserError("clutchgen campaign", "--workers", "sizes the local cluster only: with --scheduler the "
                        "cluster's own workers run")
    out = Path(out)
    js = jobs(spec)
    ident = identity(spec, js)
    store.check(out, ident, resume)
    sizes = {j.name: j.n_chunks for j in js}
    run = CampaignRun(out)
    run.skipped = store.finished(out, sizes)
    todo = [(j, i) for j in js for i in range(j.n_chunks) if (j.name, i) not in run.skipped]
    if on_start is not None:
        on_start(sum(sizes.values()), len(run.skipped))
    start = time.perf_counter()

    def done(res: ChunkResult, client: Any) -> None:
        store.write_partition(out, res.variant, res.index, res.parquet)
        run.computed.append((res.variant, res.index))
        run.chunk_seconds.append(res.seconds)
        run.chunk_cpu_seconds.append(res.cpu_seconds)
        run.places[(res.variant, res.index)] = (res.host, res.pid)
        if res.built:
            run.builds.append((res.host, res.pid, res.variant))
        if progress is not None:
            progress(1)
        if on_chunk is not None:
            on_chunk(res, client)

    if scheduler == SYNCHRONOUS or not todo:
        store.mark(out, ident)
        _synchronous(todo, done)
        run.workers, run.compute_s = 1, time.perf_counter() - start
    else:
        # The folder is made only once the cluster is there: an unreachable scheduler writes nothing.
        _distributed(todo, done, scheduler, workers, run, lambda: store.mark(out, ident))
    if summarise:
        from gen.campaign.summary import summary_files

        store.write_summary(out, summary_files(spec, store.read_all(out, sizes)))
    run.wall_s = time.perf_counter() - start
    return run


def _job(job: VariantJob) -> VariantJob:
    """The job itself: a task whose result a lost worker's replacement can recompute."""
    return job


def _synchronous(todo: list[tuple[VariantJob, int]], done: Callable[[ChunkResult, Any], None]) -> None:
    from dask.delayed import delayed

    for job, index in todo:
        res = delayed(run_chunk, pure=True)(job, index).compute(scheduler=SYNCHRONOUS)
        done(res, None)


def _client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers or default_workers()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,  # type: ignore[no-untyped-call]
                               dashboard_address=None, silence_logs=logging.ERROR)
        return Client(cluster), cluster  # type: ignore[no-untyped-call]
    try:
        return Client(scheduler, timeout="10s"), None  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError("clutchgen campaign", "--scheduler", f"expected a reachable Dask scheduler at "
                        f"{scheduler!r} ({' '.join(str(exc).split())})") from exc


def _distributed(todo: list[tuple[VariantJob, int]], done: Callable[[ChunkResult, Any], None],
                 scheduler: str | None, workers: int | None, run: CampaignRun,
                 begin: Callable[[], None]) -> None:
    from distributed import as_completed

    start = time.perf_counter()
    client, cluster = _client(scheduler, workers)
    futures: list[Any] = []
    try:
        run.workers = len(client.scheduler_info().get("workers", {}))
        run.cluster_s = time.perf_counter() - start
        begin()
        start = time.perf_counter()
        shipped = {j.name: client.submit(_job, j, pure=False, key=f"job-{j.name}-{os.getpid()}-{time.monotonic_ns()}")
                   for j in {j.name: j for j, _ in todo}.values()}
        futures = [client.submit(run_chunk, shipped[j.name], i, pure=False, key=f"chunk-{j.name}-{i:06d}-"
                                 f"{os.getpid()}-{time.monotonic_ns()}") for j, i in todo]
        for fut in as_completed(futures):  # type: ignore[no-untyped-call]
            done(fut.result(), client)
        run.compute_s = time.perf_counter() - start
    finally:
        if futures:
            client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
