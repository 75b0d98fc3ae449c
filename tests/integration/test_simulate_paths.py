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
