"""`ecu bench isobus`: ground-based speed period on the bus over simulated time.

Our node and the tractor emulator run on two python-can virtual buses on one channel, each
driven by a :class:`~ecu.isobus.runner.BusRunner` whose clock is a simulated clock that steps
at irregular 1..7 ms ticks.  The ground-based speed frames are timestamped with the simulated
clock where the tractor receives them; the period statistics come from those timestamps.
"""

from __future__ import annotations

import argparse
import math
import random
import time
import uuid

import can

from ecu.cli import count, positive

NAME = "isobus"
HELP = ("ground-based speed period/jitter over simulated time (virtual bus, irregular ticks); "
        "--flood MIX: on the real clock under a hostile bus load (2 x --duration: 20 s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ecu.bench._flood import MIXES

    parser.add_argument("--duration", type=positive("s"), default=None,
                        help="simulated seconds (60); with --flood real seconds per phase (10)")
    parser.add_argument("--flood", choices=MIXES, default=None,
                        help="real-clock run, idle then flooded: GBSD period p50/p99/max, "
                             "control_rate_ratio (flood/idle), cpu_pct of the ECU loop")
    parser.add_argument("--rate", type=positive("frames/s"), default=2000.0,
                        help="flood frames per second (2000: about a full 250 kbit/s bus)")
    parser.add_argument("--min-tick-ms", type=positive("ms"), default=1.0)
    parser.add_argument("--max-tick-ms", type=positive("ms"), default=7.0)
    parser.add_argument("--seed", type=count(0), default=1)


class SimClock:
    """A settable clock (seconds)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def period_stats(times: list[float]) -> dict:
    """Mean period, standard deviation and max |period - mean| (ms) of a timestamp list."""
    periods = [b - a for a, b in zip(times, times[1:])]
    if not periods:
        return {"count": len(times)}
    mean = sum(periods) / len(periods)
    std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
    return {"count": len(times), "mean_period_ms": mean * 1000.0, "jitter_std_ms": std * 1000.0,
            "jitter_max_ms": max(abs(p - mean) for p in periods) * 1000.0,
            "min_period_ms": min(periods) * 1000.0, "max_period_ms": max(periods) * 1000.0}


def run_sim(duration_s: float = 60.0, tick_ms: tuple[float, float] = (1.0, 7.0),
            seed: int = 1, speed_mps: float = 2.5) -> dict:
    """Run ECU + tractor for ``duration_s`` simulated seconds; return the speed-frame stats."""
    from ecu.isobus.config import NameConfig
    from ecu.isobus.name import Name
    from ecu.isobus.node import Node
    from ecu.isobus.runner import BusRunner
    from ecu.isobus.speed import GroundSpeedSender
    from ecu.isobus.states import Direction
    from ecu.sim.tractor import Tractor

    rng = random.Random(seed)
    clock = SimClock()
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    tr_bus = can.Bus(interface="virtual", channel=channel)
    try:
        ecu_runner = BusRunner(ecu_bus, clock=clock)
        node = Node(Name.from_config(NameConfig()), 128, ecu_runner.send, random.Random(seed))
        sender = GroundSpeedSender(node)
        node.add_app(sender)
        ecu_runner.add(node)
        tr_runner = BusRunner(tr_bus, clock=clock, loopback=True)
        tractor = tr_runner.add(Tractor(tr_runner.send, lambda t: speed_mps, random.Random(seed + 1),
                                        max_records=int(duration_s * 20) + 100))   # every period
        node.start(0.0)
        wall0 = time.perf_counter()
        ticks = 0
        while clock.now < duration_s:
            clock.now += rng.uniform(*tick_ms) / 1000.0
            sender.update(speed_mps + 0.02 * math.sin(clock.now), Direction.FORWARD,
                          now=clock.now)
            ecu_runner.pump()
            tr_runner.pump()
            ticks += 1
        wall = time.perf_counter() - wall0
    finally:
        ecu_bus.shutdown()
        tr_bus.shutdown()
    times = [r.time_s for r in tractor.records]
    stats = period_stats(times)
    stats.update({"simulated_s": duration_s, "ticks": ticks, "wall_s": wall,
                  "tick_ms": list(tick_ms), "claimed_address": node.address,
                  "tractor_summary": tractor.summary(), "ecu_tx": ecu_runner.tx,
                  "tractor_tx": tr_runner.tx})
    return stats


def run(args: argparse.Namespace) -> dict:
    from ecu.bench import progress_of

    if args.flood is not None:
        from ecu.bench._flood import run_flood

        bar = progress_of(args, 2)
        bar.update(note=f"idle, then {args.flood} flood, {args.duration or 10.0:g} s each")
        res = run_flood(args.flood, args.duration or 10.0, args.rate, args.seed)
        bar.advance(2)
        return res
    res = run_sim(args.duration or 60.0, (args.min_tick_ms, args.max_tick_ms), args.seed)
    res["pass"] = bool(abs(res.get("mean_period_ms", 0) - 100.0) <= 1.0
                       and res.get("jitter_max_ms", 99) <= 10.0)
    return res
