"""The controller executed on the Cortex-M4 and M0 code itself (unicorn): instructions per step, stack.

The cross-compiled objects, linked with the emulator driver into a bare-metal
ELF, replay the host driver's closed-loop standing starts; every output of
every step must equal the host build's bit for bit (so the emulated code is
the real controller doing the real work), every phase and phase change must
occur, and every step must be within the issue's budgets: 1,000 instructions
on the Cortex-M4, 2,500 on the Cortex-M0 (issue 11, "Cost on the target").
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.ecu_tools import need, need_module
from helpers.fwfixtures import Built, build_firmware

from gen.checks.cost import EMU_LAUNCHES
from gen.checks.emulate import Emulation, Image, emulate, thumb_instructions
from gen.config import load_vehicle, with_overrides

pytestmark = pytest.mark.slow  # cross builds and some 4000 emulated steps per firmware

#: The issue's budgets per step [instructions], every phase and every phase change.
BUDGETS = {"cortex-m4": 1000, "cortex-m0": 2500}


def _emulate(b: Built, work: Path) -> dict[str, Emulation]:
    for tool in ("gcc", "arm-none-eabi-gcc"):
        need(tool)
    need_module("unicorn", "unicorn")
    need_module("elftools", "pyelftools")
    return emulate(b.path, work, b.spec, b.fw.vehicle)


@pytest.fixture(scope="module")
def reference(fw_default: Built, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Emulation]:
    return _emulate(fw_default, tmp_path_factory.mktemp("emu-ref"))


@pytest.fixture(scope="module")
def variant(fw_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Emulation]:
    """A 10 ms controller period: another horizon in steps, other gains and tables."""
    b = build_firmware(fw_root, with_overrides(load_vehicle(), "controller", period=0.01))
    return _emulate(b, tmp_path_factory.mktemp("emu-10ms"))


def test_thumb_instruction_lengths() -> None:
    """ARMv7-M ARM A5.1: a halfword whose bits 15:11 are 0b11101, 0b11110 or 0b11111 starts a 32-bit
    instruction; any other halfword is a 16-bit instruction."""
    movs, bx_lr = b"\x00\x20", b"\x70\x47"        # movs r0, #0 ; bx lr
    bl = b"\x00\xf0\x00\xf8"                       # bl (0b11110 then 0b11111)
    ldrd = b"\xd0\xe9\x00\x23"                     # ldrd r2, r3, [r0] (0b11101)
    b_narrow = b"\xfe\xe7"                         # b . (0b11100: 16-bit)
    assert thumb_instructions(movs + bx_lr) == 2
    assert thumb_instructions(bl + movs) == 2
    assert thumb_instructions(ldrd + b_narrow + bl) == 3


@pytest.mark.parametrize("which", ["reference", "variant"])
def test_outputs_bit_exact_with_the_host_build(which: str, request: pytest.FixtureRequest) -> None:
    ems: dict[str, Emulation] = request.getfixturevalue(which)
    assert set(ems) == set(BUDGETS)
    for em in ems.values():
        assert len(em.steps) > 1000
        assert em.mismatches == [], em.mismatches[:3]


@pytest.mark.parametrize("which", ["reference", "variant"])
def test_every_phase_and_change_occurs_within_budget(which: str, request: pytest.FixtureRequest,
                                                     fw_default: Built) -> None:
    ems: dict[str, Emulation] = request.getfixturevalue(which)
    phases = fw_default.spec["phases"]
    for target, em in ems.items():
        assert set(em.phases()) == set(phases.values()), f"{target}: every phase is measured"
        # the launch (idle -> open loop), the switch, the fallback, and both ways into the lock
        p = phases
        assert set(em.changes()) >= {(p["idle"], p["open_loop"]), (p["open_loop"], p["optimal"]),
                                     (p["open_loop"], p["fallback"]), (p["optimal"], p["locked"]),
                                     (p["fallback"], p["locked"]), (p["optimal"], p["aborted"])}
        # the launch whose engine frames stop for longer than the CAN timeout takes the safe path: fallback
        stopped = [i for i, la in enumerate(EMU_LAUNCHES, 1) if len(la) == 5 and la[3] >= 0]
        assert stopped and all(la[4] * fw_default.spec["period_s"] > fw_default.fw.vehicle.can.timeout
                               for la in EMU_LAUNCHES if len(la) == 5 and la[3] >= 0)
        for launch in stopped:
            assert (p["open_loop"], p["fallback"]) in {(s.phase_in, s.phase_out) for s in em.steps
                                                       if s.launch == launch}
        over = [s for s in em.steps if s.instructions > BUDGETS[target]]
        assert not over, f"{target}: {len(over)} steps over {BUDGETS[target]}, worst {em.worst}: {over[:3]}"


def test_the_m0_runs_more_instructions_than_the_m4(reference: dict[str, Emulation]) -> None:
    """ARMv6-M has no 32 x 32 -> 64 multiply, no Thumb-2 and no IT blocks: the same step takes more
    instructions on the M0 than on the M4, step by step."""
    m4, m0 = reference["cortex-m4"].steps, reference["cortex-m0"].steps
    assert len(m4) == len(m0)
    assert all(b.instructions > a.instructions for a, b in zip(m4, m0, strict=True))


def test_painted_stack_within_the_static_worst_path(reference: dict[str, Emulation],
                                                    variant: dict[str, Emulation]) -> None:
    """The static worst path (gcc's frames over its call graph) bounds every executed path: the painted
    high-water mark never exceeds it."""
    for ems in (reference, variant):
        for em in ems.values():
            assert 0 < em.stack_high_water <= em.static_stack
            assert all(0 < s <= em.static_stack for s in em.stack)


def test_block_counting_equals_counting_every_instruction(reference: dict[str, Emulation]) -> None:
    """The block hook's sums equal a code hook's count of every instruction executed, call by call."""
    import unicorn

    em = reference["cortex-m0"]
    image = Image(em.image, "cortex-m0")
    each = [0]

    def on_code(uc: object, address: int, size: int, user: object) -> None:
        each[0] += 1

    image.uc.hook_add(unicorn.UC_HOOK_CODE, on_code)
    halt = image.addr("emu_halt")
    ctrl, cin, cout = image.addr("emu_ctrl"), image.addr("emu_in"), image.addr("emu_out")
    for call in [("clutch_ctrl_init", ctrl), *[("clutch_ctrl_step", ctrl, cin, cout)] * 30]:
        each[0] = 0
        counted, _ = image.call(call[0], *call[1:])
        assert counted == each[0] > 0, (call[0], counted, each[0])
    assert halt > 0


def test_the_m0_image_is_armv6m(reference: dict[str, Emulation]) -> None:
    """unicorn's Cortex-M0 model also decodes Thumb-2, so the M0 image is checked itself: ARMv6-M (ARMv6-M
    ARM, A5.2) has only six 32-bit instructions, BL, DMB, DSB, ISB, MRS and MSR."""
    import subprocess

    objdump = need("arm-none-eabi-objdump")
    text = subprocess.run([objdump, "-d", str(reference["cortex-m0"].image)], capture_output=True, text=True,
                          check=True).stdout
    wide = []
    for line in text.splitlines():
        parts = line.split("\t")
        if len(parts) >= 3 and " " in parts[1].strip():  # two halfwords: a 32-bit instruction
            wide.append(parts[2].split()[0])
    assert wide, "the M0 code calls (bl)"
    assert set(wide) <= {"bl", "dmb", "dsb", "isb", "mrs", "msr"}, sorted(set(wide))
