"""The hitch paths across processes on SocketCAN vcan0 (one VM boot for the module; the
scenario is tests/vcan/guest_hitch_paths.py):

* CANopen: `ecu emulate valve` (node 16) and the ECU (hitch.output canopen) as separate
  processes; the valve process is SIGKILLed (the ECU reports the heartbeat lost and stops
  commanding it) and restarted (the ECU sets it up again over SDO/NMT: recovered);
* J1939: `ecu emulate hitch` and the ECU (`ecu simulate --external-hitch --hitch j1939`,
  truth-based row input, so it commands real set-points); the controller process is
  SIGKILLed (the ECU sees the status lost) and restarted (recovered); finally the ECU is
  SIGKILLed while commanding a non-zero set-point: command loss, the controller's own 250 ms
  timeout sends it to neutral (fault CommandTimeout) and it holds there.

Assertions come from the candump logs (decoded here from raw ids and bytes), the emulators'
JSON-lines state logs and the ECU's health changes.  Send rates are checked on the median
interval: the control loop does not catch up after a stall (by design), so a starved guest
stretches the mean; the median is the period the sender keeps.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from buslog import (PGN_ADDRESS_CLAIMED, Frame, claims, health_events, json_lines,
                    parse_candump, periods)
from vcan_support import PYTHON, compile_bytecode

pytestmark = pytest.mark.vcan
HERE = Path(__file__).resolve().parent
NODE = 16
PID_PERIOD_S = 1 / 16
HITCH_ADDR = 0x90
PGN_HITCH_COMMAND = 0xEF00
PGN_HITCH_STATUS = 0xFF48


@dataclass
class Phase:
    name: str
    out: Path
    frames: list[Frame]
    marks: list[dict]

    def at(self, event: str, proc: str) -> float:
        return next(m["wall"] for m in self.marks if m["event"] == event
                    and m.get("proc") == f"{self.name}-{proc}")

    def exit_code(self, proc: str) -> int | None:
        return next((m["rc"] for m in self.marks if m["event"] == "exit"
                     and m.get("proc") == f"{self.name}-{proc}"), None)

    def dev(self, n: int) -> list[dict]:
        return json_lines(self.out / f"{self.name}-dev{n}.out")

    def health(self) -> list[tuple[float, str]]:
        h = health_events(self.out / f"{self.name}-ecu.out", "hitch")
        return h or health_events(self.out / f"{self.name}-ecu.err", "hitch")

    def probe(self) -> str:
        """The guest's wake-up lateness during this phase (diagnostics for timing failures)."""
        return "guest wake-up lateness: " + self.text("probe.out").strip()

    def text(self, suffix: str) -> str:
        p = self.out / f"{self.name}-{suffix}"
        return p.read_text(errors="replace")[-3000:] if p.exists() else ""

    def std(self, can_id: int, t0: float = 0.0, t1: float = float("inf")) -> list[Frame]:
        return [f for f in self.frames if not f.ext and f.can_id == can_id and t0 <= f.t < t1]


@pytest.fixture(scope="module")
def phases(vcan_vm, tmp_path_factory) -> dict[str, Phase]:
    out = tmp_path_factory.mktemp("hitch_paths")
    compile_bytecode()
    t0 = time.monotonic()
    p = vcan_vm.run([PYTHON, HERE / "guest_hitch_paths.py", out], rw=[out], timeout=400,
                    check_timeout=500)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr.decode(errors="replace")[-3000:]
    marks = json.loads((out / "timeline.json").read_text())
    print(f"vcan hitch-paths scenario: {wall:.1f} s wall")
    return {k: Phase(k, out, parse_candump(out / f"{k}-candump.out"), marks)
            for k in ("canopen", "j1939")}


# ------------------------------------------------------------------------------- CANopen

def _sdo_writes(frames: list[Frame]) -> list[tuple[int, int, int]]:
    """(index, sub, value) of expedited SDO downloads to our node."""
    out = []
    for f in frames:
        if not f.ext and f.can_id == 0x600 + NODE and len(f.data) == 8 and \
                f.data[0] in (0x2F, 0x2B, 0x27, 0x23):
            size = 4 - ((f.data[0] >> 2) & 0x3)
            out.append((f.data[1] | f.data[2] << 8, f.data[3],
                        int.from_bytes(f.data[4:4 + size], "little")))
    return out


