"""clang-format over the rendered C: the PyPI wheel's binary with the project's one style file.

The style is package data (``templates/c/clang-format.yml``; the repository's top-level
``.clang-format`` links to it, so an editor or a plain ``clang-format`` at the root uses the same
rules). The binary is the one the ``clang-format`` wheel ships, pinned in pyproject.toml, never a
system clang-format of another version: formatting is part of the output, which must be
byte-identical on every machine.
"""

from __future__ import annotations

import re
import subprocess
from functools import cache
from importlib import resources
from pathlib import Path

import clang_format

from gen.errors import ToolError

#: The style file every generated C file is formatted with.
STYLE_FILE = Path(str(resources.files("gen.templates") / "c" / "clang-format.yml"))


@cache
def column_limit() -> int:
    """The style's ColumnLimit: the longest line of the generated C [characters]."""
    m = re.search(r"^ColumnLimit:\s*(\d+)\s*$", STYLE_FILE.read_text(encoding="utf-8"), re.M)
    if m is None:
        raise ToolError("expected a ColumnLimit: N line", tool=str(STYLE_FILE), status=2)
    return int(m.group(1))


def executable() -> str:
    """Path of the clang-format binary inside the installed wheel."""
    return str(clang_format.get_executable("clang-format"))


def version() -> str:
    """The wheel's clang-format version line, e.g. 'clang-format version 23.1.5'."""
    res = subprocess.run([executable(), "--version"], capture_output=True, text=True, check=True)
    return res.stdout.strip()


def format_c(name: str, text: str) -> str:
    """``text`` (the content of the C file ``name``) as clang-format formats it with :data:`STYLE_FILE`."""
    cmd = [executable(), f"--style=file:{STYLE_FILE}", f"--assume-filename={name}"]
    try:
        res = subprocess.run(cmd, input=text.encode(), capture_output=True, check=False)
    except OSError as exc:
        raise ToolError(f"cannot run ({exc.strerror or exc}); reinstall the 'clang-format' wheel", tool=cmd[0],
                        status=2) from exc
    if res.returncode != 0:
        detail = " ".join(res.stderr.decode(errors="replace").split())
        raise ToolError(f"failed on {name} ({detail})", tool=cmd[0], status=2)
    return res.stdout.decode()
