"""Running a command with its stdout on a pseudo-terminal (where progress bars appear)."""

from __future__ import annotations

import os
import pty
import subprocess
from pathlib import Path


def run_on_a_terminal(exe: Path, *args: str) -> tuple[int, str]:
    """Run exe with stdout on a pseudo-terminal; (exit status, stderr)."""
    master, slave = pty.openpty()
    try:
        proc = subprocess.run([str(exe), *args], stdout=slave, stderr=subprocess.PIPE, text=True,
                              timeout=300, check=False)
    finally:
        os.close(slave)
        os.close(master)
    return proc.returncode, proc.stderr
