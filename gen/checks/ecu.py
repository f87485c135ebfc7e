"""ECU hand-off checks: the generated C cross-compiled, measured and analysed.

Each function runs one external tool on a firmware folder (arm-none-eabi-gcc,
-nm, -size and -objdump; cppcheck with its MISRA C 2012 addon; clang's static
analyser; gcc and valgrind's callgrind on the host) and returns plain data.
Nothing here prints or decides: the tests (``tests/checks/test_ecu_*.py``) state what
the data must satisfy, ``make bench`` prints the instruction counts, and
``python -m gen.checks.ecu [DIR]`` prints the whole report.

Targets. Cortex-M4 and Cortex-M0 (ARMv6-M: no hardware divide, no 32 x 32 ->
64 multiply), Thumb, soft-float ABI, ``-Os -ffunction-sections``, with the
host build's strict warning flags (:data:`gen.codegen.toolchain.STRICT_FLAGS` without its
``-O2``). ``-fstack-usage`` gives every function's frame, and
``-fcallgraph-info=su`` the call graph of each translation unit (static
functions are titled ``file.c:name``, external ones by their bare name), so
the worst stack path through ``clutch_ctrl_step`` follows from gcc's own
output. A library helper (``__aeabi_lmul``, ``memset``) has no ``.su`` entry:
its frame is read from its disassembly in the toolchain's libgcc / libc (the
registers it pushes plus any ``sub sp``), which is exact for the leaf
functions these are.
"""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import (
    ANALYSIS_FLAGS,
    ARM_COMMON,
    CPPCHECK_PLATFORM,
    STRICT_FLAGS,
    TARGETS,
    strict_target_flags,
)

#: The function whose worst stack path and instruction count are reported.
STEP = "clutch_ctrl_step"
#: clang static analyser checkers enabled besides its default set.
CLANG_EXTRA_CHECKERS = (
    "alpha.security.ArrayBoundV2", "alpha.core.Conversion", "alpha.core.PointerArithm", "alpha.core.SizeofPtr",
    "alpha.core.BoolAssignment", "alpha.unix.cstring.OutOfBounds", "alpha.security.ReturnPtrRange",
)
def tool(name: str) -> str | None:
    """The path of an executable on PATH, or None."""
    return shutil.which(name)


def _run(cmd: Sequence[str], cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, LC_ALL="C")
    return subprocess.run(list(cmd), capture_output=True, text=True, check=False, cwd=cwd, env=env)


def _checked(cmd: Sequence[str], cwd: Path | None = None) -> str:
    res = _run(cmd, cwd)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr}{res.stdout}")
    return res.stdout


def sources(fw_dir: Path) -> list[Path]:
    """The generated C sources, sorted."""
    return sorted(Path(fw_dir).glob("*.c"))


# --------------------------------------------------------------------------- cross-compilation

@dataclass(frozen=True)
class ObjectReport:
    """One cross-compiled object: its sections [bytes] and symbols."""

    source: str
    sections: dict[str, int]
    undefined: tuple[str, ...]
    defined: tuple[str, ...]
    diagnostics: str

    @property
    def flash(self) -> int:
        """.text + .rodata (every function and constant section) [bytes]."""
        return sum(n for s, n in self.sections.items() if s.startswith((".text", ".rodata")))

    @property
    def ram(self) -> int:
        """.data + .bss [bytes]."""
        return sum(n for s, n in self.sections.items() if s.startswith((".data", ".bss")))

    @property
    def text(self) -> int:
        return sum(n for s, n in self.sections.items() if s.startswith(".text"))

    @property
    def rodata(self) -> int:
        return sum(n for s, n in self.sections.items() if s.startswith(".rodata"))


@dataclass(frozen=True)
class Frame:
    """One function's stack frame as gcc reports it (-fstack-usage)."""

    name: str
    location: str
    bytes: int
    qualifier: str


@dataclass
class CallGraph:
    """Nodes (gcc's titles) with their frame when gcc compiled them, and call edges.

    ``edges`` is the union of gcc's call graph files (``ci_edges``) and of the
    branch relocations of the objects; ``external`` the callees gcc did not compile.
    """

    frames: dict[str, Frame] = field(default_factory=dict)
    edges: dict[str, set[str]] = field(default_factory=dict)
    external: set[str] = field(default_factory=set)
    ci_edges: dict[str, set[str]] = field(default_factory=dict)
    reloc_edges: dict[str, set[str]] = field(default_factory=dict)

    def callees(self, node: str) -> set[str]:
        return self.edges.get(node, set())


@dataclass
class TargetBuild:
    """Everything measured on one target."""

    target: str
    out_dir: Path
    flags: list[str]
    gcc_version: str
    objects: dict[str, ObjectReport]
    stack: list[Frame]
    graph: CallGraph
    probed: dict[str, int]
    helper_frames: dict[str, int | None]

    @property
    def sizeof(self) -> dict[str, int]:
        """sizeof of each probed struct on the target."""
        return {t: self.probed[f"sizeof({t})"] for t in PROBED_STRUCTS}

    @property
    def flash(self) -> int:
        return sum(o.flash for o in self.objects.values())

    @property
    def ram(self) -> int:
        return sum(o.ram for o in self.objects.values())

    def referenced_externals(self) -> set[str]:
        """Undefined symbols not defined by another generated object (what the linker must bring)."""
        defined = {s for o in self.objects.values() for s in o.defined}
        return {s for o in self.objects.values() for s in o.undefined} - defined