def _setup_done_at(ph: Phase, t0: float) -> float:
    """Time of the NMT start of our node after t0, with mode and control word written before."""
    starts = [f for f in ph.std(0x000, t0) if f.data[:2] == bytes([0x01, NODE])]
    assert starts, "no NMT start for the valve"
    t = starts[0].t
    writes = _sdo_writes(ph.std(0x600 + NODE, t0, t))
    assert (0x6042, 0, 1) in writes, writes           # device mode: set-point via bus
    assert (0x6040, 0, 0x0007) in writes, writes      # control word D|H|M
    answers = [f for f in ph.std(0x580 + NODE, t0, t) if f.data[0] == 0x60]
    assert len(answers) >= 2, "the valve did not confirm the SDO writes"
    return t


def test_canopen_processes(phases):
    ph = phases["canopen"]
    assert ph.exit_code("ecu") == 0, ph.text("ecu.err")
    assert ph.exit_code("dev1") == -9                    # SIGKILL, as planned
    assert ph.exit_code("dev2") == 0, ph.text("dev2.err")


def test_valve_is_set_up_over_sdo_and_nmt(phases):
    ph = phases["canopen"]
    t = _setup_done_at(ph, 0.0)
    assert t < ph.at("signal", "dev1")
    ops = [e for e in ph.dev(1) if e["event"] == "state" and e["nmt"] == "OPERATIONAL"]
    assert ops and ops[0]["active"] is True


def test_rpdo_at_the_control_rate_and_valve_reports(phases):
    ph = phases["canopen"]
    t_set = _setup_done_at(ph, 0.0)
    t_kill = ph.at("signal", "dev1")
    rpdo = ph.std(0x200 + NODE, t_set, t_kill)
    assert len(rpdo) >= 12, ph.probe()
    st = periods([f.t for f in rpdo])
    assert 0.8 * PID_PERIOD_S <= st["median"] <= 1.6 * PID_PERIOD_S, (st, ph.probe())
    # control word D|H|M; the fault-reset bit only after the valve reported a latched fault (a
    # starved guest can leave an RPDO gap > 250 ms: the valve faults, the ECU resets it)
    assert all(int.from_bytes(f.data[0:2], "little") & ~0x0008 == 0x0007 for f in rpdo)
    resets = [f.t for f in rpdo if f.data[0] & 0x08]
    if resets:
        faulted = [f.t for f in ph.std(0x180 + NODE, t_set, resets[0]) if f.data[0] & 0x08]
        assert faulted, ("fault reset sent with no fault reported", resets, ph.probe())
    hb = ph.std(0x700 + NODE, t_set, t_kill)
    first_op = next((i for i, f in enumerate(hb) if f.data == bytes([5])), None)
    assert first_op is not None, ("the valve never reported operational", ph.probe())
    hb = hb[first_op:]              # from when the valve took the NMT start (it may be slow)
    st = periods([f.t for f in hb])
    assert st["n"] >= 12 and 0.040 <= st["median"] <= 0.070, (st, ph.probe())  # 0x1017 = 50 ms
    assert all(f.data == bytes([5]) for f in hb)                           # stays operational
    tpdo = ph.std(0x180 + NODE, hb[0].t, t_kill)
    assert len(tpdo) >= 12
    sw = {int.from_bytes(f.data[0:2], "little") for f in tpdo}
    assert all(s & 0x0007 == 0x0007 for s in sw), sw                       # active
    assert resets or not any(s & 0x0008 for s in sw), sw                   # no fault (or reset)


def test_valve_killed_heartbeat_lost_and_commands_stop(phases):
    ph = phases["canopen"]
    t_kill, t_restart = ph.at("signal", "dev1"), ph.at("start", "dev2")
    assert not ph.std(0x700 + NODE, ph.at("exit", "dev1"), t_restart)    # it is really gone
    lost = [(t, s) for t, s in ph.health() if t_kill <= t <= t_kill + 2.0
            and s.startswith("failed") and "heartbeat lost" in s]
    assert lost, ph.health()
    assert lost[0][0] - t_kill <= 1.5
    # no set-points go to a valve that is not there (neutral; set up again when it is back)
    late = ph.std(0x200 + NODE, lost[0][0] + 0.2, t_restart)
    assert not late, [f"{f.t:.3f}" for f in late[:5]]


def test_ecu_gone_valve_goes_neutral_by_itself(phases):
    ph = phases["canopen"]
    t_exit = ph.at("exit", "ecu")
    assert not ph.std(0x200 + NODE, t_exit)                              # no more set-points
    states = [e for e in ph.dev(2) if e["event"] == "state"]
    before = [e for e in states if e["wall"] < t_exit - 0.1]
    if before and before[-1]["fault"]:
        t_fault = t_exit   # faulted already (an RPDO gap while the ECU ran): it stays at 0
    else:
        faults = [e for e in states if e["wall"] >= t_exit - 0.1 and e["fault"]]
        assert faults, states                                            # RPDO timeout (250 ms)
        assert faults[0]["wall"] - t_exit <= 1.5 and faults[0]["rpdo_timeouts"] >= 1
        t_fault = faults[0]["wall"]
    tpdo = ph.std(0x180 + NODE, t_fault + 0.2)
    assert tpdo and all(int.from_bytes(f.data[0:2], "little") & 0x0008 for f in tpdo)  # fault bit
    assert all(int.from_bytes(f.data[2:4], "little", signed=True) == 0 for f in tpdo)  # at 0


