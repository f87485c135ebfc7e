"""Shared firmware fixtures: generate once per test session, compile once with cffi."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gen.codegen.firmware import Firmware, generate
from gen.codegen.spectypes import Spec
from gen.config import Vehicle, load_vehicle, with_overrides
from gen.output import write_tree_atomic
from gen.twins.build import load
from gen.twins.twin import Twin


@dataclass
class Built:
    """A generated firmware, its folder, its compiled library and its twin."""

    fw: Firmware
    path: Path
    ffi: Any
    lib: Any
    twin: Twin

    @property
    def spec(self) -> Spec:
        return self.fw.spec


_CACHE: dict[tuple[Any, ...], Built] = {}


def build_firmware(root: Path, veh: Vehicle | None = None, **fixedpoint: Any) -> Built:
    """Generate, write and compile a firmware (cached per vehicle source and options)."""
    veh = veh or load_vehicle()
    key = (veh.source, veh.sha256, tuple(sorted(fixedpoint.items())), repr(veh.raw))
    if key not in _CACHE:
        if fixedpoint:
            veh = with_overrides(veh, "fixedpoint", **fixedpoint)
        fw = generate(veh)
        path = root / f"fw{len(_CACHE)}"
        write_tree_atomic(path, fw.files)
        ffi, lib = load(path, build_dir=root / "build")
        _CACHE[key] = Built(fw, path, ffi, lib, Twin(fw.spec))
    return _CACHE[key]
