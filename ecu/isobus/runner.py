"""Drive nodes from a python-can bus: read non-blockingly, hand frames over, tick, send.

:class:`BusRunner` is the only place that touches a ``can.BusABC``; nodes see frames and time.
The clock is injected (``time.monotonic`` by default; the simulator passes its own), and every
frame is stamped with that clock, sent or received, before it reaches the listeners (e.g. a
bus log writing classic can-utils ``.log`` lines).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Any, Callable, Iterable

import can

from ecu.errors import BusError
from ecu.ratelog import RepeatLimiter

log = logging.getLogger(__name__)


class BusRunner:
    """Pumps one bus for a set of handlers (nodes, the tractor emulator, ...).

    :param bus: an open python-can bus (the caller owns and shuts it down).
    :param clock: returns seconds; drives ``now`` for handlers and frame timestamps.
    :param listeners: python-can listeners (``can.Logger``, ``can.BufferedReader``...) that see
        every received and every sent frame.
    :param loopback: also hand our own sent frames to the other handlers of this runner (for
        several nodes sharing one bus object, e.g. the tractor's ECU and GNSS receiver).
    :param max_frames_per_pump: the frame budget of one :meth:`pump` (frames handed to the
        handlers); frames beyond it wait in a backlog for the next pump.
    :param backlog: the most frames waiting for a later pump; when it is full the oldest is
        dropped and counted in :attr:`rx_dropped` (a flood costs frames, never the timers).
    """

    def __init__(self, bus: can.BusABC, clock: Callable[[], float] = time.monotonic,
                 listeners: Iterable[can.Listener] = (), loopback: bool = False,
                 max_frames_per_pump: int = 200, channel: str | None = None,
                 log_offset_s: float | None = None, backlog: int = 2000) -> None:
        self.bus = bus
        self.clock = clock
        self._warn = RepeatLimiter(log)     # a broken bus: one line per 5 s, counted
        #: channel name written into frames (and so into the log)
        self.channel = channel or str(getattr(bus, "channel_id", None)
                                      or getattr(bus, "channel", None) or "can0")
        #: frame timestamp = now + log_offset_s (default: wall-clock epoch seconds)
        self.log_offset_s = (time.time() - clock()) if log_offset_s is None else log_offset_s
        self.listeners = list(listeners)
        self.handlers: list[Any] = []
        self.loopback = loopback
        self.max_frames = max_frames_per_pump
        self.backlog_max = backlog
        self._backlog: deque[tuple[can.Message, float]] = deque()
        #: received frames dropped unhandled because the backlog was full
        self.rx_dropped = 0
        #: error frames and remote frames received (they carry no data for the handlers)
        self.rx_error_frames = 0
        self.rx_remote_frames = 0
        self.listener_errors = 0
        self.rx = 0
        self.tx = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self.last_error: str = ""
        self._pending: list[tuple[can.Message, float]] = []

    def add(self, handler: Any) -> Any:
        """Register a handler with ``on_frame(frame, now)`` and ``tick(now)``; returns it."""
        self.handlers.append(handler)
        return handler

    def send(self, frame: can.Message, now: float | None = None) -> None:
        """Transmit one frame (the ``send`` callable to give nodes), stamped with ``now``: the
        time its sender sent it at (the step's ``now``; None = read the clock).  Raises
        BusError."""
        if now is None:
            now = self.clock()
        frame.timestamp = now + self.log_offset_s
        frame.channel = self.channel
        frame.is_rx = False
        try:
            self.bus.send(frame, timeout=0.05)
        except (can.CanError, OSError, ValueError) as e:
            self.tx_errors += 1
            self.last_error = str(e)
            raise BusError(f"CAN send failed: {e}") from e
        self.tx += 1
        self._listen(frame)
        if self.loopback:
            self._pending.append((frame, now))

    def _dispatch(self, frame: can.Message, now: float) -> None:
        for h in self.handlers:
            h.on_frame(frame, now)

    def pump(self) -> int:
        """Read the waiting frames (non-blocking) into the bounded backlog, hand at most
        ``max_frames_per_pump`` of them to the handlers, then tick every handler: the time a
        pump spends on frames is bounded, so periodic sends stay on time whatever the load.

        Returns the number of frames handed over. Bus read errors are counted, never raised.
        """
        self._read()
        if self._warn.pending:          # no clock read per pump on a healthy bus
            self._warn.flush(self.clock())
        n = 0
        backlog = self._backlog
        while backlog and n < self.max_frames:
            frame, t = backlog.popleft()
            self._dispatch(frame, t)
            n += 1
        now = self.clock()
        for h in self.handlers:
            h.tick(now)
        while self._pending:
            own, self._pending = self._pending, []
            for frame, t in own:
                self._dispatch(frame, t)
        return n

    def wait(self, timeout_s: float) -> bool:
        """Block until a frame arrives or ``timeout_s`` passed (the frames go to the backlog,
        handled by the next :meth:`pump`): a loop sleeps in the bus until its next due time
        instead of polling.  True when a frame arrived."""
        before = self.rx
        self._read(max(0.0, timeout_s))
        return self.rx > before

    def _read(self, first_timeout_s: float = 0.0) -> None:
        """Move every frame waiting on the bus (at most ``backlog`` per call) to the backlog;
        the first read may wait ``first_timeout_s`` for a frame."""
        timeout = first_timeout_s
        for _ in range(self.backlog_max):
            try:
                frame = self.bus.recv(timeout=timeout)
                timeout = 0
            except (can.CanError, OSError, ValueError) as e:
                self.rx_errors += 1
                self.last_error = str(e)
                self._warn.warn(self.clock(), "receive failed", f"CAN receive failed: {e}")
                return
            if frame is None:
                return
            now = self.clock()
            frame.timestamp = now + self.log_offset_s
            if frame.channel is None:
                frame.channel = self.channel
            self.rx += 1
            self._listen(frame)
            if frame.is_error_frame:
                self.rx_error_frames += 1
            elif frame.is_remote_frame:
                self.rx_remote_frames += 1
            if len(self._backlog) >= self.backlog_max:
                self._backlog.popleft()
                self.rx_dropped += 1
            self._backlog.append((frame, now))

    def _listen(self, frame: can.Message) -> None:
        """Hand ``frame`` to the listeners; a listener that fails (a log on a full disk) is
        counted in :attr:`listener_errors`, never a bus error."""
        for lst in self.listeners:
            try:
                lst.on_message_received(frame)
            except Exception as e:
                self.listener_errors += 1
                if self.listener_errors <= 3:
                    log.error("bus listener %s failed: %s", type(lst).__name__, e)

    @property
    def backlog(self) -> int:
        """Frames received and not yet handed to the handlers."""
        return len(self._backlog)

    def run(self, duration_s: float | None = None, poll_s: float = 0.001,
            should_stop: Callable[[], bool] = lambda: False,
            sleep: Callable[[float], None] = time.sleep) -> None:
        """Pump until ``duration_s`` (clock seconds) has passed or ``should_stop()``."""
        t0 = self.clock()
        while not should_stop():
            if duration_s is not None and self.clock() - t0 >= duration_s:
                break
            self.pump()
            sleep(poll_s)

    def stop_listeners(self) -> None:
        """Flush and close the listeners (e.g. the log file)."""
        for lst in self.listeners:
            try:
                lst.stop()
            except Exception as e:  # a log that cannot close must not hide the real result
                log.warning("closing listener failed: %s", e)


def open_log(path: str) -> can.Listener:
    """A bus log for ``path``: ``.log`` = classic can-utils candump lines
    (:class:`ecu.isobus.buslog.CandumpLogWriter`, which Wireshark opens), written line-complete
    and flushed at least every second by :class:`ecu.outputs.FlushingLogger` (a write failure
    is kept in its ``error``, never raised to the bus); any other suffix python-can's
    ``can.Logger`` (``.asc``, ``.blf``, ``.csv``...)."""
    from ecu.errors import InputError
    from ecu.outputs import FlushingLogger

    try:
        if str(path).lower().endswith(".log"):
            return FlushingLogger(path)
        return can.Logger(path)
    except (OSError, ValueError, InputError) as e:
        raise BusError(f"bus log {path!r}: cannot open: {e}") from e


VCAN_HINT = ("this kernel has no SocketCAN (Errno 97, address family not supported): use the "
             "virtual interface (-i virtual, or isobus.bus.interface = \"virtual\") or run the "
             "command inside tools/vcan-vm, a small VM where vcan0 is up")


def open_bus(interface: str, channel: str | None, *, name: str | None = None,
             **kw: Any) -> can.BusABC:
    """``can.Bus(interface=..., channel=..., **kw)``, or a :class:`BusError` of one line that
    names the bus (``name``, default "INTERFACE CHANNEL"), with a hint where the cause is
    known: no SocketCAN in the kernel (:data:`VCAN_HINT`), no such network interface."""
    import errno

    try:
        return can.Bus(interface=interface, channel=channel, **kw)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        why = str(e)
        code = getattr(e, "errno", None)
        if code == errno.EAFNOSUPPORT:
            why = VCAN_HINT
        elif code == errno.ENODEV:
            why = (f"no network interface {channel!r} (for a virtual one: ip link add dev "
                   f"{channel} type vcan && ip link set up {channel})")
        raise BusError(f"cannot open CAN bus {name or f'{interface} {channel}'}: {why}") \
            from None
