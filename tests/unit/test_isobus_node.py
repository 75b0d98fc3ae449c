"""NAME packing, address claim paths, requests/NACK and heartbeat on a fake clock."""

from __future__ import annotations

import random

import can
import pytest

from ecu import dbc
from ecu.errors import InputError, ProtocolError
from ecu.isobus.config import NameConfig
from ecu.isobus.name import Name
from ecu.isobus.node import ClaimState, Node

DB = dbc.load("isobus")
OURS = Name.from_config(NameConfig())


def other_name(lower: bool, identity: int = 7) -> Name:
    """A NAME just below or above ours (differs only in the identity number / top bit)."""
    if lower:
        return Name(identity_number=identity, manufacturer_code=1407, function=129,
                    device_class=17, industry_group=2, self_configurable=False)
    return Name(identity_number=identity, manufacturer_code=1407, function=200,
                device_class=17, industry_group=2, self_configurable=True)


def claim(name: Name, source: int):
    sig = DB.message("AddressClaimed").decode(name.to_bytes(), scaling=False, decode_choices=False)
    return DB.encode("AddressClaimed", sig, source=source)


def request(pgn: int, source: int, dest: int = 0xFF):
    return DB.encode("Request", {"RequestedPGN": pgn}, source=source, destination=dest)


class Harness:
    def __init__(self, name: Name = OURS, preferred: int = 128, seed: int = 3, **kw) -> None:
        self.out: list = []
        self.node = Node(name, preferred, lambda f, now: self.out.append(f), random.Random(seed),
                         **kw)
        self.t = 0.0

    def run_until(self, t_end: float, step: float = 0.005) -> None:
        while self.t < t_end - 1e-12:
            self.t = round(self.t + step, 9)
            self.node.tick(self.t)

    def feed(self, frame) -> None:
        self.node.on_frame(frame, self.t)

    def decoded(self, since: int = 0):
        return [DB.decode(f) for f in self.out[since:]]

    def names(self, since: int = 0):
        return [d.name for d in self.decoded(since)]


# ---------------------------------------------------------------- NAME
def test_name_packs_every_field_at_its_bit_position():
    n = Name(identity_number=0x1ABCDE, manufacturer_code=0x5A5, ecu_instance=5,
             function_instance=0x13, function=0xC3, device_class=0x55, device_class_instance=0xA,
             industry_group=6, self_configurable=True, reserved=1)
    v = n.value
    assert v & (2**21 - 1) == 0x1ABCDE
    assert (v >> 21) & 0x7FF == 0x5A5
    assert (v >> 32) & 0x7 == 5
    assert (v >> 35) & 0x1F == 0x13
    assert (v >> 40) & 0xFF == 0xC3
    assert (v >> 48) & 1 == 1
    assert (v >> 49) & 0x7F == 0x55
    assert (v >> 56) & 0xF == 0xA
    assert (v >> 60) & 0x7 == 6
    assert v >> 63 == 1
    assert Name.from_bytes(n.to_bytes()) == n
    assert Name.from_value(v) == n


def test_default_name_from_config():
    n = Name.from_config(NameConfig())
    assert (n.industry_group, n.device_class, n.function, n.self_configurable) == (2, 17, 129, True)
    assert n.to_bytes().hex() == "0100e0af008122a0"


@pytest.mark.parametrize("field,value", [("identity_number", 2**21), ("function", 256),
                                         ("industry_group", 8), ("ecu_instance", -1)])
def test_name_rejects_out_of_range_fields(field, value):
    kw = dict(identity_number=1, manufacturer_code=1)
    kw[field] = value
    with pytest.raises(InputError, match=field):
        Name(**kw)


def test_name_from_bytes_wrong_length():
    with pytest.raises(ProtocolError):
        Name.from_bytes(b"\x00" * 7)


