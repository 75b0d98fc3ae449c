"""CANopen valve output: the SDO set-up runs off the control thread (issue 12).

Before, ``tick`` ran NMT + three SDO writes inline: up to 0.1 s each on a slow or silent
valve, in the middle of the control step.  Here the valve's SDO server is a fake whose writes
block on an Event (a valve that does not answer yet) or fail: ``tick`` must return while a
write is blocked, never run an SDO write itself, keep the output not ready (commands not
sent, health FAILED) while the set-up runs or after it failed, and recover by itself.
Nothing here measures wall-clock time: the fake's Events say where the set-up thread is.
"""

from __future__ import annotations

import threading

import canopen
import pytest

from ecu.control.canopen_valve import RETRY_S, CanopenValveOutput, ValveState
from ecu.control.config import HitchConfig
from ecu.health import State

DT = 1 / 16
WAIT_S = 10.0   # bound on waiting for the set-up thread (never reached when the code is right)


class FakeSdo:
    """``node.sdo`` of the valve: ``sdo[index].raw = value`` records the write and the thread
    it ran on; with ``gate`` set it blocks until the gate opens (``entered`` tells it is
    blocked); ``fail`` makes each write raise as an unanswered SDO does."""

    def __init__(self, gate: threading.Event | None = None, fail: bool = False) -> None:
        self.gate, self.fail = gate, fail
        self.writes: list[tuple[int, int]] = []
        self.threads: set[int] = set()
        self.entered = threading.Event()
        self.attempts = 0       # first writes of a set-up (0x6042)

    def __getitem__(self, index: int) -> "_Var":
        return _Var(self, index)

    def write(self, index: int, value: int) -> None:
        self.threads.add(threading.get_ident())
        if index == 0x6042:
            self.attempts += 1
        self.entered.set()
        if self.gate is not None and not self.gate.wait(WAIT_S):
            raise canopen.SdoCommunicationError("No SDO response received (test gate)")
        if self.fail:
            raise canopen.SdoCommunicationError("No SDO response received")
        self.writes.append((index, value))


class _Var:
    def __init__(self, sdo: FakeSdo, index: int) -> None:
        self._sdo, self._index = sdo, index

    @property
    def raw(self) -> int:
        raise AssertionError("the set-up only writes")

    @raw.setter
    def raw(self, value: int) -> None:
        self._sdo.write(self._index, value)


@pytest.fixture
def valve(bus_factory):
    bus = bus_factory()
    out = CanopenValveOutput(HitchConfig(output="canopen", canopen_node_id=16), bus)
    clock = {"t": 10.0}

    def tick(n: int = 1, heartbeat: bool = True, u: float | None = 5.0) -> None:
        """n control steps; the valve's heartbeat (pre-operational) arrives before each."""
        for _ in range(n):
            clock["t"] += DT
            if heartbeat:
                out._on_heartbeat(0x710, bytearray([0x7F]), 0.0)
            if u is not None:
                out.command(u, clock["t"])
            out.tick(clock["t"])

    yield out, clock, tick
    out.close()
    bus.shutdown()


def test_tick_returns_while_an_sdo_write_is_blocked(valve):
    out, clock, tick = valve
    gate = threading.Event()
    out.node.sdo = sdo = FakeSdo(gate)
    try:
        tick()                                        # the valve's first heartbeat
        assert out.state is ValveState.SETTING_UP
        assert sdo.entered.wait(WAIT_S)               # the set-up thread is in the first write
        tick(8)                                       # half a second of control steps meanwhile
        assert threading.get_ident() not in sdo.threads
        assert out.state is ValveState.SETTING_UP and out.setup_attempts == 1
        assert not out.last_command.sent              # not ready: nothing goes out
        assert out.health.state is State.FAILED and "setting up" in out.health.reason
    finally:
        gate.set()
    assert out.wait_setup(WAIT_S)
    tick()
    assert out.state is ValveState.OPERATIONAL and out.setups == 1
    assert sdo.writes == [(0x6042, 1), (0x6040, 0x000F), (0x6040, 0x0007)]
    assert threading.get_ident() not in sdo.threads
    tick()
    assert out.last_command.sent and out.health.state is not State.FAILED


def test_a_failed_setup_is_flagged_and_retried_by_itself(valve):
    out, clock, tick = valve
    out.node.sdo = sdo = FakeSdo(fail=True)          # the valve's SDO server does not answer
    tick()
    assert out.wait_setup(WAIT_S)
    tick()
    assert out.state is ValveState.SETUP_FAILED
    assert out.health.state is State.FAILED and "valve setup failed" in out.health.reason
    assert not out.last_command.sent
    tick(int(RETRY_S / DT) - 2)                       # within RETRY_S of the first try
    assert out.wait_setup(WAIT_S) and sdo.attempts == 1
    sdo.fail = False                                  # the valve answers now
    tick(3)                                           # RETRY_S after the first try
    assert out.wait_setup(WAIT_S) and sdo.attempts == 2
    tick(2)
    assert out.state is ValveState.OPERATIONAL and out.last_command.sent
    assert threading.get_ident() not in sdo.threads


def test_a_valve_lost_during_its_setup_is_set_up_again_when_it_is_back(valve):
    out, clock, tick = valve
    gate = threading.Event()
    out.node.sdo = sdo = FakeSdo(gate)
    try:
        tick()
        assert sdo.entered.wait(WAIT_S)
        tick(8, heartbeat=False)                      # 0.5 s without a heartbeat
        assert out.state is ValveState.LOST
        assert out.health.state is State.FAILED and "heartbeat lost" in out.health.reason
    finally:
        gate.set()                                    # the abandoned set-up ends now
    assert out.wait_setup(WAIT_S)
    tick(heartbeat=False)
    assert out.state is ValveState.LOST and out.setups == 0   # its result is not taken
    tick()                                            # back: a new set-up
    assert out.state is ValveState.SETTING_UP and out.setup_attempts == 2
    assert out.wait_setup(WAIT_S)
    tick()
    assert out.state is ValveState.OPERATIONAL and out.setups == 1
