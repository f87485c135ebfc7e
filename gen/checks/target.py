"""Cross builds of the generated C: sections, symbols, stack frames, call graphs and struct sizes per target.

Targets. Cortex-M4 and Cortex-M0 (ARMv6-M: no hardware divide, no 32 x 32 ->
64 multiply), Thumb, soft-float ABI, ``-O2 -ffunction-sections`` (:data:`gen.codegen.toolchain.ARM_COMMON`), with the
strict warning set (:func:`gen.codegen.toolchain.strict_target_flags`).
``-fstack-usage`` gives every function's frame, and ``-fcallgraph-info=su``
the call graph of each translation unit (static functions are titled
``file.c:name``, external ones by their bare name), so the worst stack path
through ``clutch_ctrl_step`` (:mod:`gen.checks.stack`) follows from gcc's own
output. A library helper (``__aeabi_lmul``, ``memset``) has no ``.su`` entry:
its frame is read from its disassembly in the toolchain's libgcc / libc (the
registers it pushes plus any ``sub sp``), which is exact for the leaf
functions these are.
"""

from __future__ import annotations

import fnmatch
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from gen.codegen import layout
from gen.codegen.render import render_harness
from gen.codegen.toolchain import ANALYSIS_FLAGS, c_sources, checked, compile_objects, run, strict_target_flags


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
    for line in checked([size_tool, "-A", str(obj)]).stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = int(parts[1])
    return out


def _symbols(nm: str, obj: Path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    undefined = tuple(sorted(line.split()[-1] for line in checked([nm, "-u", str(obj)]).stdout.splitlines()
                             if line.strip()))
    defined = []
    for line in checked([nm, "-g", "--defined-only", str(obj)]).stdout.splitlines():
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
        local[src] = {parts[2] for line in checked([nm, str(obj)]).stdout.splitlines()
                      if len(parts := line.split()) == 3 and parts[1] == "t"}
    edges: dict[str, set[str]] = {}
    for src, obj in objects.items():
        func: str | None = None
        for line in checked([objdump, "-dr", str(obj)]).stdout.splitlines():
            if m := _FUNC.match(line.strip()):
                name = m["name"]
                func = f"{src}:{name}" if name in local[src] else name
                edges.setdefault(func, set())
            elif func is not None and (m := _RELOC.search(line)):
                sym = m["sym"]
                edges[func].add(f"{src}:{sym}" if sym in local[src] else sym)
    return edges


def _archive_for(gcc: str, flags: list[str], symbol: str) -> list[Path]:
    libgcc = checked([gcc, *flags, "-print-libgcc-file-name"]).stdout.strip()
    libc = checked([gcc, *flags, "-print-file-name=libc.a"]).stdout.strip()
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
        res = run([objdump, "-d", f"--disassemble={symbol}", str(archive)])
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
    src.write_text(render_harness("probe.c.j2", probes=[(n, exprs[k]) for k, n in names.items()]))
    obj = out_dir / "clutch_probe.o"
    checked([gcc, *flags, "-fno-common", "-I", str(fw_dir), "-c", str(src), "-o", str(obj)])
    sizes: dict[str, int] = {}
    for line in checked([nm, "-S", "--defined-only", str(obj)]).stdout.splitlines():
        parts = line.split()
        if len(parts) == 4:
            sizes[parts[3]] = int(parts[1], 16)
    return {k: sizes[n] - 1 for k, n in names.items()}


#: The API structs whose size and member offsets are probed on each target.
PROBED_STRUCTS: dict[str, tuple[str, ...]] = {
    layout.CTRL.name: (),
    layout.IN_STRUCT: tuple(s.name for s in layout.INPUTS),
    layout.OUT_STRUCT: tuple(s.name for s in layout.OUTPUTS),
    layout.CAL.name: tuple(m.name for m in layout.CAL_MEMBERS),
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
    # Compiled from inside the folder, by file name: gcc then titles the call graph
    # and the frames "clutch_ctrl.c:name", whatever the folder's path.
    for c in compile_objects(gcc, [*flags, *ANALYSIS_FLAGS], c_sources(fw_dir), out_dir, include=[Path(".")],
                             cwd=fw_dir):
        undefined, defined = _symbols(nm, c.obj)
        objects[c.source.name] = ObjectReport(c.source.name, _sections(size, c.obj), undefined, defined,
                                              c.diagnostics)
        frames += parse_su((out_dir / f"{c.source.stem}.su").read_text())
        ci_texts.append((out_dir / f"{c.source.stem}.ci").read_text())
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
    version = checked([gcc, "-dumpfullversion"]).stdout.strip()
    return TargetBuild(target, out_dir, flags, version, objects, frames, graph,
                       probe_constants(gcc, nm, flags, fw_dir, out_dir, _probe_exprs()), helpers)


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

