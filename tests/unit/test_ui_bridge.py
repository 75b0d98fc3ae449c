"""The UI bridge: config changes through the schema and the limits, undo and save, the token,
the failed-token limit, and the bridge between a runtime and the UI (latest-wins snapshots,
changes applied between steps)."""

from __future__ import annotations

import os
import stat
import tomllib

import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.errors import ConfigError
from ecu.runtime import CapturedFrame, EcuRuntime
from ecu.ui.auth import FailureLimiter, load_or_create_token, token_matches, token_path
from ecu.ui.bridge import (MAX_QUEUED_REQUESTS, UiBridge, save_config, tunable_diff,
                           validate_change)
from ecu.ui.config import UiConfig, parse_bind

CFG = EcuConfig()


# ---------------------------------------------------------------- validate_change
def test_a_gain_change_is_applied_and_reported():
    new, changed = validate_change(CFG, CFG, {"hitch": {"pid": {"kp": 1.2}}})
    assert new.hitch.pid.kp == 1.2
    assert new.hitch.pid.ki == CFG.hitch.pid.ki
    assert changed == ["hitch.pid.kp 1.0 -> 1.2"]


def test_out_of_range_value_gets_the_schema_message():
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, CFG, {"hitch": {"pid": {"kp": 120.0}}})
    assert e.value.problems == ["hitch.pid.kp: expected 0..100, got 120.0"]
    # the same words as the TOML loader
    with pytest.raises(ConfigError) as t:
        EcuConfig.from_dict({"hitch": {"pid": {"kp": 120.0}}})
    assert t.value.problems == e.value.problems


def test_every_problem_is_reported_at_once():
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, CFG, {"hitch": {"pid": {"kp": -1, "kq": 2}}, "plants": {"hue_min_deg": "x"}})
    text = "\n".join(e.value.problems)
    assert "hitch.pid.kp: expected 0..100, got -1" in text
    assert "hitch.pid.kq: unknown key" in text
    assert "plants.hue_min_deg: expected a number" in text


@pytest.mark.parametrize("partial, path", [
    ({"hitch": {"output": "j1939"}}, "hitch.output"),
    ({"hitch": {"pid": {"rate_hz": 50.0}}}, "hitch.pid.rate_hz"),
    ({"hitch": {"serial": {"port": "/dev/ttyS9"}}}, "hitch.serial.port"),
    ({"isobus": {"preferred_address": 0x90}}, "isobus.preferred_address"),
    ({"rows": {"left": {"source": "/dev/video9"}}}, "rows.left.source"),
    ({"hitch": {"pwm": {"supply_voltage": 12.0}}}, "hitch.pwm.supply_voltage"),
])
def test_structural_fields_are_not_tunable(partial, path):
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, CFG, partial)
    assert e.value.problems == [f"{path}: not tunable from the UI (restart with an edited config)"]


@pytest.mark.parametrize("path, loaded, inside, outside", [
    ("hitch.pid.output_limit", 100.0, 100.0, 100.001),
    ("hitch.pid.integral_limit", 100.0, 99.0, 101.0),
    ("hitch.pwm.max_voltage", 8.0, 8.0, 8.01),
])
def test_a_max_limit_may_be_tightened_never_raised(path, loaded, inside, outside):
    sec, *mid, key = path.split(".")

    def partial(v):
        d = {key: v}
        for m in reversed(mid):
            d = {m: d}
        return {sec: d}

    new, _ = validate_change(CFG, CFG, partial(inside))
    assert tunable_diff(new, CFG) in ({}, partial(inside))
    lowered, _ = validate_change(CFG, CFG, partial(loaded * 0.9))
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, lowered, partial(outside))
    assert e.value.problems == [f"{path}: expected at most the configured {loaded:g} (the UI "
                                f"may only tighten a limit), got {outside!r}"]


def test_min_voltage_may_only_rise():
    lo = CFG.hitch.pwm.min_voltage
    validate_change(CFG, CFG, {"hitch": {"pwm": {"min_voltage": lo + 0.5}}})
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, CFG, {"hitch": {"pwm": {"min_voltage": lo - 0.05}}})
    assert e.value.problems[0].startswith("hitch.pwm.min_voltage: expected at least the "
                                          f"configured {lo:g}")


def test_cross_checks_of_the_schema_apply():
    with pytest.raises(ConfigError) as e:
        validate_change(CFG, CFG, {"plants": {"hue_min_deg": 200.0, "hue_max_deg": 100.0}})
    assert e.value.problems == ["plants.hue_min_deg: must be <= hue_max_deg (100.0), got 200.0"]


@pytest.mark.parametrize("body", [None, [], {}, "kp=1", 3])
def test_a_change_must_be_a_json_object(body):
    with pytest.raises(ConfigError, match="config change: expected a non-empty JSON object"):
        validate_change(CFG, CFG, body)


