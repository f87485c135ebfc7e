"""The shared build caches under concurrent use: two processes (two test runs, two clones) at once.

A cffi module and a firmware folder are named by their content, so two processes may write the
same one at the same time; each must see no module (folder) or a whole one, never one another
is still writing (a half-written extension fails to import: "file too short").
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path
from typing import Any

import pytest
from helpers.fwfixtures import Built

import gen.sim.hil as hil
from gen.output import write_tree_atomic
from gen.twins.build import load


def _load_after(barrier: Any, fw_dir: str, build_dir: str, queue: Any) -> None:
    """One of two racing processes: wait for the other, build (or reuse) the module, call into it."""
    barrier.wait()
    try:
        ffi, lib = load(fw_dir, build_dir=build_dir)
        c = ffi.new("clutch_ctrl_t *")
        lib.clutch_ctrl_init(c)
        queue.put(("ok", int(c.phase)))
    except Exception as exc:  # reported to the parent, which asserts on it
        queue.put(("error", repr(exc)))


@pytest.mark.slow
def test_two_processes_building_one_module_at_once_both_import_it(fw_default: Built, tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("spawn")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_load_after, args=(barrier, str(fw_default.path), str(tmp_path), queue))
             for _ in range(2)]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]  # blocks on the children's reports, no timing involved
    for p in procs:
        p.join()
    assert results == [("ok", 0), ("ok", 0)], results  # both started idle (phase 0)
    # One module left in the cache, and no process's private build folder.
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == []
    assert len(list(tmp_path.glob("_clutch_*.so"))) == 1


def test_a_firmware_folder_written_meanwhile_by_another_process_is_kept(fw_default: Built, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    files = fw_default.fw.files
    first = hil.firmware_dir(files, tmp_path / "a")
    real = hil.write_tree_atomic

    def racing(out_dir: Path, content: dict[str, bytes], **kw: Any) -> None:
        # Another process finishes the same folder while this one stages its own.
        real(out_dir, content, **kw)
        if not (tmp_path / "b" / first.name).exists():
            write_tree_atomic(tmp_path / "b" / first.name, content)
            (tmp_path / "b" / first.name / "theirs").write_bytes(b"")

    (tmp_path / "b").mkdir()
    monkeypatch.setattr(hil, "write_tree_atomic", racing)
    path = hil.firmware_dir(files, tmp_path / "b")
    assert path == tmp_path / "b" / first.name
    assert (path / "theirs").exists()  # the other writer's folder stands
    assert all((path / name).read_bytes() == data for name, data in files.items())
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == [first.name]  # no staging folder left
