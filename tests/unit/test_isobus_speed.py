"""Ground-based speed out (limits, n/a, error, staleness, distance wrap) and speed receivers."""

from __future__ import annotations

import math
import random

import pytest

from ecu import dbc
from ecu.isobus.config import NameConfig
from ecu.isobus.name import Name
from ecu.isobus.node import Node
from ecu.isobus.speed import (DISTANCE_WRAP_MM, DistanceCounter, GnssSpeedReceiver,
                              GroundSpeedSender, WheelSpeedReceiver, build_ground_speed,
                              wheel_slip)
from ecu.isobus.states import Direction, Range, classify_raw

DB = dbc.load("isobus")


def raw(frame, sig):
    return dbc.raw_value(DB, "GroundBasedSpeedAndDistance", sig, frame)


@pytest.mark.parametrize("speed,expect_raw", [
    (0.0, 0), (0.001, 1), (1.2345, 1234), (64.254, 64254), (64.255, 0xFAFF),
    (64.2551, 0xFE00), (64.256, 0xFE00), (100.0, 0xFE00), (-0.5, 0xFE00), (math.inf, 0xFE00),
    (math.nan, 0xFFFF), (None, 0xFFFF)])
def test_speed_encoding_limits(speed, expect_raw):
    f = build_ground_speed(DB, speed, 0.0, Direction.FORWARD, 0x80)
    assert raw(f, "GroundBasedSpeed") == expect_raw


def test_fault_sends_error_values_and_direction_error():
    f = build_ground_speed(DB, 2.0, 5.0, Direction.FORWARD, 0x80, fault=True)
    assert raw(f, "GroundBasedSpeed") == 0xFE00
    assert raw(f, "GroundBasedDirection") == 2
    assert bytes(f.data)[6] == 0xFF and bytes(f.data)[7] >> 2 == 0x3F  # reserved bits are 1


def test_distance_counter_wraps_to_zero_after_max():
    d = DistanceCounter(4211081.214)
    assert d.metres == pytest.approx(4211081.214)
    d.add(0.001)
    assert d.metres == pytest.approx(4211081.215)
    d.add(0.001)
    assert d.metres == 0.0
    d.add(0.0105)
    assert d.metres == pytest.approx(0.010)
    assert DISTANCE_WRAP_MM == 0xFB000000


def test_distance_at_max_encodes():
    f = build_ground_speed(DB, 1.0, 4211081.215, Direction.FORWARD, 0x80)
    assert raw(f, "GroundBasedDistance") == 0xFAFFFFFF


def claimed_node(out):
    node = Node(Name.from_config(NameConfig()), 128, lambda f, now: out.append(f),
                random.Random(0))
    node.start(0.0)
    t = 0.0
    while not node.claimed:
        t += 0.01
        node.tick(t)
    return node, t


def gbsd(out):
    return [(f.timestamp, DB.decode(f)) for f in out
            if DB.decode(f).name == "GroundBasedSpeedAndDistance"]


def test_sender_period_distance_and_staleness():
    out: list = []
    node, t = claimed_node(out)
    s = GroundSpeedSender(node)
    node.add_app(s)
    step = 0.004
    t0 = t
    while t < 10.0:
        t = round(t + step, 6)
        s.update(2.0, Direction.FORWARD, valid=True, now=t)
        node.tick(t)
    frames = gbsd(out)
    periods = [b[0] - a[0] for a, b in zip(frames, frames[1:])]
    assert sum(periods) / len(periods) == pytest.approx(0.1, abs=0.001)
    assert max(abs(p - 0.1) for p in periods) <= step + 1e-9
    last_t, last = frames[-1]
    assert last.signals["GroundBasedSpeed"] == pytest.approx(2.0)
    assert last.signals["GroundBasedDistance"] == pytest.approx(2.0 * (last_t - t0), abs=0.01)
    assert last.signals["GroundBasedDirection"] == Direction.FORWARD
    # updates stop: valid until 300 ms, then not available
    t_last_update = t
    n0 = len(out)
    while t < t_last_update + 1.0:
        t = round(t + step, 6)
        node.tick(t)
    after = [(ft, d) for ft, d in gbsd(out[n0:])]
    for ft, d in after:
        r = dbc.raw_value(DB, "GroundBasedSpeedAndDistance", "GroundBasedSpeed",
                          DB.encode(d.name, d.signals, source=128))
        if ft - t_last_update > 0.3:
            assert r == 0xFFFF and d.signals["GroundBasedDirection"] == Direction.NOT_AVAILABLE
        else:
            assert d.signals["GroundBasedSpeed"] == pytest.approx(2.0)
    assert any(ft - t_last_update > 0.3 for ft, _ in after)


def test_sender_not_valid_and_fault():
    out: list = []
    node, t = claimed_node(out)
    s = GroundSpeedSender(node, machine_selected_speed=True)
    s.update(1.0, valid=False, now=t)
    f = s.frame(t)
    assert raw(f, "GroundBasedSpeed") == 0xFFFF
    s.update(1.0, fault=True, now=t)
    assert raw(s.frame(t), "GroundBasedSpeed") == 0xFE00
    s.update(1.0, now=t)
    m = DB.decode(s.mss_frame(t))
    assert m.signals["SpeedSource"] == 1 and m.signals["MachineSelectedSpeed"] == pytest.approx(1)


