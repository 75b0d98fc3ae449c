"""Line codec, firmware emulator against the golden lines, and the host link on a fake port
and on loop:// (all with fake clocks)."""

from __future__ import annotations

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from ecu.control import linecodec
from ecu.control.config import SerialConfig
from ecu.control.serial_link import LinkState, SerialLink, url_opener
from ecu.errors import LinkError, ProtocolError
from ecu.health import State
from ecu.sim.firmware_emu import FakeSerialPort, FirmwareEmu, golden_path, read_golden

GOLDEN = read_golden()


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_golden_file_present_and_paired():
    assert golden_path().exists()
    kinds = [k for k, _ in GOLDEN]
    assert kinds.count("send") >= 50
    for i, (k, _) in enumerate(GOLDEN):
        if k == "send":
            assert GOLDEN[i + 1][0] in ("reply", "prefix")


def _golden_pairs():
    pairs = []
    for i, (k, line) in enumerate(GOLDEN):
        if k == "send":
            pairs.append((line, GOLDEN[i + 1]))
    return pairs


def test_emulator_follows_golden_lines():
    emu = FirmwareEmu()
    t = 5.0
    for i, (k, line) in enumerate(GOLDEN):
        if k == "reset":
            emu.reset()
        elif k == "send":
            t += 0.001
            reply = emu.feed(line.encode() + b"\r\n", t)
            assert reply.endswith(b"\r\n"), line
            text = reply.decode().rstrip("\r\n")
            want_kind, want = GOLDEN[i + 1]
            if want_kind == "reply":
                assert text == want, f"> {line}"
            else:
                assert text.startswith(want), f"> {line}"
                linecodec.parse(text)  # checksum must verify


@pytest.mark.parametrize("sent,expected", [(s, e) for s, (k, e) in _golden_pairs() if k == "reply"])
def test_codec_frames_golden_replies(sent, expected):
    """Every golden reply parses and re-frames to itself with the shared codec."""
    line = linecodec.parse(expected)
    assert linecodec.frame(",".join((line.kind, *line.fields))) == expected


@pytest.mark.parametrize("sent", [s for s, _ in _golden_pairs()
                                  if s.startswith("$") and s.endswith(("*46", "*5E", "*59"))])
def test_codec_builds_golden_requests(sent):
    line = linecodec.parse(sent)
    assert linecodec.encode(line.kind, *line.fields) == (sent + "\r\n").encode()


@pytest.mark.parametrize("bad", ["$PWM,100*00", "$PWM,100*2a", "$PWM,100", "PWM,100*2A",
                                 "$PWM,100*2A0", "$*", ""])
def test_codec_rejects(bad):
    with pytest.raises(ProtocolError):
        linecodec.parse(bad)


