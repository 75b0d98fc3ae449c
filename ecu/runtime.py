"""The ECU application: cameras in, hitch command and ground-based speed out, with health.

:class:`EcuRuntime` wires the parts and owns no transport and no clock: the CAN bus (a
``can.BusABC``), the frame sources and the hitch output are passed in, and time is the ``now``
argument of :meth:`EcuRuntime.step` (``time.monotonic`` in ``ecu run``, the simulated clock in
``ecu simulate``).  One ``step(now)``:

1. pumps the bus (:class:`ecu.isobus.runner.BusRunner`): received frames go to the ISOBUS node
   (address claim, requests, heartbeat) and the wheel / GNSS speed receivers; the node ticks the
   ground-based speed sender (every ``isobus.speed_period_ms``, "not available" while the
   optical speed is not valid, never older than ``isobus.speed_stale_ms``);
2. pulls every new frame from the row and ground sources (each timestamped at capture) and
   checks it (dead or frozen camera, black or saturated frame);
3. feeds each ground frame to the tracker and the speed sender;
4. at the PID rate (16 Hz): row detector on the newest left/right frames -> PID -> hitch output;
   a lost row freezes the PID at once and sends the hitch to neutral after ``ROW_LOST_NEUTRAL_S``;
5. ticks the hitch output and updates the health table;
6. with an operator UI attached (:attr:`EcuRuntime.ui`, an :class:`ecu.ui.bridge.UiBridge`),
   after the command left: applies the changes the UI queued (:meth:`apply_config`,
   :meth:`set_guidance`) and publishes a latest-wins snapshot; the UI never calls a part.

Health: every source and output has a :class:`~ecu.health.Health` (ok / degraded / failed +
reason); every change is recorded in :attr:`EcuRuntime.events` and logged.  Faults degrade the
right outputs (speed "not available", PID frozen and hitch to neutral) and recovery is automatic
when the cause goes away.  Exceptions inside a step are caught, counted and logged: nothing
crashes the process.  :meth:`shutdown` sends neutral and the heartbeat's shutdown value (255).

Latency: capture time of the oldest frame used in a control step -> the moment the hitch
command left (``clock()`` after the output accepted it), per step in :attr:`latency_s` and in
the trial log.
"""

from __future__ import annotations

import logging
import re
import math
import random
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Protocol

import can
import numpy as np

from ecu.config import EcuConfig
from ecu.errors import SourceError
from ecu.health import Health, State, worst
from ecu.isobus.states import Direction

log = logging.getLogger(__name__)

STALE_AFTER_PERIODS = 5      # no new frame for this many frame periods -> degraded ("stale")
DEAD_AFTER_S = 1.0           # no new frame for this long (and >= STALE) -> failed ("dead")
FROZEN_AFTER_FRAMES = 3      # identical consecutive frames -> camera degraded ("frozen")
BLACK_MEAN = 12.0            # mean grey level below -> "black frame"
SATURATED_FRACTION = 0.85    # share of pixels at >= 250 -> "saturated frame"
ROW_LOST_NEUTRAL_S = 0.5     # row lost this long -> hitch to neutral
BUS_ERROR_HOLD_S = 1.0       # a bus error keeps the bus FAILED/DEGRADED this long
CLAIM_RETRY_S = 5.0          # without an address for this long -> claim again


