"""The ECU, the tractor emulator (`ecu tractor`) and an independent python-can-j1939 node as
separate processes on SocketCAN vcan0, recorded by `candump -L` (one VM boot for the module;
the scenario is tests/vcan/guest_ecu_tractor.py, the assertions are here).

Timing bounds are generous for a TCG guest on a loaded 2-core host, but every test checks real
behaviour: claim order, a 100 ms schedule, heartbeat sequence, request answers and NACKs, and
address contention between two independent J1939 stacks.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from buslog import (PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_GROUND_SPEED, PGN_HEARTBEAT, PGN_REQUEST,
                    Frame, claims, ground_speed, json_lines, name_fields, parse_candump, periods)
from guest_nodes import SIM_PHYSICS_HZ
from vcan_support import PYTHON, compile_bytecode

pytestmark = pytest.mark.vcan
HERE = Path(__file__).resolve().parent
ECU_SECONDS = 12.0
TRACTOR_KMH = 6.0
TRUTH_MPS = TRACTOR_KMH / 3.6
ECU_FUNCTION = 129          # camera system (ecu/isobus/config.py NameConfig default)
UNSUPPORTED_PGN = 65262     # what guest_j1939_node.py requests destination-specifically


@dataclass
class Run:
    out: Path
    frames: list[Frame]
    timeline: list[dict]
    wall_s: float
    ecu_name: int
    ecu_first: int      # the ECU's first address
    ecu_second: int     # its address after losing the contention

    def text(self, name: str) -> str:
        p = self.out / name
        return p.read_text(errors="replace") if p.exists() else ""

    def probe(self) -> str:
        """The guest's wake-up lateness during the run (diagnostics for timing failures)."""
        return "guest wake-up lateness: " + self.text("probe.out").strip()

    def own_frames(self, address: int) -> list[Frame]:
        """What the ECU sent from ``address``, from its own bus log (``--bus-log``: the ECU's
        timestamps, not the bus's)."""
        return [f for f in parse_candump(self.out / "ecu-bus.log") if f.ext and f.sa == address]

    def pace(self) -> float:
        """Wall seconds per second of the ECU's own clock: the span of its heartbeats on the
        bus (candump) over the span of the same heartbeats (address, sequence number) in its
        own log.  The ECU in the guest is `ecu simulate --realtime`, which slips its clock
        rather than catch up when the loaded TCG guest runs it slower than real time (1.0 on a
        quiet host); every period the bus sees is stretched by this factor, whatever the ECU's
        schedule.  (Heartbeats, not all frames: the first claim goes out while the simulator
        is still being set up, before its clock starts.)"""
        def beats(frames: list[Frame]) -> dict[tuple[int, int], float]:
            out: dict[tuple[int, int], float] = {}
            for f in frames:
                if f.ext and f.pgn == PGN_HEARTBEAT and f.sa in (self.ecu_first, self.ecu_second):
                    out.setdefault((f.sa, f.data[0]), f.t)
            return out

        own, bus = beats(parse_candump(self.out / "ecu-bus.log")), beats(self.frames)
        common = sorted(own.keys() & bus.keys(), key=own.get)
        assert len(common) >= 20, (len(own), len(bus), len(common))
        a, b = common[0], common[-1]
        return (bus[b] - bus[a]) / (own[b] - own[a])

    def ecu_frames(self, address: int, t0: float = 0.0, t1: float = float("inf")) -> list[Frame]:
        return [f for f in self.frames if f.ext and f.sa == address and t0 <= f.t < t1
                and not (f.pgn == PGN_ADDRESS_CLAIMED and f.name() != self.ecu_name)]

    def contention_at(self) -> float:
        """When the j1939 node claimed the ECU's first address (candump time)."""
        return next(f.t for f in claims(self.frames)
                    if f.sa == self.ecu_first and f.name() != self.ecu_name)


