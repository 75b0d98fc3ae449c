"""The ECU application: cameras in, hitch command and ground-based speed out, with health.

:class:`EcuRuntime` is the schedule of the parts :func:`ecu.build.build_ecu` built from the
config; it owns no transport and no clock: the CAN bus (a ``can.BusABC``), the frame sources
and the hitch output's transport are passed to the build, and time is the ``now`` argument of
:meth:`EcuRuntime.step` (``time.monotonic`` in ``ecu run``, the simulated clock in ``ecu
simulate``).  The parts with their own ``step`` / health live in :mod:`ecu.parts` (ISOBUS,
ground speed, row guidance); ``ecu run`` sleeps in the bus until :meth:`EcuRuntime.next_due`
(control slot, node timers, camera periods, health).  One ``step(now)``:

1. steps the ISOBUS part (:class:`ecu.parts.IsobusPart`): received frames go to the node
   (address claim, requests, heartbeat), the wheel / GNSS speed receivers and, with
   ``orientation.source = "bus"``, the hitch angle receiver; the node ticks the
   ground-based speed sender (every ``isobus.speed_period_ms``, "not available" while the
   optical speed is not valid, never older than ``isobus.speed_stale_ms``);
2. pulls every new frame from the row and ground sources (each timestamped at capture) and
   checks it (dead or frozen camera, black or saturated frame);
3. feeds each ground frame to the ground-speed part (:class:`ecu.parts.GroundSpeedPart`:
   tracker -> speed sender) and each row frame to the row-guidance part;
4. steps the row-guidance part (:class:`ecu.parts.RowGuidancePart`): when its slot is due
   (16 Hz), row detector on the newest left/right frames -> PID -> hitch output (a lost row
   freezes the PID at once and sends the hitch to neutral after ``ROW_LOST_NEUTRAL_S``); the
   step's outcome is the trial-log line (:class:`StepRecord`);
5. ticks the hitch output (the guidance part's :meth:`~ecu.parts.RowGuidancePart.tick`) and
   updates the health table from every part's health;
6. with an operator UI attached (:attr:`EcuRuntime.ui`, an :class:`ecu.ui.bridge.UiBridge`),
   after the command left: applies the changes the UI queued (:meth:`apply_config`,
   :meth:`set_guidance`) and publishes a latest-wins snapshot; the UI never calls a part.

Health: every source and output has a :class:`~ecu.health.Health` (ok / degraded / failed +
reason); every change is recorded in :attr:`EcuRuntime.events` (the last
:data:`EVENTS_KEPT`) and logged.  Faults degrade the
right outputs (speed "not available", PID frozen and hitch to neutral) and recovery is automatic
when the cause goes away.  Exceptions inside a step are caught, counted and logged: nothing
crashes the process.  :meth:`shutdown` sends neutral and the heartbeat's shutdown value (255).

Latency: capture time of the oldest frame used in a control step -> the moment the hitch
command left (``clock()`` after the output accepted it), per step in :attr:`latency_s` and in
the trial log.
"""

from __future__ import annotations

import functools
import logging
import math
import re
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
from ecu.parts import (BUS_ERROR_HOLD_S, CLAIM_RETRY_S,  # noqa: F401 (re-exported for callers)
                       ROW_LOST_NEUTRAL_S, ControlOutcome, GroundSpeedPart, LatencyStat,
                       RowGuidancePart, ROW_KEYS)

log = logging.getLogger(__name__)

STALE_AFTER_PERIODS = 5      # no new frame for this many frame periods -> degraded ("stale")
DEAD_AFTER_S = 1.0           # no new frame for this long (and >= STALE) -> failed ("dead")
FROZEN_AFTER_FRAMES = 3      # identical consecutive frames -> camera degraded ("frozen")
BLACK_MEAN = 12.0            # mean grey level below -> "black frame"
SATURATED_FRACTION = 0.85    # share of pixels at >= 250 -> "saturated frame"
CHECK_SUBSAMPLE = 8          # the camera checks read every 8th row and column of a frame
HEALTH_PERIOD_S = 0.05       # the health table is due at least this often (ecu run)
MIN_WAIT_S = 0.001           # a due time in the past waits this long (no busy loop)


@functools.lru_cache(maxsize=512)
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


#: health events kept in :attr:`EcuRuntime.events`: a fault changes a few components' health a
#: few times (a flapping input a few times a second), so this is the last minutes to hours of
#: changes; older ones are counted (:attr:`EventLog.dropped`), not kept (the ECU runs for days)
EVENTS_KEPT = 1000


