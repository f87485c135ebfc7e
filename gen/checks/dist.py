"""``make dist`` (``clutchgen dist``): the firmware folder as a reproducible tarball with a SHA-256 manifest.

The archive holds one top folder, ``clutch-firmware-<vehicle>-<version>/``
(read from the folder's manifest.json), with every file of the firmware
folder and ``SHA256SUMS`` (``sha256sum`` format, so ``sha256sum -c SHA256SUMS``
checks an unpacked copy); beside the tarball, ``<tarball>.sha256`` holds its own digest in the
same format (``sha256sum -c <tarball>.sha256`` in its folder checks the download). It depends
only on the files' names and contents: entries sorted by name, ustar format, mtime 0, uid and gid 0, no user or group
names, mode 0644 (0755 for the folder), gzip with mtime 0 and no file name.
Two runs on two copies of the same folder give the same bytes.
"""

from __future__ import annotations

import gzip
import io
import json
import tarfile
from pathlib import Path

from gen.errors import UserError
from gen.output import Target, check_targets, commit, sha256sums

#: Name of the checksum file added to the archive.
SUMS = "SHA256SUMS"


def package_name(fw_dir: Path) -> str:
    """clutch-firmware-<vehicle>-<generator version>, from the folder's manifest.json."""
    try:
        doc = json.loads((Path(fw_dir) / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise UserError(str(fw_dir), "manifest.json", f"expected a generated firmware folder ({exc})") from exc
    return f"clutch-firmware-{doc['vehicle']['name']}-{doc['generator']['version']}"


def firmware_files(fw_dir: Path) -> dict[str, bytes]:
    """{relative path: bytes} of every regular file below fw_dir (symbolic links refused)."""
    fw_dir = Path(fw_dir)
    out: dict[str, bytes] = {}
    for p in sorted(fw_dir.rglob("*")):
        rel = p.relative_to(fw_dir).as_posix()
        if p.is_symlink():
            raise UserError(str(p), "", "expected regular files only, found a symbolic link")
        if p.is_file():
            if rel == SUMS:
                raise UserError(str(p), "", f"expected no {SUMS} in the firmware folder")
            out[rel] = p.read_bytes()
    if not out:
        raise UserError(str(fw_dir), "", "expected a non-empty firmware folder")
    return out


def _info(name: str, size: int, directory: bool = False) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type = tarfile.DIRTYPE if directory else tarfile.REGTYPE
    info.size = 0 if directory else size
    info.mode = 0o755 if directory else 0o644
    info.mtime = 0
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info


def tarball(files: dict[str, bytes], top: str) -> bytes:
    """The .tar.gz bytes of files (plus SHA256SUMS) under the folder ``top``."""
    entries = {**files, SUMS: sha256sums(files)}
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        tar.addfile(_info(top, 0, directory=True))
        for name in sorted(entries):
            tar.addfile(_info(f"{top}/{name}", len(entries[name])), io.BytesIO(entries[name]))
    out = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=out, compresslevel=9, mtime=0) as gz:
        gz.write(raw.getvalue())
    return out.getvalue()


def make_dist(fw_dir: Path, out_dir: Path, force: bool = False) -> Path:
    """Write <out_dir>/<package>.tar.gz of fw_dir and, beside it, <package>.tar.gz.sha256 (one
    ``sha256sum`` line naming the tarball by its file name, so ``sha256sum -c`` run in out_dir
    checks it), both at once; returns the tarball's path.

    A file of either name that is not a previous output of clutchgen dist is the user's: UserError,
    nothing written, unless ``force``.
    """
    top = package_name(fw_dir)
    out_dir = Path(out_dir)
    target = Target(out_dir / f"{top}.tar.gz", "--out", folder=False)
    sums = Target(checksum_path(target.path), "--out", folder=False)
    if out_dir.is_dir():
        check_targets([target, sums], force)  # before the work
    data = tarball(firmware_files(fw_dir), top)
    out_dir.mkdir(parents=True, exist_ok=True)
    commit([(target, data), (sums, sha256sums({target.path.name: data}))], force)
    return target.path


def checksum_path(tarball_path: Path) -> Path:
    """Where make_dist writes the tarball's checksum: the tarball's name plus '.sha256'."""
    return tarball_path.with_name(tarball_path.name + ".sha256")
