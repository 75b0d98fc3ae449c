"""One place that builds the ECU: :func:`build_ecu` constructs every part from the config.

``ecu run`` passes the real transports (SocketCAN bus, threaded cameras, a serial URL), ``ecu
simulate`` its emulated ones (a virtual bus, simulated cameras, an in-memory serial port, its
own bus object for the CANopen valve) at exactly the same places; the result,
:class:`EcuParts`, is what :class:`ecu.runtime.EcuRuntime` runs.  Nothing here opens a device:
transports are passed in, the caller owns them.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import can

from ecu.config import EcuConfig
from ecu.errors import ConfigError

CAMERAS = ("left", "right", "ground")


@dataclass
class EcuParts:
    """Everything the runtime runs, built from one config (see :func:`build_ecu`).

    ``cameras`` maps left / right / ground to a frame source (missing = not fitted).  The bus
    parts (runner, node, speed sender, wheel and GNSS receivers) are None without a bus; the
    hitch output is None when there is none.
    """

    cfg: EcuConfig
    clock: Callable[[], float]
    detector: Any
    pid: Any
    tracker: Any = None
    hitch: Any = None
    bus: can.BusABC | None = None
    runner: Any = None
    node: Any = None
    speed_sender: Any = None
    wheel: Any = None
    gnss: Any = None
    isobus: Any = None       # :class:`ecu.parts.IsobusPart` of the five above
    canopy: Any = None       # canopy-height estimator (ground.canopy_estimation, needs a bus)
    canopy_sender: Any = None
    hitch_angle: Any = None  # hitch angle receiver (orientation.source bus, needs a bus)
    cameras: dict[str, Any] = field(default_factory=dict)


def build_isobus(cfg: EcuConfig, bus: can.BusABC, clock: Callable[[], float], *,
                 bus_clock: Callable[[], float] | None = None,
                 listeners: Iterable[can.Listener] = (),
                 rng: random.Random | None = None) -> dict[str, Any]:
    """Our control function on ``bus``: the runner, the node (NAME, address claim, heartbeat),
    the ground-based speed sender (``isobus.speed_period_ms``), the wheel / GNSS speed
    receivers (stale after ``isobus.speed_stale_ms``) and, with ``orientation.source`` bus,
    the hitch angle receiver (from ``orientation.bus_address``, -1 = any claimed sender)."""
    from ecu.isobus.name import Name
    from ecu.isobus.node import Node
    from ecu.isobus.runner import BusRunner
    from ecu.isobus.speed import GnssSpeedReceiver, GroundSpeedSender, WheelSpeedReceiver

    ic = cfg.isobus
    stale_s = ic.speed_stale_s
    runner = BusRunner(bus, clock=clock, listeners=listeners)
    node = Node(Name.from_config(ic.name), ic.preferred_address, runner.send,
                rng=rng or random.Random(), address_range=(ic.address_min, ic.address_max),
                heartbeat=ic.heartbeat, label="ecu", bus_clock=bus_clock)
    sender = GroundSpeedSender(node, period_s=ic.speed_period_s, stale_s=stale_s,
                               machine_selected_speed=ic.send_machine_selected_speed)
    node.add_app(sender)
    wheel = WheelSpeedReceiver(stale_s=stale_s)
    wheel.attach(node)
    gnss = GnssSpeedReceiver(stale_s=stale_s)
    gnss.attach(node)
    hitch_angle = None
    if cfg.orientation.source == "bus":
        from ecu.isobus.hitch_angle import HitchAngleReceiver

        addr = cfg.orientation.bus_address
        hitch_angle = HitchAngleReceiver(address=None if addr < 0 else addr)
        hitch_angle.attach(node)
    runner.add(node)
    return {"runner": runner, "node": node, "speed_sender": sender, "wheel": wheel,
            "gnss": gnss, "hitch_angle": hitch_angle}


def make_ground_tracker(cfg: Any) -> Any:
    """The tracker ``ground.method`` names, with the camera calibration ``ground.calibration``
    (a TOML file written by ``ecu calibrate``; '' = none) undistorting its frames."""
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.tracking import make_tracker

    cal = CameraCalibration.load(cfg.calibration) if cfg.calibration else None
    return make_tracker(cfg.method, cfg, cal)


def build_ecu(cfg: EcuConfig, bus: can.BusABC | None = None, *,
              cameras: Mapping[str, Any] | None = None, hitch: Any = None,
              output: Any = True, detector: Any = None, tracker: Any = None,
              clock: Callable[[], float] = time.monotonic,
              bus_clock: Callable[[], float] | None = None,
              listeners: Iterable[can.Listener] = (),
              rng: random.Random | None = None) -> EcuParts:
    """Build the ECU's parts from ``cfg`` on the transports given.

    :param bus: the open ISOBUS bus (the caller owns it), or None for no CAN at all.
    :param cameras: left / right / ground frame sources (missing or None = not fitted).
    :param hitch: the hitch output's transport: for ``pwm`` a pyserial URL, an opener
        ``() -> port`` or an open port (None = ``hitch.serial.port``); for ``canopen`` a bus
        object of its own on the ISOBUS channel (its network reads in a notifier thread; None
        = ``bus``); ``j1939`` commands through our node and takes none.
    :param output: True = build the output ``hitch.output`` names on that transport; an
        object with the :class:`~ecu.control.hitch.HitchOutput` interface = use it; None or
        False = no hitch.
    :param detector, tracker: row detector / ground tracker (None = built from the config;
        the tracker only when a ground camera is fitted).
    :param clock: the runtime clock (s); ``bus_clock``: the clock the bus sees (default
        ``clock``; the simulator paced to a real bus passes wall time).
    :param listeners: python-can listeners that see every frame (a bus log).
    :param rng: source of the address-claim delay.
    """
    from ecu.control.pid import Pid
    from ecu.vision.rows import RowDetector

    cams = {k: v for k, v in (cameras or {}).items() if v is not None}
    unknown = set(cams) - set(CAMERAS)
    if unknown:
        raise ValueError(f"cameras: expected keys {', '.join(CAMERAS)}, got {sorted(unknown)}")
    parts = EcuParts(cfg=cfg, clock=clock, bus=bus, cameras=cams,
                     detector=detector or RowDetector(cfg.plants, cfg.rows),
                     pid=Pid(cfg.hitch.pid), tracker=tracker)
    if parts.tracker is None and "ground" in cams:
        parts.tracker = make_ground_tracker(cfg.ground)
    if bus is None and cfg.orientation.source == "bus":
        raise ConfigError("orientation.source: bus reads the hitch angle sensor on the ISOBUS, "
                          "but the ECU is built without a bus (expected none, row_cameras or "
                          "ground_camera, or a bus)")
    if bus is not None:
        from ecu.parts import IsobusPart

        isobus = build_isobus(cfg, bus, clock, bus_clock=bus_clock, listeners=listeners, rng=rng)
        for k, v in isobus.items():
            setattr(parts, k, v)
        parts.isobus = IsobusPart(bus, **isobus)
        if cfg.ground.canopy_estimation:
            from ecu.isobus.canopy import CanopyHeightSender
            from ecu.vision.canopy import CanopyEstimator

            parts.canopy = CanopyEstimator.from_config(cfg.ground)
            parts.canopy_sender = CanopyHeightSender(parts.node)
            parts.node.add_app(parts.canopy_sender)
    if output is True:
        from ecu.control.hitch import make_hitch_output

        parts.hitch = make_hitch_output(cfg.hitch, bus=bus, node=parts.node, transport=hitch)
    elif output:
        parts.hitch = output
    return parts