# ---------------------------------------------------------------- address claim
def test_claim_win_sequence_and_timing():
    h = Harness()
    h.node.start(0.0)
    assert h.out == []
    h.run_until(0.16)  # random delay is at most 153 ms
    assert h.names() == ["Request"]
    req = h.decoded()[0]
    assert req.source == 254 and req.destination == 255 and req.signals["RequestedPGN"] == 60928
    t_req = h.out[0].timestamp
    assert 0 <= t_req <= 0.1535 + 0.005
    h.run_until(t_req + 0.245)
    assert len(h.out) == 1  # 250 ms contention wait
    h.run_until(t_req + 0.26)
    assert h.names() == ["Request", "AddressClaimed"]
    ac = h.decoded()[1]
    assert ac.source == 128 and Name.from_bytes(bytes(h.out[1].data)) == OURS
    assert h.node.state is ClaimState.CLAIMING and not h.node.claimed
    t_claim = h.out[1].timestamp
    h.run_until(t_claim + 0.24)
    assert len(h.out) == 2  # nothing but network management until the claim completes
    h.run_until(t_claim + 0.26)
    assert h.node.claimed and h.node.address == 128
    assert h.names()[2] == "Heartbeat"


def test_random_delay_comes_from_the_injected_rng():
    delays = set()
    for seed in range(6):
        h = Harness(seed=seed)
        h.node.start(0.0)
        h.run_until(0.2, step=0.0005)
        delays.add(round(h.out[0].timestamp, 4))
        expect = random.Random(seed).randint(0, 255) * 0.0006
        assert h.out[0].timestamp == pytest.approx(expect, abs=0.0006)
    assert len(delays) > 1


def claimed_harness(**kw) -> Harness:
    h = Harness(**kw)
    h.node.start(0.0)
    h.run_until(0.8)
    assert h.node.claimed
    return h


def test_lower_name_during_contention_takes_preferred_and_we_move():
    h = Harness()
    h.node.start(0.0)
    h.run_until(0.16)
    h.feed(claim(other_name(lower=True), 128))
    h.run_until(0.8)
    assert h.node.claimed and h.node.address == 129
    assert [d.source for d in h.decoded() if d.name == "AddressClaimed"] == [129]


def test_higher_name_on_preferred_address_is_contested_and_we_keep_it():
    h = Harness()
    h.node.start(0.0)
    h.run_until(0.16)
    h.feed(claim(other_name(lower=False), 128))
    h.run_until(0.8)
    assert h.node.address == 128


def test_lose_and_move_skips_addresses_in_use():
    h = claimed_harness()
    h.feed(claim(other_name(lower=False, identity=50), 129))  # 129 taken by someone else
    n0 = len(h.out)
    h.feed(claim(other_name(lower=True), 128))  # a late claim from a lower NAME
    assert h.node.state is ClaimState.CLAIMING and h.node.stats.claims_lost == 1
    assert h.decoded(n0)[0].name == "AddressClaimed" and h.decoded(n0)[0].source == 130
    h.run_until(h.t + 0.1)
    assert [d.name for d in h.decoded(n0)] == ["AddressClaimed"]  # silent while claiming
    h.run_until(h.t + 0.2)
    assert h.node.claimed and h.node.address == 130


def test_late_claim_from_higher_name_is_defended():
    h = claimed_harness()
    n0 = len(h.out)
    h.feed(claim(other_name(lower=False), 128))
    d = h.decoded(n0)
    assert [x.name for x in d] == ["AddressClaimed"] and d[0].source == 128
    assert h.node.claimed and h.node.address == 128


def test_not_self_configurable_loses_and_sends_cannot_claim():
    fixed = Name(identity_number=99, manufacturer_code=1407, function=129, device_class=17,
                 industry_group=2, self_configurable=False)
    h = claimed_harness(name=fixed)
    n0 = len(h.out)
    h.feed(claim(Name(identity_number=1, manufacturer_code=0), 128))
    d = h.decoded(n0)
    assert [x.name for x in d] == ["AddressClaimed"] and d[0].source == 254
    assert h.node.state is ClaimState.CANNOT_CLAIM and h.node.address is None
    h.run_until(h.t + 1.0)
    assert len(h.out) == n0 + 1  # stopped transmitting: no heartbeat, nothing
    # a request for address claimed is answered with Cannot Claim after a random delay
    h.feed(request(60928, 0xF0))
    h.run_until(h.t + 0.16)
    d = h.decoded(n0 + 1)
    assert [(x.name, x.source) for x in d] == [("AddressClaimed", 254)]