def _reason_kind(reason: str) -> str:
    """A health reason without its numbers ("black frame (mean 7)" and "(mean 8)" are one
    event, not one per frame)."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason)


@dataclass(frozen=True)
class CapturedFrame:
    """One frame and its capture time (s, the runtime's clock)."""

    image: np.ndarray
    t_s: float
    seq: int = 0


class FrameSource(Protocol):
    """A camera: ``grab(now)`` returns the frames captured since the last call (maybe none).

    Raises :class:`~ecu.errors.SourceError` when the device is gone; ``period_s`` is the
    nominal frame period.
    """

    period_s: float

    def grab(self, now: float) -> list[CapturedFrame]: ...


@dataclass
class HealthEvent:
    """A change of one component's health."""

    t_s: float
    component: str
    state: str
    reason: str


@dataclass
class StepRecord:
    """What one control step saw and did (one trial-log line)."""

    t_s: float
    est_offset_cm: float | None
    est_valid: bool
    fusion: str
    u: float | None
    command: float | None
    command_unit: str
    optical_speed_mps: float | None
    gnss_speed_mps: float | None
    wheel_speed_mps: float | None
    latency_s: float | None
    hitch_neutral: bool
    kp: float | None = None       # proportional gain in use (after the gain schedule)
    canopy_height_cm: float | None = None  # estimated crop-canopy height (ground.canopy_*)
    change: str = ""              # an operator change applied just before this step, and who


def _orientation(cfg: EcuConfig, detector: Any) -> Any:
    """The pivot-hitch orientation compensation of ``cfg.orientation``
    (:mod:`ecu.vision.orientation`), hooked into ``detector`` before its fusion; None when
    ``orientation.source`` is none or the detector has no hook (a truth model)."""
    from ecu.vision.orientation import make_row_orientation

    o = make_row_orientation(cfg.orientation, cfg.rows.left, cfg.rows.right, cfg.rows.travel_axis)
    if o is not None and hasattr(detector, "correct"):
        detector.correct = o.correct
        return o
    return None


class ThreadedCamera:
    """A :class:`FrameSource` that grabs in its own thread, so a slow camera never blocks the
    control loop.

    ``source`` has ``read() -> (frame | None, t_capture_s)`` and ``close()`` (an
    :func:`ecu.vision.camera.open_source` source; its clock must be the runtime's clock).  The
    thread keeps only the latest frame, its capture time and a sequence number; :meth:`grab`
    returns it once (``[]`` when nothing new arrived: a frozen or slow camera shows as stale
    frames, which the runtime's :class:`CameraMonitor` turns into degraded, then failed health).
    When ``read`` raises or returns no frame (device gone, end of a file) the thread stops and
    :meth:`grab` raises :class:`~ecu.errors.SourceError` with the reason.

    :param period_s: nominal frame period (s).
    :param pace_s: minimum interval between reads (s), for files that would otherwise be read
        as fast as the disk allows; 0 for live cameras (their read waits for the next frame).
    :param sleep: the pause used for pacing (``time.sleep``).
    """

    def __init__(self, source: Any, period_s: float, name: str = "camera", *,
                 pace_s: float = 0.0, sleep: Callable[[float], None] = time.sleep,
                 start: bool = True) -> None:
        self.source = source
        self.period_s = period_s
        self.name = name
        self.pace_s = pace_s
        self._sleep = sleep
        self._cond = threading.Condition()
        self._latest: CapturedFrame | None = None
        self._seq = 0
        self._given = 0
        self._error: str | None = None
        self._stop = threading.Event()
        self.reads = 0
        self._thread = threading.Thread(target=self._loop, name=f"grab-{name}", daemon=True)
        if start:
            self._thread.start()

    @property
    def seq(self) -> int:
        """Number of frames captured so far."""
        with self._cond:
            return self._seq

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                img, t = self.source.read()
            except Exception as e:  # a broken driver ends this camera, not the ECU
                self._finish(f"read failed: {type(e).__name__}: {e}")
                return
            if img is None:
                self._finish("no frame (device gone or end of file)")
                return
            with self._cond:
                self._seq += 1
                self.reads += 1
                self._latest = CapturedFrame(img, float(t), self._seq)
                self._cond.notify_all()
            if self.pace_s > 0:
                self._sleep(self.pace_s)

    def _finish(self, reason: str) -> None:
        log.warning("camera %s: %s", self.name, reason)
        with self._cond:
            self._error = f"{self.name}: {reason}"
            self._cond.notify_all()

    def grab(self, now: float) -> list[CapturedFrame]:
        """The latest frame if it is new since the last call (never blocks)."""
        with self._cond:
            fr, err = self._latest, self._error
            if fr is not None and fr.seq != self._given:
                self._given = fr.seq
                return [fr]
        if err is not None:
            raise SourceError(err)
        return []

    def wait_for(self, seq: int, timeout_s: float = 5.0) -> bool:
        """Block until ``seq`` frames were captured or the thread ended (tests, start-up)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._seq >= seq or self._error is not None,
                                       timeout_s) and self._seq >= seq

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (a read that hangs is abandoned: the thread is a daemon) and close
        the source."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        try:
            self.source.close()
        except Exception as e:  # closing a dead device may fail; it is gone either way
            log.warning("camera %s: close failed: %s", self.name, e)


class CameraMonitor:
    """Health of one camera from the frames it delivers (dead, frozen, black, saturated)."""

    def __init__(self, name: str, period_s: float) -> None:
        self.name = name
        self.period_s = period_s
        self.last_t: float | None = None
        self.started: float | None = None
        self._prev_sig: bytes | None = None
        self._same = 0
        self.frame_health = Health.good()
        self.error: str | None = None
        self.frames = 0

    def check(self, frame: CapturedFrame) -> bool:
        """Check one frame; True when it is usable for estimation."""
        self.error = None
        self.last_t = frame.t_s
        self.frames += 1
        img = frame.image
        if img is None or getattr(img, "size", 0) == 0:
            self.frame_health = Health.failed("empty frame")
            return False
        sub = img[::8, ::8]
        sig = sub.tobytes()
        self._same = self._same + 1 if sig == self._prev_sig else 0
        self._prev_sig = sig
        mean = float(sub.mean())
        # black / saturated first: uniform frames are identical too, but that is not "frozen"
        if mean < BLACK_MEAN:
            self.frame_health = Health.degraded(f"black frame (mean {mean:.0f})")
            return False
        if float(np.mean(sub >= 250)) >= SATURATED_FRACTION:
            self.frame_health = Health.degraded("saturated frame")
            return False
        if self._same >= FROZEN_AFTER_FRAMES - 1:
            self.frame_health = Health.degraded("frozen camera (identical frames)")
            return False
        self.frame_health = Health.good()
        return True

    def health(self, now: float) -> Health:
        if self.error:
            return Health.failed(f"camera error: {self.error}")
        ref = self.last_t if self.last_t is not None else self.started
        if ref is not None:
            age = now - ref
            if age > max(DEAD_AFTER_S, STALE_AFTER_PERIODS * self.period_s):
                return Health.failed(f"dead camera (no frame for {age:.2f} s)")
            if age > STALE_AFTER_PERIODS * self.period_s:
                return Health.degraded(f"stale frames (no new frame for {age:.2f} s)")
        return self.frame_health


class _Stat:
    """Running latency statistics (s)."""

    def __init__(self) -> None:
        self.values: deque[float] = deque(maxlen=20000)

    def add(self, v: float) -> None:
        self.values.append(v)

    def summary(self) -> dict[str, float | None]:
        if not self.values:
            return {"n": 0, "mean_ms": None, "p95_ms": None, "max_ms": None}
        a = np.asarray(self.values) * 1000.0
        return {"n": int(a.size), "mean_ms": float(a.mean()),
                "p95_ms": float(np.percentile(a, 95)), "max_ms": float(a.max())}


def make_ground_tracker(cfg: Any) -> Any:
    """The tracker ``ground.method`` names, with the camera calibration ``ground.calibration``
    (a TOML file written by ``ecu calibrate``; '' = none) undistorting its frames."""
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.tracking import make_tracker

    cal = CameraCalibration.load(cfg.calibration) if cfg.calibration else None
    return make_tracker(cfg.method, cfg, cal)


def _health_of(obj: Any, now: float) -> Health:
    """Health of a part that exposes ``health`` as a property, a method of now, or neither."""
    h = getattr(obj, "health", None)
    if h is None:
        return Health.good()
    if callable(h):
        try:
            return h(now)
        except TypeError:
            return h()
    return h


class EcuRuntime:
    """The ECU (see the module docstring).

    :param cfg: the whole configuration.
    :param bus: an open python-can bus (the caller owns it), or None for no CAN at all.
    :param left, right, ground: frame sources (None = not fitted).
    :param hitch: a hitch output with ``command(u, now)``, ``neutral(now, reason)``,
        ``tick(now)``, ``health``; ``"auto"`` or ``"pwm"`` = build the one ``cfg.hitch.output``
        names with :func:`ecu.control.hitch.make_hitch_output` (on this runtime's node / bus,
        and ``hitch_port`` for PWM: a pyserial URL, an opener or a port object;
        ``hitch_bus``: a separate bus object for the CANopen network); None = no hitch.
    :param tracker: ground tracker with ``update(frame, t_s) -> SpeedSample``; None = built from
        ``cfg.ground`` when a ground source is given.
    :param clock: the runtime clock (for latency and bus timestamps); default ``time.monotonic``.
    :param bus_clock: the clock the bus sees (the address claim's 250 ms quiet time is measured
        on it); default ``clock``.  The simulator paced to a real bus passes wall time.
    :param listeners: python-can listeners that see every frame (e.g. a ``can.Logger``).
    :param on_step: called with every :class:`StepRecord` (the trial log).
    :param rng: source of the address-claim delay.
    """

    def __init__(self, cfg: EcuConfig, bus: can.BusABC | None, *, left: FrameSource | None = None,
                 right: FrameSource | None = None, ground: FrameSource | None = None,
                 hitch: Any = None, hitch_port: Any = None, hitch_bus: Any = None,
                 tracker: Any = None,
                 detector: Any = None,
                 clock: Callable[[], float] = time.monotonic,
                 bus_clock: Callable[[], float] | None = None,
                 listeners: Iterable[can.Listener] = (),
                 on_step: Callable[[StepRecord], None] | None = None,
                 rng: random.Random | None = None) -> None:
        from ecu.control.pid import Pid
        from ecu.vision.rows import RowDetector

        self.cfg = cfg
        self.bus = bus
        self.clock = clock
        self.sources = {"left_camera": left, "right_camera": right, "ground_camera": ground}
        self.monitors = {k: CameraMonitor(k, getattr(s, "period_s", 0.04))
                         for k, s in self.sources.items() if s is not None}
        self.detector = detector or RowDetector(cfg.plants, cfg.rows)
        self.orientation = _orientation(cfg, self.detector)   # pivot hitches; None = off
        self.pid = Pid(cfg.hitch.pid)
        self.period_s = 1.0 / cfg.hitch.pid.rate_hz
        self.hitch = hitch
        self.tracker = tracker
        if self.tracker is None and ground is not None:
            self.tracker = make_ground_tracker(cfg.ground)
        self.on_step = on_step
        self.events: list[HealthEvent] = []
        self.errors = 0
        self.claim_retries = 0
        self.steps = 0
        self.latency = _Stat()
        self.speed_latency = _Stat()
        self._health: dict[str, Health] = {}
        self._been_ok: set[str] = set()
        self._latest: dict[str, CapturedFrame | None] = {"left_camera": None, "right_camera": None}
        self._used_seq: dict[str, int] = {}
        self._next_control: float | None = None
        self._last_control: float | None = None
        self._row_lost_since: float | None = None
        self._row_health = Health.good()
        self._ground_health = Health.good()
        self._speed: Any = None
        self._speed_valid_at: float | None = None
        self.speed_stale_s = cfg.isobus.speed_stale_ms / 1000.0
        self._hitch_neutral = True
        self._hitch_neutral_reason = "start"
        self._output_sent = True   # the last command / neutral went out
        self._claim_lost_since: float | None = None
        self._bus_error_at: float | None = None
        self._bus_error = ""
        self._seen_tx_errors = 0
        self._seen_rx_errors = 0
        self._seen_send_failed = 0
        self._seen_rx_counts = (0, 0, 0)   # error frames, remote frames, dropped (runner)
        self._bus_warn_at: float | None = None
        self._bus_warn = ""
        #: files the ECU writes (bus log, trial CSV): objects with ``error`` (None or the first
        #: write failure); a failure is the health component "logging", never a bus error
        self.log_sinks: list[Any] = [lst for lst in listeners if hasattr(lst, "error")]
        self.started = False
        self.stopped = False
        # the operator UI (ecu.ui.bridge.UiBridge): publishes snapshots and applies queued
        # change requests between steps; None = no UI
        self.ui: Any = None
        self.operator_hold = ""       # non-empty: the operator holds the hitch at neutral
        self.last_record: StepRecord | None = None
        self.last_estimate: Any = None
        self.last_frames: dict[str, CapturedFrame] = {}   # newest frame per camera, good or bad
        self._change_note = ""

        self.runner = None
        self.node = None
        self.speed_sender = None
        self.canopy = None         # canopy-height part (ground.canopy_estimation, needs a bus)
        self.canopy_sender = None
        self.wheel = None
        self.gnss = None
        if bus is not None:
            from ecu.isobus.name import Name
            from ecu.isobus.node import Node
            from ecu.isobus.runner import BusRunner
            from ecu.isobus.speed import GnssSpeedReceiver, GroundSpeedSender, WheelSpeedReceiver

            self.runner = BusRunner(bus, clock=clock, listeners=listeners)
            self.node = Node(Name.from_config(cfg.isobus.name), cfg.isobus.preferred_address,
                             self.runner.send, rng=rng or random.Random(),
                             address_range=(cfg.isobus.address_min, cfg.isobus.address_max),
                             heartbeat=cfg.isobus.heartbeat, label="ecu",
                             bus_clock=bus_clock)
            self.speed_sender = GroundSpeedSender(
                self.node, period_s=cfg.isobus.speed_period_ms / 1000.0,
                stale_s=self.speed_stale_s,
                machine_selected_speed=cfg.isobus.send_machine_selected_speed)
            self.node.add_app(self.speed_sender)
            if cfg.ground.canopy_estimation:
                from ecu.isobus.canopy import CanopyHeightSender
                from ecu.vision.canopy import CanopyEstimator

                self.canopy = CanopyEstimator.from_config(cfg.ground)
                self.canopy_sender = CanopyHeightSender(self.node)
                self.node.add_app(self.canopy_sender)
            self.wheel = WheelSpeedReceiver(stale_s=self.speed_stale_s)
            self.wheel.attach(self.node)
            self.gnss = GnssSpeedReceiver(stale_s=self.speed_stale_s)
            self.gnss.attach(self.node)
            self.runner.add(self.node)
        if isinstance(hitch, str):
            from ecu.control.hitch import make_hitch_output

            # the CANopen network reads its bus in its own notifier thread: give it its own
            # bus object on the same channel (``hitch_bus``) so the ISOBUS runner keeps ours
            self.hitch = make_hitch_output(cfg.hitch, bus=hitch_bus if hitch_bus is not None
                                           else bus, port=hitch_port, node=self.node)

    # ------------------------------------------------------------------ lifecycle
    def start(self, now: float) -> None:
        """Begin address claim, mark the cameras as started and the hitch at neutral."""
        self.started = True
        for m in self.monitors.values():
            m.started = now
        if self.node is not None:
            self.node.start(now)
        if self.hitch is not None:
            self._safe(lambda: self.hitch.neutral(now, "start"), "hitch neutral")
        self._next_control = now

    def shutdown(self, now: float) -> None:
        """Hitch to neutral, heartbeat shutdown value (255), stop transmitting. Idempotent."""
        if self.stopped:
            return
        self.stopped = True
        if self.hitch is not None:
            self._safe(lambda: self.hitch.neutral(now, "shutdown"), "hitch neutral")
            self._safe(lambda: self.hitch.tick(now), "hitch tick")
        if self.node is not None:
            self._safe(lambda: self.node.shutdown(now), "node shutdown")
        if self.runner is not None:
            self._safe(self.runner.pump, "bus pump")
        log.info("ECU shut down at %.3f s", now)

    def close(self) -> None:
        """Close the hitch output and the frame sources that have ``close`` and flush the bus
        listeners (the bus stays the caller's)."""
        if self.hitch is not None and hasattr(self.hitch, "close"):
            self._safe(self.hitch.close, "hitch close")
        for src in self.sources.values():
            if src is not None and hasattr(src, "close"):
                self._safe(src.close, "camera close")
        if self.runner is not None:
            self.runner.stop_listeners()

    # ------------------------------------------------------------------ main step
    def step(self, now: float) -> None:
        """Run everything that is due at ``now`` (see the module docstring). Never raises."""
        if not self.started:
            self.start(now)
        if self.stopped:
            return
        if self.runner is not None:
            self._safe(self.runner.pump, "bus pump")
        self._safe(lambda: self._pull_frames(now), "frames")
        if self._next_control is not None and now + 1e-9 >= self._next_control:
            self._safe(lambda: self._control(now), "control")
            self._next_control += self.period_s
            if self._next_control < now:   # we fell behind: do not try to catch up
                self._next_control = now + self.period_s
        if self.hitch is not None:
            self._safe(lambda: self.hitch.tick(now), "hitch tick")
        self._safe(lambda: self._update_health(now), "health")
        if self.ui is not None:     # after the command left: publishing never delays it
            self._safe(lambda: self.ui.between_steps(self, now), "ui")

    def _safe(self, fn: Callable[[], Any], what: str) -> Any:
        try:
            return fn()
        except Exception as e:  # nothing crashes the ECU
            self.errors += 1
            if self.errors <= 20 or self.errors % 1000 == 0:
                log.exception("%s failed (%d errors so far): %s", what, self.errors, e)
            return None

    # ------------------------------------------------------------------ frames
    def _grab(self, key: str, now: float) -> list[CapturedFrame]:
        src = self.sources[key]
        mon = self.monitors[key]
        try:
            frames = src.grab(now) or []
        except (SourceError, OSError) as e:
            mon.error = str(e)
            return []
        except Exception as e:  # a broken driver is a dead camera, not a dead ECU
            mon.error = f"{type(e).__name__}: {e}"
            return []
        mon.error = None
        return frames

    def _pull_frames(self, now: float) -> None:
        for key in ("left_camera", "right_camera"):
            if self.sources[key] is None:
                continue
            for fr in self._grab(key, now):
                self.last_frames[key] = fr
                self._latest[key] = fr if self.monitors[key].check(fr) else None
                if self.orientation is not None and self._latest[key] is not None:
                    self.orientation.observe(key.split("_")[0], fr.image, fr.t_s)
        if self.sources["ground_camera"] is not None:
            for fr in self._grab("ground_camera", now):
                self.last_frames["ground_camera"] = fr
                ok = self.monitors["ground_camera"].check(fr)
                self._ground(fr, ok, now)

    def _ground(self, fr: CapturedFrame, ok: bool, now: float) -> None:
        if not ok:
            if self.speed_sender is not None:
                self.speed_sender.update(math.nan, valid=False, fault=False, now=fr.t_s)
            self._ground_health = self.monitors["ground_camera"].frame_health
            self._speed = None
            return
        s = self.tracker.update(fr.image, fr.t_s)
        self._speed = s
        if self.orientation is not None:
            self.orientation.observe_heading(getattr(s, "heading_deg", math.nan),
                                             bool(getattr(s, "valid", False)), fr.t_s)
        valid = bool(getattr(s, "valid", False)) and s.speed_mps is not None \
            and math.isfinite(s.speed_mps)
        fault = bool(getattr(s, "fault", False))
        if fault:
            self._ground_health = Health.degraded(f"tracker fault: {s.fault}"
                                                  if isinstance(s.fault, str) else "tracker fault")
        elif not valid:
            # one invalid frame is not a fault (the sender holds the last speed until stale)
            if self._speed_valid_at is None or \
                    fr.t_s - self._speed_valid_at > self.speed_stale_s:
                self._ground_health = Health.degraded("optical speed not valid")
        else:
            self._speed_valid_at = fr.t_s
            self._ground_health = Health.good()
        speed = s.speed_mps if valid else math.nan
        if self.canopy is not None:
            speed = self._canopy_step(speed if valid else None, fr.t_s)
        if self.speed_sender is not None:
            self.speed_sender.update(speed, valid=valid, fault=fault, now=fr.t_s,
                                     direction=Direction.REVERSE if getattr(s, "reverse", False)
                                     else Direction.FORWARD)
            self.speed_latency.add(max(0.0, self.clock() - fr.t_s))

    def _canopy_step(self, optical_mps: float | None, now: float) -> float:
        """Canopy height from the optical and the GNSS (else wheel) speed; returns the optical
        speed corrected by it (NaN when not valid)."""
        ref = self._reading(self.gnss, now)
        if ref is None:
            ref = self._reading(self.wheel, now)
        est = self.canopy.update(now, optical_mps, ref)
        self.canopy_sender.update(est)
        return est.speed_mps if est.speed_mps is not None else math.nan

    # ------------------------------------------------------------------ control
    def optical_speed(self) -> float | None:
        """Latest valid optical speed (m/s) or None."""
        s = self._speed
        if s is None or not getattr(s, "valid", False) or s.speed_mps is None \
                or not math.isfinite(s.speed_mps):
            return None
        return float(s.speed_mps)

    def _reading(self, rx: Any, now: float) -> float | None:
        if rx is None:
            return None
        r = rx.reading(now)
        return r.speed_mps if r.valid else None

    def _control(self, now: float) -> None:
        left = self._latest["left_camera"]
        right = self._latest["right_camera"]
        # a frame is used once; an old frame is not a new estimate
        fresh = []
        for key, fr in (("left_camera", left), ("right_camera", right)):
            if fr is not None and self._used_seq.get(key) != fr.seq and \
                    now - fr.t_s <= 2 * self.period_s + 0.1:
                fresh.append(fr)
            else:
                fresh.append(None)
        lf, rf = fresh
        if left is not None:
            self._used_seq["left_camera"] = left.seq
        if right is not None:
            self._used_seq["right_camera"] = right.seq
        est = self.detector.estimate(lf.image if lf else None, rf.image if rf else None) \
            if (lf or rf) else None
        self.last_estimate = est
        valid = bool(est is not None and est.valid and est.offset_cm is not None)
        speed = self.optical_speed()
        u = None
        command = None
        unit = "V" if self.cfg.hitch.output == "pwm" else "%"
        latency = None
        dt = self.period_s if self._last_control is None else max(1e-3, now - self._last_control)
        self._last_control = now
        # an output that must stay at neutral (transport down, no address, operator hold)
        # freezes the PID too: no integral wind-up against an implement nobody steers, and the
        # resume starts from the held output (bumpless)
        must_neutral = self._neutral_reason(now) if self.hitch is not None else ""
        if valid:
            self._row_lost_since = None
            self._row_health = Health.good()
            if must_neutral:
                self.pid.freeze()
            else:
                self.pid.unfreeze()
                u = self.pid.update(float(est.offset_cm), dt, speed)
        else:
            self.pid.freeze()
            if self._row_lost_since is None:
                self._row_lost_since = now
            why = getattr(est, "reason", "") if est is not None else ""
            self._row_health = Health.degraded(
                (f"row lost: {why}" if why else "row lost") if (lf or rf) else "no row frames")
        hitch_ok = self.hitch is not None
        if hitch_ok:
            if not must_neutral:   # the row may have been lost just now
                must_neutral = self._neutral_reason(now)
            if must_neutral:
                if not self._hitch_neutral or self._hitch_neutral_reason != must_neutral:
                    log.info("hitch to neutral: %s", must_neutral)
                res = self.hitch.neutral(now, must_neutral)
                self._output_sent = getattr(res, "sent", True) is not False
                self._hitch_neutral = True
                self._hitch_neutral_reason = must_neutral
            elif valid:
                res = self.hitch.command(u, now)
                self._output_sent = getattr(res, "sent", True) is not False
                self._hitch_neutral = False
                self._hitch_neutral_reason = ""
                # the trial log records what went out: nothing while the transport is down
                command = self._command_value(res, u) if self._output_sent else None
                used = [f.t_s for f in (lf, rf) if f is not None]
                if used:
                    latency = max(0.0, self.clock() - min(used))
                    self.latency.add(latency)
            # valid == False but within ROW_LOST_NEUTRAL_S: hold (the PID is frozen; the last
            # command stays on the output, which keeps its own keep-alive)
        self.steps += 1
        gains = self.pid.last.gains if self.pid.last is not None else None
        rec = StepRecord(
            t_s=now, est_offset_cm=float(est.offset_cm) if valid else None, est_valid=valid,
            fusion=getattr(getattr(est, "case", None), "value", "") if est else "none",
            u=u, command=command, command_unit=unit, optical_speed_mps=speed,
            gnss_speed_mps=self._reading(self.gnss, now),
            wheel_speed_mps=self._reading(self.wheel, now), latency_s=latency,
            hitch_neutral=self._hitch_neutral, kp=gains.kp if gains else None,
            change=self._change_note,
            canopy_height_cm=self.canopy.height_cm if self.canopy is not None else None)
        self._change_note = ""
        self.last_record = rec
        if self.on_step is not None:
            self.on_step(rec)

    def _command_value(self, res: Any, u: float) -> float | None:
        """The command as sent (V or %) from what the hitch output returned."""
        for attr in ("volts", "percent", "value", "command"):
            v = getattr(res, attr, None)
            if isinstance(v, (int, float)):
                return float(v)
        if isinstance(res, (int, float)) and not isinstance(res, bool):
            return float(res)
        return float(u)

    def _neutral_reason(self, now: float) -> str:
        """Why the hitch must be at neutral now ('' = it may be commanded)."""
        if self.operator_hold:
            return self.operator_hold
        if self._row_lost_since is not None and now - self._row_lost_since >= ROW_LOST_NEUTRAL_S:
            return self._row_health.reason or "row lost"
        if self.cfg.hitch.output != "pwm" and self.node is not None and not self.node.claimed:
            return "no address claimed"
        return self._transport_down(now)

    def _transport_down(self, now: float) -> str:
        """Why the hitch output's transport is down ('' = up): the CAN bus for the J1939 and
        CANopen outputs (bus-off, send errors), the output's own health (serial link), or the
        last command that did not go out."""
        if self.hitch is None:
            return ""
        if self.cfg.hitch.output != "pwm":
            bus = self._health.get("bus")
            if bus is not None and bus.state is State.FAILED:
                return f"output transport down ({bus.reason})"
        hh = _health_of(self.hitch, now)
        if hh.state is State.FAILED:
            return f"output failed ({hh.reason})"
        if not self._output_sent:
            return "output transport down (last command not sent)"
        return ""

    # ------------------------------------------------------------------ operator changes
    def apply_config(self, cfg: EcuConfig, who: str, changed: Iterable[str] = ()) -> None:
        """Use ``cfg`` from the next control step on (an operator's tuning, checked by the
        caller against the schema and the limits).  Only what can change live is taken: PID
        gains, limits and schedule, the hitch mapping, plant and row parameters; the hitch
        output, rates, buses and ports stay as built.  Recorded in the events and the next
        trial-log line as ``changed`` by ``who``."""
        note = ", ".join(changed) or "config"
        self.cfg = cfg
        self.pid = self.pid.retuned(cfg.hitch.pid)
        from ecu.vision.rows import RowDetector

        if type(self.detector) is RowDetector:
            self.detector = RowDetector(cfg.plants, cfg.rows)
            self.orientation = _orientation(cfg, self.detector)
        if self.hitch is not None and hasattr(self.hitch, "cfg"):
            self.hitch.cfg = cfg.hitch     # its mapping reads cfg on every command
        self._change_note = f"{note} by {who}"
        t = self._last_control if self._last_control is not None else 0.0
        self.events.append(HealthEvent(t, "config", "changed", self._change_note))
        log.warning("config changed: %s", self._change_note)

    def set_guidance(self, engaged: bool, who: str) -> None:
        """Engage guidance, or hold the hitch at neutral (from the next control step)."""
        self.operator_hold = "" if engaged else f"operator hold ({who})"
        t = self._last_control if self._last_control is not None else 0.0
        what = "engaged" if engaged else "hold"
        self.events.append(HealthEvent(t, "guidance", what, f"guidance {what} by {who}"))
        log.warning("guidance %s by %s", what, who)

    # ------------------------------------------------------------------ health
    def _bus_health(self, now: float) -> Health:
        if self.runner is None:
            return Health.good()
        r = self.runner
        failed = self.node.stats.send_failed if self.node is not None else 0
        if r.tx_errors > self._seen_tx_errors or r.rx_errors > self._seen_rx_errors or \
                failed > self._seen_send_failed:
            self._bus_error_at = now
            self._bus_error = r.last_error or "send failed"
        self._seen_tx_errors, self._seen_rx_errors = r.tx_errors, r.rx_errors
        self._seen_send_failed = failed
        state = getattr(self.bus, "state", None)
        if state is can.BusState.ERROR:
            self._bus_error_at = now
            self._bus_error = "bus-off"
        if self._bus_error_at is not None and now - self._bus_error_at < BUS_ERROR_HOLD_S:
            return Health.failed(f"bus error: {self._bus_error}")
        counts = (r.rx_error_frames, r.rx_remote_frames, r.rx_dropped)
        if counts != self._seen_rx_counts:
            new = [b - a for a, b in zip(self._seen_rx_counts, counts)]
            self._seen_rx_counts = counts
            self._bus_warn_at = now
            self._bus_warn = ", ".join(f"{n} {what}" for n, what in zip(
                new, ("error frames", "remote frames", "frames dropped (bus overload)")) if n)
        if self._bus_warn_at is not None and now - self._bus_warn_at < BUS_ERROR_HOLD_S:
            return Health.degraded(f"bus: {self._bus_warn}")
        return Health.good()

    def _network_health(self, now: float) -> Health:
        if self.node is None:
            return Health.good()
        from ecu.isobus.node import ClaimState

        st = self.node.state
        if st is ClaimState.CLAIMED:
            self._claim_lost_since = None
            return Health.good()
        if self._claim_lost_since is None:
            self._claim_lost_since = now
        if st is ClaimState.CANNOT_CLAIM:
            if now - self._claim_lost_since >= CLAIM_RETRY_S:
                # forget who held which address (a holder may have left the bus without a
                # word) and claim again: the Request for Address Claimed makes every node
                # that is still there answer, which refills the table
                log.warning("no address for %.1f s: clearing the address table and claiming "
                            "again", now - self._claim_lost_since)
                self._claim_lost_since = now
                self.node.address_table.clear()
                self.node.start(now)
                self.claim_retries += 1
            return Health.failed("address claim lost (cannot claim)")
        if st is ClaimState.STOPPED:
            return Health.failed("stopped")
        refused = self.node.stats.claim_send_failed
        if refused:
            return Health.degraded(f"claiming address ({st.value}; {refused} claim frames "
                                   "refused by the bus)")
        return Health.degraded(f"claiming address ({st.value})")

    def health(self, now: float | None = None) -> dict[str, Health]:
        """The health table (component -> Health) as of the last step."""
        return dict(self._health)

    def _update_health(self, now: float) -> None:
        table: dict[str, Health] = {}
        for k, m in self.monitors.items():
            table[k] = m.health(now)
        if self.sources["left_camera"] is not None or self.sources["right_camera"] is not None:
            table["row"] = self._row_health
        if self.orientation is not None:
            table["orientation"] = self.orientation.health()
        if self.sources["ground_camera"] is not None:
            gh = self._ground_health
            table["ground_speed"] = worst(gh, table["ground_camera"])
        if self.runner is not None:
            table["bus"] = self._bus_health(now)
            table["network"] = self._network_health(now)
        if self.log_sinks:
            errs = [s.error for s in self.log_sinks if getattr(s, "error", None)]
            table["logging"] = Health.failed(f"write failed: {errs[0]}") if errs \
                else Health.good()
        if self.hitch is not None:
            hh = _health_of(self.hitch, now)
            if self._hitch_neutral and self._hitch_neutral_reason not in ("", "start") \
                    and hh.state is State.OK:
                hh = Health.degraded(f"neutral: {self._hitch_neutral_reason}")
            table["hitch"] = hh
        for k, h in table.items():
            old = self._health.get(k)
            if old is None or old.state != h.state or (h.state != State.OK and
                                                       _reason_kind(old.reason)
                                                       != _reason_kind(h.reason)):
                if old is not None or h.state != State.OK:
                    self.events.append(HealthEvent(now, k, h.state.name.lower(), h.reason))
                    # a component that has not been ok yet is starting up: not a warning
                    warn = h.state is State.FAILED or (h.state is not State.OK
                                                        and k in self._been_ok)
                    log.log(logging.WARNING if warn else logging.INFO, "health %s: %s %s",
                            k, h.state.name.lower(), h.reason)
            if h.state is State.OK:
                self._been_ok.add(k)
        self._health = table

    # ------------------------------------------------------------------ reports
    def stats(self) -> dict[str, Any]:
        """Counters for summaries (JSON-able)."""
        out: dict[str, Any] = {"steps": self.steps, "errors": self.errors,
                               "write_errors": [s.error for s in self.log_sinks
                                                if getattr(s, "error", None)],
                               "latency_capture_to_command": self.latency.summary(),
                               "latency_capture_to_speed_update": self.speed_latency.summary()}
        if self.runner is not None:
            out["bus"] = {"rx": self.runner.rx, "tx": self.runner.tx,
                          "tx_errors": self.runner.tx_errors, "rx_errors": self.runner.rx_errors,
                          "rx_error_frames": self.runner.rx_error_frames,
                          "rx_remote_frames": self.runner.rx_remote_frames,
                          "rx_dropped": self.runner.rx_dropped}
            if self.node is not None:
                out["address"] = self.node.address
                out["claim_send_failed"] = self.node.stats.claim_send_failed
                out["ground_speed_sent"] = self.speed_sender.sent
        return out


class ErrorInjectingBus:
    """Wraps a python-can bus and fails on demand: ``fail_sends`` makes every send raise,
    ``bus_off`` reports ``can.BusState.ERROR`` and neither sends nor receives (bus-off).
    For fault-injection tests and the simulator's fault scenarios; the inner bus stays the
    caller's."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.fail_sends = False
        self.bus_off = False
        self.channel_info = getattr(inner, "channel_info", "wrapped")
        self.channel_id = getattr(inner, "channel_id", None)   # the runner names frames by it
        self._is_shutdown = False

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.bus_off else can.BusState.ACTIVE

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_sends or self.bus_off:
            raise can.CanOperationError("bus-off" if self.bus_off else "send failed (injected)")
        self.inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.bus_off:
            return None
        return self.inner.recv(timeout)

    def shutdown(self) -> None:
        self._is_shutdown = True
