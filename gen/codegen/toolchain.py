"""The toolchain facts of the generated C, in one place: flags, targets, the cffi declarations, compile and run.

Every build of a generated folder (the cffi host build in :mod:`gen.twins.build`,
the target builds, analysers and harnesses in :mod:`gen.checks`) and every
document that states them (the ECU README) take them from here.

One warning set, :data:`STRICT_WARNINGS`, for every build of the firmware; the
optimisation is what differs, and is stated once per kind of build: the host
builds (cffi, callgrind) add :data:`HOST_OPT`, the targets optimise for size
(:data:`ARM_COMMON`), and each harness build chooses its own for its
instrumentation (:mod:`gen.checks.harness`).
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gen.codegen import layout
from gen.codegen.render import render_harness
from gen.codegen.spectypes import Spec
from gen.errors import ToolError

#: The C standard and the warning set of every build of the firmware; warnings are errors.
STRICT_WARNINGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
                   "-Wshadow", "-Werror"]
#: Optimisation of the host builds (the cffi module, the callgrind measurement).
HOST_OPT = "-O2"
#: Flags of the host build: the ECU build's strictness at the host's optimisation.
STRICT_FLAGS = [*STRICT_WARNINGS, HOST_OPT]
#: Warnings of the test harnesses' own C (drivers, fuzz and replay harnesses), not of the firmware.
HARNESS_WARN = ["-std=c99", "-Wall", "-Wextra", "-Werror"]

#: Flags shared by both targets (besides the strict warning set). -O2, not -Os: the ECU budget is
#: instructions per step, and at -Os gcc keeps the interpolation's fourteen cf_lerp as calls (about
#: 150 instructions of call overhead per step on the Cortex-M4); flash is not the constraint.
ARM_COMMON = ["-mthumb", "-mfloat-abi=soft", "-O2", "-ffunction-sections"]
#: The two targets of the hand-off and their machine flags.
TARGETS: dict[str, list[str]] = {
    "cortex-m4": ["-mcpu=cortex-m4", *ARM_COMMON],
    "cortex-m0": ["-mcpu=cortex-m0", *ARM_COMMON],
}
#: How the emulator's bare-metal image is linked (gen.checks.emulate): no start files (its driver has the
#: vector table), newlib's stubs for the library helpers, unused sections dropped.
EMU_LINK = ["-nostartfiles", "--specs=nosys.specs", "-Wl,--gc-sections"]
#: The analysis flags added to every target compile.
ANALYSIS_FLAGS = ["-fstack-usage", "-fcallgraph-info=su"]
#: cppcheck's platform file closest to a 32-bit ARM target (int 32-bit, long 32-bit).
CPPCHECK_PLATFORM = "arm32-wchar_t4"


def strict_target_flags(target: str) -> list[str]:
    """The compile flags of a target: the strict warning set, then the target's machine and optimisation."""
    return [*STRICT_WARNINGS, *TARGETS[target]]


# --------------------------------------------------------------------------- sources, running, compiling


def c_sources(fw_dir: Path) -> list[Path]:
    """The generated .c files of a firmware folder, in name order."""
    return sorted(Path(fw_dir).glob("*.c"))


def c_files(fw_dir: Path) -> list[Path]:
    """The generated .c and .h files of a firmware folder, in name order."""
    return sorted(Path(fw_dir).glob("*.[ch]"))


