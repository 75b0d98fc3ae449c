"""Our node against an independent J1939 stack (python-can-j1939) on python-can's virtual bus.

The j1939 stack runs its own threads on real time, so these tests run our BusRunner on the real
monotonic clock for about 1.5 s and check with generous tolerances.
"""

from __future__ import annotations

import random
import threading
import time

import pytest

j1939 = pytest.importorskip("j1939", reason="python-can-j1939 (can-j1939) is not installed")

from ecu.isobus.config import NameConfig  # noqa: E402
from ecu.isobus.name import Name  # noqa: E402
from ecu.isobus.node import Node  # noqa: E402
from ecu.isobus.runner import BusRunner  # noqa: E402
from ecu.isobus.speed import GroundSpeedSender  # noqa: E402
from ecu.isobus.states import Direction  # noqa: E402

OURS = Name.from_config(NameConfig())


class RecordingCA(j1939.ControllerApplication):
    """A j1939 controller application that records the address claims it processes."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.claims: list[tuple[int, int]] = []  # (source address, NAME value)
        self.lock = threading.Lock()

    def _process_addressclaim(self, mid, data, timestamp):
        with self.lock:
            self.claims.append((mid.source_address, j1939.Name(bytes=bytes(data)).value))
        super()._process_addressclaim(mid, data, timestamp)


@pytest.fixture
def telematics(channel):
    """python-can-j1939 ECU on the test's virtual channel; yields a factory for its CA."""
    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="virtual", channel=channel)
    received: list[tuple[float, int, int, bytes]] = []
    lock = threading.Lock()

    def on_message(priority, pgn, sa, timestamp, data):
        with lock:
            received.append((time.monotonic(), pgn, sa, bytes(data)))

    ecu.subscribe(on_message)
    cas: list = []

    def make(name: j1939.Name, address: int) -> RecordingCA:
        ca = RecordingCA(name, address)
        ecu.add_ca(controller_application=ca)
        ca.start()
        cas.append(ca)
        return ca

    make.received = received  # type: ignore[attr-defined]
    make.lock = lock  # type: ignore[attr-defined]
    yield make
    for ca in cas:
        ca.stop()
    ecu.disconnect()
    ecu.stop()


def ground_speeds(received, lock, source):
    with lock:
        return [(t, int.from_bytes(d[0:2], "little") * 0.001, d) for t, pgn, sa, d in received
                if pgn == 65097 and sa == source]


def run_ours(bus):
    runner = BusRunner(bus)
    node = Node(OURS, 128, runner.send, random.Random(5))
    sender = GroundSpeedSender(node)
    node.add_app(sender)
    runner.add(node)
    node.start(runner.clock())
    return node, runner, sender


def pump_for(runner, sender, seconds, speed_mps=2.5, stop=lambda: False):
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end and not stop():
        sender.update(speed_mps, Direction.FORWARD, now=runner.clock())
        runner.pump()
        time.sleep(0.001)


def test_telematics_unit_sees_our_claim_and_decodes_ground_speed(bus_factory, telematics):
    tname = j1939.Name(arbitrary_address_capable=0, industry_group=j1939.Name.IndustryGroup.AgriculturalAndForestry,
                       vehicle_system_instance=0, vehicle_system=1, function=0x86,
                       function_instance=0, ecu_instance=1, manufacturer_code=1407,
                       identity_number=4242)
    ca = telematics(tname, 245)
    bus = bus_factory()
    node, runner, sender = run_ours(bus)
    try:
        pump_for(runner, sender, 1.8)
    finally:
        bus.shutdown()
    # the telematics unit claimed its own address and we saw it
    assert ca.state == j1939.ControllerApplication.State.NORMAL and ca.device_address == 245
    assert node.address_table.get(245) is not None
    assert node.address_table[245].value == tname.value
    # it saw our address claim with our NAME
    assert (128, OURS.value) in ca.claims
    # it received and decoded our ground-based speed at 100 ms
    gs = ground_speeds(telematics.received, telematics.lock, 128)
    assert len(gs) >= 5
    assert all(abs(v - 2.5) < 1e-6 for _, v, _ in gs)
    assert all(d[7] & 0x03 == 1 for _, _, d in gs)  # forward
    periods = [b[0] - a[0] for a, b in zip(gs, gs[1:])]
    mean = sum(periods) / len(periods)
    assert 0.08 <= mean <= 0.12, periods


def test_lower_name_takes_our_preferred_address_and_we_move(bus_factory, telematics):
    bus = bus_factory()
    node, runner, sender = run_ours(bus)
    try:
        _move(node, runner, sender, telematics)
    finally:
        bus.shutdown()


def _move(node, runner, sender, telematics):
    pump_for(runner, sender, 1.0, stop=lambda: node.claimed and node.stats.sent > 4)
    assert node.claimed and node.address == 128
    # a single-address telematics unit with a lower NAME claims 128
    lower = j1939.Name(arbitrary_address_capable=0,
                       industry_group=j1939.Name.IndustryGroup.Global, vehicle_system_instance=0,
                       vehicle_system=0, function=0, function_instance=0, ecu_instance=0,
                       manufacturer_code=1407, identity_number=1)
    assert lower.value < OURS.value
    ca = telematics(lower, 128)
    pump_for(runner, sender, 1.6)
    assert node.stats.claims_lost == 1
    assert node.claimed and node.address == 129
    assert ca.state == j1939.ControllerApplication.State.NORMAL and ca.device_address == 128
    assert (129, OURS.value) in ca.claims
    after = [t for t, _, _ in ground_speeds(telematics.received, telematics.lock, 129)]
    assert len(after) >= 3
