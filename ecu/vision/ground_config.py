"""Config section of the optical ground-speed tracker."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, flag, text


@dataclass(frozen=True)
class GroundConfig(Section):
    """Downward ground camera and tracker settings (see :mod:`ecu.vision.tracking`)."""

    source: str = text("", "cv2.VideoCapture source of the ground camera")
    method: str = choice("default", ("default", "flow", "phase", "clorb", "orb", "sift", "surf"),
                         "tracking method (see `ecu speed --help`)")
    match: str = choice("crosscheck", ("crosscheck", "ratio"),
                        "feature methods: 1NN with cross-check, or 2NN with Lowe's ratio 0.7")
    fps: float = bounded(25.0, 1.0, 1000.0, "Hz")
    mm_per_px: float = bounded(1.0, 0.01, 100.0, "mm/px")
    calibration: str = text("", "camera calibration TOML written by `ecu calibrate`")
    subject_depth_cm: float = bounded(100.0, 1.0, 1000.0, "cm")
    crop_height_cm: float = bounded(0.0, 0.0, 300.0, "cm")
    crop_height_exponent: float = bounded(1.0918, 0.1, 3.0)
    median_window: int = bounded(5, 1, 25, "frames",
                                 "moving-median output smoothing of the thesis methods")
    flow_median_window: int = bounded(3, 1, 25, "frames",
                                      "moving-median output smoothing of default/flow/phase")
    flow_coarse_downscale: int = bounded(4, 1, 8, "", "phase-correlation downscale factor")
    flow_grid_cols: int = bounded(12, 2, 64, "", "Lucas-Kanade grid columns")
    flow_grid_rows: int = bounded(9, 2, 64, "", "Lucas-Kanade grid rows")
    flow_window_px: int = bounded(21, 5, 61, "px", "Lucas-Kanade window")
    flow_pyramid_levels: int = bounded(2, 0, 5, "", "Lucas-Kanade pyramid levels above the base")
    flow_min_inliers: int = bounded(20, 3, 4096, "", "fewer consistent vectors = invalid frame")
    flow_agree_px: float = bounded(6.0, 0.5, 100.0, "px",
                                   "max distance between fine and coarse shift")
    flow_max_residual_px: float = bounded(1.5, 0.1, 20.0, "px",
                                          "an inlier fits the similarity within this")
    forward_image_deg: float = bounded(90.0, 0.0, 360.0, "deg",
                                       "direction the ground moves in the image when driving "
                                       "forward (0 = +x, 90 = down the image)")
    vibration_deg: float = bounded(0.3, 0.0, 2.0, "deg",
                                   "camera pitch/roll jitter amplitude (motion filter noise, "
                                   "standstill band)")
    vibration_line: bool = flag(True, "default method: model the vibration's strongest line "
                                      "(engine, PTO; aliased by the frame rate) as an "
                                      "oscillator in the motion filter")
    standstill_window: int = bounded(4, 2, 100, "frames",
                                     "standstill: image position within the vibration band "
                                     "this long")
    standstill_mps: float = bounded(0.15, 0.0, 1.0, "m/s",
                                    "standstill only below this filtered speed")
    standstill_hold: bool = flag(False, "standstill: clamp the motion filter to zero speed")
    ground_jerk: float = bounded(1.0e7, 1.0, 1.0e12, "(mm/s^3)^2 s",
                                 "motion filter: white-jerk spectral density")
    ground_coast_frames: int = bounded(3, 0, 25, "frames",
                                       "frames without a measurement bridged by the filter")
    ground_grid_cols: int = bounded(10, 2, 64, "", "default method: grid columns")
    ground_grid_rows: int = bounded(8, 2, 64, "", "default method: grid rows")
    ground_window_px: int = bounded(15, 5, 61, "px", "default method: LK window (half size)")
    ground_pyramid_levels: int = bounded(2, 0, 5, "", "default method: LK pyramid levels")
    ground_min_inliers: int = bounded(12, 3, 4096, "",
                                      "default method: fewer consistent vectors = no measurement")
    flow_parallax: float = bounded(0.1, 0.0, 0.5, "",
                                   "relief: a point may move this fraction of the shift off "
                                   "the ground-plane flow")
    ground_bounce_time_constant_s: float = bounded(0.4, 0.05, 60.0, "s",
                                                   "default method: high-pass of the bounce "
                                                   "estimate")
    canopy_estimation: bool = flag(False, "estimate the crop-canopy height from the optical "
                                          "and the GNSS (else wheel) speed, correct the optical "
                                          "speed by it and send it (CanopyHeight, dbc/canopy.dbc)")
    canopy_exponent: float = bounded(-1.0918, -5.0, -0.1, "",
                                     "P of d / D = f^P (`ecu calibrate depth`); D is "
                                     "subject_depth_cm")
    canopy_filter_distance_m: float = bounded(5.0, 0.5, 1000.0, "m",
                                              "canopy height: filtered over this distance")
    canopy_learn_distance_m: float = bounded(5.0, 0.0, 1000.0, "m",
                                             "canopy height: reported after this distance")
    canopy_min_speed_mps: float = bounded(0.5, 0.0, 10.0, "m/s",
                                          "canopy height: both speeds above this")
    canopy_max_accel_mps2: float = bounded(0.5, 0.01, 20.0, "m/s^2",
                                           "canopy height: not while accelerating harder")
    bounce_compensation: bool = flag(True, "integrate the frame-to-frame scale to undo bounce")
    bounce_time_constant_s: float = bounded(1.0, 0.05, 60.0, "s", "high-pass of the bounce estimate")

    def cross_check(self) -> list[str]:
        errs = []
        for name in ("flow_window_px", "ground_window_px"):
            if getattr(self, name) % 2 == 0:
                errs.append(f"{name}: expected an odd number, got {getattr(self, name)}")
        return errs