def test_no_address_left_sends_cannot_claim():
    h = Harness(address_range=(128, 130))
    h.node.start(0.0)
    h.run_until(0.16)
    for i, a in enumerate((128, 129, 130)):
        h.feed(claim(other_name(lower=True, identity=10 + i), a))
    h.run_until(1.0)
    assert h.node.state is ClaimState.CANNOT_CLAIM
    d = h.decoded()
    assert [(x.name, x.source) for x in d] == [("Request", 254), ("AddressClaimed", 254)]


def test_moving_node_frees_its_old_address_in_the_table():
    h = claimed_harness()
    other = other_name(lower=False, identity=60)
    h.feed(claim(other, 129))
    h.feed(claim(other, 140))
    assert 129 not in h.node.address_table and h.node.address_table[140] == other


def test_own_claim_echo_is_ignored():
    h = claimed_harness()
    n0 = len(h.out)
    h.feed(claim(OURS, 128))
    assert len(h.out) == n0 and h.node.claimed


def test_no_application_frames_before_claim():
    h = Harness()
    h.node.start(0.0)
    h.run_until(0.3)
    frame = DB.encode("Heartbeat", {"HeartbeatSequenceNumber": 1}, source=0)
    assert h.node.transmit(frame, h.t) is False
    assert h.node.stats.dropped_unclaimed == 1


# ---------------------------------------------------------------- requests
def test_request_for_address_claimed_reclaims():
    h = claimed_harness()
    for dest in (0xFF, 128):
        n0 = len(h.out)
        h.feed(request(60928, 0xF0, dest))
        d = h.decoded(n0)
        assert [(x.name, x.source) for x in d] == [("AddressClaimed", 128)]
    n0 = len(h.out)
    h.feed(request(60928, 0xF0, 0x90))  # to someone else
    assert len(h.out) == n0


def test_request_for_produced_pgn_is_answered_and_unknown_is_nacked():
    h = claimed_harness()
    n0 = len(h.out)
    h.feed(request(61668, 0xF0, 0xFF))  # heartbeat: we produce it
    assert h.names(n0) == ["Heartbeat"]
    n0 = len(h.out)
    h.feed(request(65093, 0xF0, 128))  # rear hitch: not ours, destination specific -> NACK
    d = h.decoded(n0)
    assert [x.name for x in d] == ["Acknowledgement"]
    s = d[0].signals
    assert (s["ControlByte"], s["AddressAcknowledged"], s["AcknowledgedPGN"]) == (1, 0xF0, 65093)
    assert d[0].source == 128 and d[0].destination == 255
    n0 = len(h.out)
    h.feed(request(65093, 0xF0, 0xFF))  # global request for a PGN we do not send: ignore
    h.feed(request(65093, 0xF0, 0x90))  # request to another node: ignore
    assert len(h.out) == n0


def test_registered_producer_answers_requests():
    h = claimed_harness()
    hits = []

    def responder(now):
        hits.append(now)
        return h.node.encode("Heartbeat", {"HeartbeatSequenceNumber": 5})

    h.node.produce(65097, responder)
    n0 = len(h.out)
    h.feed(request(65097, 0xF0, 128))
    assert hits == [h.t] and h.names(n0) == ["Heartbeat"]


@pytest.mark.parametrize("data", [b"", b"\x00\xee", b"\x01\x02"])
def test_malformed_request_is_counted(data):
    h = claimed_harness()
    frame = request(60928, 0xF0)
    frame.data = bytearray(data)
    frame.dlc = len(data)
    n0 = len(h.out)
    h.feed(frame)
    assert len(h.out) == n0 and h.node.stats.malformed == 1


