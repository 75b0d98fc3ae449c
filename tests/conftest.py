"""Shared fixtures: virtual CAN buses that fail the test when leaked; and one test run per
machine at a time.

Several suites (the real-time simulator paths, the SocketCAN tier in its TCG-emulated VM) check
timing on a 2-core machine; two runs side by side (a CI clone and a working copy) starve each
other's real-time threads.  So a run waits for any other run on this machine first (a
``flock`` on ``$TMPDIR/rowsight-ecu-tests.lock``, released when the process exits), for at most
``ROWSIGHT_TEST_LOCK_WAIT_S`` (default 1800 s); then it goes on with a warning.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import sys
import tempfile
import time
import uuid

import can
import pytest

_counter = itertools.count()
_run_lock = None


def pytest_configure(config) -> None:
    global _run_lock
    path = os.path.join(tempfile.gettempdir(), "rowsight-ecu-tests.lock")
    _run_lock = open(path, "a")
    wait_s = float(os.environ.get("ROWSIGHT_TEST_LOCK_WAIT_S", "1800"))
    end, told = time.monotonic() + wait_s, False
    while True:
        try:
            fcntl.flock(_run_lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError:
            if time.monotonic() >= end:
                print(f"tests: another run still holds {path} after {wait_s:.0f} s; going on",
                      file=sys.stderr)
                return
            if not told:
                print(f"tests: waiting for another test run on this machine ({path})",
                      file=sys.stderr)
                told = True
            time.sleep(1.0)


@pytest.fixture
def channel() -> str:
    """A fresh python-can virtual channel name, private to this test."""
    return f"test-{uuid.uuid4().hex[:8]}-{next(_counter)}"


@pytest.fixture
def bus_factory(channel):
    """Open virtual buses on one private channel; fail the test if one is left open."""
    opened: list[can.BusABC] = []

    def make(**kwargs) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=kwargs.pop("channel", channel),
                      receive_own_messages=kwargs.pop("receive_own_messages", False), **kwargs)
        opened.append(bus)
        return bus

    yield make
    leaked = [b for b in opened if not getattr(b, "_is_shutdown", True)]
    for b in opened:
        b.shutdown()
    if leaked:
        pytest.fail(f"{len(leaked)} virtual bus(es) not shut down by the test")
