"""The code standard, checked with the suite: ruff over the package and the tests (pyproject's rules),
mypy --strict over the package, the pipeline's import-linter contract, no dead code, module size."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.cost(90)  # scheduling only: tests/helpers/schedule.py

REPO = Path(__file__).resolve().parents[2]


def test_ruff_is_clean() -> None:
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "gen", "tests"], cwd=REPO,
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.slow
def test_mypy_strict_is_clean() -> None:
    """mypy --strict over gen/ with pyproject's [tool.mypy]: every annotation holds."""
    res = subprocess.run([sys.executable, "-m", "mypy", "--strict", "gen"], cwd=REPO,
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0 and "Success: no issues found" in res.stdout, res.stdout + res.stderr


def test_the_pipeline_layers_hold() -> None:
    """import-linter's contract in pyproject.toml: no module imports from a layer above its own."""
    res = subprocess.run([str(Path(sys.executable).parent / "lint-imports"), "--no-cache"], cwd=REPO,
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_back_edge_breaks_the_contract(tmp_path: Path) -> None:
    """The contract is live: a copy of the package with one upward import (config -> sim) fails it."""
    import shutil

    pkg = tmp_path / "gen"
    shutil.copytree(REPO / "gen", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "templates").mkdir(exist_ok=True)
    (pkg / "templates" / "__init__.py").write_text("")
    init = pkg / "config" / "__init__.py"
    init.write_text(init.read_text() + "\nfrom gen.sim import plant  # noqa: E402,F401\n")
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    res = subprocess.run([str(Path(sys.executable).parent / "lint-imports"), "--no-cache"], cwd=tmp_path,
                         capture_output=True, text=True, check=False, env={"PYTHONPATH": str(tmp_path)})
    assert res.returncode != 0 and "gen.config is not allowed to import gen.sim" in res.stdout, res.stdout


def test_no_production_check_is_a_bare_assert() -> None:
    """A check that can fire raises gen.errors' one-line errors; `python -O` strips asserts and an assert
    prints a traceback. The only asserts left in gen/ narrow a type for mypy (isinstance) on values the code
    itself built, which cannot fail."""
    import ast

    bad = []
    for path in sorted((REPO / "gen").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Assert):
                t = node.test
                narrowing = isinstance(t, ast.Call) and isinstance(t.func, ast.Name) and t.func.id == "isinstance"
                if not narrowing:
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not bad, bad


def _vulture(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(Path(sys.executable).parent / "vulture"), "gen", "vulture_whitelist.py"], cwd=root,
                          capture_output=True, text=True, check=False)


def test_no_dead_code() -> None:
    """vulture at its default confidence finds nothing in gen/ (vulture_whitelist.py: names used from
    templates, tests and decorators, each with a comment)."""
    res = _vulture(REPO)
    assert res.returncode == 0, res.stdout + res.stderr


def test_dead_code_is_found(tmp_path: Path) -> None:
    """The check is live: a copy of the package with one function nobody calls fails it."""
    import shutil

    shutil.copytree(REPO / "gen", tmp_path / "gen", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "vulture_whitelist.py", tmp_path / "vulture_whitelist.py")
    errors = tmp_path / "gen" / "errors.py"
    errors.write_text(errors.read_text() + "\n\ndef never_called_anywhere() -> int:\n    return 1\n")
    res = _vulture(tmp_path)
    assert res.returncode != 0 and "never_called_anywhere" in res.stdout, res.stdout


def test_no_module_over_500_lines() -> None:
    """Every module of gen/ is at most 500 lines (the project's standard)."""
    long = {str(p.relative_to(REPO)): n for p in sorted((REPO / "gen").rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long
