"""Stage 8: compile the generated C with cffi (API mode) for host-side tests and simulation.

The C is compiled as it would be for the ECU (C99, the strict warning set,
warnings as errors) into a Python extension; :func:`load` returns its
``ffi`` and ``lib``. One build per firmware folder content: the module name
carries a hash of the sources, so an unchanged folder is not rebuilt.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType
from typing import Any

import cffi

from gen.codegen.render import render_harness
from gen.codegen.toolchain import STRICT_FLAGS, c_files, cdef, compile_firmware
from gen.errors import ToolError

#: The test-harness helpers compiled into the cffi module only (not part of the firmware).
SHIM_TEMPLATE = "cffi_shim.c.j2"


def _digest(fw_dir: Path, extra: list[str], declarations: str, shim: str) -> str:
    h = hashlib.sha256()
    for p in c_files(fw_dir):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(" ".join(STRICT_FLAGS + extra).encode())
    h.update((declarations + shim).encode())
    return h.hexdigest()[:16]


def load(fw_dir: str | Path, build_dir: str | Path | None = None,
         extra_flags: list[str] | None = None) -> tuple[Any, Any]:
    """Compile (or reuse) the firmware in fw_dir and return (ffi, lib)."""
    fw_dir = Path(fw_dir).resolve()
    extra = list(extra_flags or [])
    declarations, shim = cdef(), render_harness(SHIM_TEMPLATE)
    name = f"_clutch_{_digest(fw_dir, extra, declarations, shim)}"
    out = Path(build_dir) if build_dir is not None else Path(tempfile.gettempdir()) / "clutchgen-build"
    out.mkdir(parents=True, exist_ok=True)
    existing = _built(out, name)
    if not existing:
        _compile(fw_dir, out, name, extra, declarations, shim)
        existing = _built(out, name)
    mod = _import(name, existing[0])
    return mod.ffi, mod.lib


def _built(out: Path, name: str) -> list[Path]:
    return sorted(out.glob(f"{name}.*.so")) + sorted(out.glob(f"{name}.so"))


def _compile(fw_dir: Path, out: Path, name: str, extra: list[str], declarations: str, shim: str) -> None:
    """Build the module in a folder of this process's own, then move it into ``out`` in one rename.

    Two processes sharing the cache (two test runs, two clones) may build the same module at once:
    each sees either no module or a whole one, never a file another is still writing.
    """
    work = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=out))
    try:
        ffi = cffi.FFI()
        # The delay line's length is left to the C compiler ('...'): nothing is read back from the headers.
        ffi.cdef(declarations)
        objects = compile_firmware(fw_dir, work / name, ["-fPIC", *extra])
        ffi.set_source(
            name,
            shim,
            include_dirs=[str(fw_dir)],
            extra_objects=[str(o) for o in objects],
            extra_compile_args=extra,
            extra_link_args=extra,
        )
        ffi.compile(tmpdir=str(work), verbose=False)
        for so in _built(work, name):
            os.replace(so, out / so.name)  # atomic on one file system; a same-content module may be replaced
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _import(name: str, path: Path) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ToolError(tool="cffi", problem=f"{path} is not a loadable extension module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[name] = mod
    return mod
