"""EcuRuntime health logic with fake sources and outputs on a fake clock.

Each fault: the degraded state and its reason, what goes out (ground-based speed "not
available" on the bus, hitch at neutral, PID frozen) and the recovery when the cause goes away.
The threaded camera grabber is tested with a fake capture (a real thread, synchronised by
conditions; the health logic only sees the fake clock).
"""

from __future__ import annotations

import random
import threading
from dataclasses import dataclass

import can
import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.dbc import load
from ecu.errors import SourceError
from ecu.health import State
from ecu.runtime import (CLAIM_RETRY_S, CapturedFrame, EcuRuntime, ErrorInjectingBus,
                         ThreadedCamera)

DT = 0.01          # runtime step (s)
FPS = 25.0
DB = load("isobus")
NA_SPEED = 64.255  # the largest valid GroundBasedSpeed; above it = not available / error


# ---------------------------------------------------------------------------- fakes
class FakeCamera:
    """Frames on demand: ``mode`` picks what the next frames look like."""

    def __init__(self, seed: int) -> None:
        self.period_s = 1.0 / FPS
        self.rng = np.random.default_rng(seed)
        self.mode = "ok"          # ok | dead | frozen | black | saturated
        self._queue: list[CapturedFrame] = []
        self._seq = 0
        self._frozen: np.ndarray | None = None

    def capture(self, t: float) -> None:
        if self.mode == "dead":
            return
        if self.mode == "frozen" and self._frozen is not None:
            img = self._frozen
        elif self.mode == "black":
            img = np.zeros((48, 64, 3), np.uint8)
        elif self.mode == "saturated":
            img = np.full((48, 64, 3), 255, np.uint8)
        else:
            img = self.rng.integers(40, 200, (48, 64, 3), dtype=np.uint8)
        self._frozen = img
        self._seq += 1
        self._queue.append(CapturedFrame(img, t, self._seq))

    def grab(self, now: float) -> list[CapturedFrame]:
        if self.mode == "dead":
            raise SourceError("camera not responding (fake)")
        out, self._queue = self._queue, []
        return out


@dataclass
class _Est:
    valid: bool
    offset_cm: float | None
    case: None = None
    reason: str = ""


class FakeDetector:
    """Row offset 1.0 cm from any frame unless ``row_lost``."""

    def __init__(self) -> None:
        self.row_lost = False
        self.reason = ""

    def estimate(self, left, right) -> _Est:
        if self.row_lost:
            return _Est(False, None, reason=self.reason)
        return _Est(True, 1.0)


@dataclass
class _Sample:
    speed_mps: float
    valid: bool = True
    fault: bool = False


class FakeTracker:
    def update(self, frame, t_s) -> _Sample:
        return _Sample(1.7)


class FakeHitch:
    """Records what the runtime asks for (neutral / command); a digital output on the CAN bus
    that needs our claimed address (as the J1939 hitch)."""

    unit = "%"
    needs_address = True
    on_bus = True

    def __init__(self) -> None:
        self.neutral_reasons: list[str] = []
        self.commands: list[float] = []
        self.at_neutral = True

    def command(self, u: float, now: float) -> float:
        self.commands.append(u)
        self.at_neutral = False
        return u

    def neutral(self, now: float, reason: str) -> None:
        self.neutral_reasons.append(reason)
        self.at_neutral = True

    def tick(self, now: float) -> None:
        pass

    def health(self, now: float):
        from ecu.health import Health

        return Health.good()


