"""`ecu simulate` paths beyond the default: an external tractor on the same bus (in real time,
as `ecu tractor` runs in another process on vcan0), --realtime pacing, and the PWM path through
the real firmware ELF in simavr."""

from __future__ import annotations

import random
import threading
import time

import can
import pytest

from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Simulation

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


class TractorThread:
    """`ecu tractor` in miniature: the tractor emulator on its own bus, real-time clock."""

    def __init__(self, channel: str, speed_mps: float) -> None:
        from ecu.isobus.runner import BusRunner
        from ecu.sim.tractor import Tractor

        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.runner = BusRunner(self.bus, clock=time.monotonic, loopback=True)
        self.tractor = self.runner.add(Tractor(self.runner.send, lambda now: speed_mps,
                                               random.Random(5)))
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            self.runner.run(should_stop=self.stop.is_set, poll_s=0.002)
        except BaseException as e:  # reported by the test
            self.errors.append(e)

    def __enter__(self) -> "TractorThread":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.bus.shutdown()


def test_external_tractor_in_real_time(channel):
    """The simulated ECU (--external-tractor --realtime) and a tractor emulator that runs on its
    own thread in real time exchange speeds: the ECU gets wheel speed and GNSS SOG, the tractor
    records our ground-based speed."""
    sim = SimConfig(duration_s=3.0, seed=2)
    with TractorThread(channel, sim.driver.speed_kmh / 3.6) as tr:
        r = Simulation(sim, EcuConfig(), channel=channel, external_tractor=True,
                       realtime=True).run()
    assert not tr.errors and not tr.thread.is_alive()
    assert r.settings["tractor"] == "external" and r.settings["realtime"]
    assert r.wall_s >= sim.duration_s * 0.99          # paced (a lower bound only)
    per = r.bus["per_message"]
    assert per.get("WheelBasedSpeedAndDistance", 0) >= 10, per
    assert per.get("CogSogRapidUpdate", 0) >= 3, per
    assert r.gnss_speed_p95_mps is not None and r.gnss_speed_p95_mps < 0.5
    s = tr.tractor.summary()
    assert s["valid"] >= 5, s                          # our speed reached the tractor
    assert abs(s["mean_error_mps"]) < 0.1, s
    assert s["ecu_addresses"], s                       # it saw our address claim
    assert r.runtime["errors"] == 0


def test_simavr_firmware_pwm_path(channel):
    from ecu.sim import simavr_port

    why = simavr_port.unavailable_reason()
    if why:
        pytest.skip(why)
    s = Simulation(SimConfig(duration_s=3.0, seed=1), EcuConfig(), channel=channel,
                   firmware="simavr")
    r = s.run()
    port = s.serial_port
    assert isinstance(port, simavr_port.SimavrFirmwarePort)
    assert b"$PWM," in bytes(port.written)             # duty commands reached the ELF
    assert not port.is_open                            # closed at teardown
    assert port.watchdog_resets == 0
    assert r.settings["firmware"] == "simavr"
    assert r.row_valid_pct > 90
    assert r.lateral_p95_cm < 3.0
    hitch = [e for e in r.health_events if e["component"] == "hitch"]
    assert hitch and hitch[-1]["state"] == "ok", hitch
    assert r.runtime["errors"] == 0


def test_firmware_choice_is_checked():
    from ecu.errors import InputError

    with pytest.raises(InputError, match="firmware: expected one of emu, simavr, got 'avr'"):
        Simulation(SimConfig(duration_s=1.0), EcuConfig(), firmware="avr")


class DeviceThread:
    """`ecu emulate hitch|valve` in miniature: a hitch device on its own bus and thread, real
    time; records the positions and modes it went through."""

    def __init__(self, channel: str, kind: str, node_id: int = 16) -> None:
        self.kind = kind
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        if kind == "j1939":
            from ecu.isobus.runner import BusRunner
            from ecu.sim.hitch_j1939 import HitchControllerEmu

            self.runner = BusRunner(self.bus, clock=time.monotonic)
            self.emu = HitchControllerEmu.on_bus(self.runner.send, rng=random.Random(3))
            self.runner.add(self.emu.node)
            self.emu.node.start(time.monotonic())
            self._tick = lambda now: self.runner.pump()
        else:
            from ecu.sim.valve_canopen import ValveEmu

            self.emu = ValveEmu(self.bus, node_id=node_id)
            self._tick = self.emu.tick
        self.positions: list[float] = []
        self.modes: set[str] = set()
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)

    def position(self) -> float:
        return self.emu.position_pct if self.kind == "j1939" else self.emu.actual_pct

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                self._tick(time.monotonic())
                self.positions.append(self.position())
                if self.kind == "j1939":
                    self.modes.add(self.emu.mode.name)
                time.sleep(0.002)
        except BaseException as e:  # reported by the test
            self.errors.append(e)

    def __enter__(self) -> "DeviceThread":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5.0)
        if self.kind == "canopen":
            self.emu.close()
        self.bus.shutdown()