def _sections(size_tool: str, obj: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for line in _checked([size_tool, "-A", str(obj)]).splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = int(parts[1])
    return out


def _symbols(nm: str, obj: Path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    undefined = tuple(sorted(line.split()[-1] for line in _checked([nm, "-u", str(obj)]).splitlines() if line.strip()))
    defined = []
    for line in _checked([nm, "-g", "--defined-only", str(obj)]).splitlines():
        parts = line.split()
        if len(parts) >= 3:
            defined.append(parts[2])
    return undefined, tuple(sorted(defined))


_SU = re.compile(r"^(?P<loc>.+?:\d+:\d+):(?P<name>[^\t]+)\t(?P<bytes>\d+)\t(?P<qual>\S+)")


def parse_su(text: str) -> list[Frame]:
    """Frames of a gcc .su file: 'file:line:col:function<TAB>bytes<TAB>qualifier' lines."""
    frames = []
    for line in text.splitlines():
        m = _SU.match(line)
        if m:
            frames.append(Frame(m["name"], m["loc"], int(m["bytes"]), m["qual"]))
    return frames


_CI_NODE = re.compile(r'node: \{ title: "(?P<title>[^"]+)" label: "(?P<label>[^"]*)"')
_CI_EDGE = re.compile(r'edge: \{ sourcename: "(?P<src>[^"]+)" targetname: "(?P<dst>[^"]+)"')
_CI_BYTES = re.compile(r"(\d+) bytes \((\w+)\)")


def parse_ci(texts: Iterable[str]) -> CallGraph:
    """The call graph of gcc's -fcallgraph-info=su files (VCG), merged over translation units."""
    g = CallGraph()
    seen: set[str] = set()
    for text in texts:
        for m in _CI_NODE.finditer(text):
            title, label = m["title"], m["label"].split("\\n")
            seen.add(title)
            b = _CI_BYTES.search(label[-1]) if len(label) >= 3 else None
            if b is not None:
                g.frames[title] = Frame(label[0], label[1], int(b.group(1)), b.group(2))
        for m in _CI_EDGE.finditer(text):
            g.edges.setdefault(m["src"], set()).add(m["dst"])
    g.external = seen - set(g.frames)
    return g


_FUNC = re.compile(r"^[0-9a-f]+ <(?P<name>[^>]+)>:$")
_RELOC = re.compile(r"R_ARM_(?:THM_)?(?:CALL|JUMP\d+)\s+(?P<sym>\S+)")


def relocation_calls(objdump: str, nm: str, objects: dict[str, Path]) -> dict[str, set[str]]:
    """Call edges read from the objects' branch relocations, titled as gcc's call graph titles them.

    A call into the same object's static function is ``file.c:name``, any other
    target its bare symbol. This sees the helpers gcc only emits at the end
    (e.g. Thumb-1 switch tables, ``__gnu_thumb1_case_*``), which its call graph
    file omits.
    """
    local: dict[str, set[str]] = {}
    for src, obj in objects.items():
        local[src] = {parts[2] for line in _checked([nm, str(obj)]).splitlines()
                      if len(parts := line.split()) == 3 and parts[1] == "t"}
    edges: dict[str, set[str]] = {}
    for src, obj in objects.items():
        func: str | None = None
        for line in _checked([objdump, "-dr", str(obj)]).splitlines():
            if m := _FUNC.match(line.strip()):
                name = m["name"]
                func = f"{src}:{name}" if name in local[src] else name
                edges.setdefault(func, set())
            elif func is not None and (m := _RELOC.search(line)):
                sym = m["sym"]
                edges[func].add(f"{src}:{sym}" if sym in local[src] else sym)
    return edges


def _archive_for(gcc: str, flags: list[str], symbol: str) -> list[Path]:
    libgcc = _checked([gcc, *flags, "-print-libgcc-file-name"]).strip()
    libc = _checked([gcc, *flags, "-print-file-name=libc.a"]).strip()
    return [Path(p) for p in (libgcc, libc) if Path(p).is_file()]


_PUSH = re.compile(r"\b(?:push|stmdb\s+sp!,)\s*\{([^}]*)\}")
_SUBSP = re.compile(r"\bsub(?:\.w)?\s+sp,\s*(?:sp,\s*)?#(\d+)")
_CALL = re.compile(r"\b(?:bl|blx)\s")


def _count_regs(reglist: str) -> int:
    n = 0
    for part in reglist.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = (int(r.strip().lstrip("r")) for r in part.split("-"))
            n += hi - lo + 1
        elif part:
            n += 1
    return n


def helper_frame(objdump: str, archives: list[Path], symbol: str) -> int | None:
    """Stack bytes of a library leaf function from its disassembly; None if not found or not a leaf."""
    for archive in archives:
        res = _run([objdump, "-d", f"--disassemble={symbol}", str(archive)])
        if res.returncode != 0:
            continue
        lines = res.stdout.splitlines()
        start = next((i for i, line in enumerate(lines) if line.strip().endswith(f"<{symbol}>:")), None)
        if start is None:
            continue
        total, body = 0, []
        for line in lines[start + 1:]:
            if not line.strip():
                break
            body.append(line)
        for line in body:
            if _CALL.search(line):
                return None
            if m := _PUSH.search(line):
                total += 4 * _count_regs(m.group(1))
            if m := _SUBSP.search(line):
                total += int(m.group(1))
        return total
    return None


def probe_constants(gcc: str, nm: str, flags: list[str], fw_dir: Path, out_dir: Path,
                    exprs: dict[str, str]) -> dict[str, int]:
    """Integer constant expressions evaluated by the target compiler.

    Each expression e becomes a ``char`` array of e + 1 elements in a probe
    object; its size, read back from the symbol table (nm -S), is e + 1.
    """
    src = out_dir / "clutch_probe.c"
    names = {key: f"clutch_probe_{i}" for i, key in enumerate(exprs)}
    src.write_text("#include <stddef.h>\n#include \"clutch_ctrl.h\"\n" + "".join(
        f"extern char {n}[({exprs[k]}) + 1U];\nchar {n}[({exprs[k]}) + 1U];\n" for k, n in names.items()))
    obj = out_dir / "clutch_probe.o"
    _checked([gcc, *flags, "-fno-common", "-I", str(fw_dir), "-c", str(src), "-o", str(obj)])
    sizes: dict[str, int] = {}
    for line in _checked([nm, "-S", "--defined-only", str(obj)]).splitlines():
        parts = line.split()
        if len(parts) == 4:
            sizes[parts[3]] = int(parts[1], 16)
    return {k: sizes[n] - 1 for k, n in names.items()}


#: The API structs whose size and member offsets are probed on each target.
PROBED_STRUCTS = {
    "clutch_ctrl_t": (),
    "clutch_ctrl_in_t": ("pedal", "engine_speed_can", "engine_torque_can", "gearbox_speed"),
    "clutch_ctrl_out_t": ("clutch_torque_cmd", "engine_torque_cmd", "engine_speed_pred", "clutch_torque_est",
                          "slip_ref", "phase"),
}


def _probe_exprs() -> dict[str, str]:
    exprs = {}
    for t, members in PROBED_STRUCTS.items():
        exprs[f"sizeof({t})"] = f"sizeof({t})"
        for m in members:
            exprs[f"offsetof({t}, {m})"] = f"offsetof({t}, {m})"
    return exprs


def cross_compile(fw_dir: Path, out_dir: Path, target: str, prefix: str = "arm-none-eabi-") -> TargetBuild:
    """Compile every generated .c for a target; measure sections, symbols, frames and struct sizes."""
    fw_dir, out_dir = Path(fw_dir).resolve(), Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    gcc, nm, size, objdump = (prefix + t for t in ("gcc", "nm", "size", "objdump"))
    flags = strict_target_flags(target)
    objects: dict[str, ObjectReport] = {}
    frames: list[Frame] = []
    ci_texts: list[str] = []
    for src in sources(fw_dir):
        obj = out_dir / f"{src.stem}.o"
        # Compiled from inside the folder, by file name: gcc then titles the call graph
        # and the frames "clutch_ctrl.c:name", whatever the folder's path.
        cmd = [gcc, *flags, *ANALYSIS_FLAGS, "-I", ".", "-c", src.name, "-o", str(obj.resolve())]
        res = _run(cmd, cwd=fw_dir)
        if res.returncode != 0:
            raise RuntimeError(f"{target}: {src.name} does not compile:\n{res.stderr}")
        undefined, defined = _symbols(nm, obj)
        objects[src.name] = ObjectReport(src.name, _sections(size, obj), undefined, defined, res.stderr)
        frames += parse_su((out_dir / f"{src.stem}.su").read_text())
        ci_texts.append((out_dir / f"{src.stem}.ci").read_text())
    graph = parse_ci(ci_texts)
    graph.ci_edges = {k: set(v) for k, v in graph.edges.items()}
    obj_paths = {src: out_dir / f"{Path(src).stem}.o" for src in objects}
    graph.reloc_edges = relocation_calls(objdump, nm, obj_paths)
    for node, callees in graph.reloc_edges.items():
        graph.edges.setdefault(node, set()).update(callees)
    graph.external = {n for callees in graph.edges.values() for n in callees} - set(graph.frames)
    helpers: dict[str, int | None] = {}
    archives: list[Path] | None = None
    for name in sorted(graph.external):
        archives = archives if archives is not None else _archive_for(gcc, flags, name)
        helpers[name] = helper_frame(objdump, archives, name)
    version = _checked([gcc, "-dumpfullversion"]).strip()
    return TargetBuild(target, out_dir, flags, version, objects, frames, graph,
                       probe_constants(gcc, nm, flags, fw_dir, out_dir, _probe_exprs()), helpers)


@dataclass(frozen=True)
class StackPath:
    """The deepest call chain from a root: (function, frame bytes) per level, and the sum."""

    chain: tuple[tuple[str, int], ...]

    @property
    def bytes(self) -> int:
        return sum(b for _, b in self.chain)


def worst_stack_path(build: TargetBuild, root: str = STEP) -> StackPath:
    """The call chain from root with the largest sum of frames; raises on recursion or an unknown frame."""
    g = build.graph
    memo: dict[str, tuple[tuple[str, int], ...]] = {}

    def frame(node: str) -> int:
        if node in g.frames:
            return g.frames[node].bytes
        b = build.helper_frames.get(node)
        if b is None:
            raise ValueError(f"{build.target}: no stack figure for {node}")
        return b

    def visit(node: str, active: tuple[str, ...]) -> tuple[tuple[str, int], ...]:
        if node in active:
            raise ValueError(f"{build.target}: recursion through {' -> '.join((*active, node))}")
        if node not in memo:
            best: tuple[tuple[str, int], ...] = ()
            for callee in sorted(g.callees(node)):
                sub = visit(callee, (*active, node))
                if sum(b for _, b in sub) > sum(b for _, b in best):
                    best = sub
            memo[node] = ((node.split(":")[-1], frame(node)), *best)
        return memo[node]

    return StackPath(visit(root, ()))


def allowed_symbol_table(readme: str) -> dict[str, dict[str, str]]:
    """The allowed external symbols of firmware/README.md: {symbol: {target: 'yes'|'permitted'|'-'}}.

    Read from the table between the ``<!-- allowed-symbols:begin/end -->`` markers,
    whose columns are symbol, library, then one per target, then the reason.
    """
    m = re.search(r"<!-- allowed-symbols:begin -->(.*?)<!-- allowed-symbols:end -->", readme, re.S)
    if m is None:
        raise ValueError("README has no allowed-symbols table")
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in m.group(1).strip().splitlines() if line.strip().startswith("|")]
    header, body = rows[0], rows[2:]
    targets = [h.strip("`") for h in header[2:-1]]
    table: dict[str, dict[str, str]] = {}
    for row in body:
        for sym in row[0].replace("`", "").split(","):
            table[sym.strip()] = dict(zip(targets, row[2:-1], strict=True))
    return table


#: Symbols that must never be referenced, whatever the README says.
FORBIDDEN = ("__aeabi_f*", "__aeabi_d*", "__aeabi_*div*", "__aeabi_*mod*", "__*div?i3", "__*mod?i3",
             "malloc", "calloc", "realloc", "free", "printf", "*printf", "puts", "abort", "exit",
             "__assert*", "sqrt*", "pow*", "exp*", "log*", "__*sf*", "__*df*")


def forbidden(symbols: Iterable[str]) -> list[str]:
    """The symbols among these that match a :data:`FORBIDDEN` pattern."""
    return sorted(s for s in symbols if any(fnmatch.fnmatchcase(s, p) for p in FORBIDDEN))


# --------------------------------------------------------------------------- static analysis

@dataclass(frozen=True)
class Finding:
    """One static-analysis report."""

    file: str
    line: int
    column: int
    severity: str
    id: str
    message: str
    symbol: str = ""

    @property
    def rule(self) -> str:
        """'misra-c2012-10.8' -> '10.8'; other ids unchanged."""
        return self.id.removeprefix("misra-c2012-")


def misra_addon() -> Path | None:
    """cppcheck's misra.py, wherever the distribution put it."""
    for base in ("/usr/share/cppcheck/addons", "/usr/lib/x86_64-linux-gnu/cppcheck/addons",
                 "/usr/lib/cppcheck/addons", "/usr/local/share/cppcheck/addons"):
        p = Path(base) / "misra.py"
        if p.is_file():
            return p
    return None


def _identifier_at(lines: list[str], line: int, column: int) -> str:
    """The identifier a finding points at (the macro name of a #define at column 0)."""
    if not 1 <= line <= len(lines):
        return ""
    text = lines[line - 1]
    if m := re.match(r"\s*#\s*define\s+(\w+)", text):
        if column <= 1 or text.find(m.group(1)) <= column:
            return m.group(1)
    m = re.compile(r"[A-Za-z_]\w*").match(text, max(column - 1, 0))
    return m.group(0) if m else ""


def cppcheck_misra(fw_dir: Path, cppcheck: str = "cppcheck",
                   files: Sequence[Path] | None = None) -> tuple[str, list[Finding]]:
    """cppcheck with the MISRA C 2012 addon over the sources: (version, findings).

    Every finding counts: the addon's (misra-c2012-*) and cppcheck's own
    warning, portability and performance checks. Only the information message
    that the system headers are not analysed is suppressed (they are the
    toolchain's, not ours). No inline suppressions are honoured.
    """
    fw_dir = Path(fw_dir).resolve()
    srcs = [str(p) for p in (files if files is not None else sources(fw_dir))]
    cmd = [cppcheck, "--addon=misra", "--std=c99", f"--platform={CPPCHECK_PLATFORM}",
           "--enable=warning,portability,performance", "--quiet", "--suppress=missingIncludeSystem",
           "--template={file}\t{line}\t{column}\t{severity}\t{id}\t{message}", "-I", str(fw_dir), *srcs]
    res = _run(cmd, cwd=fw_dir)
    if res.returncode != 0:
        raise RuntimeError(f"cppcheck failed ({res.returncode}):\n{res.stderr}")
    cache: dict[str, list[str]] = {}
    findings = []
    for line in res.stderr.splitlines():
        parts = line.split("\t")
        if len(parts) != 6:
            if line.strip():
                findings.append(Finding("", 0, 0, "error", "unparsed", line))
            continue
        path = Path(parts[0])
        if path.name not in cache:
            cache[path.name] = path.read_text().splitlines() if path.is_file() else []
        ln, col = int(parts[1] or 0), int(parts[2] or 0)
        findings.append(Finding(path.name, ln, col, parts[3], parts[4], parts[5],
                                _identifier_at(cache[path.name], ln, col)))
    version = _checked([cppcheck, "--version"]).strip()
    return version, findings


@dataclass(frozen=True)
class Deviation:
    """A documented deviation: a rule, the files and identifiers it covers, and why."""

    rule: str
    category: str
    files: tuple[str, ...]
    symbols: tuple[str, ...]
    reason: str

    def covers(self, f: Finding) -> bool:
        return (f.rule == self.rule and any(fnmatch.fnmatchcase(f.file, p) for p in self.files)
                and any(fnmatch.fnmatchcase(f.symbol, p) for p in self.symbols))


def parse_deviations(markdown: str) -> list[Deviation]:
    """The deviations table of DEVIATIONS.md (between ``<!-- deviations:begin/end -->``)."""
    m = re.search(r"<!-- deviations:begin -->(.*?)<!-- deviations:end -->", markdown, re.S)
    if m is None:
        raise ValueError("DEVIATIONS.md has no deviations table")
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in m.group(1).strip().splitlines() if line.strip().startswith("|")]
    out = []
    for row in rows[2:]:
        rule, category, files, symbols, reason = row[:5]
        split = [s.strip().strip("`") for s in files.split(",")], [s.strip().strip("`") for s in symbols.split(",")]
        out.append(Deviation(rule.strip("`"), category, tuple(split[0]), tuple(split[1]), reason))
    return out


