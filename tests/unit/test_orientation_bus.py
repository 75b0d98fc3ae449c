"""Orientation source ``bus``: a hitch angle sensor's HitchAngle gives the tool-bar's yaw while
it is fresh, carries an angle and lies within max_deg; the config knobs and their errors; and
the runtime's path from the bus to the compensation (virtual bus, fake clock)."""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

import numpy as np
import pytest

from ecu.build import build_ecu
from ecu.config import EcuConfig
from ecu.errors import ConfigError
from ecu.health import State
from ecu.isobus.hitch_angle import AngleState, HitchAngleMsg, cycle_time_s
from ecu.isobus.runner import BusRunner
from ecu.runtime import CapturedFrame, EcuRuntime
from ecu.sim.hitch_angle_sensor import HitchAngleSensorEmu
from ecu.vision.config import OrientationConfig, RowCameraConfig
from ecu.vision.orientation import RowOrientation, compensate_cm, make_row_orientation

CAM = RowCameraConfig(pivot_lateral_cm=38.0, pivot_forward_cm=-70.0)


def _orientation(**kw) -> RowOrientation:
    o = make_row_orientation(OrientationConfig(source="bus", **kw), CAM, CAM)
    assert isinstance(o, RowOrientation)
    return o


def _msg(angle: float | None, t_s: float, state: AngleState = AngleState.FULLY_FUNCTIONAL,
         reason: str = "") -> HitchAngleMsg:
    return HitchAngleMsg(angle, state, reason, 0x91, t_s)


@dataclass
class _Est:
    valid: bool = True
    offset_cm: float | None = 1.0


def test_fresh_angle_is_the_orientation_and_compensates():
    o = _orientation()
    s = o.observe_bus(_msg(4.0, 10.0), 10.01)
    assert s.valid and o.theta_deg() == 4.0
    assert o.health().state is State.OK
    got = o.correct("left", _Est())
    assert got.offset_cm == pytest.approx(compensate_cm(1.0, math.radians(4.0), CAM,
                                                        o.cfg.tool_forward_cm))
    assert o.applied == 1 and o.last_correction_cm["left"] != 0.0


def test_no_message_yet_is_not_valid_with_its_reason():
    o = _orientation()
    assert "no hitch angle message" in o.health().reason        # before any control step
    o.observe_bus(None, 0.5)
    h = o.health()
    assert o.theta_deg() is None and h.state is State.DEGRADED
    assert "no hitch angle message" in h.reason and "not compensated" in h.reason
    est = _Est()
    assert o.correct("left", est) is est and o.applied == 0


@pytest.mark.parametrize("timeout_s", [0.02, 0.06, 0.5])
def test_stale_at_just_beyond_the_timeout_and_valid_up_to_it(timeout_s):
    o = _orientation(bus_timeout_s=timeout_s)
    for age, valid in ((0.0, True), (timeout_s * 0.99, True), (timeout_s, True),
                       (timeout_s * 1.01 + 1e-6, False), (10.0, False)):
        o.observe_bus(_msg(2.0, 5.0), 5.0 + age)
        assert (o.theta_deg() is not None) is valid, age
    assert "stale" in o.health().reason and "no message for 10.00 s" in o.health().reason


@pytest.mark.parametrize("max_deg", [5.0, 20.0])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_angle_beyond_max_deg_is_not_valid(max_deg, sign):
    o = _orientation(max_deg=max_deg)
    for angle, valid in ((max_deg * 0.99, True), (max_deg, True), (max_deg + 0.01, False),
                         (40.0, False)):
        o.observe_bus(_msg(sign * angle, 1.0), 1.0)
        assert (o.theta_deg() is not None) is valid, angle
    assert "beyond" in o.health().reason and "max_deg" in o.health().reason


@pytest.mark.parametrize("state,reason", [(AngleState.ERROR, "hitch angle sensor error"),
                                          (AngleState.NOT_AVAILABLE, "hitch angle not available")])
def test_sensor_error_or_not_available_is_not_valid_and_recovers(state, reason):
    o = _orientation()
    o.observe_bus(_msg(3.0, 1.0), 1.0)
    assert o.theta_deg() == 3.0
    o.observe_bus(_msg(None, 1.02, state, reason), 1.02)
    assert o.theta_deg() is None and reason in o.health().reason
    est = _Est()
    assert o.correct("right", est) is est
    o.observe_bus(_msg(-2.5, 1.04), 1.05)                     # a good message again
    assert o.theta_deg() == -2.5 and o.health().state is State.OK
    assert o.correct("right", _Est()).offset_cm != 1.0


