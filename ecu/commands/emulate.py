"""`ecu emulate valve|hitch`: run a hitch-side device emulator on a CAN bus in real time.

* ``valve``: the CiA 408 style CANopen proportional valve (:class:`ecu.sim.valve_canopen.ValveEmu`,
  node id ``--node-id``, default 16): heartbeat, SDO, RPDO1 set-point, TPDO1 status.
* ``hitch``: the J1939 side-shift hitch controller
  (:class:`ecu.sim.hitch_j1939.HitchControllerEmu`): address claim, ``HitchCommand`` in,
  ``HitchStatus`` out, neutral by itself on command loss.

Every state change is printed as one JSON line on stdout (``{"t": monotonic s, "wall": epoch s,
"event": ..., ...}``): ``start``, ``state`` (the emulator's state changed) and, on exit
(``--duration`` over, SIGTERM or Ctrl-C), ``stop`` with the counters.  Used by the vcan tests,
where the device runs in its own process and is killed and restarted.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import sys
import time
from typing import Any, Callable

import can

from ecu.cli import count, number, positive


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="emulate the CANopen valve or the J1939 hitch controller "
                                       "on a CAN bus (real time, JSON-lines state log)")
    p.add_argument("device", choices=("valve", "hitch"), help="which device to emulate")
    p.add_argument("-i", "--interface", default="socketcan",
                   help="python-can interface (socketcan)")
    p.add_argument("-c", "--channel", default="vcan0", help="python-can channel (vcan0)")
    p.add_argument("-b", "--bitrate", type=number(int, 1, unit="bit/s"), default=None,
                   help="bit/s (e.g. 250000)")
    p.add_argument("--node-id", type=count(1, 127), default=16, help="valve: CANopen node id (16)")
    p.add_argument("--address", type=count(0, 253), default=0x90,
                   help="hitch: preferred source address (144)")
    p.add_argument("--duration", type=positive("s"), default=None, metavar="S",
                   help="stop after S seconds (default: until SIGTERM / Ctrl-C)")
    p.add_argument("--seed", type=count(0), default=None, help="hitch: random seed (claim delay)")
    p.add_argument("--poll-ms", type=number(float, 0.1, 100.0, unit="ms"), default=2.0,
                   help="loop period in ms (2)")
    p.set_defaults(func=main)


def _emit(event: str, **fields: Any) -> None:
    rec = {"t": round(time.monotonic(), 6), "wall": round(time.time(), 6), "event": event}
    rec.update(fields)
    print(json.dumps(rec, sort_keys=True), flush=True)


class _Valve:
    """ValveEmu on its own bus, with a state snapshot for the change log."""

    def __init__(self, bus: can.BusABC, node_id: int) -> None:
        from ecu.sim.valve_canopen import ValveEmu

        self.emu = ValveEmu(bus, node_id=node_id)
        self.info = {"device": "valve", "node_id": node_id}

    def tick(self, now: float) -> None:
        self.emu.tick(now)

    def state(self) -> dict[str, Any]:
        e = self.emu
        return {"nmt": e.nmt_state, "active": e.active, "fault": e.fault,
                "commanded": e.setpoint != 0, "rpdo_timeouts": e.rpdo_timeouts}

    def counters(self) -> dict[str, Any]:
        e = self.emu
        return {"rpdos": e._seen, "rpdo_timeouts": e.rpdo_timeouts,
                "actual_pct": round(e.actual_pct, 3), "setpoint": e.setpoint}

    def close(self) -> None:
        self.emu.close()


class _Hitch:
    """HitchControllerEmu with its own Node on a BusRunner."""

    def __init__(self, bus: can.BusABC, address: int, seed: int | None) -> None:
        from ecu.isobus.runner import BusRunner
        from ecu.sim.hitch_j1939 import HitchControllerEmu

        self.runner = BusRunner(bus)
        self.emu = HitchControllerEmu.on_bus(self.runner.send, rng=random.Random(seed),
                                             preferred_address=address)
        self.runner.add(self.emu.node)
        self.emu.node.start(self.runner.clock())
        self.info = {"device": "hitch", "preferred_address": address}

    def tick(self, now: float) -> None:
        self.runner.pump()

    def state(self) -> dict[str, Any]:
        e = self.emu
        return {"claim": e.node.state.value, "address": e.node.address, "mode": e.mode.name,
                "fault": e.fault.name, "commanded": e.commands > 0 and e.mode.name != "NEUTRAL"}

    def counters(self) -> dict[str, Any]:
        e = self.emu
        return {"commands": e.commands, "bad_commands": e.bad_commands, "timeouts": e.timeouts,
                "position_pct": round(e.position_pct, 3), "address": e.node.address}

    def close(self) -> None:
        try:
            self.emu.node.shutdown(self.runner.clock())
        finally:
            self.runner.stop_listeners()


def main(args: argparse.Namespace) -> int:
    poll = args.poll_ms / 1000.0
    kw = {"bitrate": args.bitrate} if args.bitrate else {}
    from ecu.isobus.runner import open_bus

    bus = open_bus(args.interface, args.channel, **kw)
    stop = {"flag": False, "why": "duration"}

    def _sig(signum: int, frame: Any) -> None:
        stop["flag"] = True
        stop["why"] = signal.Signals(signum).name

    old = {s: signal.signal(s, _sig) for s in (signal.SIGTERM, signal.SIGINT)}
    dev: Any = None
    try:
        dev = _Valve(bus, args.node_id) if args.device == "valve" else \
            _Hitch(bus, args.address, args.seed)
        _emit("start", interface=args.interface, channel=args.channel, **dev.info)
        last: dict[str, Any] | None = None
        t0 = time.monotonic()
        tick: Callable[[float], None] = dev.tick
        while not stop["flag"]:
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            tick(now)
            st = dev.state()
            if st != last:
                _emit("state", **st)
                last = st
            time.sleep(poll)
        _emit("stop", reason=stop["why"], **dev.counters())
    finally:
        try:
            if dev is not None:
                dev.close()
        finally:
            bus.shutdown()
            for s, h in old.items():
                signal.signal(s, h)
    sys.stdout.flush()
    return 0
