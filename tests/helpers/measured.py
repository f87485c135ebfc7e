"""A firmware folder as `clutchgen firmware` writes it, from one whose README `clutchgen check --readme` has filled.

The package README's target-figures block is written by ``clutchgen check DIR --readme DIR/README.md``
(tests/codegen/test_ecu_docs.py checks its figures number by number), and the manifest's SHA-256 of
README.md follows it. To compare a committed folder with a fresh render byte for byte, the committed
README takes the generated block back and its manifest entry is recomputed.
"""

from __future__ import annotations

import hashlib
import json

from gen.codegen.handoff import TARGET_FIGURES_BEGIN, TARGET_FIGURES_END
from gen.output import MANIFEST, relisted


def _parts(text: bytes) -> tuple[str, str, str]:
    head, rest = text.decode().split(TARGET_FIGURES_BEGIN, 1)
    block, tail = rest.split(TARGET_FIGURES_END, 1)
    return head, block, tail


def as_generated(committed: dict[str, bytes], generated: dict[str, bytes]) -> dict[str, bytes]:
    """``committed`` (file name -> bytes) with README.md's measured block and its manifest hash as generated.

    The manifest must list the committed README's true hash (the block's writer keeps it so).
    """
    out = dict(committed)
    head, _, tail = _parts(committed["README.md"])
    out["README.md"] = (head + TARGET_FIGURES_BEGIN + _parts(generated["README.md"])[1] + TARGET_FIGURES_END
                        + tail).encode()
    manifest = json.loads(committed[MANIFEST])
    assert manifest["files"]["README.md"] == hashlib.sha256(committed["README.md"]).hexdigest(), \
        "the manifest does not list the committed README's SHA-256"
    out[MANIFEST] = relisted(committed[MANIFEST], "README.md", out["README.md"])
    return out
