"""Config section of the optical ground-speed tracker."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, text


@dataclass(frozen=True)
class GroundConfig(Section):
    """Downward ground camera and tracker settings."""

    source: str = text("", "cv2.VideoCapture source of the ground camera")
    method: str = text("default", "tracking method name (see `ecu speed --help`)")
    fps: float = bounded(25.0, 1.0, 1000.0, "Hz")
    mm_per_px: float = bounded(1.0, 0.01, 100.0, "mm/px")
    calibration: str = text("", "camera calibration TOML written by `ecu calibrate`")
    subject_depth_cm: float = bounded(100.0, 1.0, 1000.0, "cm")
    crop_height_cm: float = bounded(0.0, 0.0, 300.0, "cm")
    crop_height_exponent: float = bounded(1.0918, 0.1, 3.0)