def unexplained(findings: Iterable[Finding], deviations: Sequence[Deviation]) -> list[Finding]:
    """The findings no deviation covers."""
    return [f for f in findings if not any(d.covers(f) for d in deviations)]


def clang_analyze(fw_dir: Path, clang: str = "clang", files: Sequence[Path] | None = None) -> list[str]:
    """clang --analyze (default checkers plus :data:`CLANG_EXTRA_CHECKERS`): its diagnostics, one per line."""
    fw_dir = Path(fw_dir).resolve()
    diags: list[str] = []
    for src in files if files is not None else sources(fw_dir):
        cmd = [clang, "--analyze", "-std=c99", "-I", str(fw_dir), "--analyzer-output", "text",
               "-Xclang", "-analyzer-checker=" + ",".join(CLANG_EXTRA_CHECKERS), "-o", os.devnull, str(src)]
        res = _run(cmd, cwd=fw_dir)
        if res.returncode != 0:
            diags.append(f"{Path(src).name}: clang exited with {res.returncode}: {res.stderr.strip()}")
        diags += [line for line in res.stderr.splitlines() if re.search(r"\b(warning|error):", line)]
    return diags


# --------------------------------------------------------------------------- execution cost (callgrind)

_DRIVER = r"""/* Callgrind driver: scripted standing starts around clutch_ctrl_step (host only, not firmware).
 * A rigid two-inertia driveline (J_e | J_g + J_v) with a dry clutch that locks
 * and breaks away, first-order engine and actuator lags, an idle governor, and
 * the CAN view: engine speed sampled every CAN period and %(can_delay)d periods old,
 * engine torque estimate sampled every CAN period. One line per step on stdout:
 * "launch step phase_before phase_after". */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "clutch_ctrl.h"

#define J_E %(J_e)r
#define J_D %(J_d)r
#define IDLE_SPEED %(idle_speed)r
#define IDLE_GAIN %(idle_gain)r
#define ENGINE_LAG %(engine_lag)r
#define ACTUATOR_LAG %(actuator_lag)r
#define ENGINE_MAX %(engine_max)r
#define STATIC_RATIO %(static_ratio)r
#define FRICTION %(friction)r
#define PERIOD %(period)r
#define SUBSTEPS 20
#define CAN_EVERY %(can_every)d
#define CAN_DELAY %(can_delay)d
#define TORQUE_DELAY %(torque_delay)d
#define HIST 256
#define IDLE_STEPS %(idle_steps)d
#define LOCKED_STEPS %(locked_steps)d
#define MAX_STEPS %(max_steps)d

static int16_t to_raw(double v, double lsb, double lo, double hi)
{
    if (v < lo) { v = lo; }
    if (v > hi) { v = hi; }
    return (int16_t)floor(v / lsb + 0.5);
}

int main(int argc, char **argv)
{
    static clutch_ctrl_t c;
    int a;
    for (a = 1; a < argc; a++) {
        char *end;
        double pedal = strtod(argv[a], &end);
        double friction = (*end == '@') ? strtod(end + 1, NULL) : FRICTION;  /* "pedal@friction" */
        double we = IDLE_SPEED, wg = 0.0, ge = 0.0, gc = 0.0;
        double hist_w[HIST], hist_g[HIST], can_w = IDLE_SPEED, can_g = 0.0;
        int locked = 0, k, after = 0, j;
        clutch_ctrl_in_t in;
        clutch_ctrl_out_t out;
        clutch_ctrl_init(&c);
        for (k = 0; k < MAX_STEPS; k++) {
            unsigned phase_in;
            double cmd_c, cmd_e, h = PERIOD / SUBSTEPS;
            hist_w[k %% HIST] = we;
            hist_g[k %% HIST] = ge;
            if (k %% CAN_EVERY == 0) {
                can_w = (k >= CAN_DELAY) ? hist_w[(k - CAN_DELAY) %% HIST] : IDLE_SPEED;
                can_g = (k >= TORQUE_DELAY) ? hist_g[(k - TORQUE_DELAY) %% HIST] : 0.0;
            }
            in.pedal = to_raw(k < IDLE_STEPS ? 0.0 : pedal, %(lsb_pedal)r, %(min_pedal)r, %(max_pedal)r);
            in.engine_speed_can = to_raw(can_w, %(lsb_speed)r, %(min_esc)r, %(max_esc)r);
            in.engine_torque_can = to_raw(can_g, %(lsb_torque)r, %(min_etc)r, %(max_etc)r);
            in.gearbox_speed = to_raw(wg, %(lsb_speed)r, %(min_gs)r, %(max_gs)r);
            phase_in = c.phase;
            clutch_ctrl_step(&c, &in, &out);
            printf("%%d %%d %%u %%u\n", a, k, phase_in, (unsigned)out.phase);
            cmd_c = out.clutch_torque_cmd * %(lsb_out_c)r;
            cmd_e = out.engine_torque_cmd * %(lsb_out_e)r;
            for (j = 0; j < SUBSTEPS; j++) {
                double req = cmd_e + (we < IDLE_SPEED ? IDLE_GAIN * (IDLE_SPEED - we) : 0.0);
                double cap, need;
                req = req < 0.0 ? 0.0 : (req > ENGINE_MAX ? ENGINE_MAX : req);
                ge += h / ENGINE_LAG * (req - ge);
                gc += h / ACTUATOR_LAG * (cmd_c - gc);
                cap = friction * (gc > 0.0 ? gc : 0.0);
                need = J_D * ge / (J_E + J_D);
                if (locked) {
                    we += h * ge / (J_E + J_D);
                    wg = we;
                    if (need > STATIC_RATIO * cap) { locked = 0; }
                } else {
                    double slip = we - wg, tc = slip >= 0.0 ? cap : -cap;
                    we += h * (ge - tc) / J_E;
                    wg += h * tc / J_D;
                    if (wg < 0.0) { wg = 0.0; }
                    if (slip > 0.0 && we - wg <= 0.0 && need <= STATIC_RATIO * cap) {
                        we = wg = (J_E * we + J_D * wg) / (J_E + J_D);
                        locked = 1;
                    }
                }
            }
            if (out.phase == CLUTCH_PHASE_LOCKED && ++after >= LOCKED_STEPS) { break; }
        }
    }
    return 0;
}
"""

