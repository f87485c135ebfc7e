"""The closing line of a test run: how many checks skipped, and the command that installs their tools."""

from __future__ import annotations

import pytest


def pytest_unconfigure(config: pytest.Config) -> None:
    """Printed after pytest's own counts (and so last in `make test`) whenever a check was skipped."""
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is None:
        return
    skipped = reporter.stats.get("skipped", [])
    if skipped:
        reporter.write_line(f"clutchgen: {len(skipped)} checks skipped (pytest -rs gives each reason); "
                            "`make tools` installs their tools (apt-get, as .ci/run does)")