@pytest.fixture(scope="module")
def run(vcan_vm, tmp_path_factory) -> Run:
    out = tmp_path_factory.mktemp("ecu_tractor")
    compile_bytecode()
    t0 = time.monotonic()
    p = vcan_vm.run([PYTHON, HERE / "guest_ecu_tractor.py", out, "--ecu-seconds", ECU_SECONDS,
                     "--tractor-kmh", TRACTOR_KMH], rw=[out], timeout=400, check_timeout=500)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr.decode(errors="replace")[-3000:]
    frames = parse_candump(out / "candump.out")
    assert frames, "candump recorded nothing"
    ours = [f for f in claims(frames) if name_fields(f.name())["function"] == ECU_FUNCTION
            and f.sa != 254]
    assert ours, "no address claim from the camera ECU: " + (out / "ecu.err").read_text()[-2000:]
    name = ours[0].name()
    addrs = []
    for f in ours:
        if f.name() == name and f.sa not in addrs:
            addrs.append(f.sa)
    assert len(addrs) >= 2, f"the ECU claimed only {addrs}"
    return Run(out, frames, json.loads((out / "timeline.json").read_text()), wall, name,
               addrs[0], addrs[1])


def test_processes_ran_and_exited_cleanly(run):
    started = {e["proc"] for e in run.timeline if e["event"] == "start"}
    assert {"candump", "ecu", "tractor", "j1939"} <= started
    rc = {e["proc"]: e["rc"] for e in run.timeline if e["event"] == "exit"}
    assert rc["ecu"] == 0, run.text("ecu.err")[-3000:]
    assert rc["tractor"] == 0, run.text("tractor.err")[-3000:]
    assert rc["j1939"] == 0, run.text("j1939.err")[-3000:] + run.text("j1939.out")[-2000:]
    print(f"vcan ecu+tractor scenario: {run.wall_s:.1f} s wall, {len(run.frames)} frames; "
          + run.probe())


def test_ecu_process_ran_real_time_and_heard_the_tractor(run):
    argv = next(e["argv"] for e in run.timeline if e.get("proc") == "ecu" and "argv" in e)
    if argv[1] != "simulate":
        pytest.skip(f"the ECU ran as {argv[1]!r} (no `ecu simulate --vision truth` here)")
    r = json.loads(run.text("ecu.out"))
    assert r["settings"]["tractor"] == "external" and r["settings"]["realtime"] is True
    assert r["settings"]["interface"] == "socketcan"
    # paced to wall time (never ahead of it) and kept up in the VM: its clock ran at least
    # 1/1.5 of real time over the session (its wall time includes the set-up in the guest)
    k = run.pace()
    assert r["wall_s"] >= ECU_SECONDS and 0.97 <= k <= 1.5, (r["wall_s"], k, run.probe())
    assert r["runtime"]["errors"] == 0
    # the tractor's GNSS speed (another process) reached the ECU's receiver
    assert r["gnss_speed_p95_mps"] is not None and r["gnss_speed_p95_mps"] < 0.3
    # losing the address showed in the health table, and it recovered
    net = [e for e in r["health_events"] if e["component"] == "network"]
    assert net[-1]["state"] == "ok" and any(e["state"] != "ok" and e["t_s"] > 1.0 for e in net), net


def test_every_source_address_claims_before_any_other_traffic(run):
    first: dict[int, Frame] = {}
    for f in run.frames:
        if f.ext and f.sa != 254:
            first.setdefault(f.sa, f)
    assert {run.ecu_first, run.ecu_second, 240, 28} <= set(first)
    bad = {sa: f"{f.can_id:08X}" for sa, f in first.items() if f.pgn != PGN_ADDRESS_CLAIMED}
    assert not bad, f"first frame from these addresses is not an address claim: {bad}"
    # The ECU asked for everyone's claims (from the null address) before claiming.
    t_claim = first[run.ecu_first].t
    req = [f for f in run.frames if f.sa == 254 and f.pgn == PGN_REQUEST and f.t < t_claim
           and f.requested_pgn() == PGN_ADDRESS_CLAIMED]
    assert req, "no Request for Address Claimed before the ECU's claim"
    # And the new address too: its claim comes before its first application frame.
    second = run.ecu_frames(run.ecu_second)
    assert second[0].pgn == PGN_ADDRESS_CLAIMED