def run(cmd: Sequence[str | Path], cwd: Path | None = None,
        env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run a tool with the C locale, capturing its text output; never raises for its exit status."""
    full = dict(os.environ if env is None else env, LC_ALL="C")
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False, cwd=cwd, env=full)


def checked(cmd: Sequence[str | Path], cwd: Path | None = None,
            env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """:func:`run`, raising ToolError (with the end of its output) unless the tool exits with 0."""
    res = run(cmd, cwd, env)
    if res.returncode != 0:
        tail = res.stderr[-4000:] + res.stdout[-2000:]
        raise ToolError(f"{' '.join(map(str, cmd))} failed ({res.returncode}):\n{tail}")
    return res


@dataclass(frozen=True)
class Compiled:
    """One object file and the compiler's diagnostics."""

    source: Path
    obj: Path
    diagnostics: str


def compile_objects(cc: str, flags: Sequence[str], sources: Sequence[Path], obj_dir: Path, *,
                    include: Sequence[Path] = (), cwd: Path | None = None, prefix: str = "") -> list[Compiled]:
    """Compile each source into obj_dir/<prefix><stem>.o; ToolError when one does not compile.

    With cwd, every source is compiled from that folder by its file name (gcc then
    titles call graphs and stack frames 'file.c:name', whatever the folder's path).
    """
    obj_dir = Path(obj_dir).resolve()
    obj_dir.mkdir(parents=True, exist_ok=True)
    incs = [a for d in include for a in ("-I", str(d))]
    out = []
    for src in sources:
        obj = obj_dir / f"{prefix}{src.stem}.o"
        name = src.name if cwd is not None else str(src)
        res = run([cc, *flags, *incs, "-c", name, "-o", str(obj)], cwd=cwd)
        if res.returncode != 0:
            raise ToolError(f"{cc} {' '.join(flags)}: {src.name} does not compile:\n{res.stderr}")
        out.append(Compiled(src, obj, res.stderr))
    return out


def compile_firmware(fw_dir: Path, obj_dir: Path, extra: Sequence[str] = (), cc: str = "gcc") -> list[Path]:
    """Every generated .c with the host's strict flags (warnings are errors) and extra, into obj_dir."""
    fw_dir = Path(fw_dir).resolve()
    return [c.obj for c in compile_objects(cc, [*STRICT_FLAGS, *extra], c_sources(fw_dir), obj_dir,
                                           include=[fw_dir])]


# --------------------------------------------------------------------------- the cffi declarations


def array_lengths(spec: Spec) -> dict[str, int]:
    """{C macro: length} of every array of the state and calibration structs of spec's firmware."""
    return {layout.DELAY_LENGTH: max(int(spec["design"]["delay_steps"]), 1),
            layout.LAUNCH_LENGTH: len(spec["launch"]["pedal"]),
            layout.FRIC_LENGTH: int(spec["friction"]["n"]),
            layout.RATE_LENGTH: max(1, int(spec["design"]["lag_steps"])) + 1}


def cdef(lengths: dict[str, int] | None = None) -> str:
    """The cffi declarations of the generated API, from :mod:`gen.codegen.layout`.

    The arrays' lengths (:func:`array_lengths`): ABI mode needs the numbers; without them '...',
    for an API-mode build, where the C compiler completes them from the headers.
    """
    macros = (layout.DELAY_LENGTH, layout.LAUNCH_LENGTH, layout.FRIC_LENGTH, layout.RATE_LENGTH)
    text = {m: "..." if lengths is None else str(lengths[m]) for m in macros}
    return render_harness("cffi.cdef.j2", structs=(*layout.STRUCTS, layout.CAL), inputs=layout.INPUTS,
                          outputs=layout.OUTPUTS, in_struct=layout.IN_STRUCT, out_struct=layout.OUT_STRUCT,
                          lengths=text, cal_global=layout.CAL_GLOBAL)


#: The structs whose size, alignment and offsets :func:`struct_layout` reports.
LAYOUT_STRUCTS = (layout.CTRL.name, layout.IN_STRUCT, layout.OUT_STRUCT, layout.CAL.name)


def struct_layout(lengths: dict[str, int]) -> dict[str, Any]:
    """Sizes and field offsets of the API structs, from the cffi declarations of :func:`cdef`.

    cffi lays the declared structs out by the C rules of the host ABI, which
    for these members (int16/int32/uint8/uint16/uint32 only) are those of AAPCS too; lengths are
    the arrays' (:func:`array_lengths`);
    the tests compare the result with the cross-compiled objects, and the cffi
    API-mode build checks the declarations against the generated headers.
    """
    import cffi

    ffi = cffi.FFI()
    ffi.cdef(cdef(lengths))
    out: dict[str, Any] = {}
    for ctype in LAYOUT_STRUCTS:
        fields = ffi.typeof(ctype).fields
        out[ctype] = {
            "sizeof": ffi.sizeof(ctype),
            "alignof": ffi.alignof(ctype),
            "offsets": {name: ffi.offsetof(ctype, name) for name, _ in fields},
        }
    return out


# --------------------------------------------------------------------------- linked images


def elf_symbols(data: bytes) -> dict[str, tuple[int, int]]:
    """{name: (address, size [bytes])} of every defined, named symbol of an ELF's ``.symtab`` (pyelftools).

    Raises ValueError when ``data`` is not a well-formed ELF with a symbol table; the callers name the file
    (a user's ELF: :mod:`gen.interop.a2l`; the emulator's own image: :mod:`gen.checks.emulate`).
    """
    import io

    from elftools.common.exceptions import ELFError
    from elftools.elf.elffile import ELFFile
    from elftools.elf.sections import SymbolTableSection

    try:
        tab = ELFFile(io.BytesIO(data)).get_section_by_name(".symtab")
        if not isinstance(tab, SymbolTableSection):
            raise ValueError("no symbol table (.symtab)")
        return {s.name: (int(s["st_value"]), int(s["st_size"])) for s in tab.iter_symbols()
                if s.name and s["st_shndx"] != "SHN_UNDEF"}
    except ELFError as exc:
        raise ValueError(str(exc)) from exc
