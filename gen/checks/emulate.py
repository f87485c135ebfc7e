"""Instructions per step and the stack measured on the Cortex-M4 and M0 code itself, executed in unicorn.

The objects of a target build (:func:`gen.checks.target.cross_compile`, the
hand-off flags of :func:`gen.codegen.toolchain.strict_target_flags`) are linked
with a small driver (``templates/harness/emu_driver.c.j2``, linker script
``emu.ld.j2``) into a bare-metal ELF, which is loaded into unicorn
(``UC_ARCH_ARM``, ``UC_MODE_THUMB | UC_MODE_MCLASS``, the target's CPU model;
unicorn's M0 model also decodes Thumb-2, so the M0 code's instruction set is the
compiler's ``-mcpu=cortex-m0``, checked in the tests). The emulator replays the
scripted standing starts of the host driver (:mod:`gen.checks.cost`): the
inputs of every step as the host build received them in closed loop, with
``clutch_ctrl_init`` at each launch, and compares every output of every step
with the host build's, bit for bit, which shows that the emulated code is the
real controller doing the real work.

Instructions: a block hook adds the instructions of each translated block it
enters (Thumb: a halfword whose top five bits are 0b11101, 0b11110 or 0b11111
starts a 32-bit instruction, any other is a 16-bit one), from the call of
``clutch_ctrl_step`` to its return into ``emu_halt``; every library helper the
step calls is counted too. Stack: the stack is painted with a pattern before
every step, and the lowest word changed afterwards is the step's high-water
mark, compared with the static worst path of :mod:`gen.checks.stack`.

No cycle counts: the Cortex-M4's depend on its pipeline (branch refills,
load pipelining) and on the flash wait states and prefetch of each part, the
Cortex-M0's on the multiplier its vendor chose (1 or 32 cycles for MULS) and
on wait states too; instructions are what the cores' documents make exact.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gen.checks.cost import EMU_LAUNCHES, Launch, StepCost, TraceStep, build_driver, host_trace
from gen.checks.stack import STEP, worst_stack_path
from gen.checks.target import TargetBuild, cross_compile
from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.codegen.render import render_harness
from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import EMU_LINK, HARNESS_WARN, TARGETS, c_sources, checked, elf_symbols
from gen.errors import ToolError

#: The issue's budgets for one clutch_ctrl_step, every phase and phase change [instructions].
BUDGETS = {"cortex-m4": 1000, "cortex-m0": 2500}
#: The unicorn CPU model of each target (names of ``unicorn.arm_const``).
CPU_MODELS = {"cortex-m4": "UC_CPU_ARM_CORTEX_M4", "cortex-m0": "UC_CPU_ARM_CORTEX_M0"}

#: The emulator's memory map: flash and RAM where Cortex-M parts have them [bytes].
FLASH_BASE, FLASH_BYTES = 0x0000_0000, 256 * 1024
RAM_BASE, RAM_BYTES = 0x2000_0000, 64 * 1024
#: The stack the image reserves and paints; gen.checks.stack's worst path is a few hundred bytes [bytes].
STACK_BYTES = 2048
#: The paint: a word no generated code stores on purpose (it is not a valid code or data address here).
PAINT = 0xA5C3_5A3C


@dataclass(frozen=True)
class Emulation:
    """One target's emulated launches: the cost and stack of every step, and the host comparison."""

    target: str
    cpu: str
    image: Path
    steps: list[StepCost]
    stack: list[int]
    static_stack: int
    mismatches: list[tuple[int, int, tuple[int, ...], tuple[int, ...]]]

    @property
    def budget(self) -> int:
        return BUDGETS[self.target]

    @property
    def worst(self) -> int:
        return max(s.instructions for s in self.steps)

    @property
    def stack_high_water(self) -> int:
        """The deepest stack of any step [bytes], from the painted stack."""
        return max(self.stack)

    def phases(self) -> dict[int, dict[str, float]]:
        """{phase after the step: steps, worst, mean, worst staying in the phase (0 if none)}."""
        out: dict[int, dict[str, float]] = {}
        for p in sorted({s.phase_out for s in self.steps}):
            v = [s.instructions for s in self.steps if s.phase_out == p]
            steady = [s.instructions for s in self.steps if s.phase_in == s.phase_out == p]
            out[p] = {"steps": len(v), "worst": max(v), "mean": sum(v) / len(v),
                      "worst_steady": max(steady, default=0)}
        return out

    def changes(self) -> dict[tuple[int, int], dict[str, float]]:
        """{(phase before, phase after): steps, worst, mean} of the steps that change phase."""
        by: dict[tuple[int, int], list[int]] = {}
        for s in self.steps:
            if s.phase_in != s.phase_out:
                by.setdefault((s.phase_in, s.phase_out), []).append(s.instructions)
        return {k: {"steps": len(v), "worst": max(v), "mean": sum(v) / len(v)} for k, v in sorted(by.items())}

    def as_json(self) -> dict[str, Any]:
        """Every figure, phases and changes by name."""
        names = {int(p): p.key for p in Phase}
        return {
            "cpu": self.cpu, "steps": len(self.steps), "bit_exact": not self.mismatches,
            "mismatches": len(self.mismatches), "budget": self.budget, "worst": self.worst,
            "within_budget": self.worst <= self.budget,
            "phases": {names.get(p, str(p)): {k: (round(v, 1) if k == "mean" else int(v)) for k, v in d.items()}
                       for p, d in self.phases().items()},
            "changes": {f"{names.get(a, a)} -> {names.get(b, b)}":
                        {k: (round(v, 1) if k == "mean" else int(v)) for k, v in d.items()}
                        for (a, b), d in self.changes().items()},
            "stack_high_water": self.stack_high_water, "static_worst_stack": self.static_stack,
        }

    def lines(self) -> list[str]:
        """The figures as printable lines."""
        names = {int(p): p.key for p in Phase}
        out = [f"{self.target} emulated ({self.cpu}, {len(self.steps)} steps, outputs "
               + ("bit-exact with the host build)" if not self.mismatches
                  else f"DIFFER from the host build at {len(self.mismatches)} steps)")]
        for p, d in self.phases().items():
            mark = "PASS" if d["worst"] <= self.budget else "MISS"
            label = f"phase {p} {names.get(p, '?')}: {int(d['steps'])} steps, worst / mean"
            out.append(f"  {label:<52} {int(d['worst']):6d} / {d['mean']:6.0f} instr   "
                       f"target <= {self.budget}   {mark}")
        for (a, b), d in self.changes().items():
            label = f"change {names.get(a, a)} -> {names.get(b, b)}: {int(d['steps'])} steps, worst / mean"
            out.append(f"  {label:<52} {int(d['worst']):6d} / {d['mean']:6.0f} instr")
        out.append(f"  stack high-water of {STEP} (painted): {self.stack_high_water} bytes; "
                   f"static worst path {self.static_stack} bytes")
        return out


