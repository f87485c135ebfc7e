"""One chunk of a campaign: its cars, drawn only from (seed, variant, chunk index), launched with every strategy.

:func:`run_chunk` is what a Dask worker runs. It returns the chunk's rows as the bytes
of one Parquet file (one row per car and strategy, :data:`COLUMNS`), so the client,
which owns the output folder, writes it; a worker needs no shared file system.

The cars of chunk c of a variant are ``draw(n, seed, dispersion, stream=(key, c))``
with ``key`` the CRC-32 of the variant's name: nothing else enters (not the number
of workers, not where or when the chunk runs, not the other variants), and the
simulation of a fixed fleet is deterministic, so the rows are bit-identical
wherever they are computed.

The optimal controller is the variant's generated C: the client generates each
variant's firmware once and ships its sources; each worker process compiles it at
most once (kept in :data:`_CONTROLLERS` by the firmware's hash; the shared object
itself is cached on disk by gen.twins.build, behind a file lock so that two workers
of one machine never compile the same sources at the same time).
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import os
import socket
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from gen.codegen.layout import Phase
from gen.codegen.spectypes import Spec
from gen.config import Vehicle
from gen.sim.hil import FIRMWARE_CACHE, CController, firmware_dir
from gen.sim.metrics import Metrics
from gen.sim.montecarlo import DRAWN, Dispersion, Draw, draw, fleet_of_draw
from gen.sim.report import make_controller
from gen.sim.simulate import Controller, simulate

#: Outcome of a launch: locked without stall (the yield), stalled, or neither by the end of the run.
STATUSES = ("locked", "stalled", "not_locked")

#: Column units of the draws (the Draw field -> column name).
DRAW_COLUMNS = {"extra_mass": "extra_mass_kg", "friction_factor": "friction_factor",
                "stiffness_factor": "stiffness_factor", "torque_bias": "torque_bias", "can_delay": "can_delay_s",
                "pedal": "pedal", "clutch_wear": "clutch_wear", "slope": "slope"}
#: Metric columns: (Metrics field, column name, scale from the field's SI unit).
METRIC_COLUMNS = (
    ("t_engage", "t_engage_s", 1.0), ("t_lock", "t_lock_s", 1.0), ("slip_time", "slip_time_s", 1.0),
    ("peak_jerk", "peak_jerk_m_s3", 1.0), ("slip_rate_at_lock", "slip_rate_at_lock_rad_s2", 1.0),
    ("dissipated_energy", "dissipated_energy_j", 1.0), ("min_engine_speed", "min_engine_speed_rad_s", 1.0),
    ("oscillation", "oscillation_rad_s", 1.0), ("y1_rms", "y1_rms_rad_s", 1.0),
)

#: The schema of every partition, in column order.
SCHEMA = pa.schema(
    [("variant", pa.string()), ("chunk", pa.int32()), ("car", pa.int64()), ("strategy", pa.string())]
    + [(c, pa.float64()) for c in DRAW_COLUMNS.values()]
    + [("clutch_friction", pa.float64()), ("status", pa.string()), ("success", pa.bool_()),
       ("fallback", pa.bool_()), ("max_phase", pa.int8()), ("lockups", pa.int32())]
    + [(c, pa.float64()) for _, c, _ in METRIC_COLUMNS]
)
COLUMNS = tuple(SCHEMA.names)


def variant_key(name: str) -> int:
    """The variant's part of every chunk's random stream: CRC-32 of its name (stable across runs and orders)."""
    return zlib.crc32(name.encode("utf-8"))


@dataclass(frozen=True)
class VariantJob:
    """Everything a worker needs for the chunks of one variant (shipped once per variant and worker).

    ``c_files``: the generated firmware's C sources and headers; ``fw_spec``: its interface
    spec; ``fw_sha256``: the hash of the whole generated package (empty, with no sources,
    when no strategy is ``optimal``). ``duration`` [s] per launch.
    """

    name: str
    vehicle: Vehicle
    c_files: dict[str, bytes]
    fw_spec: Spec | None
    fw_sha256: str
    seed: int
    cars: int
    chunk_cars: int
    strategies: tuple[str, ...]
    duration: float
    dispersion: Dispersion

    @property
    def n_chunks(self) -> int:
        """Chunks of this variant."""
        return -(-self.cars // self.chunk_cars)

    def chunk_cars_of(self, index: int) -> range:
        """The variant's car numbers in chunk ``index``."""
        if not 0 <= index < self.n_chunks:
            raise ValueError(f"chunk {index} outside 0 .. {self.n_chunks - 1}")
        first = index * self.chunk_cars
        return range(first, min(first + self.chunk_cars, self.cars))


