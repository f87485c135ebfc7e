"""What every subcommand shares: the vehicle option, progress bars, checks of output places."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

from gen.errors import UserError


def add_common(p: argparse.ArgumentParser) -> None:
    """--vehicle and --quiet."""
    p.add_argument("--vehicle", metavar="FILE", default=None,
                   help="vehicle TOML file (default: the packaged reference vehicle)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def progress(total: int, desc: str, quiet: bool, unit: str = "pt") -> AbstractContextManager[Any]:
    """A tqdm bar on a terminal; nothing when quiet or when stdout is not a TTY."""
    if quiet or not sys.stdout.isatty():
        return nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False)


def updater(bar: Any) -> Callable[[int], None] | None:
    return None if bar is None else bar.update


def vehicle(args: argparse.Namespace) -> Any:
    from gen.config import load_vehicle

    return load_vehicle(args.vehicle)


def check_destination(path: Path, option: str, folder: bool) -> None:
    """Refuse an output place we could not write, before any work is done."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(str(path), option, f"expected an existing folder {parent} to write into")
    if folder and path.exists() and not path.is_dir():
        raise UserError(str(path), option, "expected a folder, found a file")
    if not folder and path.is_dir():
        raise UserError(str(path), option, "expected a file name, found a folder")


def choice(value: str, valid: Sequence[str], what: str, option: str) -> str:
    """``value`` if it is one of ``valid``, else a one-line UserError listing them."""
    if value not in valid:
        raise UserError(f"clutchgen {what}", option, f"unknown value {value!r}: expected one of {', '.join(valid)}")
    return value


def write_tree(path: Path, files: dict[str, bytes]) -> None:
    from gen.output import write_tree_atomic

    try:
        write_tree_atomic(path, files)
    except OSError as exc:
        raise UserError(str(exc.filename or path), "", f"expected a writable place ({exc.strerror or exc})") from exc


def write_file(path: Path, data: bytes, option: str) -> None:
    """Write one file all or nothing; an OSError becomes a one-line UserError naming option."""
    from gen.output import write_file_atomic

    try:
        write_file_atomic(path, data)
    except OSError as exc:
        raise UserError(str(exc.filename or path), option,
                        f"expected a writable place ({exc.strerror or exc})") from exc