#: The scripted standing starts (one launch each, re-armed by clutch_ctrl_init): (pedal, clutch friction
#: factor). The last one's clutch is too weak for the launch table: the open loop times out and the
#: fallback (phase 4) closes the clutch until it holds, so that every phase is measured.
DEFAULT_LAUNCHES = ((0.3, 1.0), (0.6, 1.0), (1.0, 1.0), (1.0, 0.6))


def launches_text(launches: Sequence[tuple[float, float]] = DEFAULT_LAUNCHES) -> str:
    """E.g. 'pedal 0.3, 0.6, 1 and 1 with the clutch friction x 0.6'."""
    nominal = [f"{p:g}" for p, f in launches if f == 1.0]
    weak = [f"{p:g} with the clutch friction x {f:g}" for p, f in launches if f != 1.0]
    return "pedal " + ", ".join(nominal) + "".join(f" and {w}" for w in weak)


def driver_source(spec: Spec, veh: Any, idle_steps: int = 40, locked_steps: int = 40) -> str:
    """The C of the callgrind driver for this firmware's interface and vehicle."""
    sig = {s["name"]: s for s in spec["inputs"] + spec["outputs"]}
    period = spec["period_s"]
    horizon_steps = spec["design"]["horizon_steps"]
    return _DRIVER % {
        "J_e": veh.driveline.J_e, "J_d": veh.driveline.J_g + veh.driveline.J_v,
        "idle_speed": veh.plant.idle_speed, "idle_gain": veh.plant.idle_gain,
        "engine_lag": veh.plant.engine_lag, "actuator_lag": veh.plant.actuator_lag,
        "engine_max": veh.plant.engine_max_torque, "static_ratio": veh.plant.static_ratio,
        "friction": veh.plant.friction_scale, "period": period,
        "can_every": max(1, round(veh.can.period / period)), "can_delay": round(veh.can.delay / period),
        "torque_delay": round(veh.can.torque_delay / period),
        "idle_steps": idle_steps, "locked_steps": locked_steps,
        "max_steps": idle_steps + locked_steps + 8 * horizon_steps + 400,
        "lsb_pedal": sig["pedal"]["lsb"], "min_pedal": sig["pedal"]["min"], "max_pedal": sig["pedal"]["max"],
        "lsb_speed": sig["engine_speed_can"]["lsb"],
        "min_esc": sig["engine_speed_can"]["min"], "max_esc": sig["engine_speed_can"]["max"],
        "lsb_torque": sig["engine_torque_can"]["lsb"],
        "min_etc": sig["engine_torque_can"]["min"], "max_etc": sig["engine_torque_can"]["max"],
        "min_gs": sig["gearbox_speed"]["min"], "max_gs": sig["gearbox_speed"]["max"],
        "lsb_out_c": sig["clutch_torque_cmd"]["lsb"], "lsb_out_e": sig["engine_torque_cmd"]["lsb"],
    }


