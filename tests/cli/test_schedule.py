"""The test run's own schedule (tests/helpers/schedule.py): the costliest modules first, each module whole."""

from __future__ import annotations

from collections.abc import Sequence

import pytest
from helpers.schedule import costliest_modules_first, module_cost, module_of


def _module_costs(items: Sequence[pytest.Item]) -> list[float] | None:
    """The cost of each module in the order run, None when a module's items are not contiguous."""
    modules = [module_of(it) for it in items]
    runs = [m for n, m in enumerate(modules) if n == 0 or modules[n - 1] != m]
    if len(runs) != len(set(runs)):
        return None
    return [max(module_cost(it) for it in items if module_of(it) == m) for m in runs]


def test_this_session_runs_the_costliest_modules_first_and_each_module_whole(request: pytest.FixtureRequest) -> None:
    costs = _module_costs(request.session.items)
    assert costs is not None and costs == sorted(costs, reverse=True)


def test_any_order_comes_out_costliest_first_keeping_each_module_in_its_own_order(
        request: pytest.FixtureRequest) -> None:
    items = list(reversed(request.session.items))  # modules interleaved no further, but in the wrong order
    items = items[1::2] + items[::2]  # and split: every module with two items or more is now in pieces
    out = costliest_modules_first(items)
    assert sorted(map(id, out)) == sorted(map(id, items))
    costs = _module_costs(out)
    assert costs is not None and costs == sorted(costs, reverse=True)
    for module in {module_of(it) for it in items}:
        mine = [it for it in items if module_of(it) == module]
        assert [it for it in out if module_of(it) == module] == mine