def test_gain_schedule_is_tunable_and_checked():
    rows = [{"speed_mps": 0.0, "kp": 1.0, "ki": 4.0, "kd": 0.5},
            {"speed_mps": 2.0, "kp": 0.8, "ki": 3.0, "kd": 0.4}]
    new, _ = validate_change(CFG, CFG, {"hitch": {"pid": {"schedule": rows}}})
    assert [r.kp for r in new.hitch.pid.schedule] == [1.0, 0.8]
    with pytest.raises(ConfigError, match=r"schedule\[1\].speed_mps: expected > 2"):
        validate_change(CFG, CFG, {"hitch": {"pid": {"schedule": rows[::-1]}}})


def test_undo_diff_restores_the_loaded_values():
    cur, _ = validate_change(CFG, CFG, {"hitch": {"pid": {"kp": 2.0, "kd": 0.1}},
                                        "rows": {"left": {"mount_offset_cm": 1.5}}})
    back = tunable_diff(CFG, cur)
    assert back == {"hitch": {"pid": {"kp": 1.0, "kd": 0.5}},
                    "rows": {"left": {"mount_offset_cm": 0.0}}}
    again, _ = validate_change(CFG, cur, back)
    assert again == CFG


def test_save_keeps_other_keys_and_the_previous_file(tmp_path):
    p = tmp_path / "ecu.toml"
    text = "[hitch]\noutput = \"pwm\"\n\n[hitch.pid]\nkp = 1.0\nki = 3.0\n"
    p.write_text(text)
    loaded = EcuConfig.from_toml(p)
    cur, _ = validate_change(loaded, loaded, {"hitch": {"pid": {"kp": 1.7}}})
    backup = save_config(p, loaded, cur)
    assert backup.read_text() == text
    data = tomllib.loads(p.read_text())
    assert data["hitch"]["pid"] == {"kp": 1.7, "ki": 3.0}
    assert EcuConfig.from_toml(p).hitch.pid.kp == 1.7
    assert [f.name for f in tmp_path.iterdir() if f.name.endswith(".tmp")] == []


# ---------------------------------------------------------------- token and limiter
def test_token_file_created_0600_and_reused(tmp_path):
    path = token_path("", tmp_path / "ecu.toml")
    assert path == tmp_path / "ui-token"
    tok, created = load_or_create_token(path)
    assert created and len(tok) >= 16
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_or_create_token(path) == (tok, False)


def test_loose_token_file_is_tightened_and_short_one_rejected(tmp_path):
    p = tmp_path / "tok"
    p.write_text("x" * 20)
    os.chmod(p, 0o644)
    assert load_or_create_token(p) == ("x" * 20, False)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    p.write_text("short")
    with pytest.raises(ConfigError, match="ui.token_file: expected a token of at least 16"):
        load_or_create_token(p)


@pytest.mark.parametrize("header, ok", [
    ("Bearer abcdefghijklmnopqr", True), ("Bearer abcdefghijklmnopqX", False),
    ("abcdefghijklmnopqr", False), ("Basic abcdefghijklmnopqr", False), (None, False),
    ("Bearer ", False)])
def test_token_matches(header, ok):
    assert token_matches("abcdefghijklmnopqr", header) is ok


def test_failure_limiter_blocks_after_the_limit_and_forgets_after_the_window():
    t = [0.0]
    lim = FailureLimiter(3, 60.0, lambda: t[0])
    for _ in range(2):
        lim.failed("a")
    assert lim.blocked("a") == 0.0
    lim.failed("a")
    assert lim.blocked("a") == pytest.approx(60.0)
    assert lim.blocked("b") == 0.0
    t[0] = 59.9
    assert lim.blocked("a") > 0
    t[0] = 60.1
    assert lim.blocked("a") == 0.0


@pytest.mark.parametrize("bind, want", [("127.0.0.1:8080", ("127.0.0.1", 8080)),
                                        ("0.0.0.0:0", ("0.0.0.0", 0)), ("[::1]:80", ("::1", 80))])
def test_parse_bind(bind, want):
    assert parse_bind(bind) == want


@pytest.mark.parametrize("bind", ["8080", "host:", ":80", "h:65536", "h:x"])
def test_parse_bind_rejects(bind):
    with pytest.raises(ConfigError, match="ui.bind: expected HOST:PORT"):
        parse_bind(bind)


def test_ui_section_bounds_fps():
    with pytest.raises(ConfigError, match=r"ui.jpeg_fps: expected 0.2..5 Hz, got 30"):
        EcuConfig.from_dict({"ui": {"jpeg_fps": 30}})
    assert UiConfig().bind == "127.0.0.1:8080"


