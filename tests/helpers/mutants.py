"""Planted bugs in a copy of a firmware folder, for the tests that show a check finds them."""

from __future__ import annotations

import shutil
from pathlib import Path


def mutant(fw: Path, dst: Path, file: str, old: str, new: str) -> Path:
    shutil.copytree(fw, dst)
    text = (dst / file).read_text()
    assert text.count(old) == 1, f"mutation anchor not found in {file}"
    (dst / file).write_text(text.replace(old, new))
    return dst


STAB_ANCHOR = "int32_t clutch_stab(int32_t y1, int32_t y1_ref)\n{\n"


#: A signed overflow planted in the stabiliser for large slips (reachable through its own interface).
STAB_OVERFLOW = STAB_ANCHOR + "    if (y1 > 1500000000) {\n        y1 = y1 + y1;\n    }\n"
