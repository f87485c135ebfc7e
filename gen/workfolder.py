"""A folder that a tool fills while it runs (``clutchgen fuzz --out``, ``clutchgen prove --out``).

The second half of :mod:`gen.output`: the folder is claimed by the same rules (absent, empty
or a previous clutchgen output), the work happens in a staging folder, and the result is
swapped in whole with a manifest of every file, so a failed or interrupted run writes nothing.
It uses the output module's staging primitives, which is why it reaches for its private names.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gen.interrupt import committing
from gen.output import (
    MANIFEST,
    Target,
    _in_place,
    _parent,
    _Swap,
    _umask,
    check_targets,
    commit,
    foreign_entry,
    tree_manifest,
    with_manifest,
)

__all__ = ["work_folder"]



def _prune_empty(folder: Path) -> None:
    """Remove the empty folders below ``folder`` (a manifest lists files: an empty folder would be foreign)."""
    for d in sorted((p for p in folder.rglob("*") if p.is_dir() and not p.is_symlink()),
                    key=lambda p: len(p.parts), reverse=True):
        if not any(True for _ in d.iterdir()):
            d.rmdir()


def _tree_files(folder: Path) -> dict[str, bytes]:
    """{relative path: bytes} of every regular file below ``folder`` but its manifest."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.is_symlink() and p.relative_to(folder).as_posix() != MANIFEST}


@contextmanager
def work_folder(target: Target, force: bool = False, keep: bool = False) -> Iterator[Path]:
    """A folder output filled by a tool while it runs: yields the folder to work in, puts it in place at the end.

    ``target`` is claimed first (:func:`check_targets`: absent, empty or a previous clutchgen
    output, unless ``force``); the work happens in a staging folder beside it, which replaces
    ``target`` with a manifest of every file when the block ends without an exception (and
    nothing is written when it raises). ``keep`` starts the staging folder as a copy of a
    previous clutchgen output (a fuzzing corpus that grows run after run); never of a folder
    replaced by ``force``.
    """
    check_targets([target], force)
    place = target.path
    in_place = _in_place(place)
    # Beside the place, so that one rename swaps it in; a folder that cannot be renamed is updated from
    # a staging folder in the temporary directory.
    stage = Path(tempfile.mkdtemp(prefix=f".{place.resolve().name}.", suffix=".tmp",
                                  dir=None if in_place else _parent(place)))
    try:
        os.chmod(stage, 0o777 & ~_umask())  # mkdtemp makes it private; give it the usual mode
        if keep and place.is_dir() and foreign_entry(place) is None:
            for p in sorted(place.iterdir()):
                if p.name == MANIFEST:
                    continue
                if p.is_dir() and not p.is_symlink():
                    shutil.copytree(p, stage / p.name, symlinks=True)
                else:
                    shutil.copy2(p, stage / p.name, follow_symlinks=False)
        yield stage
        _prune_empty(stage)
        files = _tree_files(stage)
        if in_place:  # the current folder or a mount point: updated file by file
            commit([(target, with_manifest(files))], force)
            return
        (stage / MANIFEST).write_bytes(tree_manifest(files))
        check_targets([target], force)  # the user may have put files there while the work ran
        swap = _Swap(place, stage)
        try:
            with committing():
                swap.apply()
        finally:
            swap.finish()
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