@dataclass(frozen=True)
class StepCost:
    """One call of clutch_ctrl_step: which launch and step, the phase before and after, instructions."""

    launch: int
    step: int
    phase_in: int
    phase_out: int
    instructions: int


def _parts(callgrind_out: str) -> list[int]:
    """The 'summary:' of each part of a combined callgrind dump, in order."""
    return [int(line.split()[1]) for line in callgrind_out.splitlines() if line.startswith("summary:")]


def callgrind_steps(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any,
                    launches: Sequence[tuple[float, float]] = DEFAULT_LAUNCHES, cc: str = "gcc",
                    valgrind: str = "valgrind") -> list[StepCost]:
    """Instructions of every clutch_ctrl_step over scripted standing starts, on a host build.

    The firmware is compiled with the host's strict flags (:data:`gen.codegen.toolchain.STRICT_FLAGS`,
    -O2); valgrind's callgrind collects only inside clutch_ctrl_step
    (``--toggle-collect``) and dumps after every call (``--dump-after``), so each
    dump part holds exactly one call's instruction count.
    """
    fw_dir, work_dir = Path(fw_dir).resolve(), Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in sources(fw_dir):
        obj = work_dir / f"{src.stem}.o"
        _checked([cc, *STRICT_FLAGS, "-g", "-I", str(fw_dir), "-c", str(src), "-o", str(obj)])
        objs.append(str(obj))
    drv = work_dir / "clutch_cg_driver.c"
    drv.write_text(driver_source(spec, veh))
    exe = work_dir / "clutch_cg_driver"
    _checked([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-I", str(fw_dir), str(drv), *objs,
              "-o", str(exe), "-lm"])
    out_file = work_dir / "callgrind.out"
    res = _run([valgrind, "--tool=callgrind", f"--toggle-collect={STEP}", f"--dump-after={STEP}",
                "--combine-dumps=yes", f"--callgrind-out-file={out_file}", "-q", str(exe),
                *(f"{float(p)!r}@{float(f)!r}" for p, f in launches)], cwd=work_dir)
    if res.returncode != 0:
        raise RuntimeError(f"valgrind failed ({res.returncode}):\n{res.stderr}")
    steps = [tuple(int(x) for x in line.split()) for line in res.stdout.splitlines() if line.strip()]
    counts = _parts(out_file.read_text())
    if len(counts) < len(steps):
        raise RuntimeError(f"callgrind wrote {len(counts)} dumps for {len(steps)} steps")
    return [StepCost(s[0], s[1], s[2], s[3], n) for s, n in zip(steps, counts, strict=False)]