class EventLog:
    """The most recent :data:`EVENTS_KEPT` health events, oldest first (``log[-1]``, slices,
    iteration); :attr:`total` counts every event appended."""

    def __init__(self, keep: int | None = None) -> None:
        self._events: deque[HealthEvent] = deque(maxlen=keep or EVENTS_KEPT)
        self.total = 0

    def append(self, ev: HealthEvent) -> None:
        self._events.append(ev)
        self.total += 1

    @property
    def dropped(self) -> int:
        """Events no longer kept."""
        return self.total - len(self._events)

    def __len__(self) -> int:
        return len(self._events)

    def __iter__(self):
        return iter(self._events)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return list(self._events)[i]
        return self._events[i]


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
        sub = img[::CHECK_SUBSAMPLE, ::CHECK_SUBSAMPLE]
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


def make_ground_tracker(cfg: Any) -> Any:
    """See :func:`ecu.build.make_ground_tracker`."""
    from ecu.build import make_ground_tracker as make

    return make(cfg)


def _build_compat(cfg: EcuConfig, bus: can.BusABC | None, kw: dict[str, Any]) -> Any:
    """``EcuRuntime(cfg, bus, left=, right=, ground=, hitch=, hitch_port=, hitch_bus=, ...)``
    -> :func:`ecu.build.build_ecu` (``hitch`` "auto"/"pwm" = the configured output)."""
    from ecu.build import build_ecu

    cams = {k: kw.pop(k, None) for k in ("left", "right", "ground")}
    hitch, port, hbus = kw.pop("hitch", None), kw.pop("hitch_port", None), kw.pop("hitch_bus", None)
    configured = isinstance(hitch, str)
    return build_ecu(cfg, bus, cameras=cams, output=True if configured else hitch,
                     hitch=(hbus if hbus is not None else port) if configured else None, **kw)