class Rig:
    """A runtime on a fake clock with fake cameras, detector, tracker and hitch; ``spy`` sees
    the bus."""

    def __init__(self, bus_factory, output: str = "j1939", hitch=None, hitch_port=None,
                 self_configurable: bool = True, wrap_bus: bool = True,
                 ground: dict | None = None, **isobus: int) -> None:
        cfg = EcuConfig()
        cfg = cfg.replace(hitch=cfg.hitch.replace(output=output),
                          ground=cfg.ground.replace(**(ground or {})),
                          isobus=cfg.isobus.replace(name=cfg.isobus.name.replace(
                              self_configurable=self_configurable), **isobus))
        self.raw = bus_factory()
        self.spy = bus_factory()
        self.bus = ErrorInjectingBus(self.raw) if wrap_bus else self.raw
        self.t = 0.0
        self.cams = {k: FakeCamera(i) for i, k in enumerate(("left", "right", "ground"))}
        self.detector = FakeDetector()
        self.hitch = FakeHitch() if hitch is None else hitch
        self.ecu = EcuRuntime(cfg, self.bus, left=self.cams["left"], right=self.cams["right"],
                              ground=self.cams["ground"], hitch=self.hitch,
                              hitch_port=hitch_port, tracker=FakeTracker(),
                              detector=self.detector, clock=lambda: self.t,
                              rng=random.Random(3))
        self._next_frame = 0.0

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + DT, 6)
            if self.t + 1e-9 >= self._next_frame:
                for c in self.cams.values():
                    c.capture(self.t)
                self._next_frame += 1.0 / FPS
            self.ecu.step(self.t)

    def health(self, key: str):
        return self.ecu.health()[key]

    def speeds(self) -> list[float]:
        """GroundBasedSpeed values broadcast since the last call."""
        out = []
        while (m := self.spy.recv(0)) is not None:
            d = DB.decode(m)
            if d is not None and d.name == "GroundBasedSpeedAndDistance":
                out.append(d.signals["GroundBasedSpeed"])
        return out

    def close(self) -> None:
        self.ecu.shutdown(self.t)
        self.ecu.close()
        self.bus.shutdown()
        self.raw.shutdown()
        self.spy.shutdown()


@pytest.fixture
def rig(bus_factory):
    r = Rig(bus_factory)
    r.run(1.0)                      # address claimed, cameras streaming
    assert r.ecu.node.claimed
    assert all(h.state is State.OK for h in r.ecu.health().values()), r.ecu.health()
    r.speeds()
    yield r
    r.close()


def _assert_all_ok(r: Rig) -> None:
    bad = {k: h for k, h in r.ecu.health().items() if h.state is not State.OK}
    assert not bad, bad


# ---------------------------------------------------------------------------- cameras
@pytest.mark.parametrize("cam,mode,component,state,reason", [
    ("left", "dead", "left_camera", State.FAILED, "camera error"),
    ("left", "frozen", "left_camera", State.DEGRADED, "frozen"),
    ("right", "black", "right_camera", State.DEGRADED, "black frame"),
    ("right", "saturated", "right_camera", State.DEGRADED, "saturated"),
])
def test_row_camera_fault_degrades_and_recovers(rig, cam, mode, component, state, reason):
    rig.cams[cam].mode = mode
    rig.run(0.5)
    h = rig.health(component)
    assert h.state is state and reason in h.reason, h
    # the other camera still sees the row: the PID keeps running, the hitch is commanded
    assert rig.health("row").state is State.OK
    assert not rig.ecu.pid.frozen and not rig.hitch.at_neutral
    rig.cams[cam].mode = "ok"
    rig.run(0.3)
    _assert_all_ok(rig)


def test_both_row_cameras_black_freeze_pid_then_neutral(rig):
    rig.cams["left"].mode = rig.cams["right"].mode = "black"
    rig.run(0.2)
    assert rig.health("row").state is State.DEGRADED
    assert rig.ecu.pid.frozen
    assert not rig.hitch.at_neutral             # held for less than ROW_LOST_NEUTRAL_S
    rig.run(0.5)
    assert rig.hitch.at_neutral and rig.hitch.neutral_reasons[-1] == "no row frames"
    assert rig.health("hitch").state is State.DEGRADED
    rig.cams["left"].mode = rig.cams["right"].mode = "ok"
    n = len(rig.hitch.commands)
    rig.run(0.3)
    assert not rig.ecu.pid.frozen and len(rig.hitch.commands) > n
    _assert_all_ok(rig)


def test_lost_row_freezes_pid_and_sends_hitch_to_neutral(rig):
    rig.detector.row_lost = True
    rig.run(0.3)
    assert rig.health("row").state is State.DEGRADED and rig.health("row").reason == "row lost"
    assert rig.ecu.pid.frozen and not rig.hitch.at_neutral
    rig.run(0.3)                                # > ROW_LOST_NEUTRAL_S in all
    assert rig.hitch.at_neutral and rig.hitch.neutral_reasons[-1] == "row lost"
    h = rig.health("hitch")
    assert h.state is State.DEGRADED and "neutral: row lost" in h.reason
    rig.detector.row_lost = False
    rig.run(0.2)
    assert not rig.ecu.pid.frozen and not rig.hitch.at_neutral
    _assert_all_ok(rig)


