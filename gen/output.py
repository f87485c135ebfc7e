"""Writing outputs safely: never over what clutchgen did not write, all or nothing, checked before the work.

Every output of a command is declared up front as a :class:`Target` (a file or a folder, with the
option that named it). :func:`check_targets` runs before any computation: each place must be
writable (a probe file is created and removed in it) and must hold nothing but a previous output
of clutchgen, unless ``force``. A folder counts as clutchgen's when its ``manifest.json`` (written
into every folder output, see :func:`tree_manifest`) lists every file that is there with its
SHA-256; a file counts as clutchgen's when it is empty or an ``.npz`` with clutchgen's metadata.

:func:`commit` then stages every output beside its place (a temporary file or folder in the same
folder) and swaps them all in with SIGINT blocked (:func:`gen.interrupt.committing`), one atomic
renameat2(RENAME_EXCHANGE) each where Linux has it; if one swap fails, those already made are
swapped back. A folder that holds the current directory (``--out .``) or is a mount point cannot
be renamed: it is updated file by file in place, each file atomically.

:func:`work_folder` is the same for a tool that fills its output while it runs (``clutchgen fuzz``
and ``prove``: builds, corpus, reports): it is claimed like any folder output before the work, the
work happens in a staging folder beside it, and the whole folder, with its manifest, is swapped in
when the work ends.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from gen.errors import UserError
from gen.interrupt import committing

#: The file of a folder output that lists what clutchgen wrote there.
MANIFEST = "manifest.json"
#: The key of an .npz written by clutchgen (gen.offline.tables.metadata: ``meta_clutchgen``).
NPZ_MARK = "meta_clutchgen.npy"


def clutchgen_version() -> str:
    """The installed version of clutchgen ("unknown" when run from a bare source tree)."""
    try:
        return version("clutchgen")
    except PackageNotFoundError:
        return "unknown"


def _umask() -> int:
    """The process umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def tree_manifest(files: dict[str, bytes], vehicle: tuple[str, str] | None = None) -> bytes:
    """manifest.json of a folder output: the generator, the vehicle (name, SHA-256) and every file's SHA-256."""
    doc: dict[str, object] = {"generator": {"name": "clutchgen", "version": clutchgen_version()}}
    if vehicle is not None:
        doc["vehicle"] = {"name": vehicle[0], "sha256": vehicle[1]}
    doc["files"] = {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}
    return (json.dumps(doc, indent=2) + "\n").encode()


def with_manifest(files: dict[str, bytes], vehicle: tuple[str, str] | None = None) -> dict[str, bytes]:
    """``files`` plus a manifest.json when they have none."""
    if MANIFEST in files:
        return files
    return {**files, MANIFEST: tree_manifest(files, vehicle)}


# --------------------------------------------------------------------------- what is clutchgen's