def test_negative_speed_means_reverse():
    out: list = []
    node, t = claimed_node(out)
    s = GroundSpeedSender(node)
    s.update(-1.5, Direction.FORWARD, now=t)
    d = DB.decode(s.frame(t))
    assert d.signals["GroundBasedSpeed"] == pytest.approx(1.5)
    assert d.signals["GroundBasedDirection"] == Direction.REVERSE


def test_sender_silent_until_claimed_and_answers_requests():
    out: list = []
    node = Node(Name.from_config(NameConfig()), 128, lambda f, now: out.append(f),
                random.Random(0))
    s = GroundSpeedSender(node)
    node.add_app(s)
    node.start(0.0)
    t = 0.0
    while not node.claimed:
        s.update(1.0, now=t)
        node.tick(t)
        if not node.claimed:
            assert not gbsd(out)
        t += 0.01
    req = DB.encode("Request", {"RequestedPGN": 65097}, source=0xF0, destination=128)
    n0 = len(out)
    node.on_frame(req, t)
    assert [d.name for _, d in gbsd(out[n0:])] == ["GroundBasedSpeedAndDistance"]


# ---------------------------------------------------------------- receivers
def wbsd(speed, source=0xF0, direction=1):
    return DB.encode("WheelBasedSpeedAndDistance", {
        "WheelBasedSpeed": speed, "WheelBasedDistance": 0.0, "MaxTimeOfTractorPower": 0,
        "WheelBasedDirection": direction, "KeySwitchState": 1, "ImplementStartStopPermitted": 1,
        "OperatorDirectionReversed": 0}, source=source)


def test_wheel_receiver_valid_stale_and_not_available():
    r = WheelSpeedReceiver()
    assert not r.reading(0.0).valid
    r.on_frame(wbsd(2.2), 1.0)
    rd = r.reading(1.3)
    assert rd.valid and rd.speed_mps == pytest.approx(2.2) and rd.direction is Direction.FORWARD
    assert not r.reading(1.3002).valid
    r.on_frame(wbsd("NotAvailable"), 2.0)
    assert not r.reading(2.0).valid


@pytest.mark.parametrize("mutate,why", [
    (lambda f: setattr(f, "data", f.data[:6]), "wrong length"),
    (lambda f: f.data.__setitem__(1, 0xFE), "error value"),
    (lambda f: f.data.__setitem__(1, 0xFB), "error value"),
    (lambda f: setattr(f, "arbitration_id", (f.arbitration_id & ~0xFF) | 0xFE), "unknown source"),
    (lambda f: setattr(f, "arbitration_id", (f.arbitration_id & ~0xFF) | 0x33), "unknown source"),
])
def test_malformed_wheel_frames_are_counted_and_ignored(mutate, why):
    r = WheelSpeedReceiver(known_source=lambda sa: sa == 0xF0)
    r.on_frame(wbsd(2.0), 0.0)
    bad = wbsd(5.0)
    mutate(bad)
    bad.dlc = len(bad.data)
    r.on_frame(bad, 0.1)
    assert r.rejected == {why: 1} and r.malformed == 1
    assert r.reading(0.1).speed_mps == pytest.approx(2.0)


def test_gnss_receiver():
    r = GnssSpeedReceiver()
    f = DB.encode("CogSogRapidUpdate", {"SequenceId": 1, "CogReference": 0,
                                        "CourseOverGround": 0.0, "SpeedOverGround": 3.21},
                  source=0x1C)
    r.on_frame(f, 5.0)
    assert r.reading(5.25).speed_mps == pytest.approx(3.21) and r.reading(5.25).source == 0x1C
    assert not r.reading(5.31).valid


def test_receiver_attached_to_node_only_accepts_claimed_sources():
    out: list = []
    node, t = claimed_node(out)
    r = WheelSpeedReceiver()
    r.attach(node)
    node.on_frame(wbsd(2.0), t)
    assert r.rejected == {"unknown source": 1}
    tractor = Name(identity_number=5, manufacturer_code=1407, device_class=1, industry_group=2)
    sig = DB.message("AddressClaimed").decode(tractor.to_bytes(), scaling=False, decode_choices=False)
    node.on_frame(DB.encode("AddressClaimed", sig, source=0xF0), t)
    node.on_frame(wbsd(2.0), t)
    assert r.reading(t).valid


def test_wheel_slip():
    assert wheel_slip(1.8, 2.0) == pytest.approx(0.1)
    assert wheel_slip(None, 2.0) is None
    assert wheel_slip(1.0, 0.05) is None
    r = WheelSpeedReceiver()
    r.on_frame(wbsd(2.0), 0.0)
    assert wheel_slip(1.9, r.reading(0.1)) == pytest.approx(0.05)
    assert wheel_slip(1.9, r.reading(0.5)) is None


@pytest.mark.parametrize("raw_value,bits,expect", [
    (0, 2, Range.VALID), (1, 2, Range.VALID), (2, 2, Range.ERROR), (3, 2, Range.NOT_AVAILABLE),
    (250, 8, Range.VALID), (251, 8, Range.RESERVED), (254, 8, Range.ERROR),
    (255, 8, Range.NOT_AVAILABLE), (0xFAFF, 16, Range.VALID), (0xFB00, 16, Range.RESERVED),
    (0xFE00, 16, Range.ERROR), (0xFEFF, 16, Range.ERROR), (0xFF00, 16, Range.NOT_AVAILABLE),
    (0xFAFFFFFF, 32, Range.VALID), (0xFE000000, 32, Range.ERROR),
    (0xFFFFFFFF, 32, Range.NOT_AVAILABLE)])
def test_classify_raw(raw_value, bits, expect):
    assert classify_raw(raw_value, bits) is expect