def test_no_plant_in_view_is_named_in_the_row_health(rig):
    """A frame with no plant is reported as such, not as a silent loss."""
    from ecu.vision.rows import NO_PLANT

    rig.detector.row_lost, rig.detector.reason = True, NO_PLANT
    rig.run(0.3)
    assert rig.health("row").reason == "row lost: no plant in view"
    rig.run(0.3)
    assert rig.hitch.at_neutral and rig.hitch.neutral_reasons[-1] == "row lost: no plant in view"
    rig.detector.row_lost = False
    rig.run(0.2)
    _assert_all_ok(rig)


@pytest.mark.parametrize("mode,state,reason", [
    ("dead", State.FAILED, "camera error"),
    ("frozen", State.DEGRADED, "frozen"),
    ("black", State.DEGRADED, "black"),
    ("saturated", State.DEGRADED, "saturated"),
])
def test_ground_camera_fault_sends_speed_not_available(rig, mode, state, reason):
    assert all(abs(v - 1.7) < 1e-9 for v in rig.speeds())
    rig.cams["ground"].mode = mode
    rig.run(0.5)                               # > the sender's 300 ms stale limit
    h = rig.health("ground_speed")
    assert h.state is state and reason in h.reason, h
    sent = rig.speeds()
    assert sent and sent[-1] > NA_SPEED        # "not available" on the bus
    # the row side is not affected
    assert rig.health("row").state is State.OK and not rig.hitch.at_neutral
    rig.cams["ground"].mode = "ok"
    rig.run(0.4)
    _assert_all_ok(rig)
    sent = rig.speeds()
    assert sent and abs(sent[-1] - 1.7) < 1e-9


def test_camera_that_stops_delivering_goes_stale_then_dead(rig):
    """No exception, just no new frames (a hung driver): stale -> degraded, later failed."""
    cam = rig.cams["left"]
    cam.capture = lambda t: None
    rig.run(0.3)
    h = rig.health("left_camera")
    assert h.state is State.DEGRADED and "stale frames" in h.reason, h
    rig.run(1.0)
    h = rig.health("left_camera")
    assert h.state is State.FAILED and "dead camera" in h.reason, h
    del cam.capture                               # back to the class method
    rig.run(0.2)
    assert rig.health("left_camera").state is State.OK


# ---------------------------------------------------------------------------- bus
def test_bus_off_is_flagged_and_recovers(rig):
    rig.bus.bus_off = True
    rig.run(0.5)
    h = rig.health("bus")
    assert h.state is State.FAILED and "bus-off" in h.reason
    assert rig.speeds() == []                   # nothing goes out while bus-off
    rig.bus.bus_off = False
    rig.run(1.5)                                # BUS_ERROR_HOLD_S after the last error
    assert rig.health("bus").state is State.OK
    sent = rig.speeds()
    assert sent and abs(sent[-1] - 1.7) < 1e-9
    assert rig.ecu.errors == 0


def test_send_errors_are_flagged_and_recover(rig):
    rig.bus.fail_sends = True
    rig.run(0.3)
    h = rig.health("bus")
    assert h.state is State.FAILED and "send failed" in h.reason, h
    rig.bus.fail_sends = False
    rig.run(1.5)
    assert rig.health("bus").state is State.OK
    assert rig.speeds()
    assert rig.ecu.errors == 0