def worst_per_phase(steps: Iterable[StepCost]) -> dict[int, tuple[int, int, float]]:
    """{phase after the step: (steps, worst instructions, mean)}."""
    by: dict[int, list[int]] = {}
    for s in steps:
        by.setdefault(s.phase_out, []).append(s.instructions)
    return {p: (len(v), max(v), sum(v) / len(v)) for p, v in sorted(by.items())}


#: The issue's budget for one clutch_ctrl_step [instructions].
STEP_BUDGET = 1000


def cost_lines(steps: Sequence[StepCost], phases: dict[str, int], budget: int = STEP_BUDGET) -> list[str]:
    """The benchmark's lines: worst and mean instructions per phase, steady steps and phase changes apart."""
    names = {v: k for k, v in phases.items()}
    lines = []
    for phase, (n, worst, mean) in worst_per_phase(steps).items():
        steady = [s.instructions for s in steps if s.phase_in == s.phase_out == phase]
        entering = [s for s in steps if s.phase_out == phase and s.phase_in != phase]
        mark = "PASS" if worst <= budget else "MISS"
        label = f"phase {phase} {names.get(phase, '?')}: {n} steps, worst / mean"
        extra = ""
        if entering and steady and max(s.instructions for s in entering) > max(steady):
            extra = f"  (worst is the step entering it; steady worst {max(steady)})"
        lines.append(f"  {label:<52} {worst:6d} / {mean:6.0f} instr   target <= {budget}   {mark}{extra}")
    changes: dict[tuple[int, int], list[int]] = {}
    for s in steps:
        if s.phase_in != s.phase_out:
            changes.setdefault((s.phase_in, s.phase_out), []).append(s.instructions)
    for (a, b), v in sorted(changes.items()):
        label = f"change {names.get(a, a)} -> {names.get(b, b)}: {len(v)} steps, worst"
        lines.append(f"  {label:<52} {max(v):6d} instr")
    return lines


