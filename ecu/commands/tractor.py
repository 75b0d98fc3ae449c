"""`ecu tractor`: the tractor emulator (TECU at 240 + GNSS receiver) on any python-can bus.

It claims its address, sends wheel-based speed with slip and NMEA 2000 SOG, requests address
claims and prints the ground-based speed it receives next to its truth.
"""

from __future__ import annotations

import argparse
import random
import sys
import time

from ecu.cli import count, number, positive


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tractor", help="emulate a tractor (TECU + GNSS) on a CAN bus")
    p.add_argument("-i", "--interface", default="virtual", help="python-can interface (virtual)")
    p.add_argument("-c", "--channel", default="vcan0", help="python-can channel (vcan0)")
    p.add_argument("-b", "--bitrate", type=number(int, 1, unit="bit/s"), default=None,
                   help="bit/s (e.g. 250000)")
    p.add_argument("--speed-kmh", type=number(float, -50.0, 230.0, unit="km/h"), default=6.0,
                   help="true ground speed (6 km/h)")
    p.add_argument("--duration", type=positive("s"), default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--log", metavar="FILE", help="bus log (.log = can-utils candump format)")
    p.add_argument("--seed", type=count(0), default=None, help="random seed (slip, GNSS noise)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ecu.isobus.runner import BusRunner, open_log
    from ecu.sim.tractor import Tractor

    speed = args.speed_kmh / 3.6
    kw = {"bitrate": args.bitrate} if args.bitrate else {}
    from ecu.isobus.runner import open_bus

    bus = open_bus(args.interface, args.channel, **kw)
    listeners = [open_log(args.log)] if args.log else []
    runner = BusRunner(bus, listeners=listeners, loopback=True)
    tractor = runner.add(Tractor(runner.send, lambda now: speed, random.Random(args.seed)))
    next_print = time.monotonic() + 1.0
    printed = 0
    t0 = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - t0 < args.duration:
            runner.pump()
            if time.monotonic() >= next_print:
                next_print += 1.0
                fresh = tractor.stats.frames > printed     # records is a bounded window
                printed = tractor.stats.frames
                if fresh:
                    r = tractor.records[-1]
                    ours = "n/a" if r.ours_mps is None else f"{r.ours_mps:.3f}"
                    print(f"{r.time_s - t0:8.2f} s  ground speed from SA {r.source}: {ours} m/s"
                          f"  truth {r.truth_mps:.3f} m/s  wheel {tractor.wheel_mps:.3f} m/s",
                          flush=True)
                else:
                    print(f"{time.monotonic() - t0:8.2f} s  no ground-based speed received "
                          f"(tecu address {tractor.tecu.address})", flush=True)
            time.sleep(0.001)
    except KeyboardInterrupt:
        pass
    finally:
        summary = tractor.summary()
        try:
            tractor.shutdown(runner.clock())
        finally:
            runner.stop_listeners()
            bus.shutdown()
    for k, v in summary.items():
        print(f"{k}: {v}", file=sys.stdout)
    return 0
