"""Helpers for the vcan tier: run commands where SocketCAN's vcan0 is up.

`vcan_vm.run([...])` runs a command through tools/vcan-vm: inside a QEMU VM
(this host's kernel has no SocketCAN) or directly on a host that has vcan.
Boots cost a few seconds each, so group checks into few runs.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
VCAN_VM = REPO / "tools" / "vcan-vm"
PYTHON = sys.executable  # the venv's python; visible inside the VM through 9p


@dataclass
class VcanVM:
    mode: str  # "vm" (QEMU guest) or "host" (this host has SocketCAN)

    def run(self, cmd, *, rw=(), timeout=None, cwd=None, env=None, check_timeout=240.0,
            **kw) -> subprocess.CompletedProcess:
        """Run `cmd` (a list) with vcan0 up; stdout/stderr captured as bytes."""
        args = [sys.executable, str(VCAN_VM)]
        for d in rw:
            args += ["--rw", str(d)]
        if timeout is not None:
            args += ["--timeout", str(timeout)]
        args += ["--", *map(str, cmd)]
        return subprocess.run(args, capture_output=True, cwd=cwd, env=env, timeout=check_timeout,
                              stdin=subprocess.DEVNULL, **kw)


def compile_bytecode() -> None:
    """Write fresh .pyc files on the host before a boot: the guest's throw-away overlay would
    otherwise recompile every module another helper changed, at 15-20x the host's cost."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", "-j", "2", str(REPO / "ecu"),
                    str(REPO / "tests" / "vcan")], capture_output=True, timeout=300,
                   stdin=subprocess.DEVNULL)
