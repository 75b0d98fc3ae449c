"""HitchAngle (dbc/hitch_angle.dbc): byte vectors, round trip, J1939 error / not-available
ranges, the receiver's source filter, and the emulated sensor."""

from __future__ import annotations

import random

import can
import pytest
from hypothesis import given, strategies as st

from ecu import dbc
from ecu.errors import ProtocolError
from ecu.isobus.hitch_angle import (PGN_HITCH_ANGLE, AngleState, HitchAngleReceiver,
                                    angle_range_deg, angle_signal, build_hitch_angle,
                                    cycle_time_s, hitch_angle_db)
from ecu.sim.hitch_angle_sensor import HitchAngleSensorEmu

DB = hitch_angle_db()
RES_DEG = 0.002          # the DBC's resolution


def _frame(data: bytes, source: int = 0x91, priority: int = 3) -> can.Message:
    return can.Message(arbitration_id=(priority << 26) | (PGN_HITCH_ANGLE << 8) | source,
                       is_extended_id=True, data=data)


# (angle or choice, state, source, counter, frame id, payload): raw = (angle + 64) / 0.002,
# little endian; byte 2 bits 0-1 the state, byte 6 bits 0-3 the rolling counter, byte 7 the
# checksum (bytes 0..6 + source address) mod 256; every other bit reserved = 1
VECTORS = [
    (0.0, 0, 0x91, 0, 0x0CFF4991, "007dfcfffffff0f7"),         # raw 32000 = 0x7D00
    (5.0, 0, 0x91, 1, 0x0CFF4991, "c486fcfffffff1c5"),         # 34500 = 0x86C4
    (-5.0, 1, 0x80, 7, 0x0CFF4980, "3c73fdfffffff720"),        # 29500 = 0x733C, degraded
    (-64.0, 0, 0x91, 15, 0x0CFF4991, "0000fcffffffff89"),      # raw 0
    (64.51, 0, 0x91, 3, 0x0CFF4991, "fffafcfffffff376"),       # raw 0xFAFF, the largest valid
    ("Error", 2, 0x91, 9, 0x0CFF4991, "00fefefffffff983"),
    ("NotAvailable", 3, 0x91, 0, 0x0CFF4991, "fffffffffffff07b"),
]


@pytest.mark.parametrize("angle,state,source,counter,frame_id,payload", VECTORS)
def test_encode_vectors_and_decode_back(angle, state, source, counter, frame_id, payload):
    value = None if angle == "NotAvailable" else (angle if not isinstance(angle, str) else 0.0)
    frame = build_hitch_angle(DB, value, AngleState(state), source, counter)
    assert (frame.arbitration_id, bytes(frame.data).hex()) == (frame_id, payload)
    dec = DB.decode(frame)
    assert (dec.name, dec.pgn, dec.source, dec.priority) == ("HitchAngle", 0xFF49, source, 3)
    assert dec.signals["HitchAngleState"] == state
    assert dec.signals["HitchAngleCounter"] == counter
    if not isinstance(angle, str):
        assert dec.signals["HitchAngle"] == pytest.approx(angle, abs=1e-9)


def test_receiver_drops_a_bad_checksum_and_a_repeated_counter():
    rx = HitchAngleReceiver()
    f1 = build_hitch_angle(DB, 2.0, AngleState.FULLY_FUNCTIONAL, 0x91, counter=4)
    bad = bytearray(f1.data)
    bad[0] ^= 0x01                                   # one bit flipped on the wire
    rx.on_frame(_frame(bytes(bad)), 0.0)
    assert rx.latest is None and rx.rejected == {"bad checksum": 1}
    rx.on_frame(f1, 0.02)
    rx.on_frame(build_hitch_angle(DB, 2.5, AngleState.FULLY_FUNCTIONAL, 0x91, counter=4), 0.04)
    # the second frame repeats the sender's counter: a transmitter stuck on one frame
    assert rx.latest.t_s == 0.02 and rx.latest.angle_deg == pytest.approx(2.0)
    assert rx.rejected == {"bad checksum": 1, "repeated counter": 1} and rx.received == 1
    rx.on_frame(build_hitch_angle(DB, 2.5, AngleState.FULLY_FUNCTIONAL, 0x91, counter=5), 0.06)
    assert rx.latest.t_s == 0.06 and rx.latest.angle_deg == pytest.approx(2.5)
    # counters are per sender
    rx.on_frame(build_hitch_angle(DB, 1.0, AngleState.FULLY_FUNCTIONAL, 0x92, counter=5), 0.08)
    assert rx.latest.source == 0x92 and rx.received == 3