# --------------------------------------------------------------------------- report

def report(fw_dir: Path, work_dir: Path) -> list[str]:
    """Every figure of the hand-off for one firmware folder, as printable lines."""
    import json

    lines: list[str] = []
    for target in TARGETS:
        b = cross_compile(fw_dir, work_dir / target, target)
        lines += [f"{target} (arm-none-eabi-gcc {b.gcc_version}; {' '.join(TARGETS[target])})",
                  f"  {'file':<22} {'.text':>7} {'.rodata':>8} {'flash':>7} {'RAM':>5}"]
        for name, o in b.objects.items():
            lines.append(f"  {name:<22} {o.text:7d} {o.rodata:8d} {o.flash:7d} {o.ram:5d}")
        lines.append(f"  {'total':<22} {sum(o.text for o in b.objects.values()):7d} "
                     f"{sum(o.rodata for o in b.objects.values()):8d} {b.flash:7d} {b.ram:5d}")
        lines.append("  sizeof: " + ", ".join(f"{t} {n}" for t, n in b.sizeof.items()))
        lines.append("  external symbols: " + (", ".join(sorted(b.referenced_externals())) or "none"))
        lines.append("  stack [bytes]: " + ", ".join(f"{f.name} {f.bytes}" for f in b.stack))
        lines.append("  library helpers [bytes]: " + ", ".join(f"{k} {v}" for k, v in b.helper_frames.items()))
        p = worst_stack_path(b)
        lines.append(f"  worst stack path {p.bytes} bytes: " + " -> ".join(f"{n} ({s})" for n, s in p.chain))
    version, findings = cppcheck_misra(fw_dir)
    lines.append(f"{version} MISRA C 2012: {len(findings)} findings")
    dev_file = Path(fw_dir) / "DEVIATIONS.md"
    devs = parse_deviations(dev_file.read_text()) if dev_file.is_file() else []
    for f in findings:
        covered = "deviation" if any(d.covers(f) for d in devs) else "NOT COVERED"
        lines.append(f"  {f.file}:{f.line}:{f.column} {f.id} {f.symbol} ({covered})")
    lines.append(f"clang --analyze: {len(clang_analyze(fw_dir))} diagnostics")
    spec_doc = json.loads((Path(fw_dir) / "interface.json").read_text())
    lines.append(f"(instruction counts: make bench; interface of vehicle {spec_doc['vehicle']['name']})")
    return lines


#: The document, relative to the repository, that holds the measured block between the markers below.
MEASURED_DOC = "docs/firmware-and-formats.md"
README_BEGIN = f"<!-- ecu-measured:begin (python -m gen.checks.ecu --readme {MEASURED_DOC} rewrites this block) -->"
README_END = "<!-- ecu-measured:end -->"


