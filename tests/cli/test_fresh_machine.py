"""The repository stands on its own: a wheel installed outside it renders, and skipped checks are counted."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from helpers.measured import as_generated

pytestmark = pytest.mark.cost(40)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
#: What a clone holds but a source copy for building need not.
NOT_SOURCES = shutil.ignore_patterns(".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".*_cache",
                                     ".hypothesis", ".import_linter_cache")
#: The core packages the mission names, which a wheel of clutchgen must require.
CORE = {"numpy", "cvxpy", "clarabel", "jinja2", "cffi"}


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False, env=env)
    assert res.returncode == 0, f"{cmd}: {res.stdout[-2000:]}{res.stderr[-2000:]}"
    return res


def _site_packages(python: Path | str) -> Path:
    res = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], REPO)
    return Path(res.stdout.strip())


@pytest.mark.slow
def test_wheel_installed_outside_the_repository_renders_the_committed_firmware(tmp_path: Path) -> None:
    """pip wheel, a fresh venv elsewhere, `clutchgen firmware`: the same bytes as the repository's firmware/.

    The wheel goes in alone (--no-deps); its dependencies are read from this test run's environment
    through a .pth line, which adds that folder to sys.path without running its .pth files, so the
    editable clutchgen of the repository is not importable there and only the wheel's code and
    templates can render. That `pip install` resolves the dependencies on a fresh machine is what
    the CI's own installation of the package shows; the wheel must declare the core packages.
    """
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=NOT_SOURCES)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
          str(tmp_path / "wheels"), str(src)], tmp_path)
    wheels = list((tmp_path / "wheels").glob("clutchgen-*.whl"))
    assert len(wheels) == 1, wheels
    with zipfile.ZipFile(wheels[0]) as whl:
        meta, = (n for n in whl.namelist() if n.endswith(".dist-info/METADATA"))
        requires = set(re.findall(r"^Requires-Dist: ([A-Za-z0-9_.-]+)", whl.read(meta).decode(), re.M))
    assert CORE <= {r.lower() for r in requires}, requires
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp_path)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", str(wheels[0])], tmp_path)
    (_site_packages(venv / "bin" / "python") / "dependencies.pth").write_text(f"{_site_packages(sys.executable)}\n")
    shutil.rmtree(src)  # nothing of the sources is left to read
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = _run([str(venv / "bin" / "python"), "-c", "import gen; print(gen.__file__)"], work, env).stdout
    assert Path(where.strip()).is_relative_to(venv), where  # the wheel's package, not the repository's
    res = _run([str(venv / "bin" / "clutchgen"), "firmware", "--out", "fw"], work, env)
    assert "wrote" in res.stdout
    made = {p.relative_to(work / "fw").as_posix(): p.read_bytes() for p in (work / "fw").rglob("*") if p.is_file()}
    committed = {p.relative_to(REPO / "firmware").as_posix(): p.read_bytes()
                 for p in (REPO / "firmware").rglob("*") if p.is_file()}
    # The README's measured block is clutchgen check's: compared with the block as generated.
    assert as_generated(committed, made) == made


def test_skipped_checks_are_counted_last(tmp_path: Path) -> None:
    """The closing line of a run with skips names their number and `make tools`."""
    (tmp_path / "conftest.py").write_text("from helpers.summary import pytest_unconfigure  # noqa: F401\n")
    (tmp_path / "test_x.py").write_text(
        "import pytest\n\ndef test_a():\n    pytest.skip('frob is not installed')\n\n"
        "def test_b():\n    pytest.skip('frob is not installed')\n\ndef test_c():\n    pass\n")
    env = {**os.environ, "PYTHONPATH": str(REPO / "tests")}
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                         cwd=tmp_path, capture_output=True, text=True, env=env, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("clutchgen: 2 checks skipped") and "`make tools`" in last, res.stdout
