"""The full closed loop on the virtual bus: each hitch output, every health fault, shutdown."""

from __future__ import annotations

import pytest

from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Fault, Simulation

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


def _sim(duration=4.0, **kw) -> SimConfig:
    return SimConfig(duration_s=duration, seed=kw.pop("seed", 1), **kw)


def _cfg(output="pwm") -> EcuConfig:
    c = EcuConfig()
    return c.replace(hitch=c.hitch.replace(output=output))


def test_pwm_loop_guides_the_toolbar_and_broadcasts_speed(channel, tmp_path):
    log = tmp_path / "bus.log"
    r = Simulation(_sim(6.0), _cfg("pwm"), channel=channel, bus_log=str(log)).run()
    assert r.lateral_p95_cm < 3.0
    assert r.row_valid_pct > 90
    assert r.speed_valid_pct > 80
    assert r.bus["per_message"].get("GroundBasedSpeedAndDistance", 0) >= 50
    assert r.gnss_speed_p95_mps is not None          # the tractor emulator's SOG reached us
    assert r.runtime["errors"] == 0
    # shutdown: the last heartbeat of our node is the shutdown value 255
    hb = [ln for ln in log.read_text().splitlines() if "#" in ln and
          ln.split()[2].split("#")[0][2:6] == "F0E4"]
    assert hb and hb[-1].split("#")[1][:2] == "FF"


def test_pwm_shutdown_leaves_the_firmware_at_neutral(channel):
    s = Simulation(_sim(2.0), _cfg("pwm"), channel=channel)
    s.run()
    assert s.firmware.duty == s.firmware.neutral
    assert s.ecu.stopped


def test_j1939_loop(channel):
    r = Simulation(_sim(5.0), _cfg("j1939"), channel=channel).run()
    assert r.runtime["errors"] == 0
    assert r.row_valid_pct > 90
    assert r.lateral_p95_cm < 4.0


def test_canopen_loop(channel):
    try:
        import ecu.sim.valve_canopen  # noqa: F401
        import ecu.control.canopen_valve  # noqa: F401
    except ImportError:
        pytest.skip("CANopen valve output/emulator not in this tree yet")
    r = Simulation(_sim(5.0), _cfg("canopen"), channel=channel).run()
    assert r.runtime["errors"] == 0
    assert r.lateral_p95_cm < 4.0


FAULTS = [
    ("camera_dead", "left", "left_camera", "failed", "camera"),
    ("camera_frozen", "left", "left_camera", "degraded", "frozen"),
    ("black_frame", "right", "right_camera", "degraded", "black"),
    ("saturated_frame", "right", "right_camera", "degraded", "saturated"),
    ("row_lost", "both", "row", "degraded", "row lost"),
    ("camera_dead", "ground", "ground_speed", "failed", "camera"),
    ("bus_off", "", "bus", "failed", "bus"),
    ("send_fail", "", "bus", "failed", "send failed"),
    ("serial_unplug", "", "hitch", "failed", "serial"),
    ("claim_lost", "", "network", "degraded", "claim"),
]


@pytest.mark.parametrize("kind,target,component,state,reason", FAULTS,
                         ids=[f"{f[0]}-{f[1]}" for f in FAULTS])
def test_fault_is_reported_and_recovers(channel, kind, target, component, state, reason):
    # The fault is active 1.5..2.5 s (simulated).  The run is deterministic (simulated clock,
    # seeded noise); the checks are about this fault only: a later, unrelated degradation of the
    # same component (e.g. the hitch going neutral on a hard row frame) must not fail it.
    s = Simulation(_sim(5.0), _cfg("pwm"), channel=channel,
                   faults=(Fault(kind, 1.5, 2.5, target),))
    r = s.run()
    evs = [e for e in r.health_events if e["component"] == component]
    during = [e for e in evs if 1.5 <= e["t_s"] <= 2.6 and e["state"] != "ok"]
    assert during, f"no {component} event for {kind}: {evs}"
    if state == "failed":
        assert any(e["state"] == "failed" for e in during)
    assert any(reason in e["reason"] for e in during), during
    # (a self-configurable node may recover while the fault lasts: it claims another address)
    recovered = [e for e in evs if e["t_s"] > during[0]["t_s"] and e["state"] == "ok"]
    assert recovered, f"{component} did not recover: {evs}"
    t_ok = recovered[0]["t_s"]
    assert t_ok < 4.0, f"{component} recovered only at {t_ok} s: {evs}"
    assert not [e for e in evs if e["t_s"] > t_ok and reason in e["reason"]], \
        f"{kind} reported again after recovery: {evs}"
    assert r.runtime["errors"] == 0


def test_row_lost_freezes_pid_and_sends_hitch_to_neutral(channel):
    s = Simulation(_sim(4.0), _cfg("pwm"), channel=channel,
                   faults=(Fault("row_lost", 1.5, 3.0, "both"),))
    r = s.run()
    lost = [x for x in r.trial if 2.1 <= x["t_s"] <= 2.9]
    assert lost and all(x["est_valid"] == 0 for x in lost)
    assert all(x["command"] is None for x in lost)
    hitch = [e for e in r.health_events if e["component"] == "hitch"]
    assert any("neutral" in e["reason"] for e in hitch)
    back = [x for x in r.trial if x["t_s"] > 3.3]
    assert back and back[-1]["est_valid"] == 1 and back[-1]["command"] is not None


def test_frames_no_estimate_reads_give_the_same_trial(channel, monkeypatch):
    """The row frames superseded before the next control step are rendered only where the
    camera checks read them: the trial is the same as with every frame rendered in full."""
    from ecu.sim import rowscene

    steps: list[int] = []
    frame = rowscene.RowField.frame

    def counting(self, *a, row_step=1, **kw):
        steps.append(row_step)
        return frame(self, *a, row_step=row_step, **kw)

    monkeypatch.setattr(rowscene.RowField, "frame", counting)

    def trial(**patch):
        for k, v in patch.items():
            monkeypatch.setattr(Simulation, k, v)
        r = Simulation(_sim(3.0), _cfg("pwm"), channel=channel).run()
        return r.trial, {k: v for k, v in r.as_dict().items() if k not in ("wall_s", "runtime")}

    fast = trial()
    partial = sum(s > 1 for s in steps)
    assert partial > 0.2 * len(steps)       # 25 fps frames, 16 Hz control: about a third
    steps.clear()
    full = trial(_checks_only=lambda self, next_row, yaw: False)
    assert set(steps) == {1}
    assert fast == full