# ---------------------------------------------------------------------------- serial
def test_serial_unplug_fails_the_hitch_and_recovers(bus_factory):
    import serial

    from ecu.sim.firmware_emu import FakeSerialPort, FirmwareEmu

    fw = FirmwareEmu()
    clock = {"t": 0.0}
    port = FakeSerialPort(fw, clock=lambda: clock["t"])

    def opener():
        if port.unplugged:
            raise serial.SerialException("no such device (fake unplug)")
        port.is_open = True
        port.reset_input_buffer()
        return port

    r = Rig(bus_factory, output="pwm", hitch="pwm", hitch_port=opener)
    try:
        def run(s):
            end = r.t + s
            while r.t < end - 1e-9:
                r.run(DT)
                clock["t"] = r.t
                fw.tick(r.t)

        run(1.0)
        assert r.health("hitch").state is State.OK
        out = r.ecu.hitch
        assert not out.in_neutral and r.ecu.hitch is not None
        port.unplug()
        run(0.5)
        h = r.health("hitch")
        assert h.state is State.FAILED and "serial" in h.reason, h
        assert fw.duty == fw.neutral                 # the firmware's own watchdog
        # speed over the bus is not affected by the hitch link
        assert r.health("ground_speed").state is State.OK and r.speeds()
        port.unplugged = False
        run(1.5)                                     # reconnect_s 1 s + $CFG handshake
        assert r.health("hitch").state is State.OK
        assert out.link.up
        assert r.ecu.errors == 0
    finally:
        r.close()


# ---------------------------------------------------------------------------- address claim
def _rogue(bus_factory, address: int, t: float):
    """A node with a lower (better) NAME that is not self-configurable, on our address."""
    from ecu.isobus.name import Name
    from ecu.isobus.node import Node
    from ecu.isobus.runner import BusRunner

    bus = bus_factory()
    clock = {"t": t}
    runner = BusRunner(bus, clock=lambda: clock["t"])
    node = Node(Name(identity_number=0, manufacturer_code=0, ecu_instance=0,
                     function_instance=0, function=0, device_class=0, device_class_instance=0,
                     industry_group=2, self_configurable=False),
                address, runner.send, rng=random.Random(1), heartbeat=False, label="rogue")
    runner.add(node)
    node.start(t)
    return bus, runner, node, clock


def _run_with(r: Rig, rogue, seconds: float) -> None:
    end = r.t + seconds
    while r.t < end - 1e-9:
        r.run(DT)
        if rogue is not None:
            rogue[3]["t"] = r.t
            rogue[1].pump()


def _run_until(r: Rig, rogue, pred, max_s: float) -> float:
    """Step until ``pred()`` (at most ``max_s`` fake seconds); returns the time it took."""
    t0 = r.t
    while not pred():
        assert r.t - t0 < max_s, "condition not reached"
        _run_with(r, rogue, DT)
    return r.t - t0


def test_address_claim_lost_neutral_and_retry_after_5_s(bus_factory):
    from ecu.isobus.node import ClaimState

    r = Rig(bus_factory, output="j1939", self_configurable=False)
    rogue = None
    try:
        _run_with(r, None, 1.0)
        assert r.ecu.node.claimed and not r.hitch.at_neutral
        addr = r.ecu.node.address
        rogue = _rogue(bus_factory, addr, r.t)
        _run_until(r, rogue, lambda: rogue[2].claimed, 1.0)
        _run_with(r, rogue, 0.1)
        assert r.ecu.node.state is ClaimState.CANNOT_CLAIM
        h = r.health("network")
        assert h.state is State.FAILED and "cannot claim" in h.reason
        assert r.hitch.at_neutral and r.hitch.neutral_reasons[-1] == "no address claimed"
        r.speeds()
        _run_with(r, rogue, 1.0)
        assert r.speeds() == []                      # no address: no speed from us
        # the rogue is still there at the first retry: cannot claim again, table refilled
        _run_with(r, rogue, CLAIM_RETRY_S)
        assert r.ecu.claim_retries == 1
        assert r.ecu.node.state is ClaimState.CANNOT_CLAIM
        assert addr in r.ecu.node.address_table
        # the rogue leaves without a word; its entry is stale until the next retry clears it
        rogue[0].shutdown()
        _run_with(r, None, CLAIM_RETRY_S + 1.0)
        assert r.ecu.claim_retries == 2
        assert r.ecu.node.claimed and r.ecu.node.address == addr
        assert r.health("network").state is State.OK
        assert not r.hitch.at_neutral
        assert r.speeds()
        assert r.ecu.errors == 0
    finally:
        if rogue is not None:
            rogue[0].shutdown()
        r.close()