def test_valve_restarted_is_set_up_again_and_recovers(phases):
    ph = phases["canopen"]
    t_restart = ph.at("start", "dev2")
    back = ph.std(0x700 + NODE, t_restart)
    assert back, "no heartbeat from the restarted valve"
    boot = [f for f in back if f.data == b"\x00"]
    assert boot and boot[0].t - back[0].t <= 1.0, "no boot-up message from the restarted valve"
    t_set = _setup_done_at(ph, back[0].t)
    assert t_set - back[0].t <= 3.0
    assert len(ph.std(0x200 + NODE, t_set)) >= 10                         # commanded again
    ops = [e for e in ph.dev(2) if e["event"] == "state" and e["nmt"] == "OPERATIONAL"]
    assert ops and ops[0]["active"]
    stop = [e for e in ph.dev(2) if e["event"] == "stop"][-1]
    assert stop["rpdos"] >= 10
    t_ecu_exit = ph.at("exit", "ecu")
    faults = [e for e in ph.dev(2) if e["event"] == "state" and e["fault"]
              and e["wall"] < t_ecu_exit - 0.5]
    if faults:
        # only a real RPDO gap > 250 ms (0x1400.5) may fault the valve while the ECU runs;
        # a guest starved by a busy host can make one
        t = [f.t for f in ph.std(0x200 + NODE, t_restart, faults[0]["wall"] + 0.05)]
        gap = max(b - a for a, b in zip(t, t[1:] + [faults[0]["wall"]]))
        assert gap > 0.25, (faults, gap, ph.probe())
    after = [(t, s) for t, s in ph.health() if t >= t_restart]
    assert after and not after[-1][1].startswith("failed"), ph.health()
    assert "heartbeat" not in after[-1][1]


# --------------------------------------------------------------------------------- J1939

def _commands(ph: Phase, t0: float = 0.0, t1: float = float("inf")) -> list[Frame]:
    return [f for f in ph.frames if f.ext and f.pgn == PGN_HITCH_COMMAND and f.da == HITCH_ADDR
            and t0 <= f.t < t1]


def _status(ph: Phase, t0: float = 0.0, t1: float = float("inf")) -> list[Frame]:
    return [f for f in ph.frames if f.ext and f.pgn == PGN_HITCH_STATUS and f.sa == HITCH_ADDR
            and t0 <= f.t < t1]


def _checksum_ok(f: Frame) -> bool:
    return (sum(f.data[:7]) + f.sa) & 0xFF == f.data[7]


def test_j1939_processes(phases):
    ph = phases["j1939"]
    assert ph.exit_code("dev1") == -9 and ph.exit_code("ecu") == -9      # SIGKILL, as planned
    assert ph.exit_code("dev2") == 0, ph.text("dev2.err")


def test_controller_claims_then_is_commanded_at_the_control_rate(phases):
    ph = phases["j1939"]
    t_kill = ph.at("signal", "dev1")
    cl = [f for f in claims(ph.frames) if f.sa == HITCH_ADDR]
    assert cl and (cl[0].name() >> 40) & 0xFF == 130                      # rear hitch control
    first = next(f for f in ph.frames if f.ext and f.sa == HITCH_ADDR)
    assert first.pgn == PGN_ADDRESS_CLAIMED
    cmds = _commands(ph, 0.0, t_kill)
    assert len(cmds) >= 12, ph.probe()
    ecu_sa = cmds[0].sa
    ecu_claims = [f for f in claims(ph.frames) if f.sa == ecu_sa]
    assert ecu_claims and ecu_claims[0].t < cmds[0].t                   # claimed first
    assert cmds[0].t > cl[0].t                                           # addressed after it claimed
    assert all(_checksum_ok(f) for f in cmds)
    st = periods([f.t for f in cmds[5:]])
    # 16 Hz; the runtime does not catch up after falling behind, so a loaded VM stretches it
    assert 0.8 * PID_PERIOD_S <= st["median"] <= 1.6 * PID_PERIOD_S, (st, ph.probe())
    status = _status(ph, 0.0, t_kill)
    assert len(status) >= 12 and all(_checksum_ok(f) for f in status)
    st = periods([f.t for f in status])
    assert 0.8 * PID_PERIOD_S <= st["median"] <= 1.6 * PID_PERIOD_S, (st, ph.probe())