def test_degraded_sensor_still_compensates_but_says_so():
    o = _orientation()
    o.observe_bus(_msg(1.5, 0.0, AngleState.DEGRADED), 0.0)
    assert o.theta_deg() == 1.5
    h = o.health()
    assert h.state is State.DEGRADED and "degraded accuracy" in h.reason
    o.observe_bus(_msg(1.5, 0.02), 0.02)
    assert o.health().state is State.OK


def test_the_angle_at_the_frames_capture_time_is_interpolated_between_messages():
    o = _orientation()
    recent = [_msg(1.0, 1.00), _msg(2.0, 1.02), _msg(None, 1.04, AngleState.ERROR, "x"),
              _msg(4.0, 1.06)]
    for at_s, want in ((1.00, 1.0), (1.01, 1.5), (1.02, 2.0), (1.03, 2.5),  # over the error
                       (1.06, 4.0), (1.07, 4.0), (0.9, 4.0), (None, 4.0)):  # else the newest
        o.observe_bus(recent[-1], 1.07, at_s=at_s, recent=recent)
        assert o.theta_deg() == pytest.approx(want), at_s
    # validity is the newest message's: a stale one is not valid whatever came before it
    o.observe_bus(recent[-1], 1.2, at_s=1.01, recent=recent)
    assert o.theta_deg() is None and "stale" in o.health().reason
    # an interpolated angle beyond max_deg is not valid either
    o = _orientation(max_deg=5.0)
    o.observe_bus(_msg(4.0, 1.02), 1.02, at_s=0.99, recent=[_msg(6.0, 0.98), _msg(4.0, 1.02)])
    assert o.theta_deg() is None and "beyond" in o.health().reason


def test_other_sources_ignore_the_bus():
    o = make_row_orientation(OrientationConfig(source="row_cameras"), CAM, CAM)
    assert o.observe_bus(_msg(4.0, 0.0), 0.0) is None and o.theta_deg() is None


# ------------------------------------------------------------------ config
def test_bus_config_defaults_follow_the_dbc_cycle_time():
    cfg = EcuConfig.from_dict({"orientation": {"source": "bus"}}).orientation
    assert cfg.source == "bus" and cfg.bus_address == -1
    assert cfg.bus_timeout_s == pytest.approx(3 * cycle_time_s())
    lo = OrientationConfig.__dataclass_fields__["bus_timeout_s"].metadata["lo"]
    assert lo == pytest.approx(cycle_time_s())         # a timeout below one cycle is always stale


@pytest.mark.parametrize("key,value,message", [
    ("bus_address", 254, r"orientation.bus_address: expected -1..253, got 254"),
    ("bus_address", -2, r"orientation.bus_address: expected -1..253, got -2"),
    ("bus_timeout_s", 0.019, r"orientation.bus_timeout_s: expected 0.02..5 s, got 0.019"),
    ("bus_timeout_s", 6.0, r"orientation.bus_timeout_s: expected 0.02..5 s, got 6.0"),
    ("source", "can", r"orientation.source: expected one of none, row_cameras, ground_camera, "
                      r"bus, got 'can'"),
])
def test_bad_bus_config_values_name_field_value_and_range(key, value, message):
    with pytest.raises(ConfigError, match=message):
        EcuConfig.from_dict({"orientation": {"source": "bus", key: value}})


def test_bus_config_edges_are_accepted():
    for key, values in (("bus_address", (-1, 0, 253)), ("bus_timeout_s", (0.02, 5.0))):
        for v in values:
            got = EcuConfig.from_dict({"orientation": {key: v}}).orientation
            assert getattr(got, key) == v


def test_bus_source_needs_a_bus():
    cfg = EcuConfig.from_dict({"orientation": {"source": "bus"}})
    with pytest.raises(ConfigError, match="orientation.source: bus .* without a bus"):
        build_ecu(cfg, None)


# ------------------------------------------------------------------ runtime on a virtual bus
class _Camera:
    period_s = 0.04

    def __init__(self, seed: int) -> None:
        self.rng, self.seq, self.queue = np.random.default_rng(seed), 0, []
        self.times: list[float] = []

    def capture(self, t: float) -> None:
        self.times.append(t)
        self.seq += 1
        self.queue.append(CapturedFrame(self.rng.integers(40, 200, (24, 32, 3), np.uint8), t,
                                        self.seq))

    def grab(self, now: float):
        out, self.queue = self.queue, []
        return out