def test_self_configurable_node_moves_to_another_address(bus_factory):
    r = Rig(bus_factory, output="j1939", self_configurable=True)
    try:
        _run_with(r, None, 1.0)
        addr = r.ecu.node.address
        rogue = _rogue(bus_factory, addr, r.t)
        _run_until(r, rogue, lambda: not r.ecu.node.claimed, 1.0)
        _run_with(r, rogue, DT)
        assert r.health("network").state is not State.OK
        took = _run_until(r, rogue, lambda: r.ecu.node.claimed, 1.0)
        assert took < CLAIM_RETRY_S and r.ecu.node.address != addr
        _run_with(r, rogue, 0.1)
        assert r.health("network").state is State.OK and not r.hitch.at_neutral
        assert r.ecu.claim_retries == 0
        rogue[0].shutdown()
    finally:
        r.close()


# ---------------------------------------------------------------------------- threaded camera
class FakeCapture:
    """A capture whose ``read`` blocks until the test releases a frame (``give``)."""

    def __init__(self) -> None:
        self._sem = threading.Semaphore(0)
        self.t = 0.0
        self.fail: Exception | None = None
        self.closed = False
        self.n = 0

    def give(self, n: int = 1) -> None:
        for _ in range(n):
            self._sem.release()

    def read(self):
        self._sem.acquire()
        if self.fail is not None:
            raise self.fail
        self.n += 1
        img = np.random.default_rng(self.n).integers(40, 200, (48, 64, 3), dtype=np.uint8)
        img[0, 0, 0] = self.n
        return img, self.t + self.n * 0.04

    def close(self) -> None:
        self.closed = True
        self.give(10)


def test_threaded_camera_never_blocks_and_keeps_the_latest_frame():
    cap = FakeCapture()
    cam = ThreadedCamera(cap, 0.04, "fake")
    try:
        assert cam.grab(0.0) == []                   # read() is blocked: grab returns at once
        cap.give(3)
        assert cam.wait_for(3)
        got = cam.grab(0.2)
        assert len(got) == 1 and got[0].seq == 3     # only the latest, with its capture time
        assert got[0].t_s == pytest.approx(0.12) and int(got[0].image[0, 0, 0]) == 3
        assert cam.grab(0.2) == []                   # not given twice
    finally:
        cam.close(timeout_s=0.0)   # read() is blocked; closing the source releases it
    assert cap.closed


def test_threaded_camera_read_error_becomes_source_error():
    cap = FakeCapture()
    cam = ThreadedCamera(cap, 0.04, "fake")
    try:
        cap.fail = OSError("device unplugged")
        cap.give()
        cam.wait_for(1)
        with pytest.raises(SourceError, match="fake: read failed: OSError: device unplugged"):
            cam.grab(0.1)
    finally:
        cam.close(timeout_s=0.0)   # read() is blocked; closing the source releases it


def test_runtime_with_a_hanging_threaded_camera_degrades_then_recovers(bus_factory):
    """A camera whose read hangs: the loop keeps stepping, the camera goes stale/dead, the
    other camera keeps the PID running; frames again -> ok."""
    cap = FakeCapture()
    cam = ThreadedCamera(cap, 0.04, "left")
    cfg = EcuConfig()
    right = FakeCamera(5)
    det = FakeDetector()
    hitch = FakeHitch()
    t = {"t": 0.0}
    ecu = EcuRuntime(cfg, None, left=cam, right=right, hitch=hitch, detector=det,
                     clock=lambda: t["t"])
    try:
        def run(seconds, frames_left):
            end = t["t"] + seconds
            k = 0
            while t["t"] < end - 1e-9:
                t["t"] = round(t["t"] + 0.04, 6)
                right.capture(t["t"])
                if frames_left:
                    cap.t = t["t"] - cap.n * 0.04 - 0.04   # next capture stamped "now"
                    k += 1
                    cap.give()
                    assert cam.wait_for(cam.seq + 1)
                ecu.step(t["t"])

        run(0.4, True)
        assert ecu.health()["left_camera"].state is State.OK
        run(0.4, False)                              # read() hangs
        assert ecu.health()["left_camera"].state is State.DEGRADED
        assert "stale" in ecu.health()["left_camera"].reason
        run(1.0, False)
        assert ecu.health()["left_camera"].state is State.FAILED
        assert ecu.health()["row"].state is State.OK and not ecu.pid.frozen
        run(0.3, True)
        assert ecu.health()["left_camera"].state is State.OK
        assert ecu.errors == 0
    finally:
        ecu.shutdown(t["t"])
        ecu.close()