def test_message_is_proprietary_b_with_its_cycle_time_and_comments():
    msg = DB.message("HitchAngle")
    assert 0xFF00 <= DB.pgn("HitchAngle") <= 0xFFFF
    assert DB.pgn("HitchAngle") not in {db.pgn(m.name) for name in ("hitch", "canopy")
                                        for db in [dbc.load(name)] for m in db.messages}
    assert cycle_time_s() == msg.cycle_time / 1000.0 == 0.02
    for sig in msg.signals:
        assert sig.comment, sig.name
    assert "deg" in msg.get_signal_by_name("HitchAngle").comment
    assert angle_range_deg() == (-64.0, pytest.approx(64.51))


@given(st.floats(-64.0, 64.51))
def test_round_trip_is_within_half_a_bit(angle):
    frame = build_hitch_angle(DB, angle, AngleState.FULLY_FUNCTIONAL, 0x91)
    rx = HitchAngleReceiver()
    rx.on_frame(frame, 1.0)
    assert rx.latest.angle_deg == pytest.approx(angle, abs=RES_DEG / 2 + 1e-9)
    assert rx.latest.state is AngleState.FULLY_FUNCTIONAL and rx.latest.reason == ""


@pytest.mark.parametrize("angle,expect", [
    (None, "NotAvailable"), (float("nan"), "NotAvailable"), (float("inf"), "Error"),
    (64.51, 64.51), (64.512, "Error"), (-64.0, -64.0), (-64.002, "Error"), (1.0011, 1.002)])
def test_angle_signal_at_the_edges_of_the_range(angle, expect):
    got = angle_signal(angle)
    assert got == (pytest.approx(expect) if not isinstance(expect, str) else expect)


@pytest.mark.parametrize("raw,state,want_state,reason", [
    (0xFE00, 0, AngleState.ERROR, "error"),            # error range of the angle
    (0xFEFF, 0, AngleState.ERROR, "error"),
    (0xFF00, 0, AngleState.NOT_AVAILABLE, "not available"),
    (0xFFFF, 0, AngleState.NOT_AVAILABLE, "not available"),
    (0xFB00, 0, AngleState.ERROR, "reserved"),         # above 0xFAFF, below the error range
    (32000, 2, AngleState.ERROR, "error"),             # a valid angle, but the state says error
    (32000, 3, AngleState.NOT_AVAILABLE, "not available"),
])
def test_receiver_turns_error_and_not_available_into_no_angle(raw, state, want_state, reason):
    data = bytes([raw & 0xFF, raw >> 8, 0xFC | state, 0xFF, 0xFF, 0xFF, 0xF0])
    data += bytes([dbc.frame_checksum(data + b"\0", 0x91)])
    rx = HitchAngleReceiver()
    rx.on_frame(_frame(data), 2.5)
    m = rx.latest
    assert m.angle_deg is None and m.state is want_state and reason in m.reason
    assert (m.t_s, m.source, rx.received) == (2.5, 0x91, 1)


def test_receiver_keeps_a_degraded_angle_and_says_so():
    rx = HitchAngleReceiver()
    rx.on_frame(build_hitch_angle(DB, -3.0, AngleState.DEGRADED, 0x91), 0.0)
    assert rx.latest.angle_deg == pytest.approx(-3.0) and rx.latest.degraded