def test_our_name_fields(run):
    n = name_fields(run.ecu_name)
    assert n == {**n, "function": 129, "device_class": 17, "industry_group": 2,
                 "manufacturer": 1407, "self_configurable": True}


def _speed_frames(run, address, t0=0.0, t1=float("inf")):
    return [f for f in run.ecu_frames(address, t0, t1) if f.pgn == PGN_GROUND_SPEED]


def test_ground_speed_every_100_ms_from_our_claimed_address(run):
    t_c = run.contention_at()
    fr = _speed_frames(run, run.ecu_first, t1=t_c)
    assert len(fr) >= 10, len(fr)
    assert all(f.priority == 3 and len(f.data) == 8 and f.da == 255 for f in fr)
    # The schedule is what the ECU controls: on its own clock (its bus log, every frame stamped
    # with the step's now) 100 ms on average.  On the bus a loaded TCG guest stretches a period
    # now and then (a stall is not caught up) and runs the ECU's clock slower than wall time
    # (`Run.pace`), so there the periods are checked in units of the ECU's pace: the typical
    # period (median) and the worst ones; the real-time period under load is
    # `ecu bench isobus --flood`'s.
    own = periods([f.t for f in run.own_frames(run.ecu_first) if f.pgn == PGN_GROUND_SPEED])
    assert own["n"] >= 10 and 0.095 <= own["mean"] <= 0.105, own
    k = run.pace()
    st = periods([f.t for f in fr])
    assert 0.070 * k <= st["median"] <= 0.130 * k, (k, st, run.probe())
    assert st["mean"] <= 0.150 * k and st["p90"] <= 0.200 * k and st["max"] <= 0.500 * k, \
        (k, st, run.probe())
    # nothing but network management before the claim completed (250 ms after it)
    t_claim = run.ecu_frames(run.ecu_first)[0].t
    assert fr[0].t >= t_claim + 0.2, (fr[0].t, t_claim)
    # again at the new address, same schedule
    fr2 = _speed_frames(run, run.ecu_second)
    st2 = periods([f.t for f in fr2[:40]])
    assert st2["n"] >= 10 and 0.070 * k <= st2["median"] <= 0.130 * k, (k, st2, run.probe())