# ---------------------------------------------------------------------------- issue 12
def _ground_speed_times(r: Rig, seconds: float) -> list[float]:
    """Run ``seconds``; the runtime times at which ground-based speed frames went out."""
    out = []
    end = r.t + seconds
    while r.t < end - 1e-9:
        r.run(DT)
        out += [r.t] * len(r.speeds())
    return out


@pytest.mark.parametrize("period_ms", [50, 200])
def test_speed_period_ms_sets_the_ground_speed_broadcast_period(bus_factory, period_ms):
    r = Rig(bus_factory, speed_period_ms=period_ms)
    try:
        r.run(1.0)
        assert r.ecu.node.claimed
        r.speeds()
        t = np.array(_ground_speed_times(r, 2.0))
        assert len(t) >= 2.0 / (period_ms / 1000.0) - 2
        assert np.median(np.diff(t)) == pytest.approx(period_ms / 1000.0, abs=0.011)
    finally:
        r.close()


@pytest.mark.parametrize("stale_ms", [100, 600])
def test_speed_stale_ms_sets_when_the_optical_speed_goes_not_available(bus_factory, stale_ms):
    r = Rig(bus_factory, speed_stale_ms=stale_ms)
    try:
        r.run(1.0)
        r.speeds()
        r.cams["ground"].mode = "dead"          # no more speed updates
        r.ecu.step(r.t)
        t_dead = r.t
        seen = []
        while r.t < t_dead + 1.0:
            r.run(DT)
            seen += [(r.t, v) for v in r.speeds()]
        first_na = next(t for t, v in seen if v > NA_SPEED)
        assert stale_ms / 1000.0 - 0.05 <= first_na - t_dead <= stale_ms / 1000.0 + 0.15
    finally:
        r.close()


def test_no_address_and_no_commands_while_the_bus_refuses_every_frame(bus_factory):
    r = Rig(bus_factory)
    try:
        r.bus.fail_sends = True
        r.run(1.5)
        assert not r.ecu.node.claimed and r.ecu.node.address is None
        h = r.health("network")
        assert h.state is State.DEGRADED and "refused by the bus" in h.reason, h
        assert r.ecu.node.stats.claim_send_failed >= 2
        assert r.hitch.commands == [] and "no address claimed" in r.hitch.neutral_reasons
        r.bus.fail_sends = False
        r.run(1.5)
        assert r.ecu.node.claimed and r.hitch.commands
    finally:
        r.close()


def test_next_due_is_the_earliest_of_control_node_timers_cameras_and_health(rig):
    from ecu.runtime import HEALTH_PERIOD_S, MIN_WAIT_S

    ecu, now = rig.ecu, rig.t
    due = ecu.next_due(now)
    node_due = ecu.node.next_due()
    assert node_due is not None and node_due > now - 1e-9      # heartbeat / speed slot
    cams = [m.last_t + ecu.sources[k].period_s for k, m in ecu.monitors.items()]
    expect = min([ecu._next_control, node_due, now + HEALTH_PERIOD_S] + cams)
    assert due == pytest.approx(max(expect, now + MIN_WAIT_S))
    assert now < due <= now + HEALTH_PERIOD_S


def test_runner_wait_returns_when_a_frame_arrives_and_it_is_handled_next_pump(bus_factory):
    from ecu.isobus.runner import BusRunner

    a, b = bus_factory(), bus_factory()
    seen = []

    class H:
        def on_frame(self, frame, now):
            seen.append(frame.arbitration_id)

        def tick(self, now):
            pass

    runner = BusRunner(a, clock=lambda: 0.0)
    runner.add(H())
    assert runner.wait(0.01) is False
    b.send(can.Message(arbitration_id=0x18FEF100, data=b"\x01", is_extended_id=True))
    assert runner.wait(5.0) is True          # returns at once with the frame, not after 5 s
    assert seen == []
    runner.pump()
    assert seen == [0x18FEF100]
    a.shutdown()
    b.shutdown()


