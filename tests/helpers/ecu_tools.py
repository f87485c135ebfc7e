"""Shared helpers of the ECU hand-off tests: external tools, and parsing the generated documents."""

from __future__ import annotations

import importlib
import os
import re
import shutil
from typing import Any

import pytest

#: The apt packages that provide each tool (installed by `make tools`).
PACKAGES = {
    "arm-none-eabi-gcc": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "cppcheck": "cppcheck",
    "clang": "clang",
    "valgrind": "valgrind",
    "gcc": "build-essential",
    "frama-c": "frama-c-base",
}


def need(name: str) -> str:
    """The path of a tool; skip without it, except in CI (CI=true), where a missing tool fails."""
    path = shutil.which(name)
    if path is None:
        why = f"{name} is not installed (apt package {PACKAGES.get(name, name)}; `make tools` installs it)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI: {why}")
        pytest.skip(why)
    return path


def need_module(name: str, package: str) -> Any:
    """Import a Python module; skip without it, except in CI, where a missing module fails."""
    try:
        return importlib.import_module(name)
    except ImportError:
        why = f"{name} is not installed (pip package {package}, in the project's [test] extra)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI: {why}")
        pytest.skip(why)


def markdown_table(text: str, heading: str) -> list[dict[str, str]]:
    """The first table after a markdown heading line, as rows of {column: cell} (backticks stripped)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == heading)
    rows: list[list[str]] = []
    for line in lines[start + 1:]:
        if line.startswith("#"):
            break
        if line.strip().startswith("|"):
            rows.append([c.strip().replace("`", "") for c in line.strip().strip("|").split("|")])
        elif rows:
            break
    header, body = rows[0], rows[2:]
    return [dict(zip(header, r, strict=True)) for r in body]


def numbers(cell: str) -> list[float]:
    """Every number in a table cell, in order ('-250.0 .. 250.0' -> [-250.0, 250.0])."""
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", cell)]
