"""The parts of the ECU that have their own ``step(now)`` and ``health``.

:class:`IsobusPart` -- our control function on the ISOBUS: the bus runner (pump), the node
(address claim, requests, heartbeat), the ground-based speed sender, the wheel / GNSS speed
receivers and the hitch angle receiver (``orientation.source = "bus"``; the row-guidance part
reads it); its health is two rows of the health table, ``bus`` and ``network``.

:class:`GroundSpeedPart` -- optical ground speed: each ground camera frame through the tracker
into the speed sender; its health is the ``ground_speed`` row.

:class:`RowGuidancePart` -- row guidance: the row detector -> PID -> hitch output at the PID
rate; its health is the ``row``, ``orientation`` and ``hitch`` rows.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import can
import numpy as np

from ecu.health import Health, State
from ecu.isobus.node import ClaimState
from ecu.isobus.states import Direction

log = logging.getLogger(__name__)

BUS_ERROR_HOLD_S = 1.0       # a bus error keeps the bus FAILED/DEGRADED this long
CLAIM_RETRY_S = 5.0          # without an address for this long -> claim again


class IsobusPart:
    """The ISOBUS part (see the module docstring); built by :func:`ecu.build.build_isobus`.

    ``step(now)`` pumps the bus (received frames to the node and the receivers, then the
    node's timers and the speed sender); ``health(now)`` -> ``{"bus": ..., "network": ...}``:
    bus errors (held ``BUS_ERROR_HOLD_S``), error / remote / dropped frames, and the address
    claim; without an address for ``CLAIM_RETRY_S`` it forgets the address table and claims
    again (counted in :attr:`claim_retries`).
    """

    def __init__(self, bus: can.BusABC, runner: Any, node: Any, speed_sender: Any,
                 wheel: Any, gnss: Any, hitch_angle: Any = None) -> None:
        self.bus, self.runner, self.node = bus, runner, node
        self.speed_sender, self.wheel, self.gnss = speed_sender, wheel, gnss
        self.hitch_angle = hitch_angle      # orientation.source bus, else None
        self.claim_retries = 0
        self._claim_lost_since: float | None = None
        self._bus_error_at: float | None = None
        self._bus_error = ""
        self._seen_tx_errors = 0
        self._seen_rx_errors = 0
        self._seen_send_failed = 0
        self._seen_rx_counts = (0, 0, 0)   # error frames, remote frames, dropped (runner)
        self._bus_warn_at: float | None = None
        self._bus_warn = ""

    def start(self, now: float) -> None:
        """Begin the address claim."""
        self.node.start(now)

    def step(self, now: float) -> None:
        """Pump the bus (``now`` is the runner's clock)."""
        self.runner.pump()

    def health(self, now: float) -> dict[str, Health]:
        return {"bus": self._bus_health(now), "network": self._network_health(now)}

    def shutdown(self, now: float) -> None:
        """Heartbeat shutdown value, stop transmitting, send what is queued."""
        self.node.shutdown(now)
        self.runner.pump()

    def stats(self) -> dict[str, Any]:
        r = self.runner
        out = {"bus": {"rx": r.rx, "tx": r.tx, "tx_errors": r.tx_errors,
                       "rx_errors": r.rx_errors, "rx_error_frames": r.rx_error_frames,
                       "rx_remote_frames": r.rx_remote_frames, "rx_dropped": r.rx_dropped},
               "address": self.node.address,
               "claim_send_failed": self.node.stats.claim_send_failed,
               "ground_speed_sent": self.speed_sender.sent}
        if self.hitch_angle is not None:
            out["hitch_angle"] = self.hitch_angle.stats()
        return out

    def _bus_health(self, now: float) -> Health:
        r = self.runner
        failed = self.node.stats.send_failed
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


class GroundSpeedPart:
    """Optical ground speed (see the module docstring).

    :meth:`on_frame` takes each ground camera frame (``ok`` = the camera checks passed):
    tracker -> ``speed_sender`` (None without a bus); a bad frame makes the speed not available
    at once, a tracker fault an error; one invalid estimate is not a fault (the sender holds the
    last speed until ``stale_s``), longer is "optical speed not valid".  ``correct(speed or
    None, t_s) -> speed`` (the canopy-height part) corrects the speed sent; a tracker that saw
    the ground move backwards sends direction reverse.
    """

    def __init__(self, tracker: Any, speed_sender: Any, stale_s: float,
                 clock: Callable[[], float], on_latency: Callable[[float], None],
                 correct: Callable[[float | None, float], float] | None = None) -> None:
        self.tracker, self.speed_sender, self.stale_s = tracker, speed_sender, stale_s
        self.clock, self._on_latency, self._correct = clock, on_latency, correct
        self.sample: Any = None                 # the tracker's last SpeedSample (None: bad frame)
        self.health = Health.good()
        self._valid_at: float | None = None

    def on_frame(self, image: Any, t_s: float, ok: bool, frame_health: Health) -> None:
        """One ground frame captured at ``t_s`` (s)."""
        if not ok:
            if self.speed_sender is not None:
                self.speed_sender.update(math.nan, valid=False, fault=False, now=t_s)
            self.health = frame_health
            self.sample = None
            return
        s = self.sample = self.tracker.update(image, t_s)
        valid = bool(getattr(s, "valid", False)) and s.speed_mps is not None \
            and math.isfinite(s.speed_mps)
        fault = bool(getattr(s, "fault", False))
        if fault:
            self.health = Health.degraded(f"tracker fault: {s.fault}"
                                          if isinstance(s.fault, str) else "tracker fault")
        elif not valid:
            if self._valid_at is None or t_s - self._valid_at > self.stale_s:
                self.health = Health.degraded("optical speed not valid")
        else:
            self._valid_at = t_s
            self.health = Health.good()
        speed = s.speed_mps if valid else math.nan
        if self._correct is not None:
            speed = self._correct(speed if valid else None, t_s)
        if self.speed_sender is not None:
            self.speed_sender.update(speed, valid=valid, fault=fault, now=t_s,
                                     direction=Direction.REVERSE if getattr(s, "reverse", False)
                                     else Direction.FORWARD)
            self._on_latency(max(0.0, self.clock() - t_s))

    def speed_mps(self) -> float | None:
        """The latest valid optical speed (m/s) or None."""
        s = self.sample
        if s is None or not getattr(s, "valid", False) or s.speed_mps is None \
                or not math.isfinite(s.speed_mps):
            return None
        return float(s.speed_mps)


ROW_LOST_NEUTRAL_S = 0.5     # row lost this long -> hitch to neutral
#: a row frame older than this many control periods (+ FRAME_AGE_MARGIN_S) is not a new
#: estimate: a camera that lags by more is as good as stale for steering
FRAME_AGE_PERIODS = 2
FRAME_AGE_MARGIN_S = 0.1
ROW_KEYS = ("left_camera", "right_camera")


class LatencyStat:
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


def health_of(obj: Any, now: float) -> Health:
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


def row_orientation(cfg: Any, detector: Any) -> Any:
    """The pivot-hitch orientation compensation of ``cfg.orientation``
    (:mod:`ecu.vision.orientation`), hooked into ``detector`` before its fusion; None when
    ``orientation.source`` is none or the detector has no hook (a truth model)."""
    from ecu.vision.orientation import make_row_orientation

    o = make_row_orientation(cfg.orientation, cfg.rows.left, cfg.rows.right, cfg.rows.travel_axis)
    if o is not None and hasattr(detector, "correct"):
        detector.correct = o.correct
        detector.row_angle = cfg.orientation.source == "row_cameras"   # what anchors it
        return o
    return None


@dataclass(frozen=True)
class ControlOutcome:
    """What one control step of :class:`RowGuidancePart` saw and did."""

    estimate: Any                 # the detector's estimate (None: no fresh row frame)
    valid: bool                   # a valid row offset was found
    u: float | None               # the PID output (None: frozen)
    command: float | None         # the command as it went out (V or %), None: not sent
    latency_s: float | None       # capture of the oldest frame used -> command out
    speed_mps: float | None       # the optical speed the PID was scheduled on


class RowGuidancePart:
    """Row guidance: the row detector on the newest left / right frames -> PID -> hitch
    output, at the PID rate (``hitch.pid.rate_hz``), with the orientation compensation of
    pivot hitches hooked into the detector; health rows ``row``, ``orientation`` and
    ``hitch``.

    The runtime hands it every checked row frame (:meth:`observe_row`) and ground sample
    (:meth:`observe_heading`); :meth:`step` runs the control when it is due and returns its
    :class:`ControlOutcome` (None when not due), :meth:`tick` services the hitch output (its
    watchdog and keep-alive).  A lost row freezes the PID at once and sends the hitch to
    neutral after ``ROW_LOST_NEUTRAL_S``; so do an operator hold (:attr:`operator_hold`), a
    missing address claim (outputs that ``needs_address``) and a transport that is down (the
    CAN bus for outputs ``on_bus``, the output's own health, a command that did not go out);
    the PID stays frozen while the output must stay at neutral and resumes bumplessly.

    :param speed: the latest valid optical speed (m/s) or None (the PID's gain schedule).
    :param bus_health: the ``bus`` row of the health table as of the last step, or None.
    :param hitch_angle: the ISOBUS part's hitch angle receiver (``orientation.source`` bus):
        each control step hands its messages and the capture time of the row frames it uses
        to the orientation before the detector.
    """

    def __init__(self, cfg: Any, detector: Any, pid: Any, hitch: Any, clock: Callable[[], float],
                 *, node: Any = None, speed: Callable[[], float | None] = lambda: None,
                 bus_health: Callable[[], Health | None] = lambda: None,
                 has_row_cameras: bool = True, hitch_angle: Any = None) -> None:
        self.detector, self.pid, self.hitch, self.clock, self.node = detector, pid, hitch, clock, node
        self.hitch_angle = hitch_angle
        self.orientation = row_orientation(cfg, detector)    # pivot hitches; None = off
        self.period_s = 1.0 / cfg.hitch.pid.rate_hz
        self._speed, self._bus_health = speed, bus_health
        self.has_row_cameras = has_row_cameras
        self.latency = LatencyStat()
        self.next_control: float | None = None
        self.last_control: float | None = None
        self.last_estimate: Any = None
        self.operator_hold = ""       # non-empty: the operator holds the hitch at neutral
        self.hitch_neutral = True
        self.hitch_neutral_reason = "start"
        self._latest: dict[str, Any] = {k: None for k in ROW_KEYS}
        self._used_seq: dict[str, int] = {}
        self._row_lost_since: float | None = None
        self._row_health = Health.good()
        self._output_sent = True   # the last command / neutral went out

    # ------------------------------------------------------------------ lifecycle
    def start(self, now: float) -> None:
        """The first control slot is now; the hitch goes to neutral."""
        self.next_control = now
        if self.hitch is not None:
            self.hitch.neutral(now, "start")

    def retune(self, cfg: Any) -> None:
        """Take an operator's live tuning: PID gains, limits and schedule, plant and row
        parameters (a new row detector when it is ours), the hitch mapping."""
        self.pid = self.pid.retuned(cfg.hitch.pid)
        from ecu.vision.rows import RowDetector

        if type(self.detector) is RowDetector:
            self.detector = RowDetector(cfg.plants, cfg.rows)
            self.orientation = row_orientation(cfg, self.detector)
        if self.hitch is not None and hasattr(self.hitch, "cfg"):
            self.hitch.cfg = cfg.hitch     # its mapping reads cfg on every command

    # ------------------------------------------------------------------ inputs
    def observe_row(self, key: str, frame: Any, ok: bool) -> None:
        """A left / right camera frame (``ok``: it passed the camera checks)."""
        self._latest[key] = frame if ok else None
        if ok and self.orientation is not None:
            self.orientation.observe(key.split("_")[0], frame.image, frame.t_s)

    def observe_heading(self, sample: Any, t_s: float) -> None:
        """The ground tracker's sample of a good frame (heading for the orientation)."""
        if sample is not None and self.orientation is not None:
            self.orientation.observe_heading(getattr(sample, "heading_deg", math.nan),
                                             bool(getattr(sample, "valid", False)), t_s)

    # ------------------------------------------------------------------ schedule
    def due(self, now: float) -> bool:
        return self.next_control is not None and now + 1e-9 >= self.next_control

    def step(self, now: float) -> ControlOutcome | None:
        """The control step when it is due (the slot advances even if the step raises; a
        step that fell behind does not try to catch up)."""
        if not self.due(now):
            return None
        try:
            return self._control(now)
        finally:
            assert self.next_control is not None
            self.next_control += self.period_s
            if self.next_control < now:
                self.next_control = now + self.period_s

    def tick(self, now: float) -> None:
        """Service the hitch output (its watchdog, keep-alive and transport)."""
        if self.hitch is not None:
            self.hitch.tick(now)

    # ------------------------------------------------------------------ control
    def _fresh_row_frames(self, now: float) -> tuple[Any, Any]:
        """The newest left / right frames not used yet and not too old (each is used once; an
        old frame is not a new estimate)."""
        fresh = []
        for key in ROW_KEYS:
            fr = self._latest[key]
            ok = fr is not None and self._used_seq.get(key) != fr.seq and \
                now - fr.t_s <= FRAME_AGE_PERIODS * self.period_s + FRAME_AGE_MARGIN_S
            fresh.append(fr if ok else None)
            if fr is not None:
                self._used_seq[key] = fr.seq
        return fresh[0], fresh[1]

    def _control(self, now: float) -> ControlOutcome:
        lf, rf = self._fresh_row_frames(now)
        used = [f.t_s for f in (lf, rf) if f is not None]     # the frames' capture times
        if self.orientation is not None:
            at_s = self.orientation.frames_at_s = sum(used) / len(used) if used else None
            if self.hitch_angle is not None:
                self.orientation.observe_bus(self.hitch_angle.latest, now, at_s=at_s,
                                             recent=self.hitch_angle.recent)
        est = self.detector.estimate(lf.image if lf else None, rf.image if rf else None) \
            if (lf or rf) else None
        self.last_estimate = est
        speed = self._speed()
        dt = self.period_s if self.last_control is None else max(1e-3, now - self.last_control)
        self.last_control = now
        must_neutral = self.neutral_reason(now) if self.hitch is not None else ""
        valid, u = self._guide(est, bool(lf or rf), now, dt, speed, bool(must_neutral))
        command, latency = self._drive_hitch(u, used, now, must_neutral)
        return ControlOutcome(est, valid, u, command, latency, speed)

    def _guide(self, est: Any, any_frame: bool, now: float, dt: float, speed: float | None,
               hold: bool) -> tuple[bool, float | None]:
        """(estimate valid, u): the PID on a valid estimate, frozen while ``hold`` (an output
        that must stay at neutral: no wind-up against an implement nobody steers, and a
        bumpless resume); without one the PID is frozen and the row flagged lost."""
        if est is not None and est.valid and est.offset_cm is not None:
            self._row_lost_since = None
            self._row_health = Health.good()
            if hold:
                self.pid.freeze()
                return True, None
            self.pid.unfreeze()
            return True, self.pid.update(float(est.offset_cm), dt, speed)
        self.pid.freeze()
        if self._row_lost_since is None:
            self._row_lost_since = now
        why = getattr(est, "reason", "") if est is not None else ""
        self._row_health = Health.degraded(
            (f"row lost: {why}" if why else "row lost") if any_frame else "no row frames")
        return False, None

    def _drive_hitch(self, u: float | None, used_t: list[float], now: float,
                     must_neutral: str) -> tuple[float | None, float | None]:
        """Neutral when it must be, else the command ``u`` (None: hold, the PID is frozen and
        the output keeps its own keep-alive).  Returns (command as sent, or None when it did
        not go out; latency s)."""
        if self.hitch is None:
            return None, None
        must_neutral = must_neutral or self.neutral_reason(now)   # the row may be lost now
        if must_neutral:
            if not self.hitch_neutral or self.hitch_neutral_reason != must_neutral:
                log.info("hitch to neutral: %s", must_neutral)
            res = self.hitch.neutral(now, must_neutral)
            self._output_sent = getattr(res, "sent", True) is not False
            self.hitch_neutral = True
            self.hitch_neutral_reason = must_neutral
            return None, None
        if u is None:
            return None, None
        res = self.hitch.command(u, now)
        self._output_sent = getattr(res, "sent", True) is not False
        self.hitch_neutral = False
        self.hitch_neutral_reason = ""
        latency = None
        if used_t:
            latency = max(0.0, self.clock() - min(used_t))
            self.latency.add(latency)
        # the trial log records what went out: nothing while the transport is down
        return (_command_value(res, u) if self._output_sent else None), latency

    def neutral_reason(self, now: float) -> str:
        """Why the hitch must be at neutral now ('' = it may be commanded)."""
        if self.operator_hold:
            return self.operator_hold
        if self._row_lost_since is not None and now - self._row_lost_since >= ROW_LOST_NEUTRAL_S:
            return self._row_health.reason or "row lost"
        if getattr(self.hitch, "needs_address", False) and self.node is not None \
                and not self.node.claimed:
            return "no address claimed"
        return self._transport_down(now)

    def _transport_down(self, now: float) -> str:
        """Why the hitch output's transport is down ('' = up): the CAN bus for the outputs
        ``on_bus`` (bus-off, send errors), the output's own health (serial link), or the last
        command that did not go out."""
        if self.hitch is None:
            return ""
        if getattr(self.hitch, "on_bus", False):
            bus = self._bus_health()
            if bus is not None and bus.state is State.FAILED:
                return f"output transport down ({bus.reason})"
        hh = health_of(self.hitch, now)
        if hh.state is State.FAILED:
            return f"output failed ({hh.reason})"
        if not self._output_sent:
            return "output transport down (last command not sent)"
        return ""

    # ------------------------------------------------------------------ health
    def health(self, now: float) -> dict[str, Health]:
        """``row`` (with row cameras), ``orientation`` (pivot hitches) and ``hitch`` (with an
        output; DEGRADED while held at neutral for a reason other than the start)."""
        out: dict[str, Health] = {}
        if self.has_row_cameras:
            out["row"] = self._row_health
        if self.orientation is not None:
            out["orientation"] = self.orientation.health()
        if self.hitch is not None:
            hh = health_of(self.hitch, now)
            if self.hitch_neutral and self.hitch_neutral_reason not in ("", "start") \
                    and hh.state is State.OK:
                hh = Health.degraded(f"neutral: {self.hitch_neutral_reason}")
            out["hitch"] = hh
        return out


def _command_value(res: Any, u: float) -> float | None:
    """The command as sent (V or %) from what the hitch output returned."""
    for attr in ("volts", "percent", "value", "command"):
        v = getattr(res, attr, None)
        if isinstance(v, (int, float)):
            return float(v)
    if isinstance(res, (int, float)) and not isinstance(res, bool):
        return float(res)
    return float(u)