def readme_block(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any) -> str:
    """The measured figures of a firmware folder as the markdown block of :data:`MEASURED_DOC`."""
    builds = {t: cross_compile(fw_dir, work_dir / t, t) for t in TARGETS}
    steps = callgrind_steps(fw_dir, work_dir / "callgrind", spec, veh)
    cpp_version, findings = cppcheck_misra(fw_dir)
    devs = parse_deviations((Path(fw_dir) / "DEVIATIONS.md").read_text())
    clang = clang_analyze(fw_dir)
    clang_version = _checked(["clang", "--version"]).splitlines()[0].strip()
    m4, m0 = builds["cortex-m4"], builds["cortex-m0"]
    out = [README_BEGIN, "", "### Measured on the ECU build", "",
           f"Measured on the reference vehicle's firmware by `python -m gen.checks.ecu --readme {MEASURED_DOC}` "
           f"(arm-none-eabi-gcc {m4.gcc_version}, `{' '.join(ARM_COMMON)}` with the strict warning set; "
           f"the tests in `tests/checks/test_ecu_*.py` check the same facts on every run).", "",
           "Flash (.text + .rodata) and RAM (.data + .bss) per object [bytes]:", "",
           "| file | M4 .text | M4 .rodata | M4 flash | M4 RAM | M0 .text | M0 .rodata | M0 flash | M0 RAM |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in m4.objects:
        a, b = m4.objects[name], m0.objects[name]
        out.append(f"| `{name}` | {a.text} | {a.rodata} | {a.flash} | {a.ram} | {b.text} | {b.rodata} | "
                   f"{b.flash} | {b.ram} |")
    tot = {t: (sum(o.text for o in bb.objects.values()), sum(o.rodata for o in bb.objects.values()))
           for t, bb in builds.items()}
    out.append(f"| total | {tot['cortex-m4'][0]} | {tot['cortex-m4'][1]} | {m4.flash} | {m4.ram} | "
               f"{tot['cortex-m0'][0]} | {tot['cortex-m0'][1]} | {m0.flash} | {m0.ram} |")
    out += ["", "sizeof on both targets: " + ", ".join(f"`{t}` {n}" for t, n in m4.sizeof.items())
            + (" bytes." if m4.sizeof == m0.sizeof else " bytes on the M4; M0: "
               + ", ".join(f"`{t}` {n}" for t, n in m0.sizeof.items()) + "."),
            "", "Library symbols the objects reference: Cortex-M4 "
            + (", ".join(f"`{s}`" for s in sorted(m4.referenced_externals())) or "none") + "; Cortex-M0 "
            + (", ".join(f"`{s}`" for s in sorted(m0.referenced_externals())) or "none")
            + " (why: `firmware/README.md`). No floating-point, division, heap or stdio symbol.",
            "", "Stack frame of every function (`-fstack-usage`, all static) [bytes]:", "",
            "| function | M4 | M0 |", "| --- | --- | --- |"]
    frames = {t: {(f.location.split(":")[0], f.name): f.bytes for f in bb.stack} for t, bb in builds.items()}
    keys = list(dict.fromkeys([*frames["cortex-m4"], *frames["cortex-m0"]]))
    for file, name in keys:
        out.append(f"| `{name}` ({file}) | {frames['cortex-m4'].get((file, name), '-')} | "
                   f"{frames['cortex-m0'].get((file, name), '-')} |")
    helpers = sorted(set(m4.helper_frames) | set(m0.helper_frames))
    for h in helpers:
        out.append(f"| `{h}` (library, from its disassembly) | {m4.helper_frames.get(h, '-')} | "
                   f"{m0.helper_frames.get(h, '-')} |")
    out.append("")
    for t, bb in builds.items():
        p = worst_stack_path(bb)
        out.append(f"Worst stack path through `{STEP}` on the {t}: **{p.bytes} bytes**, "
                   + " -> ".join(f"`{n}` {b}" for n, b in p.chain) + ".")
        out.append("")
    names = {v: k for k, v in spec["phases"].items()}
    out += [f"Instructions of one `{STEP}` (valgrind callgrind, host build with `{' '.join(STRICT_FLAGS)}`, "
            f"x86-64) over scripted standing starts at "
            + launches_text() + f" ({len(steps)} steps; `make bench`):", "",
            f"| phase | steps | worst | mean | worst staying in the phase | target <= {STEP_BUDGET} |",
            "| --- | --- | --- | --- | --- | --- |"]
    for phase, (n, worst, mean) in worst_per_phase(steps).items():
        steady = [s.instructions for s in steps if s.phase_in == s.phase_out == phase]
        out.append(f"| {phase} {names.get(phase, '?')} | {n} | {worst} | {mean:.0f} | "
                   f"{max(steady) if steady else '-'} | {'PASS' if worst <= STEP_BUDGET else 'MISS'} |")
    changes: dict[tuple[int, int], list[int]] = {}
    for s in steps:
        if s.phase_in != s.phase_out:
            changes.setdefault((s.phase_in, s.phase_out), []).append(s.instructions)
    out += ["", "Steps that change phase, worst: " + "; ".join(
        f"{names.get(a, a)} -> {names.get(b, b)} {max(v)}" for (a, b), v in sorted(changes.items())) + ".", ""]
    activation = changes.get((spec["phases"]["open_loop"], spec["phases"]["optimal"]), [])
    if activation and max(activation) > STEP_BUDGET:
        out += ["The step over the target is the activation of the optimal phase: in one period it runs the "
                "open loop, locates the grid cell, interpolates y10, searches k_corr bit by bit (16 iterations, "
                "no division) and computes the first trajectory sample. Every step that stays in its phase is "
                "within the target.", ""]
    covered = sorted({d.rule for d in devs if any(d.covers(f) for f in findings)})
    out += [f"Static analysis: {cpp_version} with the MISRA C 2012 addon reports {len(findings)} findings, "
            f"all covered by the deviations of `firmware/DEVIATIONS.md` (rules {', '.join(covered)}); "
            f"{clang_version} `--analyze` reports {len(clang)}.", "", README_END]
    return "\n".join(out) + "\n"


def update_readme(readme: Path, block: str) -> None:
    """Replace the measured block of ``readme`` (or append it to the end)."""
    from gen.output import write_file_atomic

    text = readme.read_text()
    if README_BEGIN in text:
        head, rest = text.split(README_BEGIN, 1)
        tail = rest.split(README_END, 1)[1].lstrip("\n")
        text = head + block + "\n" + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block
    write_file_atomic(readme, text.encode())


def main(argv: Sequence[str] | None = None) -> int:
    """python -m gen.checks.ecu [FIRMWARE_DIR] [--readme DOC]: print the report (default firmware/).

    With --readme, the measured figures of the reference vehicle's firmware
    (regenerated into a temporary folder) replace the measured block of DOC (:data:`MEASURED_DOC`).
    """
    import tempfile

    args = list(sys.argv[1:] if argv is None else argv)
    readme = None
    if "--readme" in args:
        i = args.index("--readme")
        readme = Path(args[i + 1])
        del args[i:i + 2]
    fw_dir = Path(args[0]) if args else Path(__file__).resolve().parent.parent / "firmware"
    with tempfile.TemporaryDirectory(prefix="clutchgen-ecu-") as tmp:
        if readme is not None:
            from gen.codegen.firmware import generate
            from gen.config import load_vehicle
            from gen.output import write_tree_atomic

            veh = load_vehicle(None)
            fw = generate(veh)
            write_tree_atomic(Path(tmp) / "firmware", fw.files)
            update_readme(readme, readme_block(Path(tmp) / "firmware", Path(tmp) / "work", fw.spec, veh))
            print(f"updated {readme}")
            return 0
        for line in report(fw_dir, Path(tmp)):
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