def _recording(s: Simulation) -> list[tuple[float | None, float]]:
    """Wrap the external-hitch physics step: (position % the ECU's output reports, cylinder
    angle deg) after every physics step."""
    seen: list[tuple[float | None, float]] = []
    make = s._make_external_hitch

    def wrapped(out):
        kind, step = make(out)

        def rec_step(dt, ty, v):
            y = step(dt, ty, v)
            h = s.ecu.hitch
            st = getattr(h, "status", None) if out == "j1939" else None
            pct = (None if st is None else st.position_pct) if out == "j1939" else h.actual_pct
            seen.append((pct, s.rig.cylinder.angle_deg))
            return y

        return kind, rec_step

    s._make_external_hitch = wrapped
    return seen


@pytest.mark.parametrize("kind", ["j1939", "canopen"])
def test_external_hitch_in_real_time(channel, kind):
    """--external-hitch: the simulated ECU commands a controller that runs on its own thread in
    real time (as `ecu emulate hitch|valve` in another process); the implement follows the
    position that controller reports back, so the loop closes through the external device."""
    sim = SimConfig(duration_s=3.0, seed=2)
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=kind))
    with DeviceThread(channel, kind, cfg.hitch.canopen_node_id) as dev:
        s = Simulation(sim, cfg, channel=channel, realtime=True, vision="truth",
                       external_hitch=True)
        seen = _recording(s)
        r = s.run()
    assert not dev.errors and not dev.thread.is_alive()
    assert r.settings["hitch_device"] == "external" and r.settings["hitch"] == kind
    travel = sim.implement.travel_deg
    first = next(i for i, (p, _) in enumerate(seen) if p is not None)
    assert all(a == 0.0 for _, a in seen[:first])                   # held before any report
    assert all(abs(a - p / 100.0 * travel) < 1e-9 for p, a in seen[first:])
    moved = max(abs(a) for _, a in seen)
    assert moved > 0.3, moved                                       # really commanded
    dev_max = max(abs(p) for p in dev.positions) / 100.0 * travel
    assert abs(moved - dev_max) < 0.25 * dev_max + 0.2, (moved, dev_max)  # the device moved it
    if kind == "j1939":
        assert dev.emu.commands >= 20 and dev.emu.bad_commands == 0
        assert "LATERAL_SETPOINT" in dev.modes, dev.modes
    else:
        assert dev.emu._seen >= 20
    assert r.row_valid_pct > 90
    assert r.lateral_p95_cm < 4.0, r.lateral_p95_cm
    hitch = [e for e in r.health_events if e["component"] == "hitch"]
    assert hitch and hitch[-1]["state"] == "ok", hitch
    assert r.runtime["errors"] == 0


def test_external_hitch_absent_controller_holds(channel):
    """--external-hitch with nothing on the bus: no report, so the cylinder holds where it is
    and the ECU reports the controller missing (no emulator was started in-process)."""
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="j1939"))
    s = Simulation(SimConfig(duration_s=2.0, seed=1), cfg, channel=channel, vision="truth",
                   external_hitch=True)
    seen = _recording(s)
    r = s.run()
    assert not hasattr(s, "hitch_emu")
    assert seen and all(p is None and a == 0.0 for p, a in seen)
    hitch = [e for e in r.health_events if e["component"] == "hitch"]
    assert hitch and hitch[-1]["state"] != "ok", hitch


def test_external_hitch_rejects_pwm():
    from ecu.errors import InputError

    with pytest.raises(InputError, match="external hitch: expected hitch output j1939 or "
                                         "canopen, got 'pwm'"):
        Simulation(SimConfig(duration_s=1.0), EcuConfig(), external_hitch=True)
