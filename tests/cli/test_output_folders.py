"""Output places: nothing clutchgen did not write is ever replaced, and a bad place is refused before the work."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers.ecu_tools import need

from gen.errors import UserError
from gen.output import MANIFEST, Target, commit, foreign_entry, write_tree_atomic
from gen.workfolder import work_folder

pytestmark = pytest.mark.cost(160)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]


def clutchgen(*args: str, cwd: Path = REPO, env: dict[str, str] | None = None,
              user: int | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLUTCHGEN, *args], cwd=cwd, capture_output=True, text=True, timeout=600, check=False,
                          env={**os.environ, **(env or {})}, user=user)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def users_folder(tmp_path: Path) -> Path:
    """A folder of the user's own files, as in the report: notes.txt and sub/ecu_task.c."""
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes\n")
    (out / "sub" / "ecu_task.c").write_text("void ecu_task(void) {}\n")
    return out


@pytest.mark.parametrize("command", [
    ["firmware", "--out", "{out}"],
    ["tables", "--plot", "{out}"],
    ["simulate", "--scenario", "nominal_p40", "--strategy", "standard", "--plot", "{out}"],
    ["montecarlo", "--n", "2", "--out", "{out}"],
    ["report", "--out", "{out}"],
    ["prove", "firmware", "--out", "{out}"],
    ["fuzz", "firmware", "--out", "{out}", "--runs", "1", "--min-steps", "1"],
])
def test_a_folder_of_the_users_files_survives(command: list[str], tmp_path: Path) -> None:
    out = users_folder(tmp_path)
    before = snapshot(out)
    res = clutchgen(*[c.replace("{out}", str(out)) for c in command], env={"CLUTCHGEN_CHECKPOINTS": "1"})
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if not line.startswith("clutchgen: checkpoint")]
    assert errors == [errors[0]] and f"error: {out}:" in errors[0] and "notes.txt was not written by clutchgen" \
        in errors[0], res.stderr
    assert "checkpoint compile" not in res.stderr  # refused before any work
    assert snapshot(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_force_replaces_and_a_previous_output_is_replaced(tmp_path: Path) -> None:
    out = users_folder(tmp_path)
    res = clutchgen("tables", "--plot", str(out), "--force", "--quiet")
    assert res.returncode == 0, res.stderr
    assert sorted(snapshot(out)) == sorted([MANIFEST, "gamma_c_opt.png", "y1_opt.png"])
    res = clutchgen("tables", "--plot", str(out), "--quiet")  # now clutchgen's own: replaced without --force
    assert res.returncode == 0, res.stderr
    (out / "y1_opt.png").write_bytes(b"edited by hand")  # an edit since is the user's: kept
    res = clutchgen("tables", "--plot", str(out), "--quiet")
    assert res.returncode == 2 and "y1_opt.png was not written by clutchgen" in res.stderr
    assert (out / "y1_opt.png").read_bytes() == b"edited by hand"


def test_foreign_entry_judges_by_the_manifest(tmp_path: Path) -> None:
    out = tmp_path / "fw"
    assert foreign_entry(out) is None
    out.mkdir()
    assert foreign_entry(out) is None  # empty
    write_tree_atomic(out, {"a.c": b"a", "sub/b.h": b"b"})
    assert foreign_entry(out) is None
    (out / "sub" / "c.h").write_text("mine")
    assert foreign_entry(out) == "sub/c.h"


def test_a_work_folder_is_claimed_staged_and_swapped_in_whole(tmp_path: Path) -> None:
    """fuzz and prove fill their --out while they run: claimed first, filled beside it, swapped in at the end."""
    out = tmp_path / "work"
    target = Target(out, "--out", folder=True)
    with work_folder(target) as work:
        assert not out.exists() and work.parent == tmp_path  # staged beside the place, which is untouched
        (work / "corpus").mkdir()
        (work / "corpus" / "a").write_bytes(b"input a")
        (work / "artifacts").mkdir()  # empty at the end: not left behind (it would be foreign to the manifest)
    assert sorted(snapshot(out)) == ["corpus/a", MANIFEST] and foreign_entry(out) is None
    with work_folder(target, keep=True) as work:  # a previous output: its files carried over
        assert (work / "corpus" / "a").read_bytes() == b"input a"
        (work / "corpus" / "b").write_bytes(b"input b")
    assert sorted(snapshot(out)) == ["corpus/a", "corpus/b", MANIFEST] and foreign_entry(out) is None
    with pytest.raises(RuntimeError), work_folder(target) as work:  # a failing run writes nothing
        (work / "half").write_bytes(b"half")
        raise RuntimeError("the tool failed")
    assert sorted(snapshot(out)) == ["corpus/a", "corpus/b", MANIFEST]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]  # no staging folder left
    (out / "corpus" / "mine.txt").write_text("my file\n")
    with pytest.raises(UserError, match=r"corpus/mine\.txt was not written by clutchgen"), work_folder(target):
        pytest.fail("the work must not start in a folder holding the user's file")
    assert (out / "corpus" / "mine.txt").read_text() == "my file\n"
    with work_folder(target, force=True, keep=True) as work:  # --force replaces, never carries the user's file
        assert list(work.iterdir()) == []
    assert sorted(snapshot(out)) == [MANIFEST]


