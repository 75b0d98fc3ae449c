"""`ecu firmware ping|set DUTY|status --port PORT`: bench work on the hitch PWM firmware.

Opens the port (any pyserial URL), waits for the board (an Uno resets on open), configures it
like the runtime does, sends one request and prints the answer.  ``set`` holds the duty by
re-sending it at the control rate for ``--hold`` seconds (the firmware goes back to neutral
after its 250 ms command timeout when we stop).
"""

from __future__ import annotations

import argparse
import time

from ecu.cli import add_config_option, config_from_args, count, number, positive
from ecu.control.pwm_output import serial_neutral_duty
from ecu.control.serial_link import ECHO_REASON, SerialLink, url_opener
from ecu.errors import LinkError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("firmware", help="talk to the hitch PWM firmware on a serial port")
    add_config_option(p)
    p.add_argument("--port", help="pyserial URL or device (default: hitch.serial.port)")
    p.add_argument("--wait", type=positive("s"), default=3.0, help="seconds to wait for the board")
    # the README's form `ecu firmware ping --port X` works too: the options after the action
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--port", default=argparse.SUPPRESS,
                        help="pyserial URL or device (default: hitch.serial.port)")
    common.add_argument("--wait", type=positive("s"), default=argparse.SUPPRESS,
                        help="seconds to wait for the board (3)")
    fsub = p.add_subparsers(dest="fw_cmd", metavar="ACTION", required=True)
    fsub.add_parser("ping", help="firmware version and uptime", parents=[common])
    fsub.add_parser("status", help="duty, watchdog timeouts, bad lines", parents=[common])
    sp = fsub.add_parser("set", help="set the PWM duty (0..255)", parents=[common])
    sp.add_argument("duty", type=count(0, 255))
    sp.add_argument("--hold", type=number(float, 0, unit="s"), default=0.0,
                    help="keep sending it for this many s")
    p.set_defaults(func=run)


def _pump(link: SerialLink, until, limit_s: float) -> bool:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        link.tick(time.monotonic())
        if until():
            return True
        time.sleep(0.002)
    return False


def connect(hitch, url: str, wait_s: float) -> SerialLink:
    """Open ``url`` and configure the board as the runtime does (``$CFG`` until it answers,
    at most ``wait_s``; an Uno resets on open); returns the link UP, or raises
    :class:`LinkError` of one line naming the port and why: it cannot be opened, it echoes
    what we write (``loop://``: not a firmware, fails at once), no answer."""
    serial_cfg = hitch.serial.replace(port=url)   # errors name the port actually opened
    link = SerialLink(serial_cfg, serial_neutral_duty(hitch), url_opener(url, hitch.serial.baudrate))
    c = link.counters
    _pump(link, lambda: link.up or c.echoes > 0 or c.connect_failures > 0, wait_s)
    if not link.up:
        why = link.last_error
        link.close()
        if c.echoes:
            raise LinkError(f"{url}: not a firmware: {ECHO_REASON}")
        if c.connect_failures:
            raise LinkError(f"{url}: no answer from the firmware: {why}")
        raise LinkError(f"{url}: no answer from the firmware within {wait_s:g} s ({why})")
    return link


def ping(link: SerialLink, url: str):
    """``$PNG`` on an UP link: the :class:`~ecu.control.serial_link.FirmwarePong`."""
    link.ping(time.monotonic())
    if not _pump(link, lambda: link.last_pong is not None, 1.0):
        raise LinkError(f"{url}: no answer to $PNG ({link.last_error})")
    return link.last_pong


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args).hitch
    url = args.port or cfg.serial.port
    link = connect(cfg, url, args.wait)
    try:
        now = time.monotonic
        if args.fw_cmd == "ping":
            pong = ping(link, url)
            print(f"firmware {pong.version}, up {pong.uptime_ms} ms")
        elif args.fw_cmd == "status":
            link.request_status(now())
            if not _pump(link, lambda: link.last_status is not None, 1.0):
                raise LinkError(f"{url}: no answer to $STA ({link.last_error})")
            s = link.last_status
            print(f"duty {s.duty}, timeouts {s.timeouts}, bad lines {s.bad_lines}")
        else:
            end = now() + args.hold
            while True:
                link.send_duty(args.duty, now())
                if not _pump(link, lambda: link.last_ack_duty == args.duty, 1.0):
                    raise LinkError(f"{url}: $PWM,{args.duty} not acknowledged ({link.last_error})")
                if now() >= end:
                    break
                _pump(link, lambda: False, 1.0 / cfg.pid.rate_hz)
            print(f"duty {args.duty} acknowledged")
    finally:
        link.close()
    return 0