def test_malformed_claim_is_counted():
    h = claimed_harness()
    frame = claim(other_name(True), 128)
    frame.data = frame.data[:5]
    frame.dlc = 5
    h.feed(frame)
    assert h.node.claimed and h.node.stats.malformed == 1


# ---------------------------------------------------------------- heartbeat
def heartbeats(h: Harness, since: int = 0):
    return [(f.timestamp, DB.decode(f).signals["HeartbeatSequenceNumber"]) for f in h.out[since:]
            if DB.decode(f).name == "Heartbeat"]


def test_heartbeat_sequence_period_and_wrap():
    h = claimed_harness()
    h.run_until(h.t + 26.0, step=0.01)
    hb = heartbeats(h)
    seq = [s for _, s in hb]
    assert seq[0] == 251
    assert seq[1:252] == list(range(0, 251))
    assert seq[252:255] == [0, 1, 2]
    periods = [b[0] - a[0] for a, b in zip(hb, hb[1:])]
    assert all(abs(p - 0.1) < 0.0101 for p in periods)


def test_heartbeat_error_and_shutdown_values():
    h = claimed_harness()
    h.node.heartbeat_error = True
    n0 = len(h.out)
    h.run_until(h.t + 0.3)
    assert {s for _, s in heartbeats(h, n0)} == {254}
    h.node.heartbeat_error = False
    n0 = len(h.out)
    h.run_until(h.t + 0.15)
    assert all(s <= 250 for _, s in heartbeats(h, n0))
    n0 = len(h.out)
    h.node.shutdown(h.t)
    assert [s for _, s in heartbeats(h, n0)] == [255]
    h.run_until(h.t + 0.5)
    assert len(h.out) == n0 + 1


def test_send_failure_is_counted_not_raised_and_the_claim_does_not_advance():
    """Issue 12: with every send failing the node reached CLAIMED with 0 frames on the bus."""
    def broken(frame, now):
        raise can.CanError("bus off")

    node = Node(OURS, 128, broken, random.Random(1))
    node.start(0.0)
    for i in range(400):
        node.tick(i * 0.005)
    assert node.stats.send_failed >= 2
    assert not node.claimed and node.address is None
    assert node.state in (ClaimState.DELAY, ClaimState.CONTENTION)
    assert node.stats.claim_send_failed >= 3
    assert node.stats.sent == 0


# ---------------------------------------------------------------- issue 12: claim on the bus


def test_claim_refused_once_is_retried_and_a_refused_claim_restarts_after_the_delay():
    sent: list = []
    refuse = {"claims": 2}

    def flaky(frame, now):
        if DB.decode(frame).name == "AddressClaimed" and refuse["claims"] > 0:
            refuse["claims"] -= 1
            raise can.CanError("tx buffer full")
        sent.append(frame)

    node = Node(OURS, 128, flaky, random.Random(1))
    node.start(0.0)
    t = 0.0
    while not node.claimed and t < 3.0:
        t = round(t + 0.005, 9)
        node.tick(t)
    assert node.claimed and node.stats.claim_send_failed == 1
    names = [DB.decode(f).name for f in sent]
    # the refused claim (sent twice, both refused) sent the node back to the delay: a second
    # request for address claimed, then the claim the bus accepted
    assert names[:3] == ["Request", "Request", "AddressClaimed"]
    t_claim = sent[2].timestamp
    assert t - t_claim >= 0.25 - 1e-9


def test_own_global_request_for_address_claimed_is_answered_by_us():
    h = claimed_harness()
    n0 = len(h.out)
    assert h.node.request(60928, h.t)
    assert [(d.name, d.source) for d in h.decoded(n0)] == [("Request", 128),
                                                           ("AddressClaimed", 128)]
    # the echo of our own request (a loopback bus) is not answered a second time
    h.feed(h.out[n0])
    assert len(h.out) == n0 + 2