def test_controller_killed_ecu_sees_status_lost(phases):
    ph = phases["j1939"]
    t_kill, t_restart = ph.at("signal", "dev1"), ph.at("start", "dev2")
    assert not _status(ph, ph.at("exit", "dev1"), t_restart)             # it is really gone
    lost = [(t, s) for t, s in ph.health() if t_kill <= t <= t_restart and "status" in s
            and not s.startswith("ok")]
    assert lost, ph.health()
    assert lost[0][0] - t_kill <= 1.5


def test_controller_restarted_recovers(phases):
    ph = phases["j1939"]
    t_restart, t_ecu_kill = ph.at("start", "dev2"), ph.at("signal", "ecu")
    cl = [f for f in claims(ph.frames) if f.sa == HITCH_ADDR and f.t >= t_restart]
    assert cl, "the restarted controller did not claim"
    cmds = _commands(ph, cl[0].t, t_ecu_kill)
    assert len(cmds) >= 10, "the ECU does not command the restarted controller"
    after = [(t, s) for t, s in ph.health() if t_restart <= t < t_ecu_kill]
    assert after and "status" not in after[-1][1] and not after[-1][1].startswith("failed"), \
        ph.health()
    stop = [e for e in ph.dev(2) if e["event"] == "stop"][-1]
    assert stop["commands"] >= 10 and stop["bad_commands"] == 0


def _setpoint_pct(f: Frame) -> float:
    """HitchSetpoint / HitchPosition (bytes 0-1, signed, 0.01 %)."""
    return int.from_bytes(f.data[0:2], "little", signed=True) / 100.0


def test_command_loss_controller_holds_neutral_by_itself(phases):
    """The ECU is SIGKILLed while it commands a non-zero lateral set-point: the controller's own
    command timeout (250 ms) sends it to neutral, fault CommandTimeout, and it holds there."""
    ph = phases["j1939"]
    t_exit = ph.at("exit", "ecu")
    assert not _commands(ph, t_exit)                                     # the ECU is gone
    cmds = _commands(ph, 0.0, t_exit)
    assert cmds, "no commands"
    last = cmds[-1]
    if last.data[2] & 0x0F == 0:
        kind = next((m.get("kind") for m in ph.marks if m["event"] == "ecu-kind"
                     and m.get("phase") == "j1939"), "run")
        assert kind == "run", ("the simulated ECU (truth-based row input, --external-hitch) "
                               "sent only neutral commands", ph.text("ecu.err"))
        pytest.skip("the ECU only sent neutral commands (`ecu run` without cameras: no row "
                    "input; this `ecu simulate` has no --external-hitch), so a command timeout "
                    "cannot trip")
    assert last.data[2] & 0x0F == 1, last                                # lateral set-point
    recent = [f for f in cmds if f.t >= last.t - 1.0]
    assert any(abs(_setpoint_pct(f)) >= 0.05 for f in recent), \
        [_setpoint_pct(f) for f in recent]                               # a real set-point
    t_last = last.t
    tripped = [f for f in _status(ph, t_last) if f.data[2] & 0x0F == 0]
    assert tripped, "the controller never went neutral"
    t_status = tripped[0].t
    held = _status(ph, t_last, t_status)
    assert held and all(f.data[2] & 0x0F == 1 for f in held)             # obeyed until then
    # the timeout is 250 ms; the status goes out every 62.5 ms, so the first neutral frame may
    # come one period after the trip; a loaded VM adds wake-up lateness
    assert 0.245 <= t_status - t_last <= 0.40 + PID_PERIOD_S, (t_status - t_last, ph.probe())
    after = _status(ph, t_status)
    assert len(after) >= 5, "the controller stopped reporting"
    assert all(f.data[2] & 0x0F == 0 for f in after)                     # mode neutral
    assert all(f.data[2] >> 4 == 1 for f in after)                       # fault CommandTimeout
    pos = {_setpoint_pct(f) for f in after}
    assert max(pos) - min(pos) <= 0.02, pos                              # holds its position
    dev = ph.dev(2)
    assert any(e["event"] == "state" and e["commanded"] and e["mode"] == "LATERAL_SETPOINT"
               for e in dev), dev
    states = [e for e in dev if e["event"] == "state" and e["wall"] >= t_last]
    trip = [e for e in states if e["mode"] == "NEUTRAL"]
    assert trip and trip[0]["fault"] == "COMMAND_TIMEOUT", states
    assert 0.245 <= trip[0]["wall"] - t_last <= 0.40, (trip[0]["wall"] - t_last, ph.probe())
    stop = [e for e in dev if e["event"] == "stop"][-1]
    assert stop["timeouts"] >= 1, stop
