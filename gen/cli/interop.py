"""The interop subcommands: fmu (an FMI 2.0 co-simulation FMU), replay (a recorded MDF4 log through the C) and
a2l-addresses (clutch.a2l with the addresses of the ECU's linked ELF)."""

from __future__ import annotations

import argparse
from typing import Any

from gen.cli.common import add_common, commit_outputs, output_targets, say, vehicle


def cmd_fmu(args: argparse.Namespace) -> int:
    """Generate the firmware and pack it as an FMI 2.0 co-simulation FMU (sources and a linux64 binary)."""
    veh = vehicle(args, "firmware")
    targets = output_targets(args, ("out", "--out", False))

    from gen.codegen.firmware import generate
    from gen.interop.fmu import build_fmu

    data = build_fmu(generate(veh).files)
    commit_outputs(args, [(targets[0], data)])
    say(args, f"{veh.name}: wrote the FMI 2.0 co-simulation FMU {args.out} ({len(data)} bytes)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Feed a recorded launch's controller inputs through the generated C; write its outputs and figures."""
    veh = vehicle(args, "firmware")
    targets = output_targets(args, ("out", "--out", True))

    from gen.interop.replay import check_log, replay_files
    from gen.output import with_manifest

    check_log(args.log)  # a file that is no log fails before the QP sweep

    from gen.codegen.firmware import generate

    r, files = replay_files(args.log, veh, generate(veh).files, args.map)
    commit_outputs(args, [(targets[0], with_manifest(files, (veh.name, veh.sha256)))])
    same = [k for k in r.recorded if bool((r.outputs[k] == r.recorded[k]).all())]
    say(args, f"{veh.name}: replayed {len(r.t)} controller periods of {args.log}; outputs equal to the recording: "
         f"{len(same)} of {len(r.recorded)} recorded; wrote {len(files)} files to {args.out} (replay.md)")
    return 0


def cmd_a2l_addresses(args: argparse.Namespace) -> int:
    """Write the A2L with every address taken from the ELF's symbols and the A2L's SYMBOL_LINKs."""
    from pathlib import Path

    from gen.errors import UserError
    from gen.interop.a2l import elf_symbols, fill_addresses

    targets = output_targets(args, ("out", "--out", False))
    data = {}
    for option, name in (("A2L", args.a2l), ("ELF", args.elf)):
        try:
            data[option] = Path(name).read_bytes()
        except OSError as exc:
            raise UserError(name, option, f"expected a readable file ({exc.strerror or exc})") from exc
    text, n = fill_addresses(data["A2L"].decode("latin-1"), elf_symbols(data["ELF"], args.elf), args.elf)
    commit_outputs(args, [(targets[0], text.encode("latin-1"))])
    say(args, f"wrote {args.out}: {n} addresses from the symbols of {args.elf}")
    return 0


def register(sub: Any) -> None:
    """Add the interop subcommands to the subparsers sub."""
    p = sub.add_parser("fmu", help="pack the generated C as an FMI 2.0 co-simulation FMU",
                       description="Generate the firmware of the vehicle and wrap it, unchanged, in an FMI 2.0 "
                       "co-simulation FMU: every interface.json input and output as a variable in physical units, "
                       "the controller period as the only communication step, the sources and a linux64 binary "
                       "inside (docs/interop.md).")
    add_common(p)
    p.add_argument("--out", metavar="FILE", required=True, help="the .fmu file to write (e.g. clutch_ctrl.fmu)")
    p.set_defaults(func=cmd_fmu)

    p = sub.add_parser("replay", help="replay a recorded launch (ASAM MDF4) through the generated C",
                       description="Read the controller inputs of LOG.mf4 (channel names as the A2L's, or mapped "
                       "by --map), resample them to the controller period by zero-order hold, run them through "
                       "the vehicle's generated C and write replay.mf4, replay.md and figures comparing the "
                       "outputs with the recorded ones into DIR (docs/interop.md).")
    p.add_argument("log", metavar="LOG.mf4", help="the recorded launch")
    add_common(p)
    p.add_argument("--map", metavar="MAP.toml", default=None,
                   help="[channels] signal = \"log channel name\" for the channels named otherwise")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (replaced as a whole)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("a2l-addresses", help="fill clutch.a2l's addresses from the ECU's linked ELF",
                       description="Read the symbol table of ELF (the ECU's linked executable) and write A2L to "
                       "--out with the address of every CHARACTERISTIC, AXIS_PTS and MEASUREMENT (ECU_ADDRESS) "
                       "set to its SYMBOL_LINK's symbol plus offset; nothing else of the A2L changes.")
    p.add_argument("a2l", metavar="A2L", help="clutch.a2l of the generated firmware")
    p.add_argument("elf", metavar="ELF", help="the linked executable holding the firmware and its globals")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--force", action="store_true", help="replace --out even when clutchgen did not write it")
    p.add_argument("--out", metavar="FILE", required=True, help="the A2L to write (e.g. clutch_ecu.a2l)")
    p.set_defaults(func=cmd_a2l_addresses)
