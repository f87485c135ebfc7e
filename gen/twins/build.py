"""Stage 8: compile the generated C with cffi (API mode) for host-side tests and simulation.

The C is compiled as it would be for the ECU (C99, the strict warning set,
warnings as errors) into a Python extension; :func:`load` returns its
``ffi`` and ``lib``. One build per firmware folder content: the module name
carries a hash of the sources, so an unchanged folder is not rebuilt.
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType
from typing import Any

import cffi

from gen.codegen.toolchain import CDEF, STRICT_FLAGS
from gen.errors import ToolError

#: Test-harness helpers compiled into the cffi module only (not part of the firmware).
SIZEOF_SHIM = """#include <stddef.h>
size_t clutch_sizeof_ctrl(void) { return sizeof(clutch_ctrl_t); }
void clutch_ctrl_step_batch(size_t n, clutch_ctrl_t *c, const clutch_ctrl_in_t *in, clutch_ctrl_out_t *out)
{
    size_t i;
    for (i = 0; i < n; i++) {
        clutch_ctrl_step(&c[i], &in[i], &out[i]);
    }
}
"""


def _sources(fw_dir: Path) -> list[Path]:
    return sorted(fw_dir.glob("*.c"))


def _digest(fw_dir: Path, extra: list[str]) -> str:
    h = hashlib.sha256()
    for p in sorted(fw_dir.glob("*.[ch]")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(" ".join(STRICT_FLAGS + extra).encode())
    h.update((CDEF + SIZEOF_SHIM).encode())
    return h.hexdigest()[:16]


def delay_length(fw_dir: Path) -> int:
    """CLUTCH_DELAY_STEPS as generated (the cdef must match the header)."""
    for line in (fw_dir / "clutch_predictor.h").read_text().splitlines():
        if line.startswith("#define CLUTCH_DELAY_STEPS"):
            return int(line.split("(")[1].split("U")[0])
    raise ValueError("CLUTCH_DELAY_STEPS not found")


def compile_objects(fw_dir: Path, obj_dir: Path, extra: list[str], cc: str = "gcc") -> list[Path]:
    """Compile every generated .c with the strict flags (warnings are errors) into obj_dir."""
    obj_dir.mkdir(parents=True, exist_ok=True)
    objects = []
    for src in _sources(fw_dir):
        obj = obj_dir / (src.stem + ".o")
        cmd = [cc, *STRICT_FLAGS, "-fPIC", *extra, "-I", str(fw_dir), "-c", str(src), "-o", str(obj)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"{cc} failed on {src.name}:\n{res.stderr}")
        objects.append(obj)
    return objects


def load(fw_dir: str | Path, build_dir: str | Path | None = None,
         extra_flags: list[str] | None = None) -> tuple[Any, Any]:
    """Compile (or reuse) the firmware in fw_dir and return (ffi, lib)."""
    fw_dir = Path(fw_dir).resolve()
    extra = list(extra_flags or [])
    name = f"_clutch_{_digest(fw_dir, extra)}"
    out = Path(build_dir) if build_dir is not None else Path(tempfile.gettempdir()) / "clutchgen-build"
    out.mkdir(parents=True, exist_ok=True)
    existing = sorted(out.glob(f"{name}.*.so")) + sorted(out.glob(f"{name}.so"))
    if not existing:
        ffi = cffi.FFI()
        ffi.cdef(CDEF % {"delay": delay_length(fw_dir)})
        objects = compile_objects(fw_dir, out / name, extra)
        ffi.set_source(
            name,
            '#include "clutch_ctrl.h"\n#include "clutch_stab.h"\n' + SIZEOF_SHIM,
            include_dirs=[str(fw_dir)],
            extra_objects=[str(o) for o in objects],
            extra_compile_args=extra,
            extra_link_args=extra,
        )
        ffi.compile(tmpdir=str(out), verbose=False)
        existing = sorted(out.glob(f"{name}.*.so")) + sorted(out.glob(f"{name}.so"))
    mod = _import(name, existing[0])
    return mod.ffi, mod.lib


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
