"""All generated text comes from templates/, and every rendered harness file names its template."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers.fwfixtures import Built

from gen.checks.harness import limits_header
from gen.codegen.render import render_harness
from gen.codegen.toolchain import cdef

REPO = Path(__file__).resolve().parents[2]
BANNER = re.compile(r"templates/(harness/\S+?\.j2)")


def _template_of(text: str) -> str:
    m = BANNER.search(text[:600])
    assert m is not None, text[:300]
    return next(g for g in m.groups() if g)


# The firmware's own files name their template too: tests/codegen/test_c_form.py.


@pytest.mark.parametrize("template", ["cffi_shim.c.j2", "probe.c.j2"])
def test_harness_renders_name_their_template(template: str) -> None:
    text = render_harness(template, probes=[("p0", "sizeof(int)")])
    assert _template_of(text) == f"harness/{template}"


def test_cdef_and_limits_name_their_template(fw_default: Built) -> None:
    import json

    assert _template_of(cdef()) == "harness/cffi.cdef.j2"
    doc = json.loads(fw_default.fw.files["interface.json"])
    assert _template_of(limits_header(doc)) == "harness/fuzz_limits.h.j2"


def test_no_c_in_python_strings() -> None:
    """No module of gen/ assembles C itself: no preprocessor directive or C function body in its text."""
    pattern = re.compile(r"#include\s*[<\"]|#define\s+\w+|\bint main\s*\(|\bstatic (?:int|void|double)\s+\w+\s*\(")
    bad = [str(p.relative_to(REPO)) for p in sorted((REPO / "gen").rglob("*.py"))
           if pattern.search(p.read_text()) is not None]
    assert bad == []