@given(st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789,-.", max_size=30))
def test_codec_round_trip(body):
    line = linecodec.parse(linecodec.frame(body))
    assert ",".join((line.kind, *line.fields)) == body


def test_emulator_watchdog_edges():
    emu = FirmwareEmu()
    emu.feed(b"$PWM,200*54\r\n", 10.000)
    assert not emu.tick(10.250) and emu.duty == 200      # exactly 250 ms: not yet
    assert emu.tick(10.251) and emu.duty == 128           # just past: neutral
    assert emu.timeouts == 1 and not emu.tick(20.0)       # counted once, disarmed


def make_link(clock, port=None, **kw):
    port = port or FakeSerialPort(clock=clock)
    cfg = SerialConfig(**{"reply_timeout_s": 0.05, "reconnect_s": 1.0, "connect_grace_s": 0.5,
                          **kw})
    holder = {"port": port, "opens": 0}

    def opener():
        holder["opens"] += 1
        if holder["port"] is None:
            raise serial.SerialException("no such device")
        return holder["port"]

    return SerialLink(cfg, neutral_duty=106, opener=opener), holder


def test_link_connects_configures_and_commands():
    clock = Clock()
    link, h = make_link(clock)
    emu = h["port"].emu
    assert link.health(clock.t).state is State.FAILED
    link.tick(clock.t)                     # open + $CFG, reply arrives with the next read
    assert link.state is LinkState.CONNECTING
    link.tick(clock.t)
    assert link.up and link.health(clock.t).ok
    assert (emu.neutral, emu.timeout_ms) == (106, 250)
    for k in range(32):                    # 2 s at 16 Hz
        clock.t += 1 / 16
        assert link.send_duty(k * 7, clock.t)
        link.tick(clock.t)
        assert emu.duty == k * 7 and link.last_ack_duty == k * 7
    assert emu.timeouts == 0
    assert link.counters.acked == link.counters.sent == 33
    assert link.send_neutral(clock.t) and (link.tick(clock.t) or emu.duty == 106)
    assert link.last_ack_duty == 106
    link.request_status(clock.t)
    link.ping(clock.t)
    link.tick(clock.t)
    assert link.last_status.duty == 106 and link.last_status.bad_lines == 0
    assert link.last_pong.version == "0.1.0"


def test_link_drops_commands_while_down():
    clock = Clock()
    link, _ = make_link(clock)
    assert not link.send_duty(10, clock.t)
    assert link.counters.dropped_commands == 1


def test_duty_out_of_range_rejected():
    link, _ = make_link(Clock())
    with pytest.raises(LinkError, match="duty: expected 0..255, got 256"):
        link.send_duty(256, 0.0)


def test_unplug_then_reconnect_rate_limited():
    clock = Clock()
    link, h = make_link(clock)
    link.tick(clock.t)
    link.tick(clock.t)
    assert link.up
    h["port"].unplug()
    clock.t += 0.0625
    assert not link.send_duty(50, clock.t)     # write fails -> down, no exception
    assert link.state is LinkState.DOWN
    assert link.health(clock.t).state is State.FAILED
    assert "write failed" in link.health(clock.t).reason
    h["port"] = None                           # device gone: opening fails
    opens = h["opens"]
    for _ in range(20):                        # 20 ticks within 1 s: one attempt at most
        clock.t += 0.04
        link.tick(clock.t)
    assert h["opens"] - opens <= 1
    h["port"] = FakeSerialPort(clock=clock)    # plugged back (fresh board)
    for _ in range(40):
        clock.t += 0.0625
        link.tick(clock.t)
        if link.up:
            break
    assert link.up
    assert link.counters.connects == 2
    assert link.send_duty(77, clock.t)
    link.tick(clock.t)
    assert h["port"].emu.duty == 77 and link.health(clock.t).state is not State.FAILED


def test_silent_device_marks_link_down_after_missed_replies():
    clock = Clock()
    link, h = make_link(clock, max_missed_replies=3)
    link.tick(clock.t)
    link.tick(clock.t)
    assert link.up
    h["port"].drop_replies = True
    for _ in range(6):
        clock.t += 0.0625
        link.send_duty(100, clock.t)
        link.tick(clock.t)
        if link.state is LinkState.DOWN:
            break
    assert link.state is LinkState.DOWN
    assert link.counters.missed_replies == 3
    assert "3 replies missing" in link.last_error


def test_board_booting_gets_grace_then_gives_up():
    clock = Clock()
    port = FakeSerialPort(clock=clock)
    port.drop_replies = True                   # bootloader: no answers
    link, h = make_link(clock, port=port, connect_grace_s=0.5)
    link.tick(clock.t)
    for _ in range(6):                         # 0.3 s: still connecting, $CFG repeated
        clock.t += 0.05
        link.tick(clock.t)
    assert link.state is LinkState.CONNECTING
    assert link.health(clock.t).state is State.DEGRADED
    port.drop_replies = False                  # firmware started
    for _ in range(3):
        clock.t += 0.05
        link.tick(clock.t)
        link.tick(clock.t)
    assert link.up
    # and a board that never answers: down after the grace period
    clock2 = Clock()
    dead = FakeSerialPort(clock=clock2)
    dead.drop_replies = True
    link2, _ = make_link(clock2, port=dead, connect_grace_s=0.5)
    for _ in range(10):                        # 0.5 s grace: still trying
        link2.tick(clock2.t)
        clock2.t += 0.05
    assert link2.state is LinkState.CONNECTING
    for _ in range(3):
        link2.tick(clock2.t)
        clock2.t += 0.05
    assert link2.state is LinkState.DOWN and "no answer to $CFG" in link2.last_error


def test_nak_counted_and_degrades():
    clock = Clock()
    link, h = make_link(clock)
    link.tick(clock.t)
    link.tick(clock.t)
    link._write("PWM", (999,), clock.t, 999)   # out of range on purpose: device NAKs
    link.tick(clock.t)
    assert link.counters.naks == 1
    assert link.health(clock.t).state is State.DEGRADED
    assert "NAK,RANGE" in link.health(clock.t).reason
    clock.t += 1.1
    assert link.health(clock.t).ok


def test_loop_url_echo_is_a_wrong_reply():
    """On loop:// our own line comes back: the link must not take it for an answer."""
    clock = Clock()
    cfg = SerialConfig(port="loop://", reply_timeout_s=0.05, connect_grace_s=0.2)
    link = SerialLink(cfg, neutral_duty=128, opener=url_opener("loop://"))
    link.tick(clock.t)
    assert link.state is LinkState.CONNECTING
    link.tick(clock.t)
    assert link.state is LinkState.CONNECTING       # "$CFG,128,250*.." is not "$ACK,CFG"
    assert link.counters.bad_replies == 1
    assert "expected $ACK, got $CFG" in link.last_error
    for _ in range(10):
        clock.t += 0.05
        link.tick(clock.t)
    assert link.state is LinkState.DOWN
    link.close()


def test_loop_url_carries_codec_lines():
    port = serial.serial_for_url("loop://", timeout=0)
    try:
        port.write(linecodec.encode("STA", 128, 0, 0))
        got = port.read(64)
    finally:
        port.close()
    assert got == b"$STA,128,0,0*51\r\n"
    assert linecodec.parse(got) == linecodec.Line("STA", ("128", "0", "0"))


def test_a_garbage_line_is_warned_once_per_kind_then_summarised(caplog):
    """Issue 13: garbage on the line made a warning per chunk (90 KB/s of stderr).  Now the
    first of a kind at once, then one summary line per 5 s, with exact counts."""
    import logging
    import re

    clock = Clock()
    link, h = make_link(clock)
    link.tick(clock.t)
    link.tick(clock.t)
    assert link.up
    port = h["port"]
    caplog.set_level(logging.WARNING, logger="ecu.control.serial_link")
    for i in range(3000):                        # 30 s at 100 Hz, garbage in every read
        clock.t += 0.01
        link.send_duty(100, clock.t)
        port._rx += b"\x17\xa9noise%d\r\n$ZZ*00\r\n" % i
        if i % 7 == 0:
            port._rx += b"x" * 300               # no line end at all
        link.tick(clock.t)
    clock.t += 6.0
    link.tick(clock.t)                           # the last summaries are due
    lines = [r.getMessage() for r in caplog.records if r.name == "ecu.control.serial_link"]
    events = link.counters.bad_replies + link.counters.unexpected_replies
    assert events > 5000
    def events_in(line: str) -> int:    # "MSG (+N like it ...)": 1 + N; "MSG (N like it ...)": N
        m = re.search(r"\((\+?)(\d+) like it in the last", line)
        return 1 if m is None else int(m.group(2)) + (1 if m.group(1) else 0)

    assert sum(events_in(ln) for ln in lines) == events        # every event counted, once
    kinds = ("serial link: unexpected reply", "serial link: reply too long")
    assert all(ln.startswith(kinds) for ln in lines)
    for kind in kinds:                           # the first at once, then one line per 5 s
        assert 30 / 5 <= sum(ln.startswith(kind) for ln in lines) <= 30 / 5 + 2
    assert link.up                                # still up: garbage is not a dead link