@pytest.mark.slow  # three tarballs of the firmware, about 5 s
def test_dist_replaces_its_own_tarball_and_never_the_users_file(tmp_path: Path) -> None:
    """`clutchgen dist` writes <package>.tar.gz and its .sha256: again over its own pair, but a user's file of
    either name is refused (one line, exit 2) and survives."""
    from gen.checks.dist import package_name

    out = tmp_path / "dist"
    for _ in range(2):  # the second run replaces the first run's tarball
        res = clutchgen("dist", "firmware", "--out", str(out))
        assert res.returncode == 0, res.stderr
    tarball = out / f"{package_name(REPO / 'firmware')}.tar.gz"
    sums = out / f"{tarball.name}.sha256"
    assert sorted(out.iterdir()) == [tarball, sums]
    theirs = b"0" * 64 + f"  {tarball.name}\n".encode()  # a checksum line, but not of this tarball
    sums.write_bytes(theirs)
    res = clutchgen("dist", "firmware", "--out", str(out))
    assert res.returncode == 2, res.stderr
    line, = res.stderr.strip().splitlines()
    assert f"error: {sums}: --out:" in line and "not written by clutchgen" in line, line
    assert sums.read_bytes() == theirs
    sums.unlink()
    tarball.write_bytes(b"\x1f\x8b the user's own gzip, by chance of the same name")
    res = clutchgen("dist", "firmware", "--out", str(out))
    assert res.returncode == 2, res.stderr
    line, = res.stderr.strip().splitlines()
    assert f"error: {tarball}: --out:" in line and "not written by clutchgen" in line, line
    assert tarball.read_bytes().startswith(b"\x1f\x8b the user's own gzip")


def test_an_output_of_the_wrong_kind_is_a_type_error(tmp_path: Path) -> None:
    """A caller's bug (bytes for a folder, a tree for a file) stops before anything is written."""
    with pytest.raises(TypeError, match="folder output"):
        commit([(Target(tmp_path / "dir", "--out", folder=True), b"not a tree")])
    with pytest.raises(TypeError, match="file output"):
        commit([(Target(tmp_path / "f.npz", "--out", folder=False), {"a": b"a tree"})])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # four Eva runs, about 25 s
def test_prove_owns_its_work_folder(tmp_path: Path) -> None:
    """A second `clutchgen prove` replaces its own --out; a file of the user's put there since stops it, exit 2."""
    need("frama-c")
    out = tmp_path / "prove"
    res = clutchgen("prove", "firmware", "--out", str(out))
    assert res.returncode == 0, res.stderr
    files = snapshot(out)
    assert {"x86_64/eva.csv", "x86_64-rte/eva-all.csv", MANIFEST} <= set(files) and foreign_entry(out) is None
    assert ".tmp" not in res.stdout and f"-report-csv {out.resolve() / 'x86_64' / 'eva.csv'}" in res.stdout
    (out / "x86_64" / "eva.csv").write_text("the user's own table\n")  # edited since: the user's
    res = clutchgen("prove", "firmware", "--out", str(out))
    assert res.returncode == 2, res.stderr
    line, = res.stderr.strip().splitlines()
    assert f"error: {out}: --out:" in line and "x86_64/eva.csv was not written by clutchgen" in line
    assert (out / "x86_64" / "eva.csv").read_text() == "the user's own table\n"


