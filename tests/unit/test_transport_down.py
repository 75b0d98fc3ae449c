"""A hitch output whose transport is down (bus-off on the J1939/CANopen paths, a serial link
that failed on the PWM path, a command that did not go out) holds neutral with the PID frozen,
records no command in the trial log, and resumes by itself, bumplessly (issue 13)."""

from __future__ import annotations

from ecu.health import State
from tests.unit.test_runtime import Rig


class UnsentHitch:
    """A hitch output whose transport can be cut: results say whether the frame went out."""

    def __init__(self) -> None:
        from ecu.control.hitch import OutputCommand

        self._cmd = OutputCommand
        self.down = False
        self.commands: list[float] = []
        self.neutral_reasons: list[str] = []

    def command(self, u, now):
        if not self.down:
            self.commands.append(u)
        return self._cmd(now, u, False, "", percent=u, sent=not self.down)

    def neutral(self, now, reason):
        self.neutral_reasons.append(reason)
        return self._cmd(now, None, True, reason, percent=0.0, sent=not self.down)

    def tick(self, now):
        pass

    def health(self, now):
        from ecu.health import Health

        return Health.failed("link down") if self.down else Health.good()


def test_bus_off_on_a_bus_output_freezes_the_pid_and_holds_neutral(bus_factory):
    r = Rig(bus_factory, output="j1939")
    rows = []
    r.ecu.on_step = rows.append
    try:
        r.run(1.5)
        assert r.ecu.node.claimed and not r.ecu.pid.frozen
        n_cmd = len(r.hitch.commands)
        assert n_cmd > 0
        r.bus.bus_off = True
        r.run(1.0)
        assert r.health("bus").state is State.FAILED
        assert r.ecu.pid.frozen
        assert r.hitch.neutral_reasons[-1].startswith("output transport down")
        assert len(r.hitch.commands) <= n_cmd + 1        # at most the step that hit it
        frozen_u = r.ecu.pid.output
        r.bus.bus_off = False
        r.run(2.0)                                       # BUS_ERROR_HOLD_S, then resume
        assert not r.ecu.pid.frozen and len(r.hitch.commands) > n_cmd + 1
        first_after = r.hitch.commands[n_cmd + 1] if len(r.hitch.commands) > n_cmd + 1 else None
        assert first_after is not None and abs(first_after - frozen_u) < 1.0   # bumpless
    finally:
        r.close()


def test_a_command_that_did_not_go_out_is_not_in_the_trial_log(bus_factory):
    hitch = UnsentHitch()
    r = Rig(bus_factory, output="pwm", hitch=hitch)
    rows = []
    r.ecu.on_step = rows.append
    try:
        r.run(1.0)
        assert any(x.command is not None for x in rows)
        hitch.down = True
        n = len(rows)
        r.run(1.0)
        during = rows[n:]
        assert during and all(x.command is None for x in during)
        assert r.ecu.pid.frozen and r.health("hitch").state is State.FAILED
        hitch.down = False
        n = len(rows)
        r.run(1.0)
        assert any(x.command is not None for x in rows[n:]) and not r.ecu.pid.frozen
    finally:
        r.close()