def test_ground_speed_values_are_the_truth(run):
    fr = _speed_frames(run, run.ecu_first, t1=run.contention_at()) + _speed_frames(run, run.ecu_second)
    decoded = [ground_speed(f.data) for f in fr]
    valid = [v for v, d in decoded if v is not None]
    assert len(valid) >= 0.8 * len(decoded), decoded[:20]
    assert all(d == 1 for v, d in decoded if v is not None)      # forward
    err = sorted(abs(v - TRUTH_MPS) for v in valid)
    assert err[len(err) // 2] <= 0.1 and err[int(0.95 * (len(err) - 1))] <= 0.3, err[-5:]
    # reserved bits are sent as 1
    assert all(f.data[6] == 0xFF and f.data[7] >> 2 == 0x3F for f in fr)


def test_heartbeat(run):
    hb = [f for f in run.ecu_frames(run.ecu_first, t1=run.contention_at())
          if f.pgn == PGN_HEARTBEAT]
    assert len(hb) >= 10
    seq = [f.data[0] for f in hb]
    assert seq[0] == 251, seq[:5]
    nxt = [0 if a >= 250 else a + 1 for a in seq[1:-1]]
    assert seq[2:] == nxt, seq
    own = periods([f.t for f in run.own_frames(run.ecu_first) if f.pgn == PGN_HEARTBEAT])
    assert own["n"] >= 10 and 0.095 <= own["mean"] <= 0.105, own   # on the ECU's clock
    k = run.pace()          # on the bus: in units of the ECU's pace (see Run.pace)
    st = periods([f.t for f in hb])
    assert 0.070 * k <= st["median"] <= 0.130 * k and st["mean"] <= 0.150 * k, (k, st, run.probe())
    # graceful shutdown value last
    last = [f for f in run.ecu_frames(run.ecu_second) if f.pgn == PGN_HEARTBEAT]
    assert last and last[-1].data[0] == 255, [f.data[0] for f in last[-5:]]


def test_requests_for_address_claimed_are_answered(run):
    # the tractor joins after the ECU claimed and asks everyone (global request) ...
    reqs = [f for f in run.frames if f.sa == 240 and f.pgn == PGN_REQUEST
            and f.requested_pgn() == PGN_ADDRESS_CLAIMED]
    assert reqs, "the tractor did not request address claims"
    r = reqs[0]
    assert r.da == 255 and r.t > run.ecu_frames(run.ecu_first)[0].t
    addr = run.ecu_first if r.t < run.contention_at() else run.ecu_second
    answer = [f for f in run.ecu_frames(addr, r.t, r.t + 1.0) if f.pgn == PGN_ADDRESS_CLAIMED]
    assert answer, "no claim from the ECU within 1 s of the tractor's request"
    # ... and the j1939 node asks the ECU directly (destination-specific)
    reqs = [f for f in run.frames if f.pgn == PGN_REQUEST and f.da == run.ecu_second
            and f.requested_pgn() == PGN_ADDRESS_CLAIMED]
    assert len(reqs) == 1
    r = reqs[0]
    answer = [f for f in run.ecu_frames(run.ecu_second, r.t, r.t + 1.0)
              if f.pgn == PGN_ADDRESS_CLAIMED]
    assert len(answer) == 1 and answer[0].name() == run.ecu_name


def test_request_for_ground_speed_is_answered_at_once(run):
    """Each Request for 65097 is answered in the ECU step that received it.

    Asserted on what the ECU controls, its own log (frames stamped with its clock when received
    and when sent): under load the guest may wake the ECU late, which moves request and answer
    together on the bus; the step that handles a request must send the answer, before the
    next 100 ms slot.  On candump's clock only that an answer follows each request."""
    node = json_lines(run.out / "j1939.out")
    reqs = [e for e in node if e["event"] == "request" and e["pgn"] == PGN_GROUND_SPEED]
    assert len(reqs) >= 3, node[-5:]
    frames = [f for f in run.frames if f.pgn == PGN_REQUEST and f.da == run.ecu_second
              and f.requested_pgn() == PGN_GROUND_SPEED]
    assert len(frames) == len(reqs)
    speed = [f.t for f in _speed_frames(run, run.ecu_second)]
    for r in frames:
        assert any(r.t <= t <= r.t + 0.3 for t in speed), \
            f"no ground-based speed within 0.3 s of the request at {r.t}"
    own = parse_candump(run.out / "ecu-bus.log")
    got = [f for f in own if f.pgn == PGN_REQUEST and f.da == run.ecu_second
           and f.requested_pgn() == PGN_GROUND_SPEED]
    assert len(got) == len(frames), "the ECU's log misses requests candump saw"
    ours = [f.t for f in own if f.pgn == PGN_GROUND_SPEED and f.sa == run.ecu_second]
    step_s = 1.0 / SIM_PHYSICS_HZ
    for r in got:
        answer = min(t for t in ours if t >= r.t - 1e-6)
        assert answer - r.t <= step_s + 1e-6, (r.t, answer, run.probe())
        before = max(t for t in ours if t < r.t - 1e-6)
        # an extra frame between two periodic ones: the next slot is 100 ms after `before`
        assert answer < before + 0.1 + step_s, (before, r.t, answer)
    # no NACK for a PGN we produce
    nacks = [f for f in run.frames if f.pgn == PGN_ACK and f.sa == run.ecu_second
             and int.from_bytes(f.data[5:8], "little") == PGN_GROUND_SPEED]
    assert not nacks


def test_destination_specific_request_for_unsupported_pgn_is_nacked(run):
    req = [f for f in run.frames if f.pgn == PGN_REQUEST and f.da == run.ecu_second
           and f.requested_pgn() == UNSUPPORTED_PGN]
    assert len(req) == 1
    r = req[0]
    acks = [f for f in run.ecu_frames(run.ecu_second, r.t, r.t + 1.0) if f.pgn == PGN_ACK]
    assert len(acks) == 1, acks
    a = acks[0]
    assert a.data[0] == 1                                   # NACK
    assert a.data[4] == r.sa                                # the requester
    assert int.from_bytes(a.data[5:8], "little") == UNSUPPORTED_PGN
    assert a.data[1:4] == b"\xff\xff\xff"
    node = json_lines(run.out / "j1939.out")
    assert any(e["event"] == "ack" and e["control"] == 1 and e["pgn"] == UNSUPPORTED_PGN
               for e in node), "python-can-j1939 did not receive the NACK"


def test_tractor_sees_our_speed(run):
    out = run.text("tractor.out")
    summary = dict(l.split(": ", 1) for l in out.splitlines() if ": " in l and " s " not in l)
    assert int(summary["frames"]) >= 40, out
    assert int(summary["valid"]) >= 0.8 * int(summary["frames"]), out
    assert abs(float(summary["mean_error_mps"])) <= 0.1 and float(summary["rmse_mps"]) <= 0.2, out
    k = run.pace()          # the tractor's clock is the bus's: in units of the ECU's pace
    assert 0.080 * k <= float(summary["mean_period_s"]) <= 0.125 * k, (k, out + run.probe())
    assert str(run.ecu_second) in summary["ecu_addresses"], out
    assert f"ground speed from SA {run.ecu_first}" in out
    assert f"ground speed from SA {run.ecu_second}" in out


# -------------------------------------------------------------------- python-can-j1939 node

def test_j1939_node_decodes_our_ground_speed(run):
    node = json_lines(run.out / "j1939.out")
    got = [e for e in node if e["event"] == "ground_speed" and e["sa"] in (run.ecu_first,
                                                                            run.ecu_second)]
    assert len(got) >= 30
    assert all(e["priority"] == 3 for e in got)
    valid = [e for e in got if e["speed_mps"] is not None]
    assert len(valid) >= 0.8 * len(got)
    assert all(e["direction"] == 1 for e in valid)
    med = sorted(e["speed_mps"] for e in valid)[len(valid) // 2]
    assert abs(med - TRUTH_MPS) <= 0.1, med
    # the distance counts up
    dist = [e["distance_m"] for e in valid if e["distance_m"] is not None]
    assert dist[-1] > dist[0]
    ours = [e for e in node if e["event"] == "claim" and e["sa"] == run.ecu_first]
    assert ours and ours[0]["name"]["value"] == run.ecu_name


def test_lower_name_takes_our_address_and_we_move(run):
    node = json_lines(run.out / "j1939.out")
    stop = [e for e in node if e["event"] == "stop"][-1]
    assert stop["ca_address"] == run.ecu_first        # it holds our old address
    assert stop["moved_to"] == run.ecu_second
    t_c = run.contention_at()
    contender = next(f for f in claims(run.frames) if f.t == t_c and f.sa == run.ecu_first)
    assert contender.name() < run.ecu_name
    # we claim another address right away ...
    moved = [f for f in claims(run.frames) if f.name() == run.ecu_name and f.t >= t_c]
    assert moved and moved[0].sa == run.ecu_second and moved[0].t - t_c <= 1.0
    # ... and send nothing more from the lost address (a frame already queued may slip out)
    late = [f for f in run.ecu_frames(run.ecu_first, t_c + 0.2)
            if f.pgn != PGN_ADDRESS_CLAIMED and f.pgn != PGN_REQUEST]
    assert not late, [f"{f.t:.3f} {f.can_id:08X}" for f in late[:5]]
    # the speed continues from the new address, decoded by the j1939 node
    got = [e for e in node if e["event"] == "ground_speed" and e["sa"] == run.ecu_second]
    assert len(got) >= 10