# ---------------------------------------------------------------- bridge on a runtime
class _Cam:
    """A frame source that hands out one new noise frame per grab (``frozen``: the same one)."""

    period_s = 0.04

    def __init__(self, seed, frozen=False):
        self.rng, self.seq, self.frozen = np.random.default_rng(seed), 0, frozen
        self.img = self.rng.integers(60, 200, (48, 64, 3), dtype=np.uint8)

    def grab(self, now):
        self.seq += 1
        if not self.frozen:
            self.img = self.rng.integers(60, 200, (48, 64, 3), dtype=np.uint8)
        return [CapturedFrame(self.img, now, self.seq)]


def _runtime(bridge, frozen=False):
    rt = EcuRuntime(CFG, None, left=_Cam(1, frozen), right=_Cam(2))
    rt.ui = bridge
    return rt


def test_snapshot_tells_why_a_camera_is_degraded():
    b = UiBridge(CFG)
    rt = _runtime(b, frozen=True)
    for k in range(40):
        rt.step(k * 0.005)
    h = b.latest().state["health"]
    assert h["left_camera"] == {"state": "degraded", "reason": "frozen camera (identical frames)"}
    assert h["right_camera"]["state"] == "ok"
    assert any(e["component"] == "left_camera" and "frozen" in e["reason"]
               for e in b.latest().state["events"])


def test_bridge_publishes_latest_wins_snapshots_at_its_rate():
    b = UiBridge(CFG, snapshot_hz=10.0)
    rt = _runtime(b)
    assert b.latest() is None
    for k in range(200):                         # 1 s at 200 Hz
        rt.step(k * 0.005)
    # about one snapshot per 0.1 s of the runtime's clock (not one per step)
    assert 9 <= b.published <= 11
    snap = b.latest()
    assert snap.seq == b.published and snap.state["seq"] == snap.seq
    assert set(snap.frames) == {"left_camera", "right_camera"}
    assert snap.state["health"]["left_camera"]["state"] == "ok"
    assert snap.state["config"]["hitch.pid.kp"] == 1.0
    rows = b.history()
    assert len(rows) == rt.steps                 # one plot row per control step
    assert [r[0] for r in b.history(rows[-3][0])] == [rows[-2][0], rows[-1][0]]


def test_changes_wait_for_the_runtime_and_apply_between_steps():
    b = UiBridge(CFG)
    rt = _runtime(b)
    rt.step(0.0)
    fut = b.submit("config", {"hitch": {"pid": {"kp": 2.5}}}, "tester@1.2.3.4")
    assert not fut.done() and rt.pid.cfg.kp == 1.0       # nothing happens off the ECU thread
    rt.step(0.005)
    assert fut.result(0)["changed"] == ["hitch.pid.kp 1.0 -> 2.5"]
    assert rt.pid.cfg.kp == 2.5 and rt.cfg.hitch.pid.kp == 2.5
    assert b.latest().state["config"]["hitch.pid.kp"] == 2.5   # published before the answer
    assert rt.events[-1].component == "config"
    assert "by tester@1.2.3.4" in rt.events[-1].reason
    bad = b.submit("config", {"hitch": {"pid": {"kp": 101}}}, "t")
    rt.step(0.01)
    with pytest.raises(ConfigError, match="hitch.pid.kp: expected 0..100, got 101"):
        bad.result(0)
    undo = b.submit("undo", None, "t")
    rt.step(0.015)
    assert undo.result(0)["changed"] == ["hitch.pid.kp 2.5 -> 1.0"]
    assert rt.pid.cfg.kp == 1.0


def test_hold_sends_the_hitch_to_neutral_and_engage_releases_it():
    b = UiBridge(CFG)
    rt = _runtime(b)
    rt.step(0.0)
    b.submit("guidance", False, "op")
    rt.step(0.005)
    assert rt.operator_hold == "operator hold (op)"
    assert rt._neutral_reason(0.01) == "operator hold (op)"
    assert b.latest().state["guidance"] == {"engaged": False, "hold": "operator hold (op)"}
    b.submit("guidance", True, "op")
    rt.step(0.01)
    assert rt.operator_hold == ""


def test_the_request_queue_is_bounded():
    import queue

    b = UiBridge(CFG)
    for _ in range(MAX_QUEUED_REQUESTS):
        b.submit("guidance", True, "x")
    with pytest.raises(queue.Full):
        b.submit("guidance", True, "x")
    assert b.dropped_requests == 1


def test_retune_keeps_the_pid_windows():
    from ecu.control.pid import Pid

    pid = Pid(CFG.hitch.pid)
    for e in (1.0, 2.0, 3.0):
        pid.update(e, 1 / 16)
    new = pid.retuned(CFG.hitch.pid.replace(kp=0.0, kd=0.0))
    ref = Pid(CFG.hitch.pid.replace(kp=0.0, kd=0.0))
    for e in (1.0, 2.0, 3.0):
        ref.update(e, 1 / 16)
    assert new.update(4.0, 1 / 16) == pytest.approx(ref.update(4.0, 1 / 16))
    assert new.last.p == 0.0
