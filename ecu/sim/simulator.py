"""Closed-loop field trial in simulation: the real ECU runtime on a simulated clock.

One :class:`Simulation` owns a simulated clock and, on it:

* the field and the hand-driven tractor (:mod:`ecu.sim.field`), the implement and hitch
  (:mod:`ecu.sim.dynamics`);
* the scene renderers: two row cameras (:class:`ecu.sim.rowscene.RowField`, one per row, from
  the tool-bar's true lateral position) and the ground camera
  (:class:`ecu.sim.groundscene.GroundScene`, from the implement's true motion), each frame
  stamped with its simulated capture time;
* the real :class:`ecu.runtime.EcuRuntime` with its real python-can bus (virtual by default,
  any interface/channel), the tractor emulator on its own bus object on the same channel, and
  the hitch: for ``pwm`` the real serial link to the firmware emulator through an in-memory
  serial port (the emulator's duty -> volts -> the analog controller), for ``j1939`` / ``canopen``
  the emulated controllers on the bus; with ``orientation.source = "bus"`` the pivot's hitch
  angle sensor (:mod:`ecu.sim.hitch_angle_sensor`) on the bus too.

Everything runs as fast as the CPU allows; the simulated clock is what every component sees.
Faults can be scheduled (:class:`Fault`) to exercise the runtime's health handling.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import logging
import math
import os
import pickle
import random
import threading
import time
import uuid
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from ecu.config import EcuConfig
from ecu.errors import InputError, SourceError
from ecu.build import build_ecu, make_ground_tracker
from ecu.runtime import CHECK_SUBSAMPLE, CapturedFrame, EcuRuntime, ErrorInjectingBus, StepRecord
from ecu.sim.config import SimConfig
from ecu.sim.disturbance import FieldDisturbances, plant_scatter_cm
from ecu.sim.dynamics import HitchRig
from ecu.sim.field import Field, TractorPath, crop_stage

log = logging.getLogger(__name__)

ROW_CAMERA_LATERAL_RANGE_CM = 30.0
EXPOSURE_S = 0.003
#: per-step values kept (compactly) for the summary
_SCORED = ("t_s", "true_error_cm", "optical_speed_mps", "true_speed_mps", "gnss_speed_mps",
           "est_valid", "est_offset_cm")
REALTIME_SLIP_S = 0.02       # --realtime: further behind wall time than this -> resynchronise
FAULT_KINDS = ("camera_dead", "camera_frozen", "black_frame", "saturated_frame", "row_lost",
               "bus_off", "send_fail", "serial_unplug", "claim_lost", "angle_sensor_stopped",
               "angle_sensor_error")
#: faults of the hitch angle sensor, which is on the bus only with orientation.source bus
ANGLE_SENSOR_FAULTS = ("angle_sensor_stopped", "angle_sensor_error")


@dataclass(frozen=True)
class Fault:
    """A fault active from ``start_s`` to ``end_s`` (simulated s). ``target`` names the camera
    for camera faults ('left', 'right', 'ground')."""

    kind: str
    start_s: float
    end_s: float
    target: str = "left"

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


class SimCamera:
    """A frame source fed by the simulator (implements :class:`ecu.runtime.FrameSource`)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._queue: list[CapturedFrame] = []
        self.dead = False
        self._seq = 0

    def push(self, image: np.ndarray, t_s: float) -> None:
        if self.dead:
            return
        self._seq += 1
        self._queue.append(CapturedFrame(image, t_s, self._seq))

    def grab(self, now: float) -> list[CapturedFrame]:
        if self.dead:
            raise SourceError("camera not responding (simulated)")
        out, self._queue = self._queue, []
        return out


_GROUND_CACHE: dict[tuple, Any] = {}
_ROW_CACHE: dict[tuple, Any] = {}
#: scenes this process rendered (cache misses of the two caches below) and their CPU seconds,
#: and those it loaded from :data:`SCENE_DIR` instead; read by campaigns to tell per-run scene
#: set-up from the run itself
SCENE_STATS = {"renders": 0, "cpu_s": 0.0, "loaded": 0}
#: a folder the processes of one campaign share (:func:`set_scene_dir`): a scene one of them
#: rendered is loaded there by the others instead of rendered again (a ground scene costs about
#: 1.7 CPU-s, a row field 0.6; loading them 0.03); None: each process keeps its own only
SCENE_DIR: Path | None = None


def set_scene_dir(path: str | Path | None) -> None:
    """Share rendered scenes through the folder ``path`` (None: stop sharing).  It is used
    only where it exists (the campaign makes it on its own machine; a worker elsewhere that
    does not see it renders its own scenes and leaves nothing behind)."""
    global SCENE_DIR
    SCENE_DIR = None if path is None else Path(path)


@functools.lru_cache(maxsize=1)
def _renderer_version() -> str:
    """Digest of the simulator's source files: a scene saved by other renderer code is never
    loaded (a campaign resumed after the code changed renders again)."""
    h = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def _scene_file(kind: str, key: tuple) -> Path | None:
    if SCENE_DIR is None:
        return None
    name = hashlib.sha256(repr((kind, key, _renderer_version())).encode()).hexdigest()[:24]
    return SCENE_DIR / f"{kind}-{name}.pickle"


def _scene(kind: str, cache: dict, limit: int, key: tuple, build: Callable[[], Any]) -> Any:
    """The scene ``key`` from this process's ``cache``, else from :data:`SCENE_DIR`, else
    ``build()`` (counted in :data:`SCENE_STATS`) and saved there for the other processes.
    The folder is best-effort: one that cannot be read or written only costs renders."""
    if key in cache:
        return cache[key]
    path = _scene_file(kind, key)
    scene = None
    if path is not None and path.exists():
        try:
            scene = pickle.loads(path.read_bytes())
            SCENE_STATS["loaded"] += 1
        except (OSError, pickle.UnpicklingError, EOFError) as e:
            log.debug("scene %s: not loaded (%s)", path, e)
    if scene is None:
        t0 = time.thread_time()
        scene = build()
        _count_render(t0)
        if path is not None:
            try:
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                tmp.write_bytes(pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL))
                os.replace(tmp, path)       # readers see the whole file or none
            except OSError as e:
                log.debug("scene %s: not saved (%s)", path, e)
    if len(cache) > limit:
        cache.clear()
    cache[key] = scene
    return scene


def _count_render(t0: float) -> None:
    SCENE_STATS["renders"] += 1
    SCENE_STATS["cpu_s"] += time.thread_time() - t0