def link_image(build: TargetBuild, fw_dir: Path, work_dir: Path, prefix: str = "arm-none-eabi-") -> Path:
    """The build's objects and the driver, linked into a bare-metal ELF for the emulator."""
    fw_dir, work_dir = Path(fw_dir).resolve(), Path(work_dir).resolve()
    work_dir.mkdir(parents=True, exist_ok=True)
    gcc = prefix + "gcc"
    drv = work_dir / "clutch_emu_driver.c"
    drv.write_text(render_harness("emu_driver.c.j2", inputs=layout.INPUTS, outputs=layout.OUTPUTS,
                                  in_struct=layout.IN_STRUCT, out_struct=layout.OUT_STRUCT))
    script = work_dir / "clutch_emu.ld"
    script.write_text(render_harness("emu.ld.j2", flash_base=FLASH_BASE, flash_bytes=FLASH_BYTES,
                                     ram_base=RAM_BASE, ram_bytes=RAM_BYTES, stack_bytes=STACK_BYTES))
    drv_obj = work_dir / "clutch_emu_driver.o"
    checked([gcc, *HARNESS_WARN, *TARGETS[build.target], "-I", str(fw_dir), "-c", str(drv), "-o", str(drv_obj)])
    objs = [build.out_dir / f"{src.stem}.o" for src in c_sources(fw_dir)]
    elf = work_dir / f"clutch_emu_{build.target}.elf"
    checked([gcc, *TARGETS[build.target], *EMU_LINK, "-T", str(script), str(drv_obj), *objs, "-o", str(elf)])
    return elf


