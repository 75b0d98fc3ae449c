"""Every config key is used: a config with every key set to a non-default value, run through
the paths that use the config (``ecu simulate`` with each hitch output and implement, ``ecu run
--check``), and every key must have been read by the code (config access tracking, as Klipper
does: a key nobody reads is a key that is accepted and ignored).  Issue 12:
``isobus.speed_period_ms`` / ``speed_stale_ms`` were accepted and ignored by the runtime.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable


from ecu.config import EcuConfig
from ecu.configlib import leaf_paths, track_reads
from ecu.dbc import dbc_dir
from ecu.errors import UnsupportedError

# values a generic "next value" cannot give (files that must exist, consistent ranges)
OVERRIDES: dict[str, Any] = {
    "hitch.canopen_eds": str(dbc_dir() / "valve.eds"),
    "hitch.pid.schedule": [{"speed_mps": 0.0, "kp": 0.9, "ki": 0.05, "kd": 0.02}],
    "isobus.address_min": 129,
    "isobus.address_max": 240,
    "isobus.bus.interface": "socketcan",
    "sim.duration_s": 1.5,
    "ground.flow_window_px": 23,        # odd
    "ground.ground_window_px": 17,      # odd
    "plants.channels": "rgb",           # a valid channel order
    "ui.bind": "127.0.0.1:0",           # any free port
}


# keys these scenarios do not reach yet (added after the test; read only on a path the short
# runs here do not take); each needs a scenario, then its line goes.  A key listed here that
# the scenarios do read fails the test too, so the list only shrinks.
NOT_REACHED: dict[str, str] = {
    "ground.ground_coast_frames": "coasting over bad ground frames (issue 11)",
    "ground.standstill_hold": "the standstill detector holding 0 (issue 11)",
    "orientation.filter_gain": "orientation estimator on a pivot run with rows (issue 15)",
    "orientation.row_angle_gain": "orientation estimator on a pivot run with rows (issue 15)",
}


def _other(f: dataclasses.Field, owner: type) -> Any:
    """A valid value of field ``f`` that is not its default."""
    meta = f.metadata
    kind = meta["ecu_kind"]
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if kind == "number":
        lo, hi = meta["lo"], meta["hi"]
        is_int = isinstance(default, int) and not isinstance(default, bool)
        step = 1 if is_int else max(abs(default) * 0.1, (hi - lo) * 0.01)
        v = default + step if default + step <= hi else default - step
        return max(lo, min(hi, v))
    if kind == "choice":
        opts = meta["options"]
        return opts[(opts.index(default) + 1) % len(opts)]
    if kind == "flag":
        return not default
    if kind == "text":
        return f"nondefault-{f.name}"
    if kind == "floats":
        return [max(meta["lo"], min(meta["hi"], x * 1.05)) for x in default] or [meta["lo"]]
    raise AssertionError(f"{owner.__name__}.{f.name}: no non-default value for kind {kind}")


def _nondefault(cls: type, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        if path in OVERRIDES:
            out[f.name] = OVERRIDES[path]
        elif f.metadata["ecu_kind"] == "section":
            out[f.name] = _nondefault(f.metadata["cls"], path + ".")
        else:
            out[f.name] = _other(f, cls)
    return out


def _calibration_file() -> str:
    """A ground camera calibration (no distortion) for ``ground.calibration``."""
    import tempfile

    from ecu.sim.config import SimConfig
    from ecu.vision.calibration import CameraCalibration

    s = SimConfig()
    w, h = s.ground_width_px, s.ground_height_px
    path = Path(tempfile.gettempdir()) / f"config-reads-calibration-{w}x{h}.toml"
    CameraCalibration(w, h, fx=500.0, fy=500.0, cx=w / 2, cy=h / 2).save(path)
    return str(path)


def nondefault_config(**hitch: Any) -> EcuConfig:
    import tempfile

    data = _nondefault(EcuConfig)
    data["ui"]["token_file"] = str(Path(tempfile.gettempdir()) / "config-reads-ui-token")
    data["ground"]["calibration"] = _calibration_file()
    data["hitch"].update(hitch)
    return EcuConfig.from_dict(data)


def _simulate(output: str, implement: str, faults: tuple = (), orientation: str | None = None,
              vision: str = "render") -> Callable[[EcuConfig], None]:
    def run(cfg: EcuConfig) -> None:
        from ecu.sim.simulator import Simulation

        cfg = cfg.replace(hitch=cfg.hitch.replace(output=output))
        if orientation is not None:
            cfg = cfg.replace(orientation=cfg.orientation.replace(source=orientation))
        sim = cfg.sim.replace(implement=cfg.sim.implement.replace(hitch=implement))
        if output != "pwm":     # guiding rods drive the analog (pwm) controller only
            sim = sim.replace(row_sensor="vision")
        Simulation(sim, cfg, vision=vision, faults=faults).run()
    return run


def _choices(section: str) -> Callable[[EcuConfig], None]:
    """Every option of every choice key of ``section`` (rows, ground), one short run each:
    the keys of a method are read when that method runs."""
    def run(cfg: EcuConfig) -> None:
        from ecu.sim.simulator import Simulation

        sec = getattr(cfg, section)
        for f in dataclasses.fields(sec):
            if f.metadata["ecu_kind"] != "choice":
                continue
            for opt in f.metadata["options"]:
                c = cfg.replace(**{section: sec.replace(**{f.name: opt})})
                try:
                    Simulation(cfg.sim.replace(duration_s=0.5), c, vision="render").run()
                except UnsupportedError:    # SURF without opencv-contrib non-free
                    pass
    return run


def _pwm_silent_board(cfg: EcuConfig) -> None:
    """The PWM output on the firmware emulator that stops answering after 0.5 s."""
    from ecu.control.hitch import make_hitch_output
    from ecu.sim.firmware_emu import FakeSerialPort

    t = {"now": 0.0}
    port = FakeSerialPort(clock=lambda: t["now"])
    out = make_hitch_output(cfg.hitch.replace(output="pwm"), port=port)
    for i in range(1, 160):
        t["now"] = now = i * 0.02
        port.drop_replies = now > 0.5
        out.command(1.0, now)
        out.tick(now)
    out.close()


def _run_check(cfg: EcuConfig) -> None:
    from ecu.commands.run import _check

    for output in ("pwm", "canopen"):
        _check(cfg.replace(hitch=cfg.hitch.replace(output=output)))


def _run(tmp: Path) -> Callable[[EcuConfig], None]:
    """`ecu run` for 0.3 s on a private virtual bus, no cameras (the device names are
    read, whatever they are), the bus log in ``tmp``."""
    def run(cfg: EcuConfig) -> None:
        from ecu.cli import main
        from ecu.configlib import to_toml

        c = cfg.replace(
            rows=cfg.rows.replace(left=cfg.rows.left.replace(source=""),
                                  right=cfg.rows.right.replace(source="")),
            ground=cfg.ground.replace(source=""),
            isobus=cfg.isobus.replace(bus=cfg.isobus.bus.replace(
                interface="virtual", channel=f"reads-{id(tmp)}",
                log_file=str(tmp / "bus.log"))))
        path = tmp / "run.toml"
        path.write_text(to_toml(c.to_dict()))
        assert main(["--config", str(path), "run", "--duration", "0.3"]) == 0
        assert (tmp / "bus.log").read_text()
    return run


def scenarios(tmp: Path) -> list[tuple[str, Callable[[EcuConfig], None]]]:
    from ecu.sim.simulator import Fault

    unplug = (Fault("serial_unplug", 0.5, 1.0),)
    return [("simulate pwm stabilizer", _simulate("pwm", "stabilizer", unplug)),
            ("simulate j1939 pivot", _simulate("j1939", "pivot")),
            ("simulate canopen sideshift", _simulate("canopen", "sideshift")),
            ("simulate pwm pivot, angle sensor", _simulate("pwm", "pivot", orientation="bus")),
            ("simulate truth-based sensors", _simulate("pwm", "stabilizer", vision="truth")),
            ("pwm silent board", _pwm_silent_board),
            ("run --check", _run_check), ("run", _run(tmp))]


def test_every_key_differs_from_its_default():
    cfg, default = nondefault_config(), EcuConfig()
    same = []
    for path in leaf_paths(EcuConfig):
        a, b = cfg, default
        for part in path.split("."):
            a, b = getattr(a, part), getattr(b, part)
        if a == b:
            same.append(path)
    assert not same


def test_every_config_key_is_read_by_the_code(tmp_path):
    """Each scenario runs with every key non-default (what is read whatever the values) and
    with the defaults (a non-default config does not guide: no row found, no controller of
    that NAME, so the keys of the working loop are read only in a working run); each method
    of the row detector and the ground tracker runs once with the defaults."""
    default = EcuConfig()
    default = default.replace(sim=default.sim.replace(duration_s=OVERRIDES["sim.duration_s"]))
    runs = [(cfg, fn) for cfg in (nondefault_config(), default) for _, fn in scenarios(tmp_path)]
    runs += [(default, _choices("rows")), (default, _choices("ground"))]
    read: set[tuple[type, str]] = set()
    for cfg, fn in runs:
        with track_reads() as r:
            fn(cfg)
        read |= r
    unread = sorted(p for p, key in leaf_paths(EcuConfig).items() if key not in read)
    never = [p for p in unread if p not in NOT_REACHED]
    assert not never, f"{len(never)} config keys are accepted and never read: {never}"
    reached = sorted(set(NOT_REACHED) - set(unread))
    assert not reached, f"read now, take them out of NOT_REACHED: {reached}"


def test_tracking_sees_a_read_and_ignores_checks():
    cfg = EcuConfig()
    isobus = cfg.isobus
    with track_reads() as r:
        cfg.replace(isobus=isobus.replace(heartbeat=False))   # checks and copies, not uses
        cfg.to_dict()
        assert r == set()
        _ = isobus.speed_stale_ms
    assert r == {(type(isobus), "speed_stale_ms")}
