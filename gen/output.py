"""Writing outputs all or nothing: into a temporary place, then moved into place at once."""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from pathlib import Path

from gen.errors import UserError


def _umask() -> int:
    """The process umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_file_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(str(path), "", f"the folder {parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; give it the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders atomically with Linux's renameat2(RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return int(renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)) == 0


def write_tree_atomic(out_dir: Path, files: dict[str, bytes]) -> None:
    """Replace the folder ``out_dir`` by exactly ``files`` ({relative path: bytes}).

    Everything is written to a sibling temporary folder first; only when every
    write has succeeded are the two folders swapped in one atomic rename
    (renameat2 RENAME_EXCHANGE; where the system lacks it, the old folder is moved
    aside and the new one renamed in its place), so an interrupted or failing run
    leaves the previous folder as it was.
    """
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(str(out_dir), "", f"the folder {parent} does not exist")
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(str(out_dir), "", "expected a folder, found a file")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private; give it the usual mode
    old: Path | None = None
    try:
        for rel, data in sorted(files.items()):
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(target, "wb") as f:
                f.write(data)
        # One atomic swap where the system has it: out_dir is never missing, and tmp then holds the
        # old folder, which the cleanup below removes.
        swapped = out_dir.exists() and _exchange(tmp, out_dir)
        if not swapped:
            if out_dir.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".old", dir=parent))
                old.rmdir()
                os.rename(out_dir, old)
            os.rename(tmp, out_dir)
    except BaseException:
        if old is not None and not out_dir.exists():
            os.rename(old, out_dir)
            old = None
        raise
    finally:
        # tmp is the unfinished new folder, or after the swap the old one; either way not out_dir.
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
