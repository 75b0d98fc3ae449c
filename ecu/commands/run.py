"""`ecu run --config FILE [--check]`: the ECU on real hardware (cameras, CAN bus, serial port)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import Any, Callable

from ecu.cli import add_config_option, config_from_args, positive
from ecu.commands._ui import add_ui_options, start_ui, ui_wanted

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the ECU (or --check a config and its hardware)")
    add_config_option(p)
    p.add_argument("--check", action="store_true",
                   help="validate the config and open the hardware it names, then exit")
    p.add_argument("--duration", type=positive("s"), default=None, help="stop after this many s")
    p.add_argument("--trial-csv", metavar="FILE", help="trial log (one line per control step)")
    add_ui_options(p)
    p.set_defaults(func=run)


def _is_device(spec: str) -> bool:
    """A camera index ("0") or a device node, as opposed to a video file / image sequence."""
    return spec.strip().lstrip("-").isdigit() or spec.startswith("/dev/")


def open_camera(spec: str, fps: float, name: str, clock=time.monotonic,
                size: tuple[int, int] | None = None):
    """A threaded camera (:class:`ecu.runtime.ThreadedCamera`) on
    :func:`ecu.vision.camera.open_source` (a device asked for ``size`` px); files and image
    sequences are paced at ``fps``."""
    from ecu.runtime import ThreadedCamera
    from ecu.vision.camera import open_source

    src = open_source(spec, clock, size)
    return ThreadedCamera(src, 1.0 / fps, name, pace_s=0.0 if _is_device(spec) else 1.0 / fps)


class ReopeningCamera:
    """A camera that may be missing: opened by ``opener()`` in a background thread, retried
    every ``retry_s`` s while it cannot be opened or after it failed; :meth:`grab` raises
    :class:`~ecu.errors.SourceError` meanwhile, so the runtime reports the camera as failed
    (speed "not available", hitch neutral) and comes up without it."""

    def __init__(self, opener, period_s: float, name: str, retry_s: float = 2.0) -> None:
        import threading

        self.opener = opener
        self.period_s = period_s
        self.name = name
        self.retry_s = retry_s
        self.attempts = 0
        self._cam = None
        self._error = "opening"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"{name}-open", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        from ecu.errors import SourceError

        while not self._stop.is_set():
            with self._lock:
                need = self._cam is None
            if need:
                self.attempts += 1
                try:
                    cam = self.opener()
                except (SourceError, OSError) as e:
                    with self._lock:
                        self._error = f"cannot open: {e}"
                    if self.attempts == 1 or self.attempts % 30 == 0:
                        log.warning("%s: %s (retrying every %.0f s)", self.name, e, self.retry_s)
                else:
                    with self._lock:
                        self._cam = cam
                    log.info("%s: opened (attempt %d)", self.name, self.attempts)
            self._wake.wait(self.retry_s)
            self._wake.clear()

    def grab(self, now: float):
        from ecu.errors import SourceError

        with self._lock:
            cam, err = self._cam, self._error
        if cam is None:
            raise SourceError(f"{self.name}: {err} (retrying every {self.retry_s:g} s)")
        try:
            return cam.grab(now)
        except SourceError:
            with self._lock:
                self._cam = None
                self._error = "failed, reopening"
            cam.close()
            self._wake.set()
            raise

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        with self._lock:
            cam, self._cam = self._cam, None
        if cam is not None:
            cam.close()


PROBE_S = 1.0
"""`--check`: how long the J1939 hitch controller or the CANopen valve has to answer (s).  A
J1939 node answers a Request for Address Claimed within 250 ms (J1939-81), a CANopen server an
SDO upload within tens of ms; 1 s leaves room for a loaded controller."""
VIRTUAL_BUS = ("a bus inside this process: no tractor or hitch controller can be on it (on the "
               "implement: isobus.bus.interface = \"socketcan\", channel = \"can0\")")


def _check(cfg) -> list[tuple[str, str, str]]:
    """Open everything the config names, as ``ecu run`` would; return (item, status, detail)
    lines, status ``ok``, ``WARN``, ``FAIL`` or ``--`` (not tried).  The serial port gets the firmware handshake
    (``$CFG`` then ``$PNG``, within ``hitch.serial.connect_grace_s`` + 0.5 s); the CAN bus is
    opened (a virtual one is only a warning: nothing else can be on it)."""
    from ecu.errors import EcuError
    from ecu.isobus.runner import open_bus

    out: list[tuple[str, str, str]] = [("config", "ok", "valid")]
    for name, key, spec in (("left camera", "rows.left.source", cfg.rows.left.source),
                            ("right camera", "rows.right.source", cfg.rows.right.source),
                            ("ground camera", "ground.source", cfg.ground.source)):
        if not spec:
            out.append((f"{name} [{key}]", "ok", "not fitted (no source)"))
            continue
        try:
            from ecu.vision.camera import open_source

            src = open_source(spec)     # raises SourceError unless a first frame was read
            src.close()
            out.append((f"{name} [{key}]", "ok", f"{spec}: opened, frame read"))
        except Exception as e:
            out.append((f"{name} [{key}]", "FAIL", str(e)))
    b = cfg.isobus.bus
    bus_item = "CAN bus [isobus.bus]"
    bus = None
    try:
        bus = open_bus(b.interface, b.channel, bitrate=b.bitrate)
        if b.interface == "virtual":
            out.append((bus_item, "WARN", f"virtual {b.channel} opened, but it is {VIRTUAL_BUS}"))
        else:
            out.append((bus_item, "ok", f"{b.interface} {b.channel} opened"))
    except EcuError as e:
        out.append((bus_item, "FAIL", str(e)))
    hitch_item = f"hitch [hitch.output = {cfg.hitch.output}]"
    try:
        if cfg.hitch.output != "pwm":
            out.append(_check_can_hitch(cfg, bus, hitch_item))
        if cfg.orientation.source == "bus":
            out.append(_check_angle_sensor(cfg, bus, "hitch angle sensor [orientation.source = bus]"))
    finally:
        if bus is not None:
            bus.shutdown()
    if cfg.hitch.output == "pwm":
        from ecu.commands.firmware import connect, ping

        port = cfg.hitch.serial.port
        item = "serial port [hitch.serial.port]"
        try:
            link = connect(cfg.hitch, port, cfg.hitch.serial.connect_grace_s + 0.5)
            try:
                pong = ping(link, port)
            finally:
                link.close()
            out.append((item, "ok", f"{port}: firmware {pong.version} answered (up "
                                    f"{pong.uptime_ms} ms)"))
        except EcuError as e:
            out.append((item, "FAIL", str(e)))
    return out


def _check_can_hitch(cfg, bus, item: str) -> tuple[str, str, str]:
    """Ask the hitch device on the bus (:func:`probe_hitch`); the check line."""
    b = cfg.isobus.bus
    if bus is None:
        return (item, "--", "not tried: its CAN bus did not open")
    found = probe_hitch(bus, cfg.hitch)
    if found:
        return (item, "ok", found)
    what = (f"no J1939 hitch controller (NAME function {cfg.hitch.controller_name_function}, "
            f"hitch.controller_name_function) answered a Request for Address Claimed"
            if cfg.hitch.output == "j1939" else
            f"no CANopen valve at node {cfg.hitch.canopen_node_id} (hitch.canopen_node_id) "
            f"answered an SDO upload of 0x1000")
    return (item, "FAIL", f"{what} within {PROBE_S:g} s{_unheard(b)}")


def _unheard(b) -> str:
    """Why a device on bus config ``b`` may not have answered (the end of a FAIL line)."""
    return f"; virtual {b.channel} is {VIRTUAL_BUS}" if b.interface == "virtual" else \
        f" on {b.interface} {b.channel}: is it powered and on this bus?"


def _listen(bus, wait_s: float, answer: Callable[[Any], Any]) -> Any:
    """The first non-None ``answer(frame)`` of the frames received within ``wait_s``, or None."""
    end = time.monotonic() + wait_s
    while (left := end - time.monotonic()) > 0:
        m = bus.recv(left)
        if m is not None and (found := answer(m)) is not None:
            return found
    return None


def _check_angle_sensor(cfg, bus, item: str, wait_s: float = PROBE_S) -> tuple[str, str, str]:
    """Listen for the pivot's hitch angle sensor (``HitchAngle``, ``dbc/hitch_angle.dbc``) from
    ``orientation.bus_address`` (-1: any sender) for ``wait_s``; the check line."""
    from ecu.isobus.hitch_angle import PGN_HITCH_ANGLE, HitchAngleReceiver

    b = cfg.isobus.bus
    if bus is None:
        return (item, "--", "not tried: its CAN bus did not open")
    addr = cfg.orientation.bus_address
    # no address claims are heard in a second: any sender below the null address counts
    rx = HitchAngleReceiver(address=None if addr < 0 else addr, known_source=lambda sa: True)

    def answer(m):
        rx.on_frame(m, time.monotonic())
        return rx.latest
    msg = _listen(bus, wait_s, answer)
    if msg is None:
        who = "any sender" if addr < 0 else f"address {addr} (orientation.bus_address)"
        return (item, "FAIL", f"no HitchAngle (PGN {PGN_HITCH_ANGLE}) from {who} within "
                              f"{wait_s:g} s{_unheard(b)}")
    if msg.angle_deg is None:
        return (item, "FAIL", f"HitchAngle from address {msg.source}: {msg.reason}")
    note = " (the sensor says degraded)" if msg.degraded else ""
    return (item, "ok", f"HitchAngle from address {msg.source}: {msg.angle_deg:+.2f} deg{note}")


def probe_hitch(bus, hitch, wait_s: float = PROBE_S) -> str | None:
    """Ask the CAN hitch device whether it is there: J1939, a global Request for Address
    Claimed from the null address (allowed before we claim one) and an AddressClaimed back
    with the controller's NAME function; CANopen, an SDO upload of 0x1000 (device type) and
    the node's SDO response.  Returns what answered, or None after ``wait_s``."""
    import can

    from ecu import dbc
    from ecu.dbc import NULL_ADDRESS
    from ecu.isobus.name import Name
    from ecu.isobus.node import PGN_ADDRESS_CLAIMED

    if hitch.output == "j1939":
        db = dbc.load("isobus")
        bus.send(db.encode("Request", {"RequestedPGN": PGN_ADDRESS_CLAIMED}, source=NULL_ADDRESS))

        def answer(m: can.Message) -> str | None:
            if m.is_extended_id and dbc.pgn_of(m.arbitration_id) == PGN_ADDRESS_CLAIMED \
                    and len(m.data) == 8 and \
                    Name.from_bytes(bytes(m.data)).function == hitch.controller_name_function:
                return (f"J1939 hitch controller answered from address "
                        f"{m.arbitration_id & 0xFF} (NAME function "
                        f"{hitch.controller_name_function})")
            return None
    else:
        node = hitch.canopen_node_id
        bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False,
                             data=[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))

        def answer(m: can.Message) -> str | None:
            if not m.is_extended_id and m.arbitration_id == 0x580 + node and m.data[:4] == \
                    bytes([0x43, 0x00, 0x10, 0x00]):
                return (f"CANopen valve node {node} answered (device type "
                        f"0x{int.from_bytes(bytes(m.data[4:8]), 'little'):08X})")
            return None
    return _listen(bus, wait_s, answer)


