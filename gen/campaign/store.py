"""The campaign folder: one Parquet partition per finished chunk, beside the summary.

Layout of DIR (every file written by clutchgen, each atomically through gen.output)::

    campaign.json                          what the campaign is (spec identity, firmware hashes)
    data/variant=NAME/chunk-000000.parquet one per finished chunk (Hive-style partitions)
    summary/                               summary.md, summary.json, worst.csv, plots/, replaced as a whole

A folder is taken only when it does not exist, is empty, or holds a campaign
(``campaign.json``): clutchgen never writes into, and never deletes from, a folder of
anyone else's files. An existing campaign is continued only with ``--resume`` and only
when it is the same campaign (same spec, same vehicles, same generated firmware);
otherwise the user is told, and nothing is written.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from gen.campaign.chunks import SCHEMA
from gen.errors import UserError
from gen.output import write_file_atomic, write_tree_atomic

MARKER = "campaign.json"
DATA = "data"
SUMMARY = "summary"
_CHUNK = re.compile(r"^chunk-(\d{6})\.parquet$")


def partition_path(out: Path, variant: str, index: int) -> Path:
    """Where chunk ``index`` of ``variant`` is kept."""
    return Path(out) / DATA / f"variant={variant}" / f"chunk-{index:06d}.parquet"


def identity_json(identity: dict[str, Any]) -> bytes:
    """campaign.json's bytes (sorted keys: the same campaign gives the same file)."""
    return (json.dumps(identity, indent=2, sort_keys=True) + "\n").encode()


def check(out: Path, identity: dict[str, Any], resume: bool) -> bool:
    """Check, writing nothing, that ``out`` may hold this campaign; True if it holds it already.

    Raises UserError for a file, a folder of other files, another campaign, or an
    existing campaign without ``--resume``.
    """
    out = Path(out)
    where = str(out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(where, "--out", f"expected an existing folder {parent} to write into")
    if out.exists() and not out.is_dir():
        raise UserError(where, "--out", "expected a folder, found a file")
    marker = out / MARKER
    if out.is_dir() and marker.is_file():
        try:
            found = json.loads(marker.read_text())
        except (OSError, ValueError) as exc:
            raise UserError(str(marker), "", f"expected a campaign.json written by clutchgen ({exc})") from exc
        if not resume:
            raise UserError(where, "--out", "holds a campaign already: pass --resume to continue it, "
                            "or name a new folder")
        if found != json.loads(identity_json(identity)):
            raise UserError(where, "--resume", "holds another campaign (its spec, vehicles or generated firmware "
                            "differ): resume it with its own spec, or name a new folder")
        return True
    if out.is_dir() and any(out.iterdir()):
        raise UserError(where, "--out", "expected a new or empty folder, or a campaign folder (campaign.json); "
                        "it holds other files, which clutchgen does not overwrite")
    return False


def mark(out: Path, identity: dict[str, Any]) -> None:
    """Make ``out`` (checked by :func:`check`) a campaign folder: create it and write campaign.json."""
    out = Path(out)
    if not (out / MARKER).is_file():
        out.mkdir(exist_ok=True)
        write_file_atomic(out / MARKER, identity_json(identity))


def finished(out: Path, variants: dict[str, int]) -> set[tuple[str, int]]:
    """The chunks (variant, index) already in ``out`` among ``variants`` ({name: number of chunks})."""
    done: set[tuple[str, int]] = set()
    for name, n in variants.items():
        folder = Path(out) / DATA / f"variant={name}"
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            m = _CHUNK.match(p.name)
            if m and int(m.group(1)) < n:
                done.add((name, int(m.group(1))))
    return done


def write_partition(out: Path, variant: str, index: int, data: bytes) -> Path:
    """Write one chunk's Parquet file atomically (a reader sees all of it or none)."""
    path = partition_path(out, variant, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(path, data)
    return path


def read_all(out: Path, variants: dict[str, int]) -> pa.Table:
    """Every partition of ``variants`` in variant order, then chunk order (the campaign's canonical order)."""
    tables = [pq.read_table(partition_path(out, name, i), schema=SCHEMA)
              for name, n in variants.items() for i in range(n)]
    return pa.concat_tables(tables).replace_schema_metadata(None)


def write_summary(out: Path, files: dict[str, bytes]) -> None:
    """Replace DIR/summary by exactly ``files`` in one step."""
    write_tree_atomic(Path(out) / SUMMARY, files)
