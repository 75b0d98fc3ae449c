"""`ecu bench isobus --flood MIX`: the ECU on the real clock under a hostile bus load.

The real :class:`~ecu.runtime.EcuRuntime` (no cameras, no hitch: its bus pump, ground-based
speed sender and control step) runs on ``time.monotonic`` with the loop ``ecu run`` uses (step,
sleep 2 ms), once idle and once while a second thread floods a python-can virtual bus on the
same channel at ``rate`` frames/s (default 2000, about a full 250 kbit/s bus of 8-byte
extended frames).  The ground-based speed frames are timed where they leave (a listener on the
ECU's runner, real-clock send times).

Mixes: ``claims`` (Address Claimed of random NAMEs on random addresses other than ours),
``requests`` (global Requests for Address Claimed), ``random`` (random identifiers and data,
minus claims of our own address, which a lower NAME would rightly win), ``ignored`` (PGNs we
do not handle), ``unknown-wheel`` (wheel-based speed from an address nobody claimed).
"""

from __future__ import annotations

import random
import sys
import threading
import time
import uuid
from typing import Callable

import can

from ecu import dbc as dbcmod
from ecu.dbc import pgn_of

MIXES = ("claims", "requests", "random", "ignored", "unknown-wheel")
PGN_GBSD = 65097
LOOP_SLEEP_S = 0.002   # as in `ecu run`


def frame_maker(mix: str, our_address: int, rng: random.Random) -> Callable[[], can.Message]:
    """A function returning the next flood frame of ``mix``."""
    db = dbcmod.load("isobus")
    if mix not in MIXES:
        raise ValueError(f"--flood: expected one of {', '.join(MIXES)}, got {mix!r}")
    others = [a for a in range(0, 254) if a != our_address]

    def claims() -> can.Message:
        data = rng.getrandbits(64).to_bytes(8, "little")
        sa = rng.choice(others)
        return can.Message(arbitration_id=(6 << 26) | (0xEEFF << 8) | sa, data=data)

    def requests() -> can.Message:
        return db.encode("Request", {"RequestedPGN": 60928}, source=rng.choice(others))

    def rand() -> can.Message:
        while True:
            fid = rng.getrandbits(29)
            if not (pgn_of(fid) == 60928 and fid & 0xFF == our_address):
                break
        n = rng.randint(0, 8)
        return can.Message(arbitration_id=fid, data=rng.getrandbits(64).to_bytes(8, "little")[:n])

    def ignored() -> can.Message:
        pgn = 0xFF00 | rng.randint(0, 255)   # proprietary B: nobody here handles them
        return can.Message(arbitration_id=(6 << 26) | (pgn << 8) | rng.choice(others),
                           data=rng.getrandbits(64).to_bytes(8, "little"))

    def unknown_wheel() -> can.Message:
        return db.encode("WheelBasedSpeedAndDistance",
                         {"WheelBasedSpeed": 2.5, "WheelBasedDistance": 0,
                          "MaxTimeOfTractorPower": 0, "KeySwitchState": 0,
                          "ImplementStartStopPermitted": 0,
                          "OperatorDirectionReversed": 0, "WheelBasedDirection": 1},
                         source=0x9A)

    return {"claims": claims, "requests": requests, "random": rand, "ignored": ignored,
            "unknown-wheel": unknown_wheel}[mix]


class _SendTimes(can.Listener):
    """Records the send time (real clock) of every ground-based speed frame."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self.clock = clock
        self.times: list[float] = []

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_rx and msg.is_extended_id and pgn_of(msg.arbitration_id) == PGN_GBSD:
            self.times.append(self.clock())


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def _flood_loop(bus: can.BusABC, make: Callable[[], can.Message], rate_hz: float,
                stop: threading.Event, counter: dict) -> None:
    """Send ``rate_hz`` frames/s in 2 ms batches on the real clock; drain what we receive.

    The frames are built before the clock starts (1 s of them, reused), so the generator costs
    the interpreter little beyond python-can's own send."""
    frames = [make() for _ in range(max(1, int(rate_hz)))]
    batch_s = 0.002
    t0 = time.monotonic()
    sent = 0
    cpu0 = time.thread_time()
    while not stop.is_set():
        due = int((time.monotonic() - t0) * rate_hz)
        while sent < due:
            try:
                bus.send(frames[sent % len(frames)])
            except can.CanError:
                counter["send_failed"] += 1
            sent += 1
        while bus.recv(timeout=0) is not None:
            pass
        time.sleep(batch_s)
    counter["sent"] = sent
    counter["wall_s"] = time.monotonic() - t0
    counter["cpu_s"] = time.thread_time() - cpu0


