"""Session-wide fixtures: the default firmware, generated and compiled once."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.fwfixtures import Built, build_firmware
from helpers.schedule import costliest_modules_first
from helpers.summary import pytest_unconfigure

from gen.config import load_vehicle, with_overrides


@pytest.fixture(scope="session")
def fw_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder for the firmware builds of this session."""
    return tmp_path_factory.mktemp("firmware")


@pytest.fixture(scope="session")
def fw_default(fw_root: Path) -> Built:
    """The reference vehicle's firmware (full tables, 16-bit, the default strategy)."""
    return build_firmware(fw_root)


@pytest.fixture(scope="session")
def fw_paper(fw_root: Path) -> Built:
    """The reference vehicle's firmware with the paper's strategy as its calibration (controller.strategy)."""
    return build_firmware(fw_root, with_overrides(load_vehicle(), "controller", strategy="paper"))


@pytest.fixture(scope="session")
def fw_tdc(fw_root: Path) -> Built:
    """The reference vehicle's firmware with the TDC strategy as its calibration (controller.strategy)."""
    return build_firmware(fw_root, with_overrides(load_vehicle(), "controller", strategy="tdc"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The costliest modules first (helpers.schedule says why)."""
    items[:] = costliest_modules_first(items)


__all__ = ["pytest_unconfigure"]  # the hook, re-exported for pytest to find