def _listed(folder: Path) -> dict[str, str] | None:
    """{relative path: SHA-256} from the folder's clutchgen manifest, None when it has none."""
    try:
        doc = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        if doc["generator"]["name"] != "clutchgen" or not isinstance(doc["files"], dict):
            return None
        return {str(k): str(v) for k, v in doc["files"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def foreign_entry(folder: Path) -> str | None:
    """The first entry of ``folder`` (relative path) that clutchgen did not write, None when there is none.

    An absent or empty folder has none; so has a folder whose manifest lists every file in it with
    its current SHA-256 (a file edited since is foreign: replacing the folder would lose the edit).
    """
    if not folder.is_dir():
        return None
    entries = sorted(folder.rglob("*"))
    if not entries:
        return None
    listed = _listed(folder) or {}
    wanted_dirs = {str(p) for name in listed for p in Path(name).parents if str(p) != "."}
    for p in entries:
        rel = p.relative_to(folder).as_posix()
        if rel == MANIFEST and listed:
            continue
        if p.is_dir() and not p.is_symlink():
            if rel in wanted_dirs:
                continue
            if any(True for _ in p.iterdir()):
                continue  # judged by what it holds
            return rel + "/"
        if rel not in listed:
            return rel
        try:
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        except OSError:
            return rel
        if digest != listed[rel]:
            return rel
    return None


#: How far into an MDF4 log its header comment (``<tool_id>clutchgen</tool_id>``) is looked for [byte].
MDF_HEAD = 1 << 16


def foreign_file(path: Path) -> bool:
    """Whether replacing the file ``path`` would lose something clutchgen did not write.

    clutchgen's files: an empty file, an .npz with clutchgen's metadata, an FMU whose
    modelDescription.xml names clutchgen as its generation tool, an MDF4 log whose header
    comment names it, a firmware tarball of ``clutchgen dist`` and the checksum file beside it.
    """
    if not path.exists() or (path.is_file() and path.stat().st_size == 0):
        return False
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if NPZ_MARK in names:
                return False
            return not ("modelDescription.xml" in names
                        and b'generationTool="clutchgen' in z.read("modelDescription.xml"))
    except zipfile.BadZipFile:
        pass
    except OSError:
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(MDF_HEAD)
    except OSError:
        return True
    if head.startswith(b"\x1f\x8b"):
        return not _dist_tarball(path)
    if path.name.endswith(".sha256"):
        return not _dist_checksum(path, head)
    return not (head.startswith(b"MDF     ") and b"<tool_id>clutchgen</tool_id>" in head)


def _dist_tarball(path: Path) -> bool:
    """Whether ``path`` is a tarball of ``clutchgen dist``: one top folder clutch-firmware-*, with SHA256SUMS."""
    try:
        with tarfile.open(path, "r:gz") as tar:
            names = tar.getnames()
    except (OSError, tarfile.TarError, EOFError):
        return False
    top = names[0] if names else ""
    return (top.startswith("clutch-firmware-") and "/" not in top and f"{top}/SHA256SUMS" in names
            and all(n == top or n.startswith(f"{top}/") for n in names))


def sha256sums(files: dict[str, bytes]) -> bytes:
    """``sha256sum`` output for files: '<hex>  <name>' per file, sorted by name (SHA256SUMS, <tarball>.sha256)."""
    return "".join(f"{hashlib.sha256(data).hexdigest()}  {name}\n" for name, data in sorted(files.items())).encode()


def _dist_checksum(path: Path, text: bytes) -> bool:
    """Whether ``path`` is the ``<tarball>.sha256`` of ``clutchgen dist``: exactly the :func:`sha256sums` line
    of its sibling tarball, which is a clutchgen dist tarball."""
    tar = path.with_name(path.name[: -len(".sha256")])
    try:
        data = tar.read_bytes()
    except OSError:
        return False
    return text == sha256sums({tar.name: data}) and _dist_tarball(tar)


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class Target:
    """One output place: ``path``, the command-line option that named it, a folder or a file."""

    path: Path
    option: str
    folder: bool


def _in_place(folder: Path) -> bool:
    """A folder that cannot be swapped by a rename: it holds the current directory, or it is a mount point."""
    if not folder.is_dir():
        return False
    real, cwd = folder.resolve(), Path.cwd().resolve()
    return real == cwd or real in cwd.parents or os.path.ismount(real)


def _probe(where: Path, target: Target) -> None:
    """Create and remove a file in ``where``: the one reliable test that it can be written (root included)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".clutchgen-probe.", dir=where)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise UserError(str(target.path), target.option,
                        f"expected a writable folder {where} ({exc.strerror or exc})") from exc


def check_targets(targets: list[Target], force: bool = False) -> None:
    """Refuse, before any work, outputs that cannot be written or would replace what clutchgen did not write."""
    seen: list[tuple[Path, Target]] = []
    for t in targets:
        parent = _parent(t.path)
        if not parent.is_dir():
            raise UserError(str(t.path), t.option, f"expected an existing folder {parent} to write into")
        if t.folder and t.path.exists() and not t.path.is_dir():
            raise UserError(str(t.path), t.option, "expected a folder, found a file")
        if not t.folder and t.path.is_dir():
            raise UserError(str(t.path), t.option, "expected a file name, found a folder")
        real = t.path.resolve()
        for other_real, other in seen:
            if real == other_real or other_real in real.parents or real in other_real.parents:
                raise UserError(str(t.path), t.option, f"expected a place apart from {other.option} {other.path}")
        seen.append((real, t))
        _probe(t.path if t.folder and _in_place(t.path) else parent, t)
        if force:
            continue
        if t.folder:
            rel = foreign_entry(t.path)
            if rel is not None:
                raise UserError(str(t.path), t.option,
                                f"expected an absent or empty folder or a previous clutchgen output, but "
                                f"{rel} was not written by clutchgen; nothing changed (--force replaces the folder)")
        elif foreign_file(t.path):
            raise UserError(str(t.path), t.option,
                            "expected an absent file or a previous clutchgen output, but it was not written by "
                            "clutchgen; nothing changed (--force replaces it)")


# --------------------------------------------------------------------------- staging and the swap


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically with Linux's renameat2(RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return bool(renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _stage_file(path: Path, data: bytes) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=_parent(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; give it the usual mode
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _stage_tree(out_dir: Path, files: dict[str, bytes]) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=_parent(out_dir)))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private; give it the usual mode
        for rel, data in sorted(files.items()):
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(target, "wb") as f:
                f.write(data)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


class _Swap:
    """One staged output: put in place by :meth:`apply`, undone by :meth:`undo`, tidied by :meth:`finish`."""

    def __init__(self, place: Path, staged: Path) -> None:
        self.place, self.staged = place, staged
        self.old: Path | None = None  # where the previous output went (when it was not exchanged)
        self.exchanged = False
        self.done = False

    def apply(self) -> None:
        if self.place.exists() and _exchange(self.staged, self.place):
            self.exchanged = True  # staged now holds the previous output
        else:
            if self.place.exists():
                self.old = self.staged.with_suffix(".old")
                os.rename(self.place, self.old)
            os.rename(self.staged, self.place)
        self.done = True

    def undo(self) -> None:
        if not self.done:
            return
        if self.exchanged:
            _exchange(self.staged, self.place)
        else:
            os.rename(self.place, self.staged)
            if self.old is not None:
                os.rename(self.old, self.place)
                self.old = None
        self.done = False

    def finish(self) -> None:
        """Remove what is left beside the place: the unused staging, or the previous output."""
        if not self.done or self.exchanged:
            _remove(self.staged)
        if self.old is not None:
            _remove(self.old)


def _commit_in_place(folder: Path, files: dict[str, bytes]) -> None:
    """Update a folder that cannot be renamed: stage every file inside it, then rename each into place."""
    previous = set(_listed(folder) or {})
    staged: dict[Path, Path] = {}
    made: list[Path] = []
    done = False
    try:
        for rel, data in sorted(files.items()):
            target = folder / rel
            for d in reversed(target.parents):
                if not d.exists():
                    d.mkdir()
                    made.append(d)
            staged[target] = _stage_file(target, data)
        with committing():
            for target, tmp in staged.items():
                os.replace(tmp, target)
            for rel in sorted(previous - set(files)):
                (folder / rel).unlink(missing_ok=True)
            done = True
    finally:
        for tmp in staged.values():
            tmp.unlink(missing_ok=True)
        if not done:
            for d in reversed(made):
                shutil.rmtree(d, ignore_errors=True)


def _tree_content(t: Target, content: bytes | dict[str, bytes]) -> dict[str, bytes]:
    """A folder output's {relative path: bytes}; TypeError (a caller's bug, not a user's) otherwise."""
    if not isinstance(content, dict):
        raise TypeError(f"the folder output {t.path} needs {{relative path: bytes}}, got {type(content).__name__}")
    return content


def _file_content(t: Target, content: bytes | dict[str, bytes]) -> bytes:
    """A file output's bytes; TypeError (a caller's bug, not a user's) otherwise."""
    if not isinstance(content, bytes):
        raise TypeError(f"the file output {t.path} needs bytes, got {type(content).__name__}")
    return content


def commit(outputs: list[tuple[Target, bytes | dict[str, bytes]]], force: bool = False) -> None:
    """Write every output (file bytes, or {relative path: bytes} for a folder), all or nothing.

    The places are checked again first (:func:`check_targets`), since the user may have put files
    there while the work ran.
    """
    check_targets([t for t, _ in outputs], force)
    in_place = [(t, c) for t, c in outputs if t.folder and _in_place(t.path)]
    swaps: list[_Swap] = []
    try:
        for t, content in outputs:
            if t.folder and _in_place(t.path):
                continue
            if t.folder:
                swaps.append(_Swap(t.path, _stage_tree(t.path, _tree_content(t, content))))
            else:
                swaps.append(_Swap(t.path, _stage_file(t.path, _file_content(t, content))))
        if not in_place:
            with committing():
                try:
                    for s in swaps:
                        s.apply()
                except BaseException:
                    for s in reversed(swaps):
                        s.undo()
                    raise
        else:
            if len(outputs) > 1:
                raise UserError(str(in_place[0][0].path), in_place[0][0].option,
                                "expected a folder that can be renamed when a command writes several outputs")
            t, content = in_place[0]
            _commit_in_place(t.path, _tree_content(t, content))
    finally:
        for s in swaps:
            s.finish()


def write_file_atomic(path: Path, data: bytes, force: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and one rename.

    ``force`` (the default for this library helper) replaces any existing file.
    """
    path = Path(path)
    if not _parent(path).is_dir():
        raise UserError(str(path), "", f"the folder {_parent(path)} does not exist")
    commit([(Target(path, "", folder=False), data)], force)


def write_tree_atomic(out_dir: Path, files: dict[str, bytes], force: bool = False,
                      vehicle: tuple[str, str] | None = None) -> None:
    """Replace the folder ``out_dir`` by exactly ``files`` ({relative path: bytes}) and their manifest.

    Refused (UserError) when the folder holds something clutchgen did not write, unless ``force``.
    Everything is written to a sibling temporary folder first and swapped in at once, so an
    interrupted or failing run leaves the previous folder as it was.
    """
    out_dir = Path(out_dir)
    if not _parent(out_dir).is_dir():
        raise UserError(str(out_dir), "", f"the folder {_parent(out_dir)} does not exist")
    commit([(Target(out_dir, "", folder=True), with_manifest(files, vehicle))], force)



def rewrite_listed_file(path: Path, data: bytes) -> None:
    """Write ``data`` to the file ``path``, keeping its folder's clutchgen manifest true.

    When the folder is a clutchgen output whose manifest lists the file (and holds nothing
    foreign), the file and the manifest's SHA-256 of it are replaced together, the folder
    swapped in at once: the folder stays clutchgen's, so a later run may replace it. Any
    other file is simply replaced.
    """
    path = Path(path)
    folder = _parent(path)
    listed = _listed(folder)
    if listed is None or path.name not in listed or foreign_entry(folder) is not None:
        write_file_atomic(path, data)
        return
    files = {name: (folder / name).read_bytes() for name in listed}
    files[path.name] = data
    files[MANIFEST] = relisted((folder / MANIFEST).read_bytes(), path.name, data)
    commit([(Target(folder, "", folder=True), files)])


def relisted(manifest: bytes, name: str, data: bytes) -> bytes:
    """A folder's manifest.json with the SHA-256 of its file ``name`` changed to that of ``data``."""
    doc = json.loads(manifest)
    doc["files"][name] = hashlib.sha256(data).hexdigest()
    return (json.dumps(doc, indent=2) + "\n").encode()