def run_phase(duration_s: float, mix: str | None, rate_hz: float, seed: int) -> dict:
    """Run the ECU for ``duration_s`` real seconds, under ``mix`` at ``rate_hz`` (None = idle)."""
    from ecu.config import EcuConfig
    from ecu.runtime import EcuRuntime

    cfg = EcuConfig()
    channel = f"flood-{uuid.uuid4().hex[:8]}"
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    flood_bus = can.Bus(interface="virtual", channel=channel)
    times = _SendTimes(time.monotonic)
    counter = {"sent": 0, "send_failed": 0}
    stop = threading.Event()
    try:
        ecu = EcuRuntime(cfg, ecu_bus, listeners=[times], rng=random.Random(seed))
        t0 = time.monotonic()
        while not ecu.node.claimed and time.monotonic() - t0 < 2.0:   # claim on a quiet bus
            ecu.step(time.monotonic())
            time.sleep(LOOP_SLEEP_S)
        flood = None
        # the flood comes from other nodes, not from our process: hand the GIL over quickly
        # so the generator thread does not hold the ECU loop for a 5 ms switch interval
        switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        if mix is not None:
            make = frame_maker(mix, ecu.node.address, random.Random(seed))
            flood = threading.Thread(target=_flood_loop, daemon=True,
                                     args=(flood_bus, make, rate_hz, stop, counter))
            flood.start()
        times.times.clear()
        steps0 = ecu.steps
        rx0 = ecu.runner.rx
        cpu0 = time.thread_time()
        t0 = time.monotonic()
        loops = 0
        while (now := time.monotonic()) - t0 < duration_s:
            ecu.speed_sender.update(2.5, now=now)
            ecu.step(now)
            loops += 1
            time.sleep(LOOP_SLEEP_S)
        wall = time.monotonic() - t0
        cpu = time.thread_time() - cpu0
        sys.setswitchinterval(switch)
        stop.set()
        if flood is not None:
            flood.join(5.0)
        address = ecu.node.address
        stats = ecu.stats()
        node_stats = ecu.node.stats
        ecu.shutdown(time.monotonic())
        ecu.close()
    finally:
        stop.set()
        ecu_bus.shutdown()
        flood_bus.shutdown()
    periods = [(b - a) * 1000.0 for a, b in zip(times.times, times.times[1:])]
    out: dict = {
        "wall_s": wall, "loops": loops, "control_steps": stats["steps"] - steps0,
        "control_rate_hz": (stats["steps"] - steps0) / wall,
        "cpu_pct": 100.0 * cpu / wall, "address_at_end": address,
        "rx_frames": stats["bus"]["rx"] - rx0, "rx_dropped": stats["bus"]["rx_dropped"],
        "gbsd_frames": len(times.times),
        "requests_answered": node_stats.requests_answered,
        "requests_coalesced": node_stats.requests_coalesced,
        "ecu_tx_frames": stats["bus"]["tx"],
    }
    if periods:
        out["gbsd_period_ms"] = {"p1": _percentile(periods, 0.01),
                                 "p50": _percentile(periods, 0.5),
                                 "p99": _percentile(periods, 0.99), "max": max(periods),
                                 "min": min(periods)}
        out["gbsd_periods_outside_90_110_ms"] = sum(1 for p in periods if abs(p - 100) > 10)
        out["gbsd_gaps_over_150_ms"] = sum(1 for p in periods if p > 150)
    if mix is not None:
        out["flood"] = {"mix": mix, "frames": counter["sent"],
                        "rate_hz": counter["sent"] / max(1e-9, counter.get("wall_s", wall)),
                        "generator_cpu_pct": 100.0 * counter.get("cpu_s", 0.0)
                        / max(1e-9, counter.get("wall_s", wall))}
    return out


def run_flood(mix: str, duration_s: float = 10.0, rate_hz: float = 2000.0, seed: int = 1) -> dict:
    """Idle phase, then the flood phase; the issue-13 figures at the top level."""
    frame_maker(mix, 128, random.Random(0))   # reject an unknown mix before running
    idle = run_phase(duration_s, None, rate_hz, seed)
    flood = run_phase(duration_s, mix, rate_hz, seed)
    res: dict = {"mix": mix, "rate_hz": rate_hz, "duration_s": duration_s,
                 "gbsd_period_ms": flood.get("gbsd_period_ms"),
                 "control_rate_ratio": flood["control_rate_hz"] / idle["control_rate_hz"]
                 if idle["control_rate_hz"] else None,
                 "cpu_pct": flood["cpu_pct"], "idle": idle, "flooded": flood,
                 "clock": "time.monotonic (real time)"}
    g = flood.get("gbsd_period_ms") or {}
    res["pass"] = bool(g and abs(g["p99"] - 100.0) <= 10.0 and abs(g["p1"] - 100.0) <= 10.0
                       and g["max"] <= 150.0 and res["control_rate_ratio"] is not None
                       and abs(res["control_rate_ratio"] - 1.0) <= 0.05)
    return res
