"""make dist (clutchgen dist): the firmware package as a reproducible tarball with SHA256SUMS.

Two generations into two different folders, with different file times and
permissions, packed by two separate `clutchgen dist` processes from
different working folders, must give the same bytes; the archive is then read
back with tarfile and gzip, and its SHA256SUMS checked against its members.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
from helpers.fwfixtures import Built

from gen.checks.dist import SUMS, package_name
from gen.codegen.firmware import generate
from gen.config import load_vehicle
from gen.output import write_tree_atomic

pytestmark = pytest.mark.slow  # two firmware generations and tarballs

REPO = Path(__file__).resolve().parents[2]


def _pack(fw_dir: Path, out_dir: Path, cwd: Path) -> bytes:
    res = subprocess.run([sys.executable, "-m", "gen.cli", "dist", str(fw_dir), "--out", str(out_dir)], cwd=cwd,
                         capture_output=True, text=True, check=False, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert res.returncode == 0, res.stderr
    (path,) = out_dir.glob("*.tar.gz")
    assert res.stdout.split()[0] == str(path)
    assert sorted(p.name for p in out_dir.iterdir()) == [path.name, path.name + ".sha256"]
    return path.read_bytes()


def test_two_generations_give_identical_tarballs(tmp_path: Path, fw_default: Built) -> None:
    a, b = tmp_path / "a" / "firmware", tmp_path / "elsewhere" / "deeper" / "fw"
    for d in (a, b):
        d.parent.mkdir(parents=True)
    write_tree_atomic(a, fw_default.fw.files)
    write_tree_atomic(b, generate(load_vehicle(None)).files)  # a second, independent generation
    for i, p in enumerate(sorted(b.iterdir())):
        os.utime(p, (1_000_000 + i, 2_000_000_000 - i))
        p.chmod(0o600 if i % 2 else 0o664)
    (tmp_path / "cwd1").mkdir()
    (tmp_path / "cwd2").mkdir()
    one = _pack(a, tmp_path / "dist1", tmp_path / "cwd1")
    two = _pack(b, tmp_path / "dist2", tmp_path / "cwd2")
    assert one == two
    assert hashlib.sha256(one).hexdigest() == hashlib.sha256(two).hexdigest()


def test_tarball_is_normalised_and_its_sums_hold(tmp_path: Path, fw_default: Built) -> None:
    data = _pack(fw_default.path, tmp_path / "dist", tmp_path)
    # gzip header (RFC 1952): magic, deflate, flags without FNAME, MTIME 0
    assert data[:3] == b"\x1f\x8b\x08"
    assert data[3] & 0x08 == 0, "the gzip header carries a file name"
    assert int.from_bytes(data[4:8], "little") == 0, "the gzip header carries a time"
    top = package_name(fw_default.path)
    with tarfile.open(fileobj=io.BytesIO(gzip.decompress(data))) as tar:
        members = tar.getmembers()
        names = [m.name for m in members]
        assert names[0] == top and members[0].isdir()
        assert names[1:] == sorted(names[1:]) == sorted(f"{top}/{n}" for n in [*fw_default.fw.files, SUMS])
        for m in members:
            assert (m.mtime, m.uid, m.gid, m.uname, m.gname) == (0, 0, 0, "", "")
            assert m.mode == (0o755 if m.isdir() else 0o644)
        content = {m.name.split("/", 1)[1]: tar.extractfile(m).read() for m in members[1:]}
    assert {n: d for n, d in content.items() if n != SUMS} == fw_default.fw.files
    sums = dict(reversed(line.split("  ", 1)) for line in content[SUMS].decode().splitlines())
    assert sorted(sums) == sorted(fw_default.fw.files)
    for name, digest in sums.items():
        assert hashlib.sha256(content[name]).hexdigest() == digest


def test_make_dist_packs_the_regenerated_firmware() -> None:
    res = subprocess.run(["make", "-n", "dist"], cwd=REPO, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    regen = next(i for i, line in enumerate(lines) if "clutchgen firmware --out firmware" in line)
    pack = next(i for i, line in enumerate(lines) if "clutchgen dist firmware --out dist" in line)
    assert regen < pack


def test_sha256_file_beside_the_tarball_verifies_with_sha256sum(tmp_path: Path, fw_default: Built) -> None:
    """`sha256sum -c` (coreutils, not the generator) accepts the .sha256 in the tarball's folder, and
    rejects it once the tarball is altered."""
    from helpers.ecu_tools import need

    need("sha256sum")
    data = _pack(fw_default.path, tmp_path / "dist", tmp_path)
    (path,) = (tmp_path / "dist").glob("*.tar.gz")
    sums = path.with_name(path.name + ".sha256")
    assert sums.read_text() == f"{hashlib.sha256(data).hexdigest()}  {path.name}\n"
    ok = subprocess.run(["sha256sum", "-c", sums.name], cwd=path.parent, capture_output=True, text=True, check=False)
    assert ok.returncode == 0 and f"{path.name}: OK" in ok.stdout, ok.stdout + ok.stderr
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    bad = subprocess.run(["sha256sum", "-c", sums.name], cwd=path.parent, capture_output=True, text=True, check=False)
    assert bad.returncode != 0
