"""The C harnesses of the robustness checks: their generated header, their builds, the firmware's spec.

The harnesses (``templates/harness/fuzz_clutch.c``, ``replay_main.c``,
``prove_main.c``) include ``fuzz_limits.h``, rendered here from
``templates/harness/fuzz_limits.h.j2`` with the firmware's ``interface.json``
(the raw min/max of every signal, the phases) and :mod:`gen.codegen.layout`
(the members of the state structs), so that no harness repeats a generated fact.
"""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path
from typing import Any

from gen.checks.tools import need
from gen.codegen import layout
from gen.codegen.render import render_harness
from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import HARNESS_WARN, STRICT_WARNINGS, c_sources, checked, compile_objects
from gen.errors import UserError

#: The C harnesses: package data (``templates/harness/``).
HARNESS_DIR = Path(str(resources.files("gen.templates") / "harness"))
#: The template of the harnesses' generated header.
LIMITS_TEMPLATE = "fuzz_limits.h.j2"

#: Sanitizer flags of every fuzz build; a finding aborts the run.
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
#: The builds of the harness: compiler, instrumentation and optimisation, and whether it has replay_main.c's main().
BUILDS: dict[str, tuple[str, list[str], bool]] = {
    "fuzz": ("clang", ["-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all", "-O1", "-g"], False),
    "trace": ("clang", [*SANITIZE, "-DCLUTCH_FUZZ_TRACE", "-O1", "-g"], True),
    "coverage": ("clang", ["-fprofile-instr-generate", "-fcoverage-mapping", "-O0", "-g"], True),
    "plain": ("gcc", ["-O1", "-g"], True),
}


def _c_ident(name: str) -> str:
    if not re.fullmatch(r"[a-z_][a-z0-9_]*", name):
        raise ValueError(f"signal name {name!r} is not a C identifier")
    return name


def limits_header(interface: dict[str, Any]) -> str:
    """fuzz_limits.h: X-macros over the interface signals (raw min/max of interface.json) and the state's members."""
    for group in ("inputs", "outputs"):
        for s in interface[group]:
            _c_ident(s["name"])
    for name in interface["phases"]:
        _c_ident(name)
    return render_harness(LIMITS_TEMPLATE, groups=[(g, interface[g]) for g in ("inputs", "outputs")],
                          phases=interface["phases"], structs=layout.STRUCTS, leaves=layout.leaves)


def write_limits(fw_dir: Path, out_dir: Path, interface: dict[str, Any] | None = None) -> Path:
    """Write fuzz_limits.h for the firmware in fw_dir (or the given interface) into out_dir; returns out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = interface if interface is not None else json.loads((Path(fw_dir) / "interface.json").read_text())
    (out_dir / "fuzz_limits.h").write_text(limits_header(doc))
    return out_dir


def build(fw_dir: Path, out: Path, kind: str, interface: dict[str, Any] | None = None) -> Path:
    """Build the harness of kind 'fuzz' (libFuzzer + ASan + UBSan), 'trace' (twin replay,
    ASan + UBSan), 'coverage' (clang source coverage) or 'plain' (gcc, for valgrind).

    The firmware gets the strict warning set, the harness its own; the limits checked
    are interface.json's, or those of the interface given (tests)."""
    fw_dir = Path(fw_dir).resolve()
    out = Path(out).resolve()
    inc = write_limits(fw_dir, out / "include", interface)
    compiler, flags, with_main = BUILDS[kind]
    cc = need(compiler)
    harness = [HARNESS_DIR / "fuzz_clutch.c", *([HARNESS_DIR / "replay_main.c"] if with_main else [])]
    obj = out / f"obj-{kind}"
    objects = [c.obj for c in compile_objects(cc, [*STRICT_WARNINGS, *flags], c_sources(fw_dir), obj,
                                              include=[fw_dir])]
    objects += [c.obj for c in compile_objects(cc, [*HARNESS_WARN, *flags], harness, obj, include=[fw_dir, inc],
                                               prefix="h_")]
    exe = out / f"clutch_{kind}"
    checked([cc, *flags, *map(str, objects), "-o", str(exe)])
    return exe


# --------------------------------------------------------------------------- the firmware's spec


def spec_of(vehicle: str | None = None) -> Spec:
    """The spec of a vehicle's firmware (the stages of :func:`gen.codegen.firmware.generate` up to the spec)."""
    from gen.codegen.firmware import design_spec
    from gen.config import load_vehicle

    return design_spec(load_vehicle(vehicle))[3]


def spec_for(fw_dir: Path, vehicle: str | None) -> Spec:
    """The spec of the firmware in fw_dir, regenerated from its vehicle; UserError for a stale folder."""
    from gen.codegen.render import render_c
    from gen.codegen.spec import interface_json

    spec = spec_of(vehicle)
    files = render_c(spec)
    files["interface.json"] = interface_json(spec).encode()
    stale = [n for n, data in files.items() if not (fw_dir / n).exists() or (fw_dir / n).read_bytes() != data]
    if stale:
        raise UserError(str(fw_dir), "", f"expected the firmware of this vehicle ({', '.join(stale)} differ): "
                        "run `make firmware` or pass --vehicle")
    return spec
