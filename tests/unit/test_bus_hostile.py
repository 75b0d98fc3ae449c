"""Receive path under hostile traffic (issue 13): NAME values computed once, O(1) address
table, a frame budget per pump with a bounded, counted backlog, request storms answered within
the standard's 200 ms without flooding, error/remote frames counted into bus health."""

from __future__ import annotations

import random

import can
import pytest

from ecu import dbc
from ecu.health import State
from ecu.isobus.name import Name
from ecu.isobus.node import ANSWER_BURST, ANSWER_RATE_HZ, NACK_BURST, NACK_RATE_HZ
from ecu.isobus.runner import BusRunner
from tests.unit.test_isobus_node import OURS, Harness, claim, claimed_harness, request
from tests.unit.test_runtime import Rig

DB = dbc.load("isobus")


def hostile_name(i: int) -> Name:
    return Name(identity_number=1000 + i, manufacturer_code=99, function=200, device_class=3,
                industry_group=2, self_configurable=True)


# ---------------------------------------------------------------- NAME / address table
def test_name_value_is_computed_once(monkeypatch):
    calls = []
    real = Name.to_bytes
    monkeypatch.setattr(Name, "to_bytes", lambda self: calls.append(1) or real(self))
    n = hostile_name(1)
    values = {n.value for _ in range(50)}
    assert values == {int.from_bytes(real(n), "little")}
    assert len(calls) == 1
    calls.clear()
    m = Name.from_bytes(real(n))       # unpacked NAMEs know their value without an encode
    assert m.value == int.from_bytes(real(n), "little") and calls == []


def test_claims_of_other_addresses_do_not_walk_the_address_table(monkeypatch):
    h = claimed_harness()
    frames = [claim(hostile_name(i), a) for i, a in enumerate(range(0, 250)) if a != 128]
    for f in frames:
        h.feed(f)
    assert len(h.node.address_table) == len(frames)
    encodes = []
    real = Name.to_bytes
    monkeypatch.setattr(Name, "to_bytes", lambda self: encodes.append(1) or real(self))
    n0 = len(h.out)
    for f in frames:                    # the same claims again: each one an O(1) update
        h.feed(f)
    assert encodes == [] and len(h.out) == n0
    # a NAME that moves frees its old address, found through the NAME index
    h.feed(claim(hostile_name(0), 251))
    assert 0 not in h.node.address_table and h.node.address_table[251] == hostile_name(0)
    assert len(h.node.address_table) == len(frames)
    h.node.address_table.clear()
    h.feed(claim(hostile_name(0), 252))
    assert list(h.node.address_table) == [252]


# ---------------------------------------------------------------- request storms
def _storm(h: Harness, frame_of, rate_hz: float, seconds: float) -> list[float]:
    """Feed ``frame_of(i)`` at ``rate_hz`` (ticking the node in between); request times."""
    times = []
    dt = 1.0 / rate_hz
    for i in range(int(seconds * rate_hz)):
        h.t = round(h.t + dt, 9)
        h.node.tick(h.t)
        h.feed(frame_of(i))
        times.append(h.t)
    return times


def test_request_for_address_claimed_storm_is_answered_in_time_without_a_flood():
    h = claimed_harness()
    sent_at: list[float] = []
    h.node._send = lambda f, now: (h.out.append(f), sent_at.append(h.t))
    times = _storm(h, lambda i: request(60928, 0x90 + i % 16), 2000.0, 1.0)
    h.run_until(h.t + 0.3)
    claims = [t for f, t in zip(h.out[-len(sent_at):], sent_at)
              if DB.decode(f).name == "AddressClaimed"]
    assert len(claims) <= ANSWER_BURST + ANSWER_RATE_HZ * 1.0 + 1
    assert h.node.stats.requests_coalesced >= len(times) - len(claims)
    # every request is covered by a claim sent within 200 ms (ISO 11783-3 response time)
    i = 0
    for t in times:
        while claims[i] < t:
            i += 1
        assert claims[i] - t <= 0.2 + 1e-9


def test_nack_storm_is_bounded_and_counted():
    h = claimed_harness()
    n0 = len(h.out)
    _storm(h, lambda i: request(65093, 0x90 + i % 16, 128), 1000.0, 1.0)
    nacks = [d for d in h.decoded(n0) if d.name == "Acknowledgement"]
    assert 1 <= len(nacks) <= NACK_BURST + NACK_RATE_HZ * 1.0 + 1
    assert h.node.stats.nacks_sent == len(nacks)
    assert h.node.stats.nacks_suppressed == 1000 - len(nacks)


def test_request_for_a_pgn_above_0x3ffff_is_malformed_not_a_nack():
    h = claimed_harness()
    frame = request(60928, 0xF0, 128)
    frame.data = bytearray((0x12345678).to_bytes(4, "little")[:3])   # PGN 0x345678
    n0 = len(h.out)
    h.feed(frame)
    assert len(h.out) == n0
    assert h.node.stats.nacks_sent == 0 and h.node.stats.malformed == 1


# ---------------------------------------------------------------- runner budget
def test_pump_hands_over_at_most_its_budget_and_bounds_the_backlog(bus_factory):
    ours, flood = bus_factory(), bus_factory()

    class Counter:
        def __init__(self) -> None:
            self.frames = 0
            self.ticks = 0

        def on_frame(self, frame, now):
            self.frames += 1

        def tick(self, now):
            self.ticks += 1

    runner = BusRunner(ours, clock=lambda: 0.0, max_frames_per_pump=50, backlog=300)
    c = runner.add(Counter())
    for i in range(1000):
        flood.send(can.Message(arbitration_id=0x18FEF100 | (i & 0xFF), data=bytes(8)))
    assert runner.pump() == 50 and c.ticks == 1
    assert runner.rx == 300 and runner.backlog == 250 and runner.rx_dropped == 0
    runner.pump()                    # 300 more read onto 250 waiting: the 250 oldest dropped
    assert c.frames == 100 and runner.rx_dropped == 250 and runner.backlog == 250
    while runner.pump():
        pass
    assert c.frames + runner.rx_dropped == 1000 and runner.backlog == 0
    ours.shutdown()
    flood.shutdown()


# ---------------------------------------------------------------- error / remote frames
def test_error_and_remote_frames_are_counted_into_bus_health(bus_factory):
    r = Rig(bus_factory)
    try:
        r.run(1.0)
        assert r.health("bus").state is State.OK
        r.spy.send(can.Message(is_error_frame=True, arbitration_id=0, data=b""))
        r.spy.send(can.Message(is_remote_frame=True, arbitration_id=0x18EAFF00, dlc=3))
        r.run(0.1)
        h = r.health("bus")
        assert h.state is State.DEGRADED and "1 error frames" in h.reason \
            and "1 remote frames" in h.reason, h
        assert r.ecu.node.stats.error_frames == 1 and r.ecu.node.stats.remote_frames == 1
        assert r.ecu.stats()["bus"]["rx_error_frames"] == 1
        r.run(1.5)
        assert r.health("bus").state is State.OK
    finally:
        r.close()


@pytest.mark.parametrize("seed", [1, 2])
def test_random_frames_never_raise_and_leave_us_claimed(seed):
    h = claimed_harness()
    rng = random.Random(seed)
    for _ in range(3000):
        fid = rng.getrandbits(29)
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
        h.feed(can.Message(arbitration_id=fid, data=data, is_extended_id=True))
        h.t += 0.0005
        h.node.tick(h.t)
    assert h.node.claimed
    assert h.node.name == OURS