def chunk_draw(job: VariantJob, index: int) -> Draw:
    """The cars of chunk ``index``: from (seed, variant, index) only."""
    return draw(len(job.chunk_cars_of(index)), job.seed, job.dispersion, stream=(variant_key(job.name), index))


@dataclass(frozen=True)
class ChunkResult:
    """A finished chunk: its Parquet bytes, where it ran, whether that worker compiled the C for it, its wall
    time and the CPU time of its process [s] (the second is what a loaded machine does not inflate)."""

    variant: str
    index: int
    parquet: bytes
    host: str
    pid: int
    built: bool
    seconds: float
    cpu_seconds: float


#: This process's compiled optimal controllers, by firmware hash.
_CONTROLLERS: dict[str, CController] = {}


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _optimal(job: VariantJob) -> tuple[CController, bool]:
    """The variant's compiled C controller in this process: (controller, whether it was built just now)."""
    ctrl = _CONTROLLERS.get(job.fw_sha256)
    if ctrl is not None:
        return ctrl, False
    if job.fw_spec is None:
        raise ValueError(f"variant {job.name!r}: the optimal strategy needs the firmware")
    with _locked(FIRMWARE_CACHE / f"{job.fw_sha256[:16]}.lock"):
        ctrl = CController(firmware_dir(job.c_files), job.fw_spec)
    _CONTROLLERS[job.fw_sha256] = ctrl
    return ctrl, True


def firmware_sha256(files: dict[str, bytes]) -> str:
    """Hash of a generated package: every file's name and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    return h.hexdigest()


def status_of(m: Metrics) -> np.ndarray:
    """Each car's outcome, one of :data:`STATUSES`: stalled wins over locked (a stalled car is frozen)."""
    return np.where(m.stalled, "stalled", np.where(m.locked, "locked", "not_locked"))


def _rows(job: VariantJob, index: int, dr: Draw, strategy: str, m: Metrics) -> dict[str, Any]:
    n = dr.n
    first = job.chunk_cars_of(index).start
    cols: dict[str, Any] = {
        "variant": [job.name] * n, "chunk": np.full(n, index, dtype=np.int32),
        "car": np.arange(first, first + n, dtype=np.int64), "strategy": [strategy] * n,
    }
    for field, col in DRAW_COLUMNS.items():
        cols[col] = np.asarray(getattr(dr, field), dtype=float)
    cols["clutch_friction"] = dr.clutch_friction
    cols["status"] = list(status_of(m))
    cols["success"] = np.asarray(m.success, dtype=bool)
    cols["fallback"] = np.asarray(m.max_phase == Phase.FALLBACK, dtype=bool)
    cols["max_phase"] = np.asarray(m.max_phase, dtype=np.int8)
    cols["lockups"] = np.asarray(m.lockups, dtype=np.int32)
    for field, col, scale in METRIC_COLUMNS:
        cols[col] = np.asarray(getattr(m, field), dtype=float) * scale
    return cols


def chunk_table(job: VariantJob, index: int) -> tuple[pa.Table, bool]:
    """Launch the chunk's cars with every strategy: (rows strategy by strategy, car by car; C built here)."""
    dr = chunk_draw(job, index)
    fleet = fleet_of_draw(job.vehicle, dr)
    built = False
    parts = []
    for strategy in job.strategies:
        ctrl: Controller
        if strategy == "optimal":
            ctrl, built = _optimal(job)
        else:
            ctrl = make_controller(job.vehicle, strategy)[0]
        res = simulate(ctrl, job.vehicle, fleet, duration=job.duration)
        parts.append(pa.table(_rows(job, index, dr, strategy, res.metrics), schema=SCHEMA))
    meta = {b"clutchgen.variant": job.name.encode(), b"clutchgen.chunk": str(index).encode(),
            b"clutchgen.firmware_sha256": job.fw_sha256.encode()}
    return pa.concat_tables(parts).replace_schema_metadata(meta), built


def to_parquet(table: pa.Table) -> bytes:
    """A table as the bytes of one Parquet file (no timestamps: the same rows give the same bytes)."""
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def run_chunk(job: VariantJob, index: int) -> ChunkResult:
    """The Dask task: one chunk of one variant, as Parquet bytes."""
    start, cpu = time.perf_counter(), time.process_time()
    table, built = chunk_table(job, index)
    data = to_parquet(table)
    return ChunkResult(job.name, index, data, socket.gethostname(), os.getpid(), built,
                       time.perf_counter() - start, time.process_time() - cpu)


__all__ = ["COLUMNS", "DRAWN", "SCHEMA", "STATUSES", "ChunkResult", "VariantJob", "chunk_draw", "chunk_table",
           "firmware_sha256", "run_chunk", "status_of", "to_parquet", "variant_key"]
