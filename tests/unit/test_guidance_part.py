"""The row-guidance part on its own (issue 12): detector -> PID -> hitch output with its own
``step(now)`` (the control slot at the PID rate) and its own health rows, driven on a fake
clock with fake frames, detector and hitch -- no runtime, no bus."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecu.config import EcuConfig
from ecu.control.pid import Pid
from ecu.health import Health, State
from ecu.parts import ROW_LOST_NEUTRAL_S, RowGuidancePart
from tests.unit.test_runtime import FakeDetector, FakeHitch


@dataclass
class Frame:
    image: np.ndarray
    t_s: float
    seq: int


class Claim:
    claimed = True


def make(**kw):
    cfg = EcuConfig()
    t = {"now": 0.0}
    det, hitch = FakeDetector(), FakeHitch()
    part = RowGuidancePart(cfg, det, Pid(cfg.hitch.pid), hitch, lambda: t["now"], **kw)
    return part, det, hitch, t


def feed(part, t: float, seq: int) -> None:
    img = np.full((8, 8), 100, np.uint8)
    part.observe_row("left_camera", Frame(img, t, seq), True)
    part.observe_row("right_camera", Frame(img, t, seq), True)


def test_step_runs_the_control_once_per_slot_and_steers_on_a_valid_row():
    part, det, hitch, t = make(node=Claim(), speed=lambda: 1.5)
    part.start(0.0)
    assert hitch.neutral_reasons == ["start"]
    period = part.period_s
    outcomes = []
    for i in range(40):                          # 10 ms steps, 0.4 s
        t["now"] = now = i * 0.01
        feed(part, now, i)
        outcomes.append(part.step(now))
    ran = [o for o in outcomes if o is not None]
    assert len(ran) == int(0.39 / period) + 1    # one control step per slot
    assert all(o.valid and o.u is not None and o.speed_mps == 1.5 for o in ran)
    assert hitch.commands == [o.u for o in ran]
    assert part.health(t["now"]) == {"row": Health.good(), "hitch": Health.good()}
    assert part.latency.summary()["n"] == len(ran)


def test_a_lost_row_freezes_the_pid_at_once_and_goes_neutral_after_the_hold():
    part, det, hitch, t = make(node=Claim())
    part.start(0.0)
    now, seq = 0.0, 0
    while now < 0.5:
        feed(part, now, seq)
        part.step(now)
        now, seq = round(now + part.period_s, 6), seq + 1
    n_cmd = len(hitch.commands)
    det.row_lost, det.reason = True, "no plants"
    lost_at = now
    while now < lost_at + ROW_LOST_NEUTRAL_S + 2 * part.period_s:
        feed(part, now, seq)
        o = part.step(now)
        assert o is not None and not o.valid and o.u is None and part.pid.frozen
        now, seq = round(now + part.period_s, 6), seq + 1
    assert len(hitch.commands) == n_cmd                        # no command since
    assert hitch.neutral_reasons[-1] == "row lost: no plants"
    h = part.health(now)
    assert h["row"].state is State.DEGRADED and h["row"].reason == "row lost: no plants"
    assert h["hitch"].state is State.DEGRADED and "neutral: row lost" in h["hitch"].reason
    det.row_lost = False                   # back: the row is found, the next slot steers
    feed(part, now, seq)
    assert part.step(now).valid and part.health(now)["row"].ok
    now = round(now + part.period_s, 6)
    feed(part, now, seq + 1)
    assert part.step(now).u is not None and not part.pid.frozen


def test_no_address_and_a_failed_bus_hold_an_on_bus_output_at_neutral():
    class NoClaim:
        claimed = False

    bus = {"h": None}
    part, det, hitch, t = make(node=NoClaim(), bus_health=lambda: bus["h"])
    part.start(0.0)
    feed(part, 0.0, 1)
    o = part.step(0.0)
    assert o.valid and o.u is None and part.pid.frozen         # valid row, but held
    assert part.neutral_reason(0.0) == "no address claimed"
    part.node = Claim()
    bus["h"] = Health.failed("bus-off")
    assert part.neutral_reason(0.1) == "output transport down (bus-off)"
    bus["h"] = Health.good()
    assert part.neutral_reason(0.1) == ""