def test_builder_sends_error_and_not_available_states_with_their_angle_values():
    for state, raw_hi in ((AngleState.ERROR, 0xFE), (AngleState.NOT_AVAILABLE, 0xFF)):
        f = build_hitch_angle(DB, 4.0, state, 0x91)
        assert f.data[1] == raw_hi and f.data[2] & 3 == state
    f = build_hitch_angle(DB, 99.0, AngleState.FULLY_FUNCTIONAL, 0x91)   # beyond the range
    assert f.data[1] == 0xFE and f.data[2] & 3 == AngleState.ERROR
    f = build_hitch_angle(DB, None, AngleState.FULLY_FUNCTIONAL, 0x91)
    assert f.data[1] == 0xFF and f.data[2] & 3 == AngleState.NOT_AVAILABLE


def test_receiver_source_filters_and_malformed_frames():
    good = build_hitch_angle(DB, 2.0, AngleState.FULLY_FUNCTIONAL, 0x91)
    rx = HitchAngleReceiver(address=0x92)
    rx.on_frame(good, 0.0)
    assert rx.latest is None and rx.rejected == {"other address": 1}
    rx = HitchAngleReceiver(known_source=lambda sa: sa == 0x80)
    rx.on_frame(good, 0.0)
    assert rx.latest is None and rx.rejected == {"unknown source": 1}
    rx = HitchAngleReceiver()
    rx.on_frame(_frame(bytes(good.data[:7])), 0.0)
    rx.on_frame(_frame(bytes(good.data), source=0xFE), 0.0)      # the null address
    assert rx.latest is None and rx.rejected == {"wrong length": 1, "unknown source": 1}
    rx.on_frame(_frame(bytes(good.data), priority=6), 1.0)       # any priority
    assert rx.latest.angle_deg == pytest.approx(2.0) and rx.received == 1
    rx.on_frame(can.Message(arbitration_id=0x18FF4891, is_extended_id=True, data=good.data), 2.0)
    assert rx.latest.t_s == 1.0                                  # another PGN: not ours


def test_frame_ids_match_cantools_frame_id_pack():
    from cantools.j1939 import frame_id_pack

    for prio, src in ((3, 0x91), (6, 0x00), (0, 0xFD)):
        assert DB.frame_id("HitchAngle", src, prio) == frame_id_pack(prio, 0, 0, 0xFF, 0x49, src)


class _Node:
    """Just enough of a Node for the sensor: a claimed address and a transmit."""

    def __init__(self) -> None:
        self.address, self.claimed, self.sent = 0x91, True, []

    def transmit(self, frame, now):
        self.sent.append((now, frame))
        return True

    def add_app(self, app):
        pass


def test_sensor_sends_the_truth_plus_offset_and_noise_every_cycle_and_stops():
    node = _Node()
    angle = {"deg": 4.0}
    emu = HitchAngleSensorEmu(node, lambda: angle["deg"], rng=random.Random(1),
                              noise_deg=0.02, offset_deg=0.1)
    for i in range(1001):                     # 1 s on a 1 ms clock
        emu.tick(i / 1000.0)
    times = [t for t, _ in node.sent]
    n = round(1.0 / cycle_time_s()) + 1       # at 0 s, then every cycle up to 1 s
    assert len(times) == n and times[1] - times[0] == pytest.approx(cycle_time_s())
    rx = HitchAngleReceiver()
    got = []
    for t, f in node.sent:
        rx.on_frame(f, t)
        got.append(rx.latest.angle_deg)
    err = [g - 4.1 for g in got]
    assert abs(sum(err) / len(err)) < 0.01 and 0.01 < max(map(abs, err)) < 0.1
    emu.stopped = True
    for i in range(1001, 1200):
        emu.tick(i / 1000.0)
    assert len(node.sent) == n
    emu.stopped, emu.error = False, True
    emu.tick(1.2)
    assert len(node.sent) == n + 1
    rx.on_frame(node.sent[-1][1], 1.2)
    assert rx.latest.state is AngleState.ERROR and rx.latest.angle_deg is None


def test_encode_rejects_out_of_range_numbers_through_the_dbc():
    with pytest.raises(ProtocolError):
        DB.encode_data("HitchAngle", {"HitchAngle": 64.52, "HitchAngleState": 0})
