"""Long runs keep flat memory (issue 13): nothing in a running simulation grows per step or per
event without a bound.  Count-based: the bounds are shrunk so that they fill within seconds of
simulated time, then every container reachable from the simulation is measured twice."""

from __future__ import annotations

import array
import collections
import random

import pytest

import ecu.runtime
import ecu.sim.serial_port
import ecu.sim.tractor
from ecu.commands.simulate import summary_text
from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import FAULT_KINDS, Fault, Simulation

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")

#: the per-step score arrays (8 bytes a value, what the summary's percentiles are taken over)
BY_DESIGN = ("._scored[",)


def _sizes(root, max_depth: int = 9) -> dict[str, int]:
    """``path -> len`` of every list, dict, set, deque without maxlen, bytearray and array
    reachable from ``root`` (attributes and container items; the first 20 items of each)."""
    out: dict[str, int] = {}
    seen: set[int] = set()
    stack = [(root, "sim", 0)]
    while stack:
        obj, path, depth = stack.pop()
        if id(obj) in seen or depth > max_depth:
            continue
        seen.add(id(obj))
        cls = type(obj)        # not isinstance: some objects (canopen's unset network) raise
        if issubclass(cls, (bytearray, array.array)):
            out[path] = len(obj)
            continue
        if issubclass(cls, collections.deque):
            if obj.maxlen is None:
                out[path] = len(obj)
            items = list(obj)[:20]
        elif issubclass(cls, (list, set, frozenset, tuple)):
            if not issubclass(cls, tuple):
                out[path] = len(obj)
            items = list(obj)[:20]
        elif issubclass(cls, dict):
            out[path] = len(obj)
            items = []
            for i, (k, v) in enumerate(obj.items()):
                if i >= 20:
                    break
                stack.append((v, f"{path}[{k!r}]", depth + 1))
        elif not issubclass(cls, type) and cls.__module__.split(".")[0] in (
                "ecu", "can", "canopen", "cantools") and "__dict__" in dir(cls):
            for k, v in object.__getattribute__(obj, "__dict__").items():
                stack.append((v, f"{path}.{k}", depth + 1))
            items = []
        else:
            items = []
        for i, v in enumerate(items):
            stack.append((v, f"{path}[{i}]", depth + 1))
    return out


@pytest.mark.parametrize("output", ["pwm", "j1939", "canopen"])
def test_nothing_grows_without_a_bound_in_a_long_run_with_every_fault(monkeypatch, channel,
                                                                      output):
    # shrink every bound so it fills within the first few simulated seconds
    monkeypatch.setattr(ecu.runtime, "EVENTS_KEPT", 8)
    monkeypatch.setattr(ecu.sim.tractor, "RECENT_RECORDS", 20)
    monkeypatch.setattr(ecu.sim.serial_port, "WRITTEN_KEEP_BYTES", 512)
    # every fault kind in turn, twice: 2-17.8 s (before the first count) and 18-33.8 s; a pivot
    # hitch with its angle sensor on the bus, so the sensor's faults apply too
    faults = tuple(Fault(k, t0 + 1.5 * i, t0 + 0.8 + 1.5 * i, "both" if "frame" in k else "left")
                   for t0 in (2.0, 18.0) for i, k in enumerate(FAULT_KINDS))
    assert faults[len(FAULT_KINDS) - 1].end_s <= 18.0
    snaps: dict[float, dict[str, int]] = {}
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=output),
                      orientation=cfg.orientation.replace(source="bus"))
    sim = SimConfig(duration_s=34.0, seed=2)
    sim = Simulation(sim.replace(implement=sim.implement.replace(hitch="pivot")), cfg,
                     channel=channel, vision="truth", faults=faults,
                     keep_trial=False)   # as ecu simulate

    def progress(frac: float) -> None:
        t = round(frac * 34.0)
        if t in (17, 33) and t not in snaps:
            snaps[t] = _sizes(sim)

    r = sim.run(progress=progress)
    a, b = snaps[17], snaps[33]
    assert len(a) > 50                                # the walk reached the parts
    grew = {p: (a[p], b[p]) for p in a if p in b and b[p] > a[p]
            and not any(x in p for x in BY_DESIGN)
            and not (p.endswith(".written") and b[p] <= 2 * 512)}   # trimmed at twice
    assert grew == {}
    # the bounded ones are full and count what they no longer hold
    assert len(r.health_events) == 8 and r.health_events_total > 16
    assert "older ones not kept" in summary_text(r)
    assert len(sim.tractor.records) == 20 and sim.tractor.stats.frames > 200
    if output == "pwm":
        assert len(sim.serial_port.written) <= 1024 < sim.serial_port.written_total


def test_tractor_summary_is_over_every_frame_not_only_the_kept_ones(bus_factory):
    from ecu.isobus.speed import Direction, GroundSpeedSender
    from ecu.isobus.name import Name, NameConfig
    from ecu.isobus.node import Node
    from ecu.isobus.runner import BusRunner

    class Clock:
        now = 0.0

        def __call__(self):
            return self.now

    clock = Clock()
    ecu_bus, tr_bus = bus_factory(), bus_factory()
    try:
        ecu_runner = BusRunner(ecu_bus, clock=clock)
        node = ecu_runner.add(Node(Name.from_config(NameConfig()), 128, ecu_runner.send,
                                   random.Random(1)))
        sender = GroundSpeedSender(node)
        node.add_app(sender)
        tr_runner = BusRunner(tr_bus, clock=clock, loopback=True)
        small = tr_runner.add(ecu.sim.tractor.Tractor(tr_runner.send, lambda t: 2.0,
                                                      random.Random(2), max_records=50))
        node.start(0.0)
        while clock.now < 120.0:
            clock.now += 0.005
            sender.update(2.0 + 0.1 * ((clock.now * 7) % 1), Direction.FORWARD, now=clock.now)
            ecu_runner.pump()
            tr_runner.pump()
    finally:
        ecu_bus.shutdown()
        tr_bus.shutdown()
    s = small.summary()
    assert len(small.records) == 50
    assert s["frames"] > 1150 and s["valid"] == s["frames"]    # 10 Hz over ~120 s
    assert s["mean_period_s"] == pytest.approx(0.1, abs=0.002)
    assert 0.0 < s["mean_error_mps"] < 0.1 and s["rmse_mps"] >= abs(s["mean_error_mps"])


def test_event_log_keeps_the_last_events_and_counts_all():
    log = ecu.runtime.EventLog(keep=10)
    for i in range(25):
        log.append(ecu.runtime.HealthEvent(float(i), "c", "ok", str(i)))
    assert len(log) == 10 and log.total == 25 and log.dropped == 15
    assert log[-1].reason == "24" and [e.reason for e in log[-3:]] == ["22", "23", "24"]
    assert [e.t_s for e in log][0] == 15.0


def test_emulated_serial_port_keeps_the_newest_bytes(monkeypatch):
    from ecu.sim.firmware_emu import FakeSerialPort

    port = FakeSerialPort()
    for i in range(20000):
        port.write(b"$PWM,%03d*00\n" % (i % 256))
    keep = ecu.sim.serial_port.WRITTEN_KEEP_BYTES
    assert keep <= len(port.written) <= 2 * keep
    assert port.written_total == 20000 * len(b"$PWM,000*00\n")
    assert bytes(port.written).endswith(b"$PWM,%03d*00\n" % (19999 % 256))