def _print_check(lines: list[tuple[str, str, str]]) -> int:
    for item, status, detail in lines:
        print(f"{status:<4} {item}: {detail}")
    bad = sum(1 for _, st, _ in lines if st == "FAIL")
    warn = sum(1 for _, st, _ in lines if st == "WARN")
    if bad:
        print(f"check failed: {bad} problem(s)" + (f", {warn} warning(s)" if warn else ""))
        return 1
    print("check passed" + (f" with {warn} warning(s)" if warn else ""))
    return 0


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.check:
        return _print_check(_check(cfg))
    from ecu.analysis import trial_writer
    from ecu.build import build_ecu
    from ecu.control.hitch import output_class
    from ecu.outputs import check_output_file
    from ecu.isobus.runner import open_bus
    from ecu.runtime import EcuRuntime
    from ecu.signals import StopOnSignal

    b = cfg.isobus.bus
    if b.interface == "virtual":
        print(f"ecu run: warning: isobus.bus.interface = virtual: {b.channel} is {VIRTUAL_BUS}",
              file=sys.stderr)
    for opt, path in (("--trial-csv", args.trial_csv), ("isobus.bus.log_file", b.log_file)):
        if path:
            check_output_file(path, opt)
    bus = open_bus(b.interface, b.channel, bitrate=b.bitrate)
    listeners = []
    if b.log_file:
        from ecu.isobus.runner import open_log

        listeners.append(open_log(b.log_file))
    srcs = {}
    left, right = cfg.rows.left, cfg.rows.right
    for key, spec, fps, size in (
            ("left", left.source, 25.0, (left.width_px, left.height_px)),
            ("right", right.source, 25.0, (right.width_px, right.height_px)),
            ("ground", cfg.ground.source, cfg.ground.fps, None)):
        # a camera missing at start does not stop the ECU: it is failed and retried
        srcs[key] = ReopeningCamera(
            lambda spec=spec, fps=fps, key=key, size=size: open_camera(
                spec, fps, f"{key}_camera", size=size), 1.0 / fps, f"{key}_camera") \
            if spec else None
    trial = trial_writer(args.trial_csv) if args.trial_csv else None

    def _row(r) -> None:   # streamed: line-complete, flushed every second, nothing kept
        trial.write({"t_s": r.t_s, "est_offset_cm": r.est_offset_cm,
                     "est_valid": int(r.est_valid), "command": r.command,
                     "command_unit": r.command_unit, "optical_speed_mps": r.optical_speed_mps,
                     "gnss_speed_mps": r.gnss_speed_mps, "hitch": cfg.hitch.output,
                     "kp": r.kp, "canopy_height_cm": r.canopy_height_cm,
                     "change": r.change})

    hitch_bus = None
    if output_class(cfg.hitch.output).own_bus:
        # its own bus object on the channel: one reader per socket, or the two split the frames
        hitch_bus = open_bus(b.interface, b.channel, bitrate=b.bitrate)
    parts = build_ecu(cfg, bus, cameras=srcs, hitch=hitch_bus, listeners=listeners)
    ecu = EcuRuntime(parts, on_step=_row if trial is not None else None)
    if trial is not None:
        ecu.log_sinks.append(trial)
    server = None
    if ui_wanted(args, cfg):
        ecu.ui, server = start_ui(args, cfg)
    t0 = time.monotonic()
    with StopOnSignal() as stop:
        try:
            while not stop():
                now = time.monotonic()
                if args.duration is not None and now - t0 >= args.duration:
                    break
                ecu.step(now)
                ecu.wait(time.monotonic())   # until the next due time or a received frame
        finally:
            if server is not None:
                server.stop()
            ecu.shutdown(time.monotonic())
            ecu.close()
            bus.shutdown()
            if hitch_bus is not None:
                hitch_bus.shutdown()
            if trial is not None:
                trial.close()
    print(f"stopped{' by ' + stop.name if stop.signum else ''}: {ecu.steps} control steps, "
          f"{ecu.errors} errors", file=sys.stderr)
    errors = ecu.stats()["write_errors"]
    for e in errors:
        print(f"ecu run: error: write failed: {e}", file=sys.stderr)
    return 1 if errors else stop.exit_code
