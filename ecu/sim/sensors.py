"""Truth-based sensor models for `ecu simulate --vision truth`.

They stand in for the row detector and the ground tracker when image processing is not the
point of a run: the SocketCAN tier runs the ECU inside a VM where Python is 15-20x slower, and
bus behaviour is what it checks.  The runtime, its health logic, the PID, the hitch outputs and
the bus stay the real ones; the simulator feeds small noise frames (so the camera health checks
see live, changing frames) and these models report the simulator's truth plus Gaussian noise.
"""

from __future__ import annotations

import random
from typing import Callable

import numpy as np

from ecu.vision.rows import FusedRow, FusionCase
from ecu.vision.tracking import SpeedSample


class TruthGroundTracker:
    """The ground tracker interface: the true speed at the frame's capture time (+ noise, m/s);
    heading 90 deg (forward travel: the ground moves down the image)."""

    def __init__(self, speed: Callable[[float], float], noise_mps: float = 0.0,
                 rng: random.Random | None = None) -> None:
        self.speed = speed
        self.noise_mps = noise_mps
        self.rng = rng or random.Random(0)

    def reset(self) -> None:
        """Nothing to forget (the interface of a real tracker)."""

    def update(self, frame: np.ndarray, t_s: float) -> SpeedSample:
        v = abs(self.speed(t_s))
        if self.noise_mps > 0:
            v = max(0.0, v + self.rng.gauss(0.0, self.noise_mps))
        return SpeedSample(t_s=t_s, speed_mps=v, raw_speed_mps=v, heading_deg=90.0,
                           inliers=100, valid=True)


class TruthRowDetector:
    """The row detector interface: the true row offset (row minus camera, cm) at ``clock()``
    (+ noise); no row when neither camera delivered a frame."""

    def __init__(self, offset_cm: Callable[[float], float], clock: Callable[[], float],
                 noise_cm: float = 0.0, rng: random.Random | None = None) -> None:
        self.offset = offset_cm
        self.clock = clock
        self.noise_cm = noise_cm
        self.rng = rng or random.Random(1)

    def estimate(self, left: np.ndarray | None, right: np.ndarray | None) -> FusedRow:
        if left is None and right is None:
            return FusedRow(None, None, None, FusionCase.NONE, 0.0, False)
        off = self.offset(self.clock())
        if self.noise_cm > 0:
            off += self.rng.gauss(0.0, self.noise_cm)
        case = FusionCase.MEAN if left is not None and right is not None else \
            (FusionCase.LEFT_ONLY if left is not None else FusionCase.RIGHT_ONLY)
        return FusedRow(off, off if left is not None else None,
                        off if right is not None else None, case, 1.0, True)
