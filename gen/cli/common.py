"""What every subcommand shares: the common options, the vehicle, progress bars, the outputs' checks and
their writing (gen.output), printing."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

from gen.errors import UserError
from gen.interrupt import checkpoint


def add_common(p: argparse.ArgumentParser, writes: bool = True) -> None:
    """--vehicle and --quiet, and --force for a command that writes."""
    p.add_argument("--vehicle", metavar="FILE", default=None,
                   help="vehicle TOML file (default: the packaged reference vehicle)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    if writes:
        p.add_argument("--force", action="store_true",
                       help="replace output places even when they hold files clutchgen did not write")


def progress(total: int, desc: str, quiet: bool, unit: str = "pt") -> AbstractContextManager[Any]:
    """A tqdm bar on a terminal; nothing when quiet or when stdout is not a TTY."""
    if quiet or not sys.stdout.isatty():
        return nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False)


def updater(bar: Any) -> Callable[[int], None] | None:
    return None if bar is None else bar.update


def vehicle(args: argparse.Namespace, sections: str = "all") -> Any:
    """The vehicle file, validated in the sections the command reads ("all", "firmware" or "tables")."""
    from gen import config

    used = {"all": config.ALL_SECTIONS, "firmware": config.FIRMWARE_SECTIONS, "tables": config.TABLES_SECTIONS}
    veh = config.load_vehicle(args.vehicle, used[sections])
    checkpoint("vehicle")
    for note in veh.notes:  # what was derived rather than read (one car, one source)
        say(args, f"{veh.name}: {note}")
    return veh


def output_targets(args: argparse.Namespace, *specs: tuple[str, str, bool]) -> list[Any]:
    """The outputs named on the command line ((attribute, option, folder) each), checked before any work."""
    from gen.output import Target, check_targets

    targets = [Target(Path(getattr(args, attr)), option, folder) for attr, option, folder in specs
               if getattr(args, attr) is not None]
    check_targets(targets, args.force)
    return targets


def commit_outputs(args: argparse.Namespace, outputs: list[tuple[Any, bytes | dict[str, bytes]]]) -> None:
    """Write every output of the command at once (gen.output.commit)."""
    from gen.output import commit

    try:
        commit(outputs, args.force)
    except OSError as exc:
        # Name the user's place, not the hidden staging file beside it (.NAME.xxxx.tmp).
        failed = str(exc.filename or "")
        t = next((t for t, _ in outputs if f"/.{t.path.name}." in f"/{failed}"), outputs[0][0])
        raise UserError(str(t.path), t.option, f"cannot write ({exc.strerror or exc}); nothing changed "
                        "(expected a writable place with room for the output)") from exc


def say(args: argparse.Namespace, text: str) -> None:
    """Print unless --quiet."""
    if not args.quiet:
        print(text, end="" if text.endswith("\n") else "\n")


def choice(value: str, valid: Sequence[str], what: str, option: str) -> str:
    """``value`` if it is one of ``valid``, else a one-line UserError listing them."""
    if value not in valid:
        raise UserError(f"clutchgen {what}", option, f"unknown value {value!r}: expected one of {', '.join(valid)}")
    return value
