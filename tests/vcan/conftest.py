"""Fixtures for the vcan tier (see vcan_support.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from vcan_support import VCAN_VM, VcanVM


@pytest.fixture(scope="session")
def vcan_vm() -> VcanVM:
    """The runner, prepared once (qemu installed, VM image built); skips when it cannot run."""
    p = subprocess.run([sys.executable, str(VCAN_VM), "--check"], capture_output=True, text=True,
                       timeout=600, stdin=subprocess.DEVNULL)
    out = p.stdout.strip().splitlines()
    if p.returncode != 0:
        reason = "tools/vcan-vm cannot run here: %s %s" % (" ".join(out), p.stderr.strip())
        if os.environ.get("VCAN_VM_REQUIRED") == "1":  # CI: a VM that cannot start is a failure
            pytest.fail(reason)
        pytest.skip(reason)
    return VcanVM(mode=out[-1])


@pytest.fixture(scope="session")
def vm_only(vcan_vm) -> VcanVM:
    """For tests of the VM itself (overlay, --rw): skipped where commands run on the host."""
    if vcan_vm.mode != "vm":
        pytest.skip("commands run directly on this host (it has SocketCAN): no VM to test")
    return vcan_vm