def test_quiet_time_after_the_claim_is_measured_on_the_bus_clock():
    """The node's clock (a simulated 50 Hz clock paced to a real bus) ran 2 ms behind the bus
    when the claim went out, then caught up: 250 ms on the node's clock are 248 ms on the bus,
    too early for the first application message."""
    bus = {"lag": 0.0}
    out: list = []
    h = Harness(bus_clock=lambda: h.t + bus["lag"])
    h.node._send = lambda f, now: (out.append((f, h.t + bus["lag"])), h.out.append(f))
    h.node.start(0.0)
    while h.node.state is not ClaimState.CLAIMING:
        bus["lag"] = 0.002          # the step that sends the claim is late on the bus
        h.run_until(h.t + 0.02, step=0.02)
    bus["lag"] = 0.0                # then the pacing resynchronises
    t_claim, t_claim_bus = h.t, out[-1][1]
    h.run_until(t_claim + 0.25, step=0.002)     # 250 ms after the claim on the node's clock
    assert h.t + bus["lag"] - t_claim_bus < 0.25 - 1e-6
    assert not h.node.claimed
    h.run_until(t_claim + 0.254, step=0.002)
    assert h.node.claimed
    first_app = next(t for f, t in out if DB.decode(f).name == "Heartbeat")
    assert first_app - t_claim_bus >= 0.25 - 1e-9


def test_a_bus_refusing_every_frame_is_one_warning_line_per_5_s(caplog):
    """Issue 13: a failed send logged a warning per frame (a bus-off: tens of lines a second)."""
    import logging

    from ecu.isobus.speed import Direction, GroundSpeedSender

    fail = {"on": False}
    sent = []

    def send(frame, now):
        if fail["on"]:
            raise can.CanOperationError("Transmit buffer full")
        sent.append(frame)

    node = Node(OURS, 128, send, random.Random(3))
    sender = GroundSpeedSender(node)
    node.add_app(sender)
    node.start(0.0)
    t = 0.0
    while t < 1.0:
        t += 0.005
        sender.update(2.0, Direction.FORWARD, now=t)
        node.tick(t)
    assert node.claimed
    caplog.set_level(logging.WARNING, logger="ecu.isobus.node")
    fail["on"] = True
    while t < 31.0:                               # 30 s of a bus that refuses everything
        t += 0.005
        sender.update(2.0, Direction.FORWARD, now=t)
        node.tick(t)
    lines = [r.getMessage() for r in caplog.records if "send failed" in r.getMessage()]
    assert node.stats.send_failed >= 300
    assert 30 / 5 <= len(lines) <= 30 / 5 + 2
    assert "like it in the last" in lines[-1]


# ---------------------------------------------------------------- issue 12: one timestamp


def test_a_frame_goes_out_stamped_with_the_now_it_was_sent_at(bus_factory):
    """One timestamp per send: the frame the node sends at ``now`` reaches the runner's
    listeners (the bus log) stamped ``now`` + the log offset; the runner does not read its
    clock again (before, every send took a second clock reading)."""
    from ecu.isobus.runner import BusRunner

    reads = []

    def clock() -> float:          # a clock that moves on every reading
        reads.append(1)
        return 100.0 + len(reads)

    log = can.BufferedReader()
    bus = bus_factory()
    runner = BusRunner(bus, clock=clock, listeners=[log], log_offset_s=1000.0)
    try:
        node = Node(OURS, 128, runner.send, random.Random(1), heartbeat=False)
        runner.add(node)
        node.start(0.0)
        t = 0.0
        while not node.claimed:
            t = round(t + 0.01, 6)
            node.tick(t)
        while log.get_message(0) is not None:
            pass
        n_reads = len(reads)
        assert node.transmit(DB.encode("Request", {"RequestedPGN": 65097}, source=0), 7.5)
        assert len(reads) == n_reads                  # no clock reading for the send
        sent = log.get_message(0)
        assert sent is not None and sent.timestamp == pytest.approx(1007.5)
    finally:
        bus.shutdown()
