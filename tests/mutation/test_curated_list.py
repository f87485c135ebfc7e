"""The curated mutant list stays applicable: `make mutate` reports a mutant whose code moved on as stale
(not killed), and this check says so on every test run instead of at the next `make mutate`."""

from __future__ import annotations

import re
from pathlib import Path

from mutation.run import load, stale

REPO = Path(__file__).resolve().parents[2]


def test_every_edit_finds_its_anchor_exactly_once() -> None:
    mutants = load()
    assert len(mutants) >= 25  # the floor
    bad = {m.id: stale(m) for m in mutants if stale(m)}
    assert bad == {}, f"update tests/mutation/mutants.toml: {bad}"


def test_every_edit_changes_its_anchor_and_names_existing_tests() -> None:
    for m in load():
        assert all(e.old != e.new for e in m.edits), m.id
        for t in m.tests:
            assert (REPO / t.split("::")[0]).is_file(), f"{m.id}: {t}"


def test_the_robustness_page_counts_the_list() -> None:
    """docs/robustness.md states how many curated mutants there are: as many as the list holds (load() refuses
    a repeated id)."""
    mutants = load()
    text = (REPO / "docs" / "robustness.md").read_text(encoding="utf-8")
    m = re.search(r"`tests/mutation/run.py`\): (\d+) one-line bugs", text)
    assert m, "docs/robustness.md no longer counts the curated mutants"
    assert int(m.group(1)) == len(mutants)
