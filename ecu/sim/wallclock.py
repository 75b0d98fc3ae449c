"""The ECU runtime on the wall clock with emulated devices, stepping in its own thread.

``ecu simulate`` runs the ECU on a simulated clock, where the CPU time a step takes is
invisible; this module runs it the way ``ecu run`` does (``time.monotonic``, the same step
loop) with rendered frames replayed by paced camera threads, the PWM path on the firmware
emulator and a private virtual CAN bus.  For measuring what costs wall time (``ecu bench ui``)
and for tests that need a live ECU (the UI server tests).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import deque
from typing import Any, Callable, Sequence

import can
import numpy as np

from ecu.config import EcuConfig
from ecu.build import build_ecu
from ecu.runtime import EcuRuntime, ThreadedCamera

log = logging.getLogger(__name__)

LOOP_SLEEP_S = 0.002        # the `ecu run` loop's pause between steps


class ReplayFrames:
    """A camera for :class:`~ecu.runtime.ThreadedCamera`: ``read()`` waits for the next frame
    time at ``fps`` (wall clock) and returns the next of ``frames`` (cycled) and its capture
    time (``clock()``)."""

    def __init__(self, frames: Sequence[np.ndarray], fps: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.frames = list(frames)
        self.period_s = 1.0 / fps
        self.clock = clock
        self._i = 0
        self._next = clock()
        self._closed = threading.Event()

    def read(self) -> tuple[np.ndarray | None, float]:
        wait = self._next - self.clock()
        if wait > 0 and self._closed.wait(wait):
            return None, self.clock()
        self._next = max(self._next + self.period_s, self.clock())
        img = self.frames[self._i % len(self.frames)]
        self._i += 1
        return img, self.clock()

    def close(self) -> None:
        self._closed.set()


def rendered_frames(cfg: EcuConfig, n: int = 24, seed: int = 1,
                    speed_mps: float = 1.67) -> dict[str, list[np.ndarray]]:
    """``n`` rendered frames per camera (soy 8 cm, the simulator's scenes) along a gently
    weaving path: ``{"left": [...], "right": [...], "ground": [...]}``."""
    from ecu.sim.config import SimConfig
    from ecu.sim.disturbance import plant_scatter_cm
    from ecu.sim.simulator import EXPOSURE_S, _ground_scene, _row_field

    out: dict[str, list[np.ndarray]] = {"left": [], "right": [], "ground": []}
    rng = np.random.default_rng(seed)
    scatter = plant_scatter_cm(SimConfig().disturbance, 8.0)   # the default field's plants
    left = _row_field("soy", 8.0, "low", seed * 2 + 11, 76.0, cfg.rows.left.cm_per_px, scatter)
    right = _row_field("soy", 8.0, "low", seed * 2 + 12, 76.0, cfg.rows.right.cm_per_px, scatter)
    ground = _ground_scene("seedlings", seed, cfg.ground.mm_per_px, (320, 240))
    for k in range(n):
        x = k * speed_mps * 0.04
        y_cm = 4.0 * np.sin(2 * np.pi * k / n)
        out["left"].append(left.frame(y_cm, x, speed_mps, rng=rng, exposure_s=EXPOSURE_S)[0])
        out["right"].append(right.frame(y_cm, x, speed_mps, rng=rng, exposure_s=EXPOSURE_S)[0])
        out["ground"].append(ground.frame(x, y_cm / 100.0, 0.0, rng=rng))
    return out


class WallClockEcu:
    """An :class:`~ecu.runtime.EcuRuntime` on ``time.monotonic`` in a thread of its own.

    :param cfg: ECU config (PWM hitch output on the firmware emulator).
    :param frames: per camera frames to replay (default :func:`rendered_frames`).
    :param row_fps, ground_fps: replay rates (Hz).
    :param ui: a :class:`~ecu.ui.bridge.UiBridge` to attach (None = no UI).
    """

    def __init__(self, cfg: EcuConfig | None = None, *,
                 frames: dict[str, list[np.ndarray]] | None = None, row_fps: float = 25.0,
                 ground_fps: float = 25.0, ui: Any = None) -> None:
        from ecu.sim.firmware_emu import FakeSerialPort, FirmwareEmu

        self.cfg = (cfg or EcuConfig()).replace(
            hitch=(cfg or EcuConfig()).hitch.replace(output="pwm"))
        frames = frames or rendered_frames(self.cfg)
        self.bus = can.Bus(interface="virtual", channel=f"wall-{uuid.uuid4().hex[:8]}",
                           receive_own_messages=False)
        self.port = FakeSerialPort(FirmwareEmu())
        self.cams = {k: ThreadedCamera(ReplayFrames(frames[k], fps), 1.0 / fps, f"{k}_camera")
                     for k, fps in (("left", row_fps), ("right", row_fps),
                                    ("ground", ground_fps))}
        self.runtime = EcuRuntime(build_ecu(self.cfg, self.bus, cameras=self.cams,
                                            hitch=lambda: self.port))
        self.runtime.ui = ui
        self.loops = 0
        self.control_step_s: deque[float] = deque(maxlen=100_000)   # wall time of control steps
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="ecu-wallclock", daemon=True)

    def start(self) -> "WallClockEcu":
        self._thread.start()
        return self

    def _loop(self) -> None:
        rt = self.runtime
        while not self._stop.is_set():
            steps = rt.steps
            t0 = time.perf_counter()
            rt.step(time.monotonic())
            if rt.steps != steps:
                self.control_step_s.append(time.perf_counter() - t0)
            self.loops += 1
            time.sleep(LOOP_SLEEP_S)

    def stop(self) -> None:
        """Stop stepping, shut the ECU down (hitch neutral), close cameras and the bus."""
        self._stop.set()
        self._thread.join(5.0)
        self.runtime.shutdown(time.monotonic())
        self.runtime.close()
        self.bus.shutdown()

    def __enter__(self) -> "WallClockEcu":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
