"""The parts of the ECU that have their own ``step(now)`` and ``health``.

:class:`IsobusPart` -- our control function on the ISOBUS: the bus runner (pump), the node
(address claim, requests, heartbeat), the ground-based speed sender and the wheel / GNSS speed
receivers; its health is two rows of the health table, ``bus`` and ``network``.

:class:`GroundSpeedPart` -- optical ground speed: each ground camera frame through the tracker
into the speed sender; its health is the ``ground_speed`` row.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Callable

import can

from ecu.health import Health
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
                 wheel: Any, gnss: Any) -> None:
        self.bus, self.runner, self.node = bus, runner, node
        self.speed_sender, self.wheel, self.gnss = speed_sender, wheel, gnss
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
        return {"bus": {"rx": r.rx, "tx": r.tx, "tx_errors": r.tx_errors,
                        "rx_errors": r.rx_errors, "rx_error_frames": r.rx_error_frames,
                        "rx_remote_frames": r.rx_remote_frames, "rx_dropped": r.rx_dropped},
                "address": self.node.address,
                "claim_send_failed": self.node.stats.claim_send_failed,
                "ground_speed_sent": self.speed_sender.sent}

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
