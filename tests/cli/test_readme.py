"""The README stays a ten-minute read whose map matches the repository.

It is at most 250 lines; every relative link in it and in ``docs/`` resolves
to a file and, with a ``#fragment``, to a heading of that file (GitHub's
anchor rule); and the folder tree of its "Pipeline" section names exactly the
subpackages and modules of ``gen/``, the folders of ``templates/`` and the
test folders that exist; the quick loop's test count is the one pytest collects.
"""

from __future__ import annotations

import re
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
DOCS = REPO / "docs"
MAX_README_LINES = 250

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def _outside_code(text: str) -> str:
    """The markdown text with fenced code blocks and inline code removed."""
    kept, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            kept.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(kept)


def anchors(markdown: str) -> set[str]:
    """The anchors GitHub gives the headings: lower case, punctuation dropped, spaces to hyphens, -1.. for repeats."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    fenced = False
    for line in markdown.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} +(.*?) *#* *$", line)
        if not m:
            continue
        title = re.sub(r"[`*_]|<[^>]*>", lambda t: "_" if t.group(0) == "_" else "", m.group(1)).lower()
        slug = "".join(c for c in title if c in " -_" or unicodedata.category(c)[0] in "LN").replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_anchor_rule_matches_github() -> None:
    """Examples worked out by hand from GitHub's rule (not from this module's output)."""
    doc = ("# Measured (reference vehicle, C controller)\n## Speed (`make bench`, section \"simulator\")\n"
           "## The blocks\n## The blocks\n```\n# not a heading\n```\n## Where the paper's text is corrected\n")
    assert anchors(doc) == {"measured-reference-vehicle-c-controller", "speed-make-bench-section-simulator",
                            "the-blocks", "the-blocks-1", "where-the-papers-text-is-corrected"}


def test_readme_is_short() -> None:
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines; move detail to docs/ (at most {MAX_README_LINES})"


def test_readme_links_every_page_of_docs() -> None:
    """Each page in docs/ is reachable from the README."""
    linked = {(README.parent / t.split("#")[0]).resolve() for t in LINK.findall(_outside_code(README.read_text()))}
    pages = sorted(DOCS.glob("*.md"))
    assert pages, "docs/ has no pages"
    missing = [p.name for p in pages if p.resolve() not in linked]
    assert not missing, f"README.md does not link {missing}"


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))], ids=lambda p: p.name)
def test_relative_links_resolve(page: Path) -> None:
    """Every relative link names an existing file, and its #fragment one of that file's headings."""
    broken = []
    for target in LINK.findall(_outside_code(page.read_text(encoding="utf-8"))):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, mailto: ... are not this repository's
            continue
        path, _, fragment = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif fragment and (dest.suffix != ".md" or fragment not in anchors(dest.read_text(encoding="utf-8"))):
            broken.append(f"{target}: no heading #{fragment} in {dest.relative_to(REPO)}")
    assert not broken, f"{page.relative_to(REPO)}: " + "; ".join(broken)


def readme_tree() -> dict[str, list[str]]:
    """The folder tree of the README's "Pipeline" section: {top folder: its paths, relative to the repository}."""
    text = README.read_text(encoding="utf-8")
    section = text.split("\n## Pipeline\n", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```\n(.*?)```", section, re.S)
    assert block, "the Pipeline section has no folder tree"
    tree: dict[str, list[str]] = {}
    stack: list[str] = []
    for line in block.group(1).splitlines():
        if not line.strip():
            continue
        depth = (len(line) - len(line.lstrip(" "))) // 2
        name = line.split()[0]
        stack[depth:] = [name.rstrip("/")]
        if depth == 0:
            tree[stack[0]] = []
        else:
            tree[stack[0]].append("/".join(stack) + ("/" if name.endswith("/") else ""))
    return tree


def test_readme_tree_is_gen() -> None:
    """The tree names every subpackage and module of gen/, and nothing that is not there."""
    listed = set(readme_tree()["gen"])
    gen = REPO / "gen"
    real = {f"gen/{p.parent.relative_to(gen)}/" for p in gen.glob("*/__init__.py")}
    real |= {f"gen/{p.relative_to(gen)}" for p in gen.rglob("*.py") if p.name != "__init__.py"}
    real |= {f"gen/{p.relative_to(gen)}" for p in gen.glob("*/*.toml")}
    assert {p for p in listed if p.endswith("/")} == {p for p in real if p.endswith("/")}, "subpackages differ"
    assert listed - real == set(), f"the README names what gen/ lacks: {sorted(listed - real)}"
    assert real - listed == set(), f"the README's tree lacks: {sorted(real - listed)}"


def test_readme_tree_is_templates_and_tests() -> None:
    """The tree's templates/ folders and files exist and are all there; its tests line names every test folder."""
    tree = readme_tree()
    templates = REPO / "templates"
    real = {f"templates/{p.name}/" for p in templates.iterdir() if p.is_dir() and p.name != "__pycache__"}
    real |= {f"templates/{p.name}" for p in templates.glob("*.j2")}
    assert set(tree["templates"]) == real
    tests = REPO / "tests"
    line = next(t for t in README.read_text().splitlines() if t.startswith("tests/ "))
    named = set(re.findall(r"(\w+)/", line.split(None, 1)[1]))
    folders = {p.name for p in tests.iterdir() if p.is_dir() and any(p.glob("test_*.py"))}
    assert named == folders, f"the README's test folders {sorted(named)} are not {sorted(folders)}"
    assert {"tests/conftest.py", "tests/helpers/"} <= set(tree["tests"])
    assert all((REPO / p).exists() for p in tree["tests"])


def test_each_stage_has_its_test_folder() -> None:
    """Tests mirror the packages: every subpackage of gen/ has tests/<name>/."""
    subpackages = {p.parent.name for p in (REPO / "gen").glob("*/__init__.py")}
    assert {s for s in subpackages if not (REPO / "tests" / s).is_dir()} == set()


def _collected() -> tuple[int, int]:
    """(tests of the quick loop, tests in all) as pytest counts them: one collection, the slow ones deselected."""
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-o", "addopts=", "-p", "no:xdist",
           "-p", "no:cacheprovider", "-m", "not slow", str(REPO / "tests")]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO).stdout
    m = re.search(r"^(\d+)/(\d+) tests collected \((\d+) deselected\)", out, re.M)
    assert m, out
    quick, total, slow = (int(g) for g in m.groups())
    assert quick + slow == total, out
    return quick, total


@pytest.mark.slow  # a collection of the whole suite
def test_readme_counts_the_quick_loop_as_pytest_collects_it() -> None:
    """The quick loop's comment states how many of the suite's tests it runs: those are pytest's own counts."""
    m = re.search(r'pytest -m "not slow" +# (\d+) of the (\d+) tests', README.read_text(encoding="utf-8"))
    assert m, "README.md no longer states the quick loop's share of the tests"
    assert (int(m.group(1)), int(m.group(2))) == _collected()