class EcuRuntime:
    """The ECU (see the module docstring): runs the parts :func:`ecu.build.build_ecu` built.

    ``EcuRuntime(parts, on_step=...)`` runs built parts (``ecu run`` and ``ecu simulate`` do);
    ``EcuRuntime(cfg, bus, **build_ecu_options)`` builds them first (a shortcut for tests and
    tools), where ``left`` / ``right`` / ``ground`` are the cameras and ``hitch`` is an output
    object, None (no hitch) or ``"auto"`` (the configured one on ``hitch_port`` /
    ``hitch_bus``), as before :func:`~ecu.build.build_ecu` existed.

    :param on_step: called with every :class:`StepRecord` (the trial log).
    """

    def __init__(self, parts: Any, bus: can.BusABC | None = None, *,
                 on_step: Callable[[StepRecord], None] | None = None, **build: Any) -> None:
        from ecu.build import EcuParts

        if not isinstance(parts, EcuParts):
            parts = _build_compat(parts, bus, build)
        elif build or bus is not None:
            raise TypeError("EcuRuntime(parts): the parts are built; pass no build options")
        self.parts = parts
        cfg = self.cfg = parts.cfg
        self.bus = parts.bus
        self.clock = parts.clock
        self.sources = {f"{k}_camera": parts.cameras.get(k) for k in ("left", "right", "ground")}
        self.monitors = {k: CameraMonitor(k, getattr(s, "period_s", 0.04))
                         for k, s in self.sources.items() if s is not None}
        self.hitch = parts.hitch
        self.tracker = parts.tracker
        self.isobus = parts.isobus
        self.runner = parts.runner
        self.node = parts.node
        self.speed_sender = parts.speed_sender
        self.canopy = parts.canopy                 # canopy-height part (ground.canopy_estimation)
        self.canopy_sender = parts.canopy_sender
        self.wheel = parts.wheel
        self.gnss = parts.gnss
        self.on_step = on_step
        self.guidance = RowGuidancePart(
            cfg, parts.detector, parts.pid, self.hitch, self.clock, node=self.node,
            speed=self.optical_speed, bus_health=lambda: self._health.get("bus"),
            has_row_cameras=any(self.sources[k] is not None for k in ROW_KEYS),
            hitch_angle=parts.hitch_angle)
        self._init_state()

    def _init_state(self) -> None:
        """Counters, health bookkeeping and the state of the control step."""
        self.events = EventLog()
        self.errors = 0
        self.steps = 0
        self.speed_latency = LatencyStat()
        self._health: dict[str, Health] = {}
        self._been_ok: set[str] = set()
        self.ground = GroundSpeedPart(self.tracker, self.speed_sender,
                                      self.cfg.isobus.speed_stale_s,
                                      self.clock, self.speed_latency.add,
                                      correct=self._canopy_step if self.canopy is not None
                                      else None)
        #: files the ECU writes (bus log, trial CSV): objects with ``error`` (None or the first
        #: write failure); a failure is the health component "logging", never a bus error
        self.log_sinks: list[Any] = [lst for lst in (self.runner.listeners if self.runner
                                                     is not None else ()) if hasattr(lst, "error")]
        self.started = False
        self.stopped = False
        # the operator UI (ecu.ui.bridge.UiBridge): publishes snapshots and applies queued
        # change requests between steps; None = no UI
        self.ui: Any = None
        self.last_record: StepRecord | None = None
        self.last_frames: dict[str, CapturedFrame] = {}   # newest frame per camera, good or bad
        self._change_note = ""

    # ------------------------------------------------------------------ lifecycle
    def start(self, now: float) -> None:
        """Begin address claim, mark the cameras as started and the hitch at neutral."""
        self.started = True
        for m in self.monitors.values():
            m.started = now
        if self.isobus is not None:
            self.isobus.start(now)
        self._safe(lambda: self.guidance.start(now), "hitch neutral")

    def shutdown(self, now: float) -> None:
        """Hitch to neutral, heartbeat shutdown value (255), stop transmitting. Idempotent."""
        if self.stopped:
            return
        self.stopped = True
        if self.hitch is not None:
            self._safe(lambda: self.hitch.neutral(now, "shutdown"), "hitch neutral")
            self._safe(lambda: self.hitch.tick(now), "hitch tick")
        if self.isobus is not None:
            self._safe(lambda: self.isobus.shutdown(now), "isobus shutdown")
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
        if self.isobus is not None:
            self._safe(lambda: self.isobus.step(now), "bus pump")
        self._safe(lambda: self._pull_frames(now), "frames")
        outcome = self._safe(lambda: self.guidance.step(now), "control")
        if outcome is not None:
            self._safe(lambda: self._record(now, outcome), "control")
        self._safe(lambda: self.guidance.tick(now), "hitch tick")
        self._safe(lambda: self._update_health(now), "health")
        if self.ui is not None:     # after the command left: publishing never delays it
            self._safe(lambda: self.ui.between_steps(self, now), "ui")

    def next_due(self, now: float) -> float:
        """When the next step has something to do (s, this runtime's clock): the control
        slot, the ISOBUS node's timers (claim, heartbeat, speed broadcast), the next frame of
        each camera (its period after the last one) and the health table
        (``HEALTH_PERIOD_S``); at least ``MIN_WAIT_S`` after ``now``.  ``ecu run`` waits on
        the bus until then (a received frame wakes it at once)."""
        due = [now + HEALTH_PERIOD_S]
        if self.guidance.next_control is not None:
            due.append(self.guidance.next_control)
        if self.node is not None:
            d = self.node.next_due()
            if d is not None:
                due.append(d)
        for key, mon in self.monitors.items():
            period = self.sources[key].period_s
            t = (mon.last_t if mon.last_t is not None else now) + period
            due.append(t if t > now else now + period / 4)   # a late camera: look again soon
        return max(min(due), now + MIN_WAIT_S)

    def wait(self, now: float) -> None:
        """Block until :meth:`next_due` (in the bus when there is one: a frame ends the wait)."""
        timeout = self.next_due(now) - now
        if self.runner is not None:
            self.runner.wait(timeout)
        else:
            time.sleep(timeout)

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
                self.guidance.observe_row(key, fr, self.monitors[key].check(fr))
        if self.sources["ground_camera"] is not None:
            for fr in self._grab("ground_camera", now):
                self.last_frames["ground_camera"] = fr
                ok = self.monitors["ground_camera"].check(fr)
                self._ground(fr, ok, now)

    def _ground(self, fr: CapturedFrame, ok: bool, now: float) -> None:
        self.ground.on_frame(fr.image, fr.t_s, ok, self.monitors["ground_camera"].frame_health)
        if ok:
            self.guidance.observe_heading(self.ground.sample, fr.t_s)

    @property
    def _speed(self) -> Any:
        """The tracker's last speed sample (None after a bad frame)."""
        return self.ground.sample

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
        return self.ground.speed_mps()

    def _reading(self, rx: Any, now: float) -> float | None:
        if rx is None:
            return None
        r = rx.reading(now)
        return r.speed_mps if r.valid else None

    def _record(self, now: float, c: ControlOutcome) -> None:
        """The trial-log line of one control step (:attr:`on_step`)."""
        self.steps += 1
        pid, est = self.guidance.pid, c.estimate
        gains = pid.last.gains if pid.last is not None else None
        rec = StepRecord(
            t_s=now, est_offset_cm=float(est.offset_cm) if c.valid else None, est_valid=c.valid,
            fusion=getattr(getattr(est, "case", None), "value", "") if est else "none",
            u=c.u, command=c.command, command_unit=getattr(self.hitch, "unit", "%"),
            optical_speed_mps=c.speed_mps, gnss_speed_mps=self._reading(self.gnss, now),
            wheel_speed_mps=self._reading(self.wheel, now), latency_s=c.latency_s,
            hitch_neutral=self.guidance.hitch_neutral, kp=gains.kp if gains else None,
            change=self._change_note,
            canopy_height_cm=self.canopy.height_cm if self.canopy is not None else None)
        self._change_note = ""
        self.last_record = rec
        if self.on_step is not None:
            self.on_step(rec)

    # the row-guidance part's state, as callers (the UI bridge, tests) read it
    pid = property(lambda self: self.guidance.pid)
    detector = property(lambda self: self.guidance.detector)
    orientation = property(lambda self: self.guidance.orientation)
    period_s = property(lambda self: self.guidance.period_s)
    latency = property(lambda self: self.guidance.latency)
    last_estimate = property(lambda self: self.guidance.last_estimate)
    _next_control = property(lambda self: self.guidance.next_control)
    _hitch_neutral = property(lambda self: self.guidance.hitch_neutral)
    _hitch_neutral_reason = property(lambda self: self.guidance.hitch_neutral_reason)

    @property
    def operator_hold(self) -> str:
        """Non-empty: the operator holds the hitch at neutral (why and who)."""
        return self.guidance.operator_hold

    def _neutral_reason(self, now: float) -> str:
        """Why the hitch must be at neutral now ('' = it may be commanded)."""
        return self.guidance.neutral_reason(now)

    # ------------------------------------------------------------------ operator changes
    def apply_config(self, cfg: EcuConfig, who: str, changed: Iterable[str] = ()) -> None:
        """Use ``cfg`` from the next control step on (an operator's tuning, checked by the
        caller against the schema and the limits).  Only what can change live is taken: PID
        gains, limits and schedule, the hitch mapping, plant and row parameters; the hitch
        output, rates, buses and ports stay as built.  Recorded in the events and the next
        trial-log line as ``changed`` by ``who``."""
        note = ", ".join(changed) or "config"
        self.cfg = cfg
        self.guidance.retune(cfg)
        self._change_note = f"{note} by {who}"
        t = self._event_time()
        self.events.append(HealthEvent(t, "config", "changed", self._change_note))
        log.warning("config changed: %s", self._change_note)

    def set_guidance(self, engaged: bool, who: str) -> None:
        """Engage guidance, or hold the hitch at neutral (from the next control step)."""
        self.guidance.operator_hold = "" if engaged else f"operator hold ({who})"
        t = self._event_time()
        what = "engaged" if engaged else "hold"
        self.events.append(HealthEvent(t, "guidance", what, f"guidance {what} by {who}"))
        log.warning("guidance %s by %s", what, who)

    def _event_time(self) -> float:
        """The time of an operator change: the last control step (0 before the first)."""
        t = self.guidance.last_control
        return t if t is not None else 0.0

    # ------------------------------------------------------------------ health
    def health(self, now: float | None = None) -> dict[str, Health]:
        """The health table (component -> Health) as of the last step."""
        return dict(self._health)

    def _update_health(self, now: float) -> None:
        table: dict[str, Health] = {}
        for k, m in self.monitors.items():
            table[k] = m.health(now)
        guidance = self.guidance.health(now)
        hitch = guidance.pop("hitch", None)
        table.update(guidance)                        # row, orientation
        if self.sources["ground_camera"] is not None:
            table["ground_speed"] = worst(self.ground.health, table["ground_camera"])
        if self.isobus is not None:
            table.update(self.isobus.health(now))
        if self.log_sinks:
            errs = [s.error for s in self.log_sinks if getattr(s, "error", None)]
            table["logging"] = Health.failed(f"write failed: {errs[0]}") if errs \
                else Health.good()
        if hitch is not None:
            table["hitch"] = hitch
        for k, h in table.items():
            old = self._health.get(k)
            # the reason's kind is computed only when the reason text changed (and cached)
            if old is None or old.state != h.state or (
                    h.state != State.OK and old.reason != h.reason
                    and _reason_kind(old.reason) != _reason_kind(h.reason)):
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
        if self.isobus is not None:
            out.update(self.isobus.stats())
        return out

    @property
    def claim_retries(self) -> int:
        """How often the address claim was started again after CLAIM_RETRY_S without one."""
        return self.isobus.claim_retries if self.isobus is not None else 0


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
