"""Linking the README's integration example for the Cortex-M4 and reading the ELF back (pyelftools)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from gen.codegen.toolchain import c_sources, checked, strict_target_flags
from helpers.ecu_tools import need_module

TARGET = "cortex-m4"


def readme_example(readme: str) -> str:
    """The C block of the README's Integration section."""
    section = readme.split("## Integration", 1)[1].split("\n## ", 1)[0]
    m = re.search(r"```c\n(.*?)```", section, re.S)
    assert m is not None, "no C example in the Integration section"
    return m.group(1)


def link(fw_dir: Path, example: str, out: Path, defines: tuple[str, ...] = ()) -> Path:
    """The firmware and the example (plus a main calling its two functions) linked into out/clutch.elf."""
    tasks = re.findall(r"^void (clutch_task_\w+)\(void\)", example, re.M)
    assert len(tasks) == 2, tasks
    out.mkdir(parents=True, exist_ok=True)
    src = out / "example.c"
    calls = " ".join(f"{t}();" for t in tasks)
    src.write_text(example + f"\nint main(void)\n{{\n    {calls}\n    return 0;\n}}\n")
    elf = out / "clutch.elf"
    checked(["arm-none-eabi-gcc", *strict_target_flags(TARGET), *defines, "-I", str(fw_dir),
             *map(str, c_sources(fw_dir)), str(src), "--specs=nosys.specs", "-o", str(elf)])
    return elf


def elf_symbols(elf: Path) -> dict[str, dict[str, Any]]:
    """{name: {value, size, section, type}} of the ELF's symbol table."""
    need_module("elftools", "pyelftools")
    from elftools.elf.elffile import ELFFile

    out: dict[str, dict[str, Any]] = {}
    with elf.open("rb") as f:
        e = ELFFile(f)
        symtab = e.get_section_by_name(".symtab")
        for s in symtab.iter_symbols():
            shndx = s["st_shndx"]
            section = e.get_section(shndx).name if isinstance(shndx, int) else str(shndx)
            out[s.name] = {"value": s["st_value"], "size": s["st_size"], "section": section,
                           "type": s["st_info"]["type"]}
    return out


def elf_bytes(elf: Path, address: int, n: int) -> bytes:
    """n bytes of the ELF's loaded image at address."""
    from elftools.elf.elffile import ELFFile

    with elf.open("rb") as f:
        e = ELFFile(f)
        for sec in e.iter_sections():
            if sec["sh_type"] == "SHT_PROGBITS" and sec["sh_addr"] <= address < sec["sh_addr"] + sec["sh_size"]:
                start = address - sec["sh_addr"]
                return sec.data()[start:start + n]
    raise AssertionError(f"no section holds 0x{address:x}")