def test_isobus_part_steps_and_reports_bus_and_network_health(rig):
    part = rig.ecu.isobus
    assert part is not None and part.node is rig.ecu.node and part.runner is rig.ecu.runner
    h = part.health(rig.t)
    assert set(h) == {"bus", "network"} and all(x.state is State.OK for x in h.values())
    rig.bus.fail_sends = True
    rig.run(0.3)
    assert part.health(rig.t)["bus"].state is State.FAILED
    assert rig.ecu.stats()["bus"]["tx_errors"] > 0



def test_speed_stale_ms_is_the_one_age_limit_of_every_speed(bus_factory):
    """One staleness constant (issue 12): the wheel-based speed and GNSS SOG we receive go
    invalid at isobus.speed_stale_ms like our own optical speed (the sender and the
    ground-speed health); the code's default is that key's default."""
    from ecu.isobus import speed

    assert speed.STALE_S == EcuConfig().isobus.speed_stale_ms / 1000.0
    r = Rig(bus_factory, speed_stale_ms=600)
    try:
        assert r.ecu.ground.stale_s == r.ecu.speed_sender.stale_s == 0.6
        for rx in (r.ecu.wheel, r.ecu.gnss):
            msg = DB.message(rx.message)
            signals = {sig.name: 0 for sig in msg.signals}
            signals[rx.speed_signal] = 2.0
            rx.known_source = lambda sa: True
            rx.on_frame(DB.encode(rx.message, signals, source=0x20), 10.0)
            assert rx.reading(10.55).valid, rx.message            # younger than 600 ms
            assert not rx.reading(10.65).valid, rx.message        # older (default: 300 ms)
    finally:
        r.close()

def test_ground_speed_part_holds_one_invalid_estimate_then_degrades_after_stale_s():
    from ecu.health import Health
    from ecu.parts import GroundSpeedPart

    samples = iter([_Sample(1.5), _Sample(float("nan"), valid=False),
                    _Sample(float("nan"), valid=False)])

    class Tracker:
        def update(self, image, t_s):
            return next(samples)

    sent, lat = [], []

    class Sender:
        def update(self, speed, valid, fault, now, direction=None):
            sent.append((round(speed, 3) if valid else None, now))

    part = GroundSpeedPart(Tracker(), Sender(), 0.3, lambda: 1.0, lat.append)
    part.on_frame(None, 0.0, True, Health.good())
    assert part.speed_mps() == 1.5 and part.health.state is State.OK
    part.on_frame(None, 0.2, True, Health.good())          # one invalid estimate: held
    assert part.health.state is State.OK and part.speed_mps() is None
    part.on_frame(None, 0.4, True, Health.good())          # invalid for > stale_s
    assert part.health.state is State.DEGRADED and "not valid" in part.health.reason
    part.on_frame(None, 0.5, False, Health.degraded("black frame (mean 3)"))
    assert part.sample is None and "black" in part.health.reason
    assert sent == [(1.5, 0.0), (None, 0.2), (None, 0.4), (None, 0.5)] and len(lat) == 3


# ---------------------------------------------------------------------------- issue 11
def test_canopy_part_broadcasts_its_height_and_logs_it(bus_factory):
    from ecu.vision.canopy import CanopyState

    canopy_db = load("canopy")
    r = Rig(bus_factory, ground={"canopy_estimation": True})
    try:
        r.run(1.0)
        assert r.ecu.node.claimed and r.ecu.canopy is not None
        frames, speeds = [], []
        end = r.t + 2.0
        while r.t < end:
            r.run(DT)
            while (m := r.spy.recv(0)) is not None:
                d = canopy_db.decode(m)
                if d is not None:
                    frames.append((r.t, d.signals))
                g = DB.decode(m)
                if g is not None and g.name == "GroundBasedSpeedAndDistance":
                    speeds.append(g.signals["GroundBasedSpeed"])
        assert 3 <= len(frames) <= 5  # every 500 ms
        # no GNSS or wheel speed on this bus: learning, height not available, f = 1
        assert all(s["CanopyHeightState"] == CanopyState.LEARNING for _, s in frames)
        assert r.ecu.last_record.canopy_height_cm is None
        assert speeds and all(v == pytest.approx(1.7) for v in speeds)  # uncorrected (f = 1)
    finally:
        r.close()
