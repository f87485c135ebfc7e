"""The friction observer block (clutch_friction.c) of a generated firmware, compiled alone with cffi."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cffi

from gen.codegen import layout
from gen.codegen.friction_spec import FrictionSpec, friction_spec
from gen.codegen.render import render_friction
from gen.codegen.toolchain import compile_firmware
from gen.output import write_tree_atomic
from gen.twins.build import _import
from gen.twins.twin import FrictionTwin
from helpers.fwfixtures import Built

PROTOTYPES = """
void clutch_friction_reset(clutch_friction_t *fr, int32_t omega_meas);
void clutch_friction_propagate(clutch_friction_t *fr, int32_t command, int32_t gamma_e_bar);
void clutch_friction_sample(clutch_friction_t *fr, int32_t omega_meas);
void clutch_friction_skip(clutch_friction_t *fr);
"""


@dataclass
class Block:
    """The block's folder (the firmware's files and the block's), its cffi ffi and lib, its twin and spec."""

    path: Path
    ffi: Any
    lib: Any
    twin: FrictionTwin
    spec: FrictionSpec


def declaration(n: int) -> str:
    """The cffi typedef of clutch_friction_t, from the layout, the window n periods long."""
    members = "".join(f"    {f.declaration(str(n) if f.length else None)};\n" for f in layout.FRICTION.fields)
    return f"typedef struct {{\n{members}}} {layout.FRICTION.name};\n"


def build_block(root: Path, fw: Built) -> Block:
    """Render the block for fw's firmware, write it beside the firmware's files and compile it (-Werror)."""
    spec = friction_spec(fw.fw.design, fw.spec)
    files = {**fw.fw.files, **render_friction(fw.spec, spec)}
    digest = hashlib.sha256(b"".join(files[k] for k in sorted(files))).hexdigest()[:16]
    path = root / f"friction_{digest}"
    if not path.exists():
        write_tree_atomic(path, files)
    name = f"_clutch_friction_{digest}"
    ffi = cffi.FFI()
    ffi.cdef(declaration(spec["n"]) + PROTOTYPES)
    # The block is compiled as the firmware is (the strict flags, -Werror); the cffi glue on its own.
    objects = compile_firmware(path, root / "build_friction" / name, ["-fPIC"])
    ffi.set_source(name, '#include "clutch_friction.h"\n', include_dirs=[str(path)],
                   extra_objects=[str(o) for o in objects])
    so = ffi.compile(tmpdir=str(root / "build_friction"), verbose=False)
    mod = _import(name, Path(so))
    return Block(path, mod.ffi, mod.lib, FrictionTwin(fw.spec, spec), spec)
