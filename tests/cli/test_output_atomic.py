"""All-or-nothing output: an interrupted or failing `clutchgen firmware` leaves the previous folder as it was."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from gen.output import write_tree_atomic

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def previous(tmp_path: Path) -> Path:
    """A previous output of clutchgen (its manifest lists what is there), which a new run may replace."""
    out = tmp_path / "firmware"
    write_tree_atomic(out, {"clutch_ctrl.c": b"/* the previous, good firmware */\n", "README.md": b"previous\n"})
    return out


def leftovers(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))


def test_failing_write_keeps_previous_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = previous(tmp_path)
    before = snapshot(out)
    real_open = open
    count = {"n": 0}

    def failing_open(path: object, mode: str = "r", *args: object, **kwargs: object) -> object:
        if "w" in mode:
            count["n"] += 1
            if count["n"] == 3:
                raise OSError(28, "No space left on device", str(path))
        return real_open(path, mode, *args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr("builtins.open", failing_open)
    with pytest.raises(OSError):
        write_tree_atomic(out, {f"f{i}.c": b"x" * 10 for i in range(6)})
    monkeypatch.undo()
    assert snapshot(out) == before and leftovers(tmp_path) == []


def _limit_file_size() -> None:
    # Files larger than 16 KiB cannot be written (EFBIG; Python ignores SIGXFSZ): the tables source is larger.
    resource.setrlimit(resource.RLIMIT_FSIZE, (16 * 1024, 16 * 1024))


@pytest.mark.slow
def test_cli_with_a_write_that_fails_changes_nothing(tmp_path: Path) -> None:
    out = previous(tmp_path)
    before = snapshot(out)
    res = subprocess.run([*CLUTCHGEN, "firmware", "--out", str(out)], capture_output=True, text=True, cwd=REPO,
                         preexec_fn=_limit_file_size, check=False)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "cannot write" in res.stderr
    assert "Traceback" not in res.stderr
    assert f"error: {out}: --out: cannot write (File too large)" in res.stderr  # the user's path, not a temporary
    assert snapshot(out) == before and leftovers(tmp_path) == []


def test_outputs_get_the_usual_modes(tmp_path: Path) -> None:
    """Not the private modes of mkstemp / mkdtemp: what open() and mkdir() give under the umask."""
    from gen.output import write_file_atomic

    mask = os.umask(0o022)
    try:
        write_tree_atomic(tmp_path / "fw", {"a.c": b"x", "sub/b.h": b"y"})
        write_file_atomic(tmp_path / "t.npz", b"z")
    finally:
        os.umask(mask)
    assert (tmp_path / "fw").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "fw" / "a.c").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "t.npz").stat().st_mode & 0o777 == 0o644