class _Detector:
    """A row 1 cm off in each camera, through the orientation's hook before 'fusion'."""

    def __init__(self) -> None:
        self.correct = None
        self.last: dict[str, float] = {}

    def estimate(self, left, right):
        ests = {k: _Est() for k in ("left", "right")}
        if self.correct is not None:
            ests = {k: self.correct(k, e) for k, e in ests.items()}
        self.last = {k: e.offset_cm for k, e in ests.items()}
        return dataclasses.replace(ests["left"], offset_cm=float(np.mean(list(self.last.values()))))


class _Rig:
    def __init__(self, bus_factory, **orientation) -> None:
        cfg = EcuConfig.from_dict({"orientation": {"source": "bus", **orientation}})
        self.t = 0.0
        self.cams = [_Camera(1), _Camera(2)]
        self.det = _Detector()
        self.bus = bus_factory()
        self.ecu = EcuRuntime(cfg, self.bus, left=self.cams[0], right=self.cams[1],
                              detector=self.det, clock=lambda: self.t, rng=random.Random(3))
        self.angle = 3.0              # deg, or a function of the time
        self.sensor_bus = bus_factory()
        self.runner = BusRunner(self.sensor_bus, clock=lambda: self.t)
        self.sensor = HitchAngleSensorEmu.on_bus(self.runner.send, self.true_angle,
                                                 rng=random.Random(4))
        self.runner.add(self.sensor.node)
        self.sensor.node.start(0.0)

    def true_angle(self) -> float:
        return self.angle(self.t) if callable(self.angle) else self.angle

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + 0.005, 6)
            if round(self.t / 0.04, 6) % 1 == 0:
                for c in self.cams:
                    c.capture(self.t)
            self.ecu.step(self.t)
            self.runner.pump()

    def orientation_health(self):
        return self.ecu.health()["orientation"]

    def close(self) -> None:
        self.ecu.shutdown(self.t)
        self.ecu.close()
        self.bus.shutdown()
        self.sensor_bus.shutdown()


def test_runtime_compensates_with_the_sensor_and_degrades_while_it_is_stopped(bus_factory):
    r = _Rig(bus_factory)
    try:
        r.run(1.5)                                 # both claimed, angles flowing
        assert r.ecu.orientation.theta_deg() == pytest.approx(3.0, abs=0.001)
        assert r.orientation_health().state is State.OK
        assert r.det.last["left"] != 1.0            # compensated before fusion
        r.angle = -4.0
        r.run(0.1)
        assert r.ecu.orientation.theta_deg() == pytest.approx(-4.0, abs=0.001)
        # a swinging hitch: the angle at the capture time of the frames each step used (the
        # sensor reads at the end of a 5 ms step, the ECU stamps it when it arrives)
        o, seen = r.ecu.orientation, []
        observe = o.observe_bus

        def spy(msg, now, at_s=None, recent=()):
            out = observe(msg, now, at_s, recent)
            seen.append((now, at_s, out.theta_deg))
            return out

        o.observe_bus = spy
        t0 = r.t
        r.angle = lambda t: -4.0 + 10.0 * max(0.0, t - t0)
        r.run(0.5)
        captured = {t for c in r.cams for t in c.times}
        assert len(seen) >= 7
        for now, at_s, th in seen:
            assert at_s in captured and 0 <= now - at_s <= 0.1
            assert th == pytest.approx(r.angle(at_s - 0.005), abs=0.003)
        assert max(abs(th - r.angle(now)) for now, _, th in seen) > 0.1   # not the newest
        o.observe_bus = observe
        r.angle = -4.0
        r.run(0.1)
        r.sensor.stopped = True
        r.run(0.2)
        h = r.orientation_health()
        assert h.state is State.DEGRADED and "stale" in h.reason
        assert r.det.last == {"left": 1.0, "right": 1.0}     # no compensation
        r.sensor.stopped = False
        r.run(0.2)
        assert r.orientation_health().state is State.OK
        r.sensor.error = True
        r.run(0.1)
        assert "hitch angle sensor error" in r.orientation_health().reason
        r.sensor.error = False
        r.run(0.1)
        assert r.orientation_health().state is State.OK
        states = [(e.component, e.state) for e in r.ecu.events if e.component == "orientation"]
        assert states[-4:] == [("orientation", "degraded"), ("orientation", "ok")] * 2
        stats = r.ecu.stats()["hitch_angle"]
        assert stats["received"] > 50 and stats["source"] == r.sensor.node.address
    finally:
        r.close()


def test_runtime_takes_only_the_configured_address(bus_factory):
    r = _Rig(bus_factory, bus_address=0x20)
    try:
        r.run(1.0)
        assert r.ecu.orientation.theta_deg() is None
        assert r.ecu.stats()["hitch_angle"]["rejected"]["other address"] > 10
    finally:
        r.close()
