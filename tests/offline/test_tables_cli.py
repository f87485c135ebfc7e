"""``clutchgen tables``: the npz layout of the issue, provenance, determinism, plots, quiet mode, help."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
from helpers.paper import paper_gamma_cf
from helpers.terminal import run_on_a_terminal

from gen.cli import build_parser
from gen.config import load_vehicle

pytestmark = pytest.mark.cost(70)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "gen" / "config" / "reference.toml"  # packaged: the clone stands on its own
CLUTCHGEN = REPO / ".venv" / "bin" / "clutchgen"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def clutchgen(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(CLUTCHGEN), *args], capture_output=True, text=True, timeout=300,
                          check=False, cwd=cwd)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    """One run with the packaged default vehicle and no --vehicle."""
    out = tmp_path_factory.mktemp("default") / "tables.npz"
    return clutchgen("tables", "--out", str(out)), out


@pytest.fixture(scope="module")
def npz(default_run: tuple[subprocess.CompletedProcess[str], Path]) -> dict[str, np.ndarray]:
    proc, out = default_run
    assert proc.returncode == 0, proc.stderr
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def test_default_run_succeeds_quietly_without_a_terminal(default_run: tuple[subprocess.CompletedProcess[str], Path]) \
        -> None:
    proc, out = default_run
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # no progress bar when stdout is not a TTY
    assert "72 QPs solved and verified" in proc.stdout
    assert out.is_file()


def test_npz_keys(npz: dict[str, np.ndarray]) -> None:
    required = {"t", "gamma_e0", "dgamma_c", "y10", "gamma_c_opt", "y1_opt",
                "meta_vehicle", "meta_vehicle_sha256", "meta_clutchgen", "meta_cvxpy", "meta_clarabel"}
    assert required <= set(npz)


def test_time_axis(npz: dict[str, np.ndarray]) -> None:
    # t_k = k dt, k = 0 .. N-1, N = horizon / dt = 0.6 s / 10 ms = 60 (the paper's Table 1).
    assert npz["t"].shape == (60,)
    np.testing.assert_allclose(npz["t"], 0.01 * np.arange(60), rtol=0, atol=1e-15)
    assert npz["t"].dtype == np.float64


def test_grid_axes(npz: dict[str, np.ndarray]) -> None:
    np.testing.assert_allclose(npz["gamma_e0"], np.linspace(30.0, 120.0, 9), rtol=0, atol=1e-12)
    np.testing.assert_allclose(npz["dgamma_c"], [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0], rtol=0, atol=1e-12)


def test_table_shapes_and_size(npz: dict[str, np.ndarray]) -> None:
    assert npz["y10"].shape == (9, 8)
    assert npz["gamma_c_opt"].shape == (9, 8, 60)
    assert npz["y1_opt"].shape == (9, 8, 60)
    assert npz["gamma_c_opt"].size == 4320  # Table 1: 4320 samples per trajectory table
    # "135 Kb" in the paper: 4320 samples of 32 bits are 138240 bits = 135 kilobits (of 1024).
    assert npz["gamma_c_opt"].size * 32 / 1024 == 135


def test_units_are_si(npz: dict[str, np.ndarray]) -> None:
    p = load_vehicle(None).driveline
    gc, y1 = npz["gamma_c_opt"], npz["y1_opt"]
    gcf = np.array([paper_gamma_cf(p, float(g)) for g in npz["gamma_e0"]])
    # Gamma_c*(t_0) = Gamma_c0 = Gamma_cf + dGamma_c [N m]
    np.testing.assert_allclose(gc[:, :, 0], gcf[:, None] + npz["dgamma_c"][None, :], rtol=1e-9)
    # The clutch torque only falls (u <= 0) towards Gamma_cf, staying above it.
    assert np.all(np.diff(gc, axis=2) <= 1e-9)
    assert np.all(gc >= gcf[:, None, None] - 1e-6)
    # y1*(t_0) is the activation slip y10 [rad/s], and it decays to near zero by t_{N-1}.
    np.testing.assert_allclose(y1[:, :, 0], npz["y10"], rtol=1e-12)
    assert np.all(npz["y10"] > 0) and np.all(y1[:, :, -1] < 0.05 * npz["y10"])
    # Plausible magnitudes in rad/s and N m (not rpm, not kN m): tens of rad/s, tens of N m.
    assert 1.0 < npz["y10"].max() < 500.0
    assert 10.0 < gc.max() < 250.0


def test_metadata(npz: dict[str, np.ndarray]) -> None:
    assert str(npz["meta_vehicle"]) == "reference"
    assert str(npz["meta_vehicle_sha256"]) == hashlib.sha256(REFERENCE.read_bytes()).hexdigest()
    assert str(npz["meta_clutchgen"]) == version("clutchgen")
    assert str(npz["meta_cvxpy"]) == version("cvxpy")
    assert str(npz["meta_clarabel"]) == version("clarabel")


@pytest.mark.slow
def test_byte_identical_runs_and_explicit_reference(default_run: tuple[subprocess.CompletedProcess[str], Path],
                                                    tmp_path: Path) -> None:
    _, first = default_run
    again = tmp_path / "again.npz"
    proc = clutchgen("tables", "--vehicle", str(REFERENCE), "--out", str(again), "--quiet")
    assert proc.returncode == 0, proc.stderr
    # The reference file is accepted as is, and (same bytes, same name) gives the same file.
    assert again.read_bytes() == first.read_bytes()


@pytest.mark.slow
def test_quiet_prints_nothing(tmp_path: Path) -> None:
    out = tmp_path / "q.npz"
    proc = clutchgen("tables", "--out", str(out), "--quiet")
    assert proc.returncode == 0
    assert proc.stdout == "" and proc.stderr == ""
    assert out.is_file()


@pytest.mark.slow
def test_plot_writes_two_valid_pngs(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    plots = tmp_path / "plots"
    proc = clutchgen("tables", "--plot", str(plots), "--quiet")
    assert proc.returncode == 0, proc.stderr
    files = sorted(p.name for p in plots.iterdir() if p.name != "manifest.json")
    assert files == ["gamma_c_opt.png", "y1_opt.png"]
    assert sorted(json.loads((plots / "manifest.json").read_text())["files"]) == files
    for name in files:
        data = (plots / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE)
        img = mpimg.imread(plots / name, format="png")
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        assert float(np.std(img)) > 0.01  # something is drawn on it


def test_out_into_a_missing_folder_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "missing" / "tables.npz"
    proc = clutchgen("tables", "--out", str(out))
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    assert "--out" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.parent.exists()


def test_out_onto_a_folder_and_plot_onto_a_file_are_refused(tmp_path: Path) -> None:
    (tmp_path / "a_folder").mkdir()
    (tmp_path / "a_file").write_bytes(b"keep")
    proc = clutchgen("tables", "--out", str(tmp_path / "a_folder"))
    assert proc.returncode == 2 and "--out" in proc.stderr and "Traceback" not in proc.stderr
    proc = clutchgen("tables", "--out", str(tmp_path / "t.npz"), "--plot", str(tmp_path / "a_file"))
    assert proc.returncode == 2 and "--plot" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "t.npz").exists()  # all or nothing: the npz is not written either
    assert (tmp_path / "a_file").read_bytes() == b"keep"


def test_tables_needs_an_output(tmp_path: Path) -> None:
    proc = clutchgen("tables", cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_main_help_lists_every_subcommand() -> None:
    proc = clutchgen("--help")
    assert proc.returncode == 0
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:  # type: ignore[union-attr]
        assert re.search(rf"\b{name}\b", proc.stdout), name
    assert "tables" in proc.stdout


def test_tables_help_mentions_each_option() -> None:
    proc = clutchgen("tables", "--help")
    assert proc.returncode == 0
    for option in ("--vehicle", "--out", "--plot", "--quiet", "--help"):
        assert option in proc.stdout, option
    assert "Clarabel" in proc.stdout and "packaged reference vehicle" in proc.stdout


@pytest.mark.slow
def test_progress_bar_on_a_terminal_only(tmp_path: Path) -> None:
    status, err = run_on_a_terminal(CLUTCHGEN, "tables", "--out", str(tmp_path / "a.npz"))
    assert status == 0
    assert "QP sweep" in err and "/72" in err
    status, err = run_on_a_terminal(CLUTCHGEN, "tables", "--out", str(tmp_path / "b.npz"), "--quiet")
    assert status == 0 and err == ""