def thumb_instructions(code: bytes) -> int:
    """The number of Thumb instructions in a run of code (16-bit, or 32-bit after a 0b111xx prefix but 0b11100)."""
    n = i = 0
    while i < len(code):
        half = code[i] | (code[i + 1] << 8)
        i += 4 if (half >> 11) in (0b11101, 0b11110, 0b11111) else 2
        n += 1
    return n


class Image:
    """A linked emulator image loaded into unicorn: calls into it, its inputs and outputs by symbol."""

    def __init__(self, elf: Path, target: str) -> None:
        import importlib

        from elftools.elf.elffile import ELFFile

        # unicorn ships partial annotations that mypy --strict rejects: its API is used as Any here.
        unicorn: Any = importlib.import_module("unicorn")
        arm_const: Any = importlib.import_module("unicorn.arm_const")
        self.uc: Any = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        self.cpu = CPU_MODELS[target]
        self.uc.ctl_set_cpu_model(getattr(arm_const, self.cpu))
        self.uc.mem_map(FLASH_BASE, FLASH_BYTES, unicorn.UC_PROT_READ | unicorn.UC_PROT_EXEC)
        self.uc.mem_map(RAM_BASE, RAM_BYTES, unicorn.UC_PROT_READ | unicorn.UC_PROT_WRITE)
        data = elf.read_bytes()
        for seg in ELFFile(io.BytesIO(data)).iter_segments():
            if seg["p_type"] == "PT_LOAD" and seg["p_filesz"] > 0:
                self.uc.mem_write(seg["p_vaddr"], seg.data())
        try:
            self.sym = elf_symbols(data)
        except ValueError as exc:
            raise ToolError(f"{elf}: {exc}") from exc
        self.regs = {r: getattr(arm_const, f"UC_ARM_REG_{r}") for r in ("R0", "R1", "R2", "SP", "LR", "PC")}
        n_in = len(layout.INPUTS)
        raw = bytes(self.uc.mem_read(self.addr("emu_layout"), 2 * (n_in + len(layout.OUTPUTS))))
        pairs = [(raw[2 * i], raw[2 * i + 1]) for i in range(len(raw) // 2)]
        self.in_layout, self.out_layout = pairs[:n_in], pairs[n_in:]
        self.signed_in = [s.ctype.startswith("int") for s in layout.INPUTS]
        self.signed_out = [s.ctype.startswith("int") for s in layout.OUTPUTS]
        self.stack_limit, self.stack_top = self.addr("__stack_limit"), self.addr("__stack_top")
        self.counted = 0
        self._blocks: dict[tuple[int, int], int] = {}
        self.uc.hook_add(unicorn.UC_HOOK_BLOCK, self._on_block)

    def addr(self, name: str) -> int:
        """A symbol's address (a Thumb function's without its mode bit)."""
        if name not in self.sym:
            raise ToolError(f"emulator image: no symbol {name}")
        return self.sym[name][0] & ~1

    def _on_block(self, uc: Any, address: int, size: int, _user: Any) -> None:
        key = (address, size)
        n = self._blocks.get(key)
        if n is None:
            n = self._blocks[key] = thumb_instructions(bytes(uc.mem_read(address, size)))
        self.counted += n

    def call(self, func: str, *args: int) -> tuple[int, int]:
        """Call func(args) on a painted stack: (instructions executed, stack high-water [bytes])."""
        words = (self.stack_top - self.stack_limit) // 4
        self.uc.mem_write(self.stack_limit, PAINT.to_bytes(4, "little") * words)
        for reg, value in zip(("R0", "R1", "R2"), args, strict=False):
            self.uc.reg_write(self.regs[reg], value)
        halt = self.addr("emu_halt")
        self.uc.reg_write(self.regs["SP"], self.stack_top)
        self.uc.reg_write(self.regs["LR"], halt | 1)
        self.counted = 0
        try:
            self.uc.emu_start(self.addr(func) | 1, halt, count=10_000_000)
        except Exception as exc:  # unicorn.UcError: an unmapped access, a fault, an undefined instruction
            raise ToolError(f"emulated {func} stopped: {exc}") from exc
        if self.uc.reg_read(self.regs["PC"]) != halt:
            raise ToolError(f"emulated {func} did not return within 10^7 instructions")
        paint = PAINT.to_bytes(4, "little")
        stack = bytes(self.uc.mem_read(self.stack_limit, self.stack_top - self.stack_limit))
        low = next((i for i in range(0, len(stack), 4) if stack[i:i + 4] != paint), len(stack))
        if low == 0:
            raise ToolError(f"emulated {func} used the whole painted stack ({STACK_BYTES} bytes)")
        return self.counted, len(stack) - low

    def write_inputs(self, values: Sequence[int]) -> None:
        base = self.addr("emu_in")
        for (off, size), v, signed in zip(self.in_layout, values, self.signed_in, strict=True):
            self.uc.mem_write(base + off, int(v).to_bytes(size, "little", signed=signed))

    def read_outputs(self) -> tuple[int, ...]:
        raw = bytes(self.uc.mem_read(self.addr("emu_out"), max(o + s for o, s in self.out_layout)))
        return tuple(int.from_bytes(raw[o:o + s], "little", signed=signed)
                     for (o, s), signed in zip(self.out_layout, self.signed_out, strict=True))


def emulate_trace(image: Image, trace: Sequence[TraceStep], target: str, static_stack: int) -> Emulation:
    """The host trace's inputs through the image, init at each launch; counts, stack and the comparison."""
    steps, stack, bad = [], [], []
    ctrl, cin, cout = image.addr("emu_ctrl"), image.addr("emu_in"), image.addr("emu_out")
    launch = None
    for t in trace:
        if t.launch != launch:
            image.call("clutch_ctrl_init", ctrl)
            launch = t.launch
        if t.aborted:
            image.call("clutch_ctrl_abort", ctrl)
        image.write_inputs(t.inputs)
        n, used = image.call(STEP, ctrl, cin, cout)
        out = image.read_outputs()
        if out != t.outputs:
            bad.append((t.launch, t.step, t.outputs, out))
        steps.append(StepCost(t.launch, t.step, t.phase_in, t.phase_out, n))
        stack.append(used)
    return Emulation(target, image.cpu, Path(), steps, stack, static_stack, bad)


def emulate(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any,
            builds: dict[str, TargetBuild] | None = None,
            launches: Sequence[Launch] = EMU_LAUNCHES) -> dict[str, Emulation]:
    """Both targets: cross-compile (unless builds are given), link, and replay the host's scripted launches."""
    fw_dir, work_dir = Path(fw_dir).resolve(), Path(work_dir).resolve()
    trace = host_trace(build_driver(fw_dir, work_dir / "host", spec, veh), launches)
    out = {}
    for target in TARGETS:
        build = builds[target] if builds is not None else cross_compile(fw_dir, work_dir / target, target)
        elf = link_image(build, fw_dir, work_dir / f"emu-{target}")
        em = emulate_trace(Image(elf, target), trace, target, worst_stack_path(build).bytes)
        out[target] = Emulation(em.target, em.cpu, elf, em.steps, em.stack, em.static_stack, em.mismatches)
    return out
