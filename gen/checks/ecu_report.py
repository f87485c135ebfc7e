"""The ECU hand-off report: every measured figure of a firmware folder, and the README block that states them.

:func:`check` runs the target builds (:mod:`gen.checks.target`), the stack
analysis (:mod:`gen.checks.stack`) and the static analysers
(:mod:`gen.checks.static`); ``clutchgen check DIR [--json]`` prints the result.
:func:`readme_block` adds the instruction counts (:mod:`gen.checks.cost`) and
renders the measured block of docs/firmware-and-formats.md (``clutchgen check --readme DOC``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gen.checks.cost import EMU_LAUNCHES, STEP_BUDGET, callgrind_steps, launches_text, worst_per_phase
from gen.checks.emulate import Emulation, emulate
from gen.checks.stack import STEP, worst_stack_path
from gen.checks.static import Deviation, Finding, clang_analyze, cppcheck_misra, parse_deviations, unexplained
from gen.checks.target import TargetBuild, cross_compile
from gen.codegen.layout import Phase
from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import ARM_COMMON, STRICT_FLAGS, TARGETS, checked
from gen.output import rewrite_listed_file


@dataclass
class EcuCheck:
    """Everything `clutchgen check` measures on one firmware folder."""

    fw_dir: Path
    vehicle: str
    builds: dict[str, TargetBuild]
    cppcheck_version: str
    findings: list[Finding]
    deviations: list[Deviation]
    clang: list[str]
    emulation: dict[str, Emulation]

    def uncovered(self) -> list[Finding]:
        """Findings no deviation of DEVIATIONS.md covers."""
        return unexplained(self.findings, self.deviations)

    def lines(self) -> list[str]:
        """The report, as printable lines."""
        lines: list[str] = []
        for target, b in self.builds.items():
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
        lines.append(f"{self.cppcheck_version} MISRA C 2012: {len(self.findings)} findings")
        for f in self.findings:
            covered = "deviation" if any(d.covers(f) for d in self.deviations) else "NOT COVERED"
            lines.append(f"  {f.file}:{f.line}:{f.column} {f.id} {f.symbol} ({covered})")
        lines.append(f"clang --analyze: {len(self.clang)} diagnostics")
        lines.append(f"instructions of one {STEP}, executed in unicorn over scripted standing starts at "
                     f"{launches_text(EMU_LAUNCHES)} (vehicle {self.vehicle}):")
        for em in self.emulation.values():
            lines += em.lines()
        return lines

    def failures(self) -> list[str]:
        """What makes `clutchgen check` exit 1: each as one line."""
        from gen.checks.target import forbidden

        bad = [f"forbidden symbols on {t}: {', '.join(s)}" for t, b in self.builds.items()
               if (s := forbidden(b.referenced_externals()))]
        bad += [f"MISRA finding without a deviation: {f.file}:{f.line} {f.id} {f.symbol}" for f in self.uncovered()]
        bad += [f"clang --analyze: {d}" for d in self.clang]
        for t, em in self.emulation.items():
            if em.mismatches:
                launch, step, host, emu = em.mismatches[0]
                bad.append(f"{t}: the emulated outputs differ from the host build's at {len(em.mismatches)} "
                           f"steps (first: launch {launch} step {step}: host {host}, emulated {emu})")
            if em.worst > em.budget:
                bad.append(f"{t}: a step takes {em.worst} instructions, over the budget of {em.budget}")
        return bad

    def as_json(self) -> dict[str, Any]:
        """The same figures as a JSON document."""
        targets = {}
        for target, b in self.builds.items():
            p = worst_stack_path(b)
            targets[target] = {
                "gcc": b.gcc_version, "flags": b.flags,
                "objects": {n: {"text": o.text, "rodata": o.rodata, "flash": o.flash, "ram": o.ram}
                            for n, o in b.objects.items()},
                "flash": b.flash, "ram": b.ram, "sizeof": b.sizeof,
                "external_symbols": sorted(b.referenced_externals()),
                "stack": [{"function": f.name, "location": f.location, "bytes": f.bytes} for f in b.stack],
                "library_helpers": b.helper_frames,
                "worst_stack_path": {"bytes": p.bytes, "chain": [list(c) for c in p.chain]},
            }
        return {
            "firmware": str(self.fw_dir), "vehicle": self.vehicle, "targets": targets,
            "cppcheck": {"version": self.cppcheck_version,
                         "findings": [{**asdict(f), "covered": f not in self.uncovered()} for f in self.findings]},
            "clang_analyze": self.clang,
            "emulation": {"launches": launches_text(EMU_LAUNCHES),
                          **{t: em.as_json() for t, em in self.emulation.items()}},
        }


def check(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any) -> EcuCheck:
    """Cross-compile, analyse and emulate one firmware folder, the firmware of spec (work files into work_dir)."""
    fw_dir = Path(fw_dir)
    builds = {target: cross_compile(fw_dir, work_dir / target, target) for target in TARGETS}
    emulation = emulate(fw_dir, work_dir / "emulate", spec, veh, builds)
    version, findings = cppcheck_misra(fw_dir)
    dev_file = fw_dir / "DEVIATIONS.md"
    devs = parse_deviations(dev_file.read_text()) if dev_file.is_file() else []
    vehicle = json.loads((fw_dir / "interface.json").read_text())["vehicle"]["name"]
    return EcuCheck(fw_dir, vehicle, builds, version, findings, devs, clang_analyze(fw_dir), emulation)


#: The document, relative to the repository, that holds the measured block between the markers below.
MEASURED_DOC = "docs/firmware-and-formats.md"
README_BEGIN = f"<!-- ecu-measured:begin (clutchgen check --readme {MEASURED_DOC} rewrites this block) -->"
README_END = "<!-- ecu-measured:end -->"


def readme_block(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any, ecu: EcuCheck | None = None) -> str:
    """The measured figures of a firmware folder as the markdown block of :data:`MEASURED_DOC` (``ecu``:
    the folder's :func:`check` when already made, else made here)."""
    if ecu is None:
        ecu = check(fw_dir, work_dir, spec, veh)
    builds, findings, devs, clang = ecu.builds, ecu.findings, ecu.deviations, ecu.clang
    cpp_version = ecu.cppcheck_version
    steps = callgrind_steps(fw_dir, work_dir / "callgrind", spec, veh)
    clang_version = checked(["clang", "--version"]).stdout.splitlines()[0].strip()
    m4, m0 = builds["cortex-m4"], builds["cortex-m0"]
    out = [README_BEGIN, "", "### Measured on the ECU build", "",
           f"Measured on the reference vehicle's firmware by `clutchgen check --readme {MEASURED_DOC}` "
           f"(arm-none-eabi-gcc {m4.gcc_version}, `{' '.join(ARM_COMMON)}` with the strict warning set; "
           "the tests in `tests/checks/` (test_target, test_static, test_emulate, test_cost) check the same facts "
           "on every run).", "",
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
    names = {int(p): p.key for p in Phase}
    m4e, m0e = ecu.emulation["cortex-m4"], ecu.emulation["cortex-m0"]
    out += [f"Instructions of one `{STEP}` on the targets' own code: the objects above linked with the "
            "emulator driver (`templates/harness/emu_driver.c.j2`) and executed in unicorn "
            f"(`gen/checks/emulate.py`), replaying the scripted standing starts at {launches_text(EMU_LAUNCHES)} "
            f"({len(m4e.steps)} steps; every output bit-exact with the host build: "
            f"{'yes' if not (m4e.mismatches or m0e.mismatches) else 'NO'}); library helpers included; "
            "instructions, not cycles (the cycles depend on each part's flash wait states and, on the M0, "
            "on its multiplier option):", "",
            f"| phase | steps | M4 worst | M4 mean | M0 worst | M0 mean | target M4 <= {m4e.budget}, "
            f"M0 <= {m0e.budget} |", "| --- | --- | --- | --- | --- | --- | --- |"]
    p4, p0 = m4e.phases(), m0e.phases()
    for phase in p4:
        r4, r0 = p4[phase], p0[phase]
        ok = r4["worst"] <= m4e.budget and r0["worst"] <= m0e.budget
        out.append(f"| {phase} {names.get(phase, '?')} | {int(r4['steps'])} | {int(r4['worst'])} | "
                   f"{r4['mean']:.0f} | {int(r0['worst'])} | {r0['mean']:.0f} | {'PASS' if ok else 'MISS'} |")
    c4, c0 = m4e.changes(), m0e.changes()
    out += ["", "Steps that change phase, worst M4 / M0: " + "; ".join(
        f"{names.get(a, a)} -> {names.get(b, b)} {int(c4[(a, b)]['worst'])} / {int(c0[(a, b)]['worst'])}"
        for (a, b) in c4) + ".", "",
        f"Stack high-water mark of `{STEP}`, painted in the emulator: Cortex-M4 **{m4e.stack_high_water} "
        f"bytes**, Cortex-M0 **{m0e.stack_high_water} bytes** (the static worst paths above: "
        f"{m4e.static_stack} and {m0e.static_stack}).", ""]
    out += [f"Second opinion, x86: instructions of one `{STEP}` (valgrind callgrind, host build with "
            f"`{' '.join(STRICT_FLAGS)}`, "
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
    covered = sorted({d.rule for d in devs if any(d.covers(f) for f in findings)})
    out += [f"Static analysis: {cpp_version} with the MISRA C 2012 addon reports {len(findings)} findings, "
            f"all covered by the deviations of `firmware/DEVIATIONS.md` (rules {', '.join(covered)}); "
            f"{clang_version} `--analyze` reports {len(clang)}.", "", README_END]
    return "\n".join(out) + "\n"


def firmware_block(ecu: EcuCheck) -> str:
    """The measured block of a firmware folder's README.md (between the package's target-figures markers)."""
    from gen.codegen.handoff import TARGET_FIGURES_BEGIN, TARGET_FIGURES_END

    names = {int(p): p.key for p in Phase}
    m4, m0 = ecu.builds["cortex-m4"], ecu.builds["cortex-m0"]
    e4, e0 = ecu.emulation["cortex-m4"], ecu.emulation["cortex-m0"]
    exact = "yes" if not (e4.mismatches or e0.mismatches) else "NO"
    out = [TARGET_FIGURES_BEGIN,
           f"Measured on this folder (vehicle `{ecu.vehicle}`) with arm-none-eabi-gcc {m4.gcc_version}, "
           f"over scripted standing starts at {launches_text(EMU_LAUNCHES)} ({len(e4.steps)} steps; every output "
           f"bit-exact with the host build: {exact}):", "",
           "| figure | Cortex-M4 | Cortex-M0 |", "| --- | --- | --- |",
           f"| flash (.text + .rodata) [bytes] | {m4.flash} | {m0.flash} |",
           f"| static RAM (.data + .bss) [bytes] | {m4.ram} | {m0.ram} |",
           f"| worst stack path of `{STEP}` (gcc's frames and call graph) [bytes] | "
           f"{worst_stack_path(m4).bytes} | {worst_stack_path(m0).bytes} |",
           f"| stack high-water of `{STEP}`, painted in the emulator [bytes] | {e4.stack_high_water} | "
           f"{e0.stack_high_water} |",
           f"| instructions of one step, worst (target) | {e4.worst} (<= {e4.budget}) | "
           f"{e0.worst} (<= {e0.budget}) |"]
    p4, p0 = e4.phases(), e0.phases()
    for phase in p4:
        out.append(f"| phase {phase} {names.get(phase, '?')}: instructions worst / mean | "
                   f"{int(p4[phase]['worst'])} / {p4[phase]['mean']:.0f} | "
                   f"{int(p0[phase]['worst'])} / {p0[phase]['mean']:.0f} |")
    c4, c0 = e4.changes(), e0.changes()
    for a, b in c4:
        out.append(f"| step from {names.get(a, a)} to {names.get(b, b)}: instructions worst | "
                   f"{int(c4[(a, b)]['worst'])} | {int(c0[(a, b)]['worst'])} |")
    out.append(TARGET_FIGURES_END)
    return "\n".join(out) + "\n"


def update_readme(readme: Path, block: str, begin: str = README_BEGIN, end: str = README_END) -> None:
    """Replace the block between begin and end of ``readme`` (or append it to the end).

    A README listed in its folder's clutchgen manifest keeps the manifest true
    (:func:`gen.output.rewrite_listed_file`).
    """
    text = readme.read_text()
    if begin in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1].lstrip("\n")
        text = head + block + "\n" + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block
    rewrite_listed_file(readme, text.encode())
