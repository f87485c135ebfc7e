"""The external tools of the checks: where they are, and the error when one is missing.

Running and compiling are :func:`gen.codegen.toolchain.run`, ``checked`` and
``compile_objects``; this module only finds the executables and addons.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from gen.errors import ToolMissingError

__all__ = ["ADDON_DIRS", "ToolMissingError", "misra_addon", "need"]


def need(*names: str) -> str:
    """The path of the first of these executables on PATH (e.g. 'llvm-cov', 'llvm-cov-14'), or ToolMissingError."""
    for name in names:
        path = shutil.which(name)
        if path is not None:
            return path
    raise ToolMissingError(f"{' or '.join(names)} not found on PATH")


#: Where distributions put cppcheck's addons.
ADDON_DIRS = ("/usr/share/cppcheck/addons", "/usr/lib/x86_64-linux-gnu/cppcheck/addons",
              "/usr/lib/cppcheck/addons", "/usr/local/share/cppcheck/addons")


def misra_addon() -> Path | None:
    """cppcheck's misra.py, wherever the distribution put it."""
    for base in ADDON_DIRS:
        p = Path(base) / "misra.py"
        if p.is_file():
            return p
    return None