def _ground_scene(surface: str, seed: int, mm_per_px: float, size: tuple[int, int]):
    from ecu.sim.groundscene import GroundScene

    key = (surface, seed, mm_per_px, size)
    return _scene("ground", _GROUND_CACHE, 4, key,
                  lambda: GroundScene(surface, seed, mm_per_px, size))


def _row_field(crop: str, height_cm: float, weeds: str, seed: int, spacing_cm: float,
               cm_per_px: float, plant_scatter_cm: float):
    from ecu.sim.rowscene import RowField

    key = (crop, height_cm, weeds, seed, spacing_cm, cm_per_px, plant_scatter_cm)
    return _scene("row", _ROW_CACHE, 16, key,
                  lambda: RowField(crop, height_cm, weeds, seed=seed, row_spacing_cm=spacing_cm,
                                   cm_per_px=cm_per_px,
                                   lateral_range_cm=ROW_CAMERA_LATERAL_RANGE_CM,
                                   meander_phase=0.7, plant_jitter_cm=plant_scatter_cm))


@dataclass
class SimResult:
    """Summary of one simulated trial (JSON-able through :meth:`as_dict`)."""

    settings: dict
    duration_s: float
    wall_s: float
    steps: int
    warmup_s: float          # the start not scored (ecu.analysis.warmup_s), s
    scored_steps: int        # control steps after it, the ones every score is over
    lateral_rmse_cm: float
    lateral_p95_cm: float
    lateral_max_cm: float
    #: the thesis's metric: |row offset the vision estimated| (valid steps), same warm-up
    est_rmse_cm: float
    est_p95_cm: float
    row_valid_pct: float
    speed_rmse_mps: float | None
    speed_p95_mps: float | None
    speed_valid_pct: float
    gnss_speed_p95_mps: float | None
    bus: dict
    health_events: list[dict]   # the last ones kept (ecu.runtime.EVENTS_KEPT)
    runtime: dict
    health_events_total: int = 0   # every health event of the trial, kept or not
    trial: list[dict] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "trial"}
        return _clean(d)


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.floating):
        return _clean(float(v))
    return v


class _BusStats(can.Listener):
    """Counts frames per PGN on the ECU's bus (tx and rx as the runner sees them)."""

    def __init__(self) -> None:
        self.count = 0
        self.per_pgn: dict[int, int] = {}
        self.first: float | None = None
        self.last: float | None = None

    def on_message_received(self, msg: can.Message) -> None:
        from ecu.dbc import pgn_of

        self.count += 1
        p = pgn_of(msg.arbitration_id) if msg.is_extended_id else -1
        self.per_pgn[p] = self.per_pgn.get(p, 0) + 1
        self.first = msg.timestamp if self.first is None else self.first
        self.last = msg.timestamp

    def summary(self, duration_s: float) -> dict:
        from ecu.isobus.stats import all_dbs

        def name(pgn: int) -> str:
            """What the DBCs call ``pgn`` (11-bit frames: the CANopen valve network)."""
            if pgn < 0:
                return "CANopen (11-bit)"
            for db in all_dbs():
                msg = db.by_pgn(pgn)
                if msg is not None:
                    return msg.name
            return f"PGN {pgn} (0x{pgn:04X})"

        per: dict[str, int] = {}
        for p, n in sorted(self.per_pgn.items()):
            per[name(p)] = per.get(name(p), 0) + n
        load_pct = self.count * 128 / 250_000 / max(duration_s, 1e-9) * 100.0
        return {"frames": self.count, "frames_per_s": self.count / max(duration_s, 1e-9),
                "load_pct_250k": load_pct, "per_message": per}


def _check_modes(firmware: str, vision: str, faults: tuple[Fault, ...]) -> None:
    """:class:`Simulation`'s firmware and vision modes and fault kinds, or InputError."""
    if firmware not in ("emu", "simavr"):
        raise InputError(f"firmware: expected one of emu, simavr, got {firmware!r}")
    if vision not in ("render", "truth"):
        raise InputError(f"vision: expected one of render, truth, got {vision!r}")
    for f in faults:
        if f.kind not in FAULT_KINDS:
            raise InputError(f"fault: expected one of {', '.join(FAULT_KINDS)}, got {f.kind!r}")


def _check_orientation(source: str, truth: bool, faults: tuple[Fault, ...]) -> None:
    """``orientation.source`` against the truth orientation and the angle sensor's faults."""
    if truth and source == "none":
        raise InputError("orientation truth: expected orientation.source row_cameras, "
                         "ground_camera or bus (the compensation the true yaw feeds), got "
                         "'none'")
    for f in faults:
        if f.kind in ANGLE_SENSOR_FAULTS and source != "bus":
            raise InputError(f"fault {f.kind}: the hitch angle sensor is on the bus only with "
                             f"orientation.source bus, got {source!r}")