def test_out_dot_updates_the_current_folder(tmp_path: Path) -> None:
    """`--out .` cannot swap the folder the shell is in: it is updated in place (same folder, same bytes)."""
    fw = tmp_path / "fw"
    res = clutchgen("firmware", "--out", str(fw), "--quiet")
    assert res.returncode == 0, res.stderr
    before, inode = snapshot(fw), fw.stat().st_ino
    res = clutchgen("firmware", "--out", ".", "--quiet", cwd=fw)
    assert res.returncode == 0, res.stderr
    assert fw.stat().st_ino == inode and snapshot(fw) == before
    assert not any(p.name.startswith(".") for p in fw.iterdir()) and sorted(tmp_path.iterdir()) == [fw]


def test_all_or_nothing_across_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The second of two outputs fails to go in (a full disk): the first is swapped back, both are as before."""
    import gen.output

    a, b = tmp_path / "a.npz", tmp_path / "b"
    a.write_bytes(b"")  # empty: replaceable
    write_tree_atomic(b, {"x.png": b"old"})
    before_b = snapshot(b)
    real_apply = gen.output._Swap.apply
    calls = {"n": 0}

    def apply(self: object) -> None:
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(28, "No space left on device", str(b))
        real_apply(self)  # type: ignore[arg-type]

    monkeypatch.setattr(gen.output._Swap, "apply", apply)
    with pytest.raises(OSError):
        commit([(Target(a, "--out", folder=False), b"new npz"), (Target(b, "--plot", folder=True), {"x.png": b"new"})])
    assert calls["n"] == 2
    assert a.read_bytes() == b"" and snapshot(b) == before_b
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b"]


@pytest.fixture()
def read_only(tmp_path: Path) -> Iterator[Path]:
    """A folder that cannot be written: mode 555, or for root (whom modes do not stop) sysfs's /sys."""
    if os.geteuid() == 0:
        yield Path("/sys")
        return
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        yield ro
    finally:
        os.chmod(ro, 0o755)


def test_an_unwritable_place_is_refused_before_the_work(read_only: Path, tmp_path: Path) -> None:
    """One line naming the user's path (not a temporary file), before any solve; --out is not written either."""
    ok = tmp_path / "ok.npz"
    res = clutchgen("tables", "--out", str(ok), "--plot", str(read_only / "png"), env={"CLUTCHGEN_CHECKPOINTS": "1"})
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if not line.startswith("clutchgen: checkpoint")]
    assert len(errors) == 1, errors
    assert f"error: {read_only / 'png'}: --plot: expected a writable folder {read_only}" in errors[0], errors
    assert "checkpoint compile" not in res.stderr
    assert not ok.exists() and list(tmp_path.iterdir()) == []  # --out and --plot: all or nothing


def test_quiet_help_and_version() -> None:
    res = clutchgen("simulate", "--scenario", "nominal_p40", "--strategy", "standard", "--quiet")
    assert res.returncode == 0 and res.stdout == "" and res.stderr == "", res
    from gen.sim.simulate import SCENARIOS, STRATEGIES

    text = clutchgen("simulate", "--help").stdout
    flat = " ".join(text.split())
    assert all(name in flat for name in [*SCENARIOS, *STRATEGIES])
    for command in ("tables", "firmware", "simulate", "montecarlo", "report"):
        assert "issue" not in clutchgen(command, "--help").stdout.lower()
    from importlib.metadata import version

    res = clutchgen("--version")
    assert res.returncode == 0 and res.stdout.strip() == f"clutchgen {version('clutchgen')}"
