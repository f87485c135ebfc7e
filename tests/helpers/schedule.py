"""The order of the test modules for pytest-xdist: the costliest first.

`make test` gives each worker a whole module at a time (``--dist loadscope``) in collection order
(``--no-loadscope-reorder``; by default xdist sends the modules with the most tests first, whatever
they cost). A module of a few long tests sent last keeps one worker busy while the other has nothing
left: longest first is the classic greedy schedule that leaves the least idle time at the end.

A module states its cost with ``pytestmark = pytest.mark.cost(seconds)``: its summed test time in a
fresh-clone CI run (the ``--durations`` list of `make test` shows the largest). The figure only orders
the modules; a stale one costs wall time, never a result.
"""

from __future__ import annotations

from collections.abc import Sequence

import pytest


def module_cost(item: pytest.Item) -> float:
    """The ``cost`` marker's seconds of the item's module, 0 without one."""
    mark = item.get_closest_marker("cost")
    return float(mark.args[0]) if mark is not None else 0.0


def costliest_modules_first(items: Sequence[pytest.Item]) -> list[pytest.Item]:
    """The items with whole modules ordered by decreasing cost, keeping the order inside each module and
    between modules of equal cost."""
    first: dict[str, int] = {}
    cost: dict[str, float] = {}
    for n, item in enumerate(items):
        module = module_of(item)
        first.setdefault(module, n)
        cost[module] = max(cost.get(module, 0.0), module_cost(item))
    rank = {m: r for r, m in enumerate(sorted(first, key=lambda m: (-cost[m], first[m])))}
    ordered = sorted(enumerate(items), key=lambda pair: (rank[module_of(pair[1])], pair[0]))
    return [item for _, item in ordered]


def module_of(item: pytest.Item) -> str:
    """The test module's path in the node id (``tests/sim/test_plant.py``)."""
    return item.nodeid.split("::", 1)[0]