class Simulation:
    """One closed-loop trial (see the module docstring).

    :param sim: simulator settings (field, driver, implement, duration, seed).
    :param ecu: the ECU configuration the runtime runs with (hitch output chosen there).
    :param interface, channel: python-can bus for the ECU, the tractor and the hitch emulators
        (a fresh private virtual channel by default).
    :param bus_log: can-utils ``.log`` file of the ECU's bus traffic.
    :param external_tractor: do not start the tractor emulator (one runs elsewhere).
    :param external_hitch: do not start a hitch emulator (``j1939`` or ``canopen`` only): the
        ECU commands whatever controller is on the bus (e.g. ``ecu emulate hitch|valve`` in
        another process) and the simulated implement follows the position that controller
        reports back to the ECU (held until the first report).
    :param faults: scheduled faults.
    :param realtime: pace the simulated clock to wall time (a tractor in another process runs
        in real time); default: as fast as the CPU allows.
    :param firmware: PWM path device: ``emu`` (the Python firmware emulator) or ``simavr`` (the
        real firmware ELF in simavr, :class:`ecu.sim.simavr_port.SimavrFirmwarePort`).
    :param vision: ``render`` (scene renderers + the real row detector and ground tracker) or
        ``truth`` (truth-based sensor models of :mod:`ecu.sim.sensors`, no image processing:
        for bus-level runs on slow machines such as the vcan VM).
    :param orientation_truth: pivot hitch, sim only: the ECU's orientation compensation uses
        the simulator's true tool-bar yaw instead of its estimate (the ceiling of the
        compensation: what is left is the hitch's control); needs ``orientation.source`` not
        none.
    """

    #: CPU s of run()'s thread building the trial (scenes, ECU, emulators) and tearing it
    #: down (set by run(); for the campaign overhead report)
    build_cpu_s = teardown_cpu_s = 0.0

    def __init__(self, sim: SimConfig | None = None, ecu: EcuConfig | None = None, *,
                 interface: str = "virtual", channel: str | None = None,
                 bus_log: str | None = None, external_tractor: bool = False,
                 faults: tuple[Fault, ...] = (), realtime: bool = False,
                 firmware: str = "emu", vision: str = "render",
                 external_hitch: bool = False, orientation_truth: bool = False,
                 trial_sink: Callable[[dict], None] | None = None,
                 keep_trial: bool = True) -> None:
        _check_modes(firmware, vision, faults)
        self.realtime = realtime
        self.firmware_kind = firmware
        self.vision = vision
        self.sim = sim or SimConfig()
        self.ecu_cfg = ecu or EcuConfig()
        self.orientation_truth = bool(orientation_truth)
        #: (capture time s, yaw rad) of the newest row frames, for ``--orientation truth``
        self._yaw_at: collections.deque[tuple[float, float]] = collections.deque(maxlen=16)
        _check_orientation(self.ecu_cfg.orientation.source, self.orientation_truth, faults)
        if self.ecu_cfg.rows.crop == "generic":
            # the operator tells the ECU which crop it guides in (unless the config says)
            self.ecu_cfg = self.ecu_cfg.replace(
                rows=self.ecu_cfg.rows.replace(crop=self.sim.field.crop))
        self.interface = interface
        self._given_channel = channel is not None
        self.channel = channel or f"sim-{uuid.uuid4().hex[:8]}"
        self.bus_log = bus_log
        self.external_tractor = external_tractor
        self.external_hitch = external_hitch
        if external_hitch and self.ecu_cfg.hitch.output not in ("j1939", "canopen"):
            raise InputError("external hitch: expected hitch output j1939 or canopen, got "
                             f"{self.ecu_cfg.hitch.output!r} (the PWM path has no bus device)")
        self.faults = tuple(faults)
        self.t = 0.0
        s = self.sim
        self.field = Field(s.field)
        self.path = TractorPath(s.driver, s.duration_s + 1.0, s.seed)
        self.disturb = FieldDisturbances(s.disturbance, self.path.distance_m(s.duration_s + 1.0)
                                         + 1.0, s.duration_s + 1.0, s.seed)
        if s.row_sensor == "rods" and self.ecu_cfg.hitch.output != "pwm":
            raise InputError(f"sim.row_sensor: rods drive the analog controller: expected hitch "
                             f"output pwm, got {self.ecu_cfg.hitch.output!r}")
        self.rods = None
        self.rig = HitchRig(s.implement, s.analog)
        self.rig.implement.state.y_m = self.path.lateral_m(0.0)
        #: every trial row while ``keep_trial`` (else []); ``trial_sink`` sees each row as it
        #: comes (e.g. a :class:`ecu.outputs.StreamingCsv`); the summary is scored from compact
        #: per-step arrays (8 bytes a value) either way
        self.records: list[dict] = []
        self.keep_trial = keep_trial
        self.trial_sink = trial_sink
        self._scored = {k: array("d") for k in _SCORED}
        self.steps = 0
        self.stopped_at_s: float | None = None   # set when should_stop() ended the run early
        self.health_log: list[dict] = []
        self._rogue = None
        self.angle_sensor: Any = None   # the hitch angle sensor (orientation.source bus)
        self.ui: Any = None     # an ecu.ui.bridge.UiBridge the runtime publishes to (--ui)

    # ------------------------------------------------------------------ setup
    def _open(self) -> can.BusABC:
        kw: dict[str, Any] = {}
        if self.interface == "virtual":
            kw["receive_own_messages"] = False
        from ecu.isobus.runner import open_bus

        # a made-up private channel is left out of the error (the same run, the same text)
        return open_bus(self.interface, self.channel, name=None if self._given_channel
                        else self.interface, **kw)

    def clock(self) -> float:
        return self.t

    def _build(self) -> None:
        s, cfg = self.sim, self.ecu_cfg
        self._buses: list[can.BusABC] = []
        raw = self._open()
        self._buses.append(raw)
        self.ecu_bus = ErrorInjectingBus(raw)
        self.cams = {"left": SimCamera(1.0 / s.row_fps), "right": SimCamera(1.0 / s.row_fps),
                     "ground": SimCamera(1.0 / s.ground_fps)}
        fc = s.field
        self._rng = np.random.default_rng([s.seed, 5])
        detector = tracker = None
        scatter = plant_scatter_cm(s.disturbance, fc.crop_height_cm)
        if self.vision == "render":
            cpp_l, cpp_r = cfg.rows.left.cm_per_px, cfg.rows.right.cm_per_px
            self.row_left = _row_field(fc.crop, fc.crop_height_cm, fc.weeds, s.seed * 2 + 11,
                                       fc.row_spacing_cm, cpp_l, scatter)
            self.row_right = _row_field(fc.crop, fc.crop_height_cm, fc.weeds, s.seed * 2 + 12,
                                        fc.row_spacing_cm, cpp_r, scatter)
            size = (s.ground_width_px, s.ground_height_px)
            self.ground_scene = _ground_scene(fc.surface, s.seed, cfg.ground.mm_per_px, size)
            tracker = make_ground_tracker(cfg.ground)
        else:
            from ecu.sim.sensors import TruthGroundTracker, TruthRowDetector

            self.row_left = self.row_right = self.ground_scene = None
            # the row offset from the cameras (row - camera, cm) is minus the tool-bar's
            # lateral position: the row is at y = 0
            detector = TruthRowDetector(
                lambda t: -self._true_error_cm() - self.disturb.view_cm(t), self.clock,
                noise_cm=s.truth_noise_cm, rng=random.Random(s.seed))
            tracker = TruthGroundTracker(self.path.speed_mps, noise_mps=0.005,
                                         rng=random.Random(s.seed + 1))
        if s.row_sensor == "rods":
            self._make_rods(scatter)
        hitch_transport, self._hitch_sim = self._make_hitch()
        self.bus_stats = _BusStats()
        listeners: list[can.Listener] = [self.bus_stats]
        if self.bus_log:
            from ecu.isobus.runner import open_log

            listeners.append(open_log(self.bus_log))

        # the emulated transports go where `ecu run` passes the real ones
        parts = build_ecu(cfg, self.ecu_bus, cameras=self.cams, hitch=hitch_transport,
                          tracker=tracker, detector=detector, clock=self.clock,
                          # paced to wall time, the bus (and whoever is on it) sees wall time
                          bus_clock=time.monotonic if self.realtime else None,
                          listeners=listeners, rng=random.Random(s.seed))
        self.ecu = EcuRuntime(parts, on_step=self._on_step)
        if self.orientation_truth and self.ecu.orientation is not None:
            self.ecu.orientation.truth = self._true_yaw_deg
        self.angle_sensor = self._make_angle_sensor()
        self._barrier = self._make_barrier()
        self.tractor = None
        self._tractor_runner = None
        if not self.external_tractor:
            self.tractor, self._tractor_runner = self._make_tractor()
        self._rogue = None

    def _make_barrier(self) -> "CanopenBarrier | None":
        """The CANopen path's barrier between the ECU's and the valve's notifiers, else None."""
        if getattr(self, "_canopen_spy", None) is None:
            return None
        ecu_net = getattr(getattr(self.ecu.hitch, "network", None), "notifier", None)
        emu_net = getattr(getattr(self.hitch_emu, "network", None), "notifier", None)
        if ecu_net is None or emu_net is None:
            return None
        return CanopenBarrier(self._canopen_spy, ecu_net, emu_net,
                              self.ecu_cfg.hitch.canopen_node_id,
                              settle=getattr(self.ecu.hitch, "wait_setup", None))

    def _make_rods(self, scatter_cm: float) -> None:
        """The guiding rods on the left camera's row (its plants and weeds; a field of its own
        with ``--vision truth``, which renders none)."""
        from ecu.sim.rods import GuidingRods

        s, fc = self.sim, self.sim.field
        rf = self.row_left or _row_field(fc.crop, fc.crop_height_cm, fc.weeds, s.seed * 2 + 11,
                                         fc.row_spacing_cm, self.ecu_cfg.rows.left.cm_per_px,
                                         scatter_cm)
        self.rods = GuidingRods(s.rods, s.analog, rf, fc.crop_height_cm, s.seed)

    def _make_hitch(self) -> tuple[Any, Callable[[float, float, float], float]]:
        """The hitch transport the ECU gets (:func:`ecu.build.build_ecu`'s ``hitch``: the
        serial port opener for ``pwm``, the valve's own bus object for ``canopen``, None for
        ``j1939``) and the physics step that reads its actuator.

        ``pwm``: the firmware emulator behind an in-memory serial port on the simulated clock;
        its duty becomes the guidance voltage of the analog controller.  ``j1939``: the hitch
        controller emulator on its own bus object; its actuator is the stabilizer cylinder:
        position % of half stroke x ``implement.travel_deg`` = the stabilizer angle, moving at
        most ``implement.rate_deg_s`` at full valve (the emulator runs its own position loop on
        a lateral set-point, or applies a valve command as flow).  ``canopen``: the valve emulator
        in axis position control (``dbc/valve.eds``): its actual value is the measured cylinder
        position, % of half stroke x ``implement.travel_deg`` = the stabilizer angle, servoed to
        the set-point at most ``implement.rate_deg_s``.
        """
        out = self.ecu_cfg.hitch.output
        self._closers: list[Callable[[], None]] = []
        self._extra_runners: list[Any] = []
        if out == "pwm":
            return self._make_simavr() if self.firmware_kind == "simavr" else self._make_pwm()
        if self.external_hitch:
            return self._make_external_hitch(out)
        return {"j1939": self._make_j1939, "canopen": self._make_canopen}[out]()

    def _rate_pct_per_s(self) -> float:
        """The cylinder's full-valve speed in % of half stroke per s."""
        return 100.0 * self.sim.implement.rate_deg_s / self.sim.implement.travel_deg

    def _make_pwm(self) -> tuple[Any, Callable[[float, float, float], float]]:
        """The firmware emulator behind an in-memory serial port on the simulated clock."""
        import serial

        from ecu.sim.firmware_emu import FakeSerialPort, FirmwareEmu

        self.firmware = FirmwareEmu()
        self.serial_port = FakeSerialPort(self.firmware, clock=self.clock)
        supply = self.ecu_cfg.hitch.pwm.supply_voltage
        rig = self.rig

        def opener() -> Any:   # the USB port re-appears when plugged back in
            p = self.serial_port
            if p.unplugged:
                raise serial.SerialException("no such device (emulated unplug)")
            p.is_open = True
            p.reset_input_buffer()
            return p

        def step_pwm(dt: float, ty: float, v: float) -> float:
            self.firmware.tick(self.t)
            volts = self.firmware.duty * supply / 255.0
            if self.rods is not None:     # the rods' potentiometer is wired to the controller
                volts = self.rods.step(dt, rig.implement.state.x_m * 100.0, self._row_lateral_cm())
            return rig.step(dt, volts, ty, v)

        return opener, step_pwm

    def _make_j1939(self) -> tuple[Any, Callable[[float, float, float], float]]:
        """The hitch controller emulator on its own bus object (it claims its own address)."""
        import random

        from ecu.isobus.runner import BusRunner
        from ecu.sim.hitch_j1939 import HitchControllerEmu

        bus = self._open()
        self._buses.append(bus)
        runner = BusRunner(bus, clock=self.clock)
        emu = HitchControllerEmu.on_bus(runner.send, rng=random.Random(self.sim.seed + 3),
                                        rate_pct_per_s=self._rate_pct_per_s())
        runner.add(emu.node)
        emu.node.start(0.0)
        self.hitch_emu = emu
        self._extra_runners.append(runner)
        rig, travel = self.rig, self.sim.implement.travel_deg

        def step_j1939(dt: float, ty: float, v: float) -> float:
            return rig.step_angle(dt, emu.position_pct / 100.0 * travel, ty, v)

        return None, step_j1939

    def _make_canopen(self) -> tuple[Any, Callable[[float, float, float], float]]:
        """The valve emulator on its own bus object; the ECU's valve output gets another one
        (its network reads in a notifier thread), the barrier a spy bus."""
        from ecu.sim import valve_canopen

        bus = self._open()
        self._buses.append(bus)
        emu = valve_canopen.ValveEmu(bus, node_id=self.ecu_cfg.hitch.canopen_node_id,
                                     rate_pct_per_s=self._rate_pct_per_s())
        hitch_bus = self._open()
        self._buses.append(hitch_bus)
        self.hitch_emu = emu
        self._extra_runners.append(_Ticker(emu, self.clock))
        self._closers.append(emu.close)
        self._canopen_spy = self._open()
        self._buses.append(self._canopen_spy)
        rig, travel = self.rig, self.sim.implement.travel_deg

        def step_canopen(dt: float, ty: float, v: float) -> float:
            return rig.step_angle(dt, emu.actual_pct / 100.0 * travel, ty, v)

        return hitch_bus, step_canopen

    def _make_external_hitch(self, out: str) -> tuple[Any, Callable[[float, float, float], float]]:
        """No hitch emulator: the ECU commands the controller already on the bus.

        The implement follows the position the controller reports to the ECU's hitch output
        (``j1939``: the last ``HitchStatus`` position in % of half stroke; ``canopen``: the
        TPDO actual value in %), times ``implement.travel_deg``; before any report the cylinder
        holds where it is.
        """
        rig = self.rig
        travel = self.sim.implement.travel_deg
        hitch_bus = None
        if out == "canopen":
            # the CANopen network reads in its own notifier thread: its own bus object
            hitch_bus = self._open()
            self._buses.append(hitch_bus)

        def reported_pct() -> float | None:
            h = getattr(getattr(self, "ecu", None), "hitch", None)
            if out == "j1939":
                st = getattr(h, "status", None)
                return None if st is None else float(st.position_pct)
            pct = getattr(h, "actual_pct", None)
            return None if pct is None else float(pct)

        def step_external(dt: float, ty: float, v: float) -> float:
            pct = reported_pct()
            angle = rig.cylinder.angle_deg if pct is None else pct / 100.0 * travel
            return rig.step_angle(dt, angle, ty, v)

        return hitch_bus, step_external

    def _make_simavr(self) -> tuple[Any, Callable[[float, float, float], float]]:
        """The PWM path through the real firmware ELF in simavr on the simulated clock.

        Each (re)connect of the host link opens a new co-simulation (a USB-powered board
        powers on when plugged in); the guidance voltage is the measured PD3 duty x supply, and
        0 V (signal lost: the analog controller holds) while no board is connected.
        """
        import serial

        from ecu.sim.simavr_port import SimavrFirmwarePort, build, unavailable_reason

        why = unavailable_reason()
        if why:
            from ecu.errors import UnsupportedError

            raise UnsupportedError(f"--firmware simavr: {why}")
        build()
        supply = self.ecu_cfg.hitch.pwm.supply_voltage
        self.serial_port = None
        state = {"volts": supply * 0.5}
        self._closers.append(lambda: self.serial_port is not None and self.serial_port.close())

        def opener() -> Any:
            if self._fault("serial_unplug"):
                raise serial.SerialException("no such device (emulated unplug)")
            p = self.serial_port
            if p is None or not p.is_open:
                p = self.serial_port = SimavrFirmwarePort(clock=self.clock)
            return p

        rig = self.rig

        def step_simavr(dt: float, ty: float, v: float) -> float:
            p = self.serial_port
            if p is None or not p.is_open or p.unplugged:
                volts = 0.0
            else:
                d = p.pin_duty
                if math.isfinite(d):
                    state["volts"] = d * supply
                volts = state["volts"]
            return rig.step(dt, volts, ty, v)

        return opener, step_simavr

    def _make_angle_sensor(self) -> Any:
        """With ``orientation.source`` bus, the pivot hitch's angle sensor on its own bus object
        (it claims its own address, :mod:`ecu.sim.hitch_angle_sensor`): it broadcasts the pivot
        cylinders' angle (the implement's yaw; 0 on hitches whose tool-bar does not turn) with
        ``implement.angle_sensor_offset_deg`` and ``angle_sensor_noise_deg``.  Else None."""
        if self.ecu_cfg.orientation.source != "bus":
            return None
        from ecu.isobus.runner import BusRunner
        from ecu.sim.hitch_angle_sensor import HitchAngleSensorEmu

        bus = self._open()
        self._buses.append(bus)
        runner = BusRunner(bus, clock=self.clock)
        ic, rig = self.sim.implement, self.rig
        pivot = ic.hitch == "pivot"
        emu = HitchAngleSensorEmu.on_bus(
            runner.send, lambda: rig.cylinder.angle_deg if pivot else 0.0,
            rng=random.Random(self.sim.seed + 11), noise_deg=ic.angle_sensor_noise_deg,
            offset_deg=ic.angle_sensor_offset_deg)
        runner.add(emu.node)
        emu.node.start(0.0)
        self._extra_runners.append(runner)
        return emu

    def _make_tractor(self):
        """The tractor emulator (TECU + GNSS) on its own bus object on the same channel."""
        import random

        from ecu.isobus.runner import BusRunner
        from ecu.sim.tractor import Tractor

        bus = self._open()
        self._buses.append(bus)
        runner = BusRunner(bus, clock=self.clock, loopback=True)
        tractor = Tractor(runner.send, self.path.speed_mps, random.Random(self.sim.seed + 7))
        runner.add(tractor)
        return tractor, runner

    # ------------------------------------------------------------------ per-step hooks
    def _row_lateral_cm(self) -> float:
        """The tool-bar's lateral position (cm) from the straight row line the renderer draws:
        its field position less the row's wander (:meth:`FieldDisturbances.row_m`) there."""
        imp = self.rig.implement.state
        return (imp.y_m - self.disturb.row_m(imp.x_m)) * 100.0

    def _true_error_cm(self) -> float:
        y_cm = self._row_lateral_cm()
        if self.vision == "truth":
            return y_cm
        x = self.rig.implement.state.x_m
        c = max(-ROW_CAMERA_LATERAL_RANGE_CM, min(ROW_CAMERA_LATERAL_RANGE_CM, y_cm))
        # true offset (row - camera) in the renderer's convention; the tool-bar error is its
        # negative (+ = tool-bar to +y of the row), continued linearly beyond the render range
        off = self.row_left.true_offset_cm(c, x)
        return -off + (y_cm - c)

    def _on_step(self, rec: StepRecord) -> None:
        fc = self.sim.field
        row = {
            "t_s": rec.t_s, "true_error_cm": self._true_error_cm(),
            "est_offset_cm": rec.est_offset_cm, "est_valid": int(rec.est_valid),
            "command": rec.command, "command_unit": rec.command_unit,
            "true_speed_mps": self.path.speed_mps(rec.t_s),
            "optical_speed_mps": rec.optical_speed_mps, "gnss_speed_mps": rec.gnss_speed_mps,
            "crop": fc.crop, "crop_stage": crop_stage(fc.crop_height_cm),
            "set_speed_kmh": self.sim.driver.speed_kmh, "hitch": self.ecu_cfg.hitch.output,
            "latency_ms": None if rec.latency_s is None else rec.latency_s * 1000.0,
            "kp": rec.kp, "canopy_height_cm": rec.canopy_height_cm, "change": rec.change,
            **self._orientation_log()}
        self.steps += 1
        for k, col in self._scored.items():
            v = row[k]
            col.append(math.nan if v is None else float(v))
        if self.keep_trial:
            self.records.append(row)
        if self.trial_sink is not None:
            self.trial_sink(row)

    def _orientation_log(self) -> dict:
        """Trial-log columns of the pivot hitch: the true tool-bar yaw, the ECU's estimate
        (None while not valid or with orientation.source none) and the mean compensation."""
        o = getattr(self.ecu, "orientation", None)
        est = None if o is None else o.theta_deg()
        corr = None if o is None or est is None or not o.last_correction_cm else \
            float(np.mean(list(o.last_correction_cm.values())))
        return {"true_yaw_deg": math.degrees(self.rig.implement.state.yaw_rad),
                "est_yaw_deg": est, "yaw_correction_cm": corr}

    def _fault(self, kind: str, target: str | None = None) -> bool:
        return any(f.kind == kind and f.active(self.t) and (target is None or f.target == target)
                   for f in self.faults)

    def _camera_lateral_cm(self, name: str) -> float:
        """The lateral position (cm, from its row) that row camera ``name`` looks at: the
        tool-bar's from the (wandering) row line, plus the bounce's move of the view
        (:meth:`FieldDisturbances.view_cm`), plus, when the pivot model has turned the tool-bar,
        the camera's sideways move about the hitch pivot relative to the tool-bar (C.1, the cameras where ``rows.<name>.pivot_*`` says, the
        tool-bar ``implement.pivot_distance_m`` behind the pivot); clamped to the render range."""
        from ecu.vision.orientation import false_lateral_cm

        c = self._row_lateral_cm() + self.disturb.view_cm(self.t)
        yaw = self.rig.implement.state.yaw_rad
        if yaw:
            cam = getattr(self.ecu_cfg.rows, name)
            c += false_lateral_cm(yaw, cam.pivot_lateral_cm, cam.pivot_forward_cm,
                                  -100.0 * self.sim.implement.pivot_distance_m)
        return max(-ROW_CAMERA_LATERAL_RANGE_CM, min(ROW_CAMERA_LATERAL_RANGE_CM, c))

    def _true_yaw_deg(self, at_s: float | None = None) -> float:
        """The tool-bar's yaw (deg) the row frames captured at ``at_s`` were rendered with (the
        capture nearest to it; now when None): ``--orientation truth``."""
        if at_s is None or not self._yaw_at:
            return math.degrees(self.rig.implement.state.yaw_rad)
        return math.degrees(min(self._yaw_at, key=lambda ty: abs(ty[0] - at_s))[1])

    def _render_rows(self, t: float, speed: float, next_row: float = math.inf) -> None:
        """Both row cameras capture at ``t`` (the next row frames at ``next_row``)."""
        x = self.rig.implement.state.x_m
        yaw = self.rig.implement.state.yaw_rad
        self._yaw_at.append((t, yaw))
        # a frame the ECU's next control step will not see is read only by its camera checks
        # (every CHECK_SUBSAMPLE-th row and column): only those rows are rendered
        step = CHECK_SUBSAMPLE if self._checks_only(next_row, yaw) else 1
        for name, rf in (("left", self.row_left), ("right", self.row_right)):
            if self.vision == "truth":
                self._push_frame(name, t, self._noise_frame)
            else:
                self._push_frame(name, t, lambda rf=rf, name=name: rf.frame(
                    self._camera_lateral_cm(name), x, speed, rng=self._rng,
                    exposure_s=EXPOSURE_S, yaw_rad=yaw, row_step=step)[0])

    def _checks_only(self, next_row: float, yaw: float) -> bool:
        """True when the row frames captured now are superseded before the ECU's next control
        step: the next ones come no later (``next_row`` <= its ``next_control``; both are
        checked on the same step grid, the frames before the ECU's step), so no estimate ever
        reads them.  Only on the plain path, where nothing else reads a frame: no faults
        (a frozen camera repeats its last frame), no operator UI (it shows the last frames),
        no orientation compensation (it observes every frame), no yaw (a turned frame is
        resampled)."""
        if yaw or self.faults or self.ui is not None:
            return False
        g = getattr(getattr(self, "ecu", None), "guidance", None)
        if g is None or g.orientation is not None:
            return False
        nc = g.next_control
        return nc is not None and next_row <= nc

    def _push_frame(self, name: str, t: float, render: Callable[[], np.ndarray]) -> None:
        """Camera ``name`` captures at ``t``: nothing while dead, the last image again while
        frozen, else ``render()`` with the active frame faults."""
        cam = self.cams[name]
        cam.dead = self._fault("camera_dead", name)
        if cam.dead:
            return
        if self._fault("camera_frozen", name) and getattr(cam, "_frozen_img", None) is not None:
            cam.push(cam._frozen_img, t)
            return
        img = self._frame_faults(render(), name)
        cam._frozen_img = img
        cam.push(img, t)

    def _noise_frame(self) -> np.ndarray:
        """--vision truth: a small live frame (mid-grey noise) for the camera health checks."""
        return self._rng.integers(60, 200, (24, 32, 3), dtype=np.uint8)

    def _frame_faults(self, img: np.ndarray, name: str) -> np.ndarray:
        if self._fault("black_frame", name):
            return np.zeros_like(img)
        if self._fault("saturated_frame", name):
            return np.full_like(img, 255)
        if self._fault("row_lost", name) or self._fault("row_lost", "both"):
            soil = np.empty_like(img)
            soil[...] = (60, 80, 110)      # bare brown soil, BGR
            return soil + self._rng.integers(0, 6, img.shape, dtype=np.uint8)
        return img

    def _render_ground(self, t: float, speed: float) -> None:
        if self.vision == "truth":
            self._push_frame("ground", t, self._noise_frame)
            return
        imp = self.rig.implement.state
        blur = speed * EXPOSURE_S * 1000.0 / self.ecu_cfg.ground.mm_per_px
        self._push_frame("ground", t, lambda: self.ground_scene.frame(
            imp.x_m, imp.y_m, 0.0, blur_px=blur, rng=self._rng))

    def _apply_bus_faults(self) -> None:
        self.ecu_bus.bus_off = self._fault("bus_off")
        self.ecu_bus.fail_sends = self._fault("send_fail")
        port = getattr(self, "serial_port", None)
        if port is not None and port.unplugged != self._fault("serial_unplug"):
            if self._fault("serial_unplug"):
                port.unplug()
            else:
                port.unplugged = False
        if self.angle_sensor is not None:
            self.angle_sensor.stopped = self._fault("angle_sensor_stopped")
            self.angle_sensor.error = self._fault("angle_sensor_error")
        if self._fault("claim_lost"):
            if self._rogue is None:
                self._rogue = self._start_rogue()
        elif self._rogue is not None:
            self._stop_rogue()

    def _start_rogue(self):
        """Another ECU with a lower NAME claims our address (and holds it while active)."""
        from ecu.isobus.name import Name
        from ecu.isobus.node import Node
        from ecu.isobus.runner import BusRunner

        bus = self._open()
        runner = BusRunner(bus, clock=self.clock)
        addr = self.ecu.node.address if self.ecu.node.address is not None else \
            self.ecu_cfg.isobus.preferred_address
        node = Node(Name(identity_number=0, manufacturer_code=0, ecu_instance=0,
                         function_instance=0, function=0, device_class=0,
                         device_class_instance=0, industry_group=2, self_configurable=False),
                    addr, runner.send, heartbeat=False, label="rogue")
        runner.add(node)
        node.start(self.t)
        return bus, runner, node

    def _stop_rogue(self) -> None:
        bus, runner, node = self._rogue
        bus.shutdown()
        self._rogue = None

    # ------------------------------------------------------------------ run
    def run(self, progress: Callable[[float], None] | None = None,
            should_stop: Callable[[], bool] = lambda: False) -> SimResult:
        """Run the trial; returns the summary (the trial rows are in ``result.trial``).

        ``should_stop()`` (checked every step, e.g. set by SIGTERM) ends the trial early the
        normal way: hitch neutral, heartbeat 255, files closed, the summary of what ran."""
        wall0 = time.perf_counter()
        s = self.sim
        dt = 1.0 / s.physics_hz
        n = int(round(s.duration_s * s.physics_hz))
        row_p = 1.0 / s.row_fps
        gnd_p = 1.0 / s.ground_fps
        next_row = next_gnd = 0.0
        last_prog = 0.0
        self._buses = []
        try:
            c0 = time.thread_time()
            self._build()
            self.build_cpu_s = time.thread_time() - c0
            self.ecu.ui = self.ui       # the operator UI's bridge (--ui), or None
            pace0 = time.perf_counter()      # --realtime: simulated t=0 is now
            for i in range(1, n + 1):
                self.t = t = i * dt
                ty = self.path.lateral_m(t)
                v = self.path.speed_mps(t)
                self.rig.side_m = self.disturb.soil_m(self.rig.implement.state.x_m)
                self._apply_bus_faults()
                self._hitch_sim(dt, ty, v)
                if t + 1e-9 >= next_row:
                    self._render_rows(t, v, next_row + row_p)
                    next_row += row_p
                if t + 1e-9 >= next_gnd:
                    self._render_ground(t, v)
                    next_gnd += gnd_p
                if self.realtime:
                    pace0 = self._pace(pace0, t)
                self.ecu.step(t)
                self._pump_others()
                if progress is not None and t - last_prog >= 1.0:
                    last_prog = t
                    progress(t / s.duration_s)
                if should_stop():
                    log.warning("stopped at %.3f s of %.3f s", t, s.duration_s)
                    self.stopped_at_s = t
                    break
            self.ecu.shutdown(self.t)
            if self._tractor_runner is not None:
                self._tractor_runner.pump()
        finally:
            c0 = time.thread_time()
            self._teardown()
            self.teardown_cpu_s = time.thread_time() - c0
        wall = time.perf_counter() - wall0
        return self._result(wall)

    @staticmethod
    def _pace(pace0: float, t: float) -> float:
        """--realtime: sleep until wall time ``pace0 + t``; returns the (slipped) origin."""
        ahead = pace0 + t - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -REALTIME_SLIP_S:
            # fell behind (a slow or loaded machine): slip the origin rather than catch up in
            # a burst, so periods on the bus stay regular
            pace0 -= ahead
        return pace0

    def _pump_others(self) -> None:
        """The other nodes on the bus: tractor, rogue claimant, hitch emulators, with the
        CANopen barrier before and after them: before, so that the valve emulator's tick sees
        every frame the ECU sent in this step (its notifier thread writes the set-point),
        after, so that the ECU's next step sees every frame the emulator sent."""
        if self._tractor_runner is not None:
            self._tractor_runner.pump()
        if self._rogue is not None:
            self._rogue[1].pump()
        if self._barrier is not None:
            self._barrier.sync()
        for r in getattr(self, "_extra_runners", ()):
            r.pump()
        if self._barrier is not None:
            self._barrier.sync()

    def _teardown(self) -> None:
        try:
            if hasattr(self, "ecu"):
                self.ecu.close()
        except Exception as e:  # pragma: no cover - best effort
            log.warning("closing the ECU failed: %s", e)
        if hasattr(self, "ecu_bus"):
            self.ecu_bus.shutdown()
        if self._rogue is not None:
            self._stop_rogue()
        for fn in getattr(self, "_closers", ()):
            try:
                fn()
            except Exception as e:  # pragma: no cover
                log.warning("closing failed: %s", e)
        for b in self._buses:
            b.shutdown()

    def _result(self, wall: float) -> SimResult:
        from ecu.analysis import p95_abs, scored, scores

        rows = self.records
        # the warm-up (address claim, first estimates) is not scored: the same definition
        # (ecu.analysis.scores) as `ecu analyze` on this trial's CSV
        cols = {k: np.frombuffer(v, dtype=float) if len(v) else np.zeros(0)
                for k, v in self._scored.items()}
        sc = scores(cols["t_s"], cols["true_error_cm"], cols["est_valid"],
                    cols["optical_speed_mps"], cols["true_speed_mps"], cols["est_offset_cm"])
        keep = scored(cols["t_s"])
        gn, tru = cols["gnss_speed_mps"][keep], cols["true_speed_mps"][keep]
        fc = self.sim.field
        settings = {"speed_kmh": self.sim.driver.speed_kmh, "crop": fc.crop,
                    "crop_height_cm": fc.crop_height_cm, "crop_stage": crop_stage(fc.crop_height_cm),
                    "weeds": fc.weeds, "hitch": self.ecu_cfg.hitch.output,
                    "implement": self.sim.implement.hitch, "duration_s": self.sim.duration_s,
                    "seed": self.sim.seed, "interface": self.interface, "channel": self.channel,
                    "row_fps": self.sim.row_fps, "ground_fps": self.sim.ground_fps,
                    "ground_frame": [self.sim.ground_width_px, self.sim.ground_height_px],
                    "tractor": "external" if self.external_tractor else "emulated",
                    "hitch_device": "external" if self.external_hitch else "emulated",
                    "realtime": self.realtime, "firmware": self.firmware_kind
                    if self.ecu_cfg.hitch.output == "pwm" else None,
                    "row_sensor": self.sim.row_sensor,
                    "field_difficulty": self.sim.disturbance.difficulty}
        ran_s = self.stopped_at_s if self.stopped_at_s is not None else self.sim.duration_s
        bus = self.bus_stats.summary(ran_s)
        bus.update(self.ecu.stats().get("bus", {}))
        def opt_(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return SimResult(
            settings=settings, duration_s=ran_s, wall_s=wall, steps=self.steps,
            warmup_s=sc["warmup_s"], scored_steps=sc["scored_steps"],
            lateral_rmse_cm=sc["lateral_rmse_cm"], lateral_p95_cm=sc["lateral_p95_cm"],
            lateral_max_cm=sc["lateral_max_cm"], row_valid_pct=sc["row_valid_pct"],
            est_rmse_cm=sc["est_rmse_cm"], est_p95_cm=sc["est_p95_cm"],
            speed_rmse_mps=opt_(sc["speed_rmse_mps"]), speed_p95_mps=opt_(sc["speed_p95_mps"]),
            speed_valid_pct=sc["speed_valid_pct"],
            gnss_speed_p95_mps=p95_abs(gn - tru) if np.isfinite(gn).any() else None,
            bus=bus,
            health_events=[{"t_s": round(ev.t_s, 3), "component": ev.component,
                            "state": ev.state, "reason": ev.reason} for ev in self.ecu.events],
            health_events_total=self.ecu.events.total,
            runtime=self.ecu.stats(), trial=rows)


class _Counter(can.Listener):
    """Counts the 11-bit (CANopen) frames a notifier thread has finished dispatching."""

    def __init__(self, cond: threading.Condition) -> None:
        self.cond = cond
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_extended_id:
            with self.cond:
                self.count += 1
                self.cond.notify_all()


class CanopenBarrier:
    """Makes the CANopen path independent of thread timing.

    The ``canopen`` networks of the ECU's valve output and of the valve emulator read their
    buses in notifier threads; the simulated clock runs much faster than wall time, so without
    a barrier how many simulated ms a frame takes to arrive would depend on the CPU load.
    :meth:`sync` (called once per simulated step) counts, on a spy bus of the same channel, every
    11-bit frame each side has sent so far and waits until the other side's notifier has
    dispatched as many (counting listeners are added after the canopen listeners, so a count
    means "handled").  The wait is on a condition with a generous timeout, never a fixed sleep.
    ``settle(timeout_s)`` (the valve output's ``wait_setup``) is waited for first: the output's
    SDO set-up runs in a thread of its own, and in the simulation it takes no simulated time.
    """

    TIMEOUT_S = 5.0

    def __init__(self, spy: can.BusABC, ecu_notifier: can.Notifier, emu_notifier: can.Notifier,
                 node_id: int, settle: Callable[[float], bool] | None = None) -> None:
        self.spy = spy
        self.settle = settle
        self.node_id = node_id
        self.cond = threading.Condition()
        self.at_ecu = _Counter(self.cond)
        self.at_emu = _Counter(self.cond)
        ecu_notifier.add_listener(self.at_ecu)
        emu_notifier.add_listener(self.at_emu)
        self.from_ecu = 0      # NMT, SDO requests, RPDOs
        self.from_emu = 0      # boot-up / heartbeat, SDO responses, TPDOs
        self.timeouts = 0

    def _count_new(self) -> int:
        """Count the 11-bit frames the spy got since the last call (by sender); how many."""
        n = 0
        while (m := self.spy.recv(0)) is not None:
            if m.is_extended_id:
                continue
            n += 1
            if self._from_emu(m.arbitration_id):
                self.from_emu += 1
            else:
                self.from_ecu += 1
        return n

    def _from_emu(self, can_id: int) -> bool:
        fn = can_id - self.node_id     # function code of a CiA 301 default COB-ID
        return fn in (0x700, 0x580, 0x180, 0x280, 0x380, 0x480)

    def sync(self) -> None:
        """Wait until both notifiers have handled every CANopen frame sent so far, including
        those a notifier sent while handling one (an SDO response, a PDO answered at once):
        the spy is read again after each wait until it is empty (a virtual bus queues a frame
        to every other bus of the channel before ``send`` returns)."""
        if self.settle is not None and not self.settle(self.TIMEOUT_S):
            self.timeouts += 1
            log.warning("CANopen barrier: the valve set-up did not end within %.0f s",
                        self.TIMEOUT_S)
        ok = True
        while self._count_new() and ok:
            with self.cond:
                ok = self.cond.wait_for(lambda: self.at_emu.count >= self.from_ecu and
                                        self.at_ecu.count >= self.from_emu, self.TIMEOUT_S)
        if not ok:
            self.timeouts += 1
            log.warning("CANopen barrier: notifier threads did not catch up within %.0f s "
                        "(ecu %d/%d, valve %d/%d)", self.TIMEOUT_S, self.at_ecu.count,
                        self.from_emu, self.at_emu.count, self.from_ecu)


class _Ticker:
    """Adapts an object with ``tick(now)`` to the runner ``pump()`` call."""

    def __init__(self, obj: Any, clock: Callable[[], float]) -> None:
        self.obj, self.clock = obj, clock

    def pump(self) -> None:
        self.obj.tick(self.clock())
