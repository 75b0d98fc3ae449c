"""`ecu speed VIDEO`: ground speed of a downward-camera video, one CSV row per frame."""

from __future__ import annotations

import argparse
import csv
import logging
import math

from ecu.errors import SourceError

log = logging.getLogger(__name__)

COLUMNS = ("frame", "t_s", "speed_mps", "raw_speed_mps", "heading_deg", "inliers", "valid")
#: this many unreadable frames in a row is the end of the input (fewer, then a good frame:
#: they were bad frames, counted and skipped)
END_AFTER_BAD = 5


def register(sub: argparse._SubParsersAction) -> None:
    from ecu.cli import add_config_option
    from ecu.vision.tracking import MATCHERS, METHODS

    p = sub.add_parser("speed", help="optical ground speed of a video (CSV out)",
                       description="Frame i of the CSV describes the motion from frame i-1 to "
                                   "frame i (frame 0 is not valid). Methods: "
                                   + ", ".join(METHODS) + ".")
    p.add_argument("video", help="anything cv2.VideoCapture opens (file, image pattern like "
                                 "img_%%04d.png, device index)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (Hz); default config")
    p.add_argument("--mm-per-px", type=float, default=None, help="ground sampling (mm/px)")
    p.add_argument("--csv", required=True, metavar="OUT", help="output CSV path")
    p.add_argument("--method", choices=METHODS, default=None)
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="camera TOML from `ecu calibrate` (undistortion; mm/px if not given)")
    p.add_argument("--crop-height-cm", type=float, default=None,
                   help="crop canopy height (cm) for the depth compensation (D - h^P) / D")
    p.add_argument("--match", choices=MATCHERS, default=None, help="feature matcher")
    add_config_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import cv2

    from ecu.cli import config_from_args
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.tracking import make_tracker

    from ecu.outputs import atomic_output, check_output_file

    check_output_file(args.csv, "--csv")
    g = config_from_args(args).ground
    cal = None
    cal_path = args.calibration or g.calibration or None
    if cal_path:
        cal = CameraCalibration.load(cal_path)
    changes = {}
    if args.fps is not None:
        changes["fps"] = args.fps
    if args.mm_per_px is not None:
        changes["mm_per_px"] = args.mm_per_px
    elif cal is not None and cal.mm_per_px > 0:
        changes["mm_per_px"] = cal.mm_per_px
    if args.crop_height_cm is not None:
        changes["crop_height_cm"] = args.crop_height_cm
    if args.method is not None:
        changes["method"] = args.method
    if args.match is not None:
        changes["match"] = args.match
    g = g.replace(**changes)  # checked: bad numbers raise ConfigError naming the field
    tracker = make_tracker(g.method, g, cal)
    src = int(args.video) if args.video.isdigit() else args.video
    cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise SourceError(f"{args.video}: cannot open video")
    n = 0          # frames read
    index = 0      # frame index in the input (bad frames keep their slot in time)
    bad: list[int] = []
    pending_bad: list[int] = []
    try:
        # a temporary file renamed on success: a failing run leaves an existing CSV as it was
        with atomic_output(args.csv, newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            while len(pending_bad) < END_AFTER_BAD:
                ok, frame = cap.read()
                if not ok or frame is None:
                    pending_bad.append(index)
                    index += 1
                    continue
                if pending_bad:   # a good frame after unreadable ones: those were bad frames
                    bad.extend(pending_bad)
                    log.warning("%s: %d unreadable frame(s) skipped at index %s", args.video,
                                len(pending_bad), ", ".join(map(str, pending_bad)))
                    pending_bad = []
                t = index / g.fps
                s = tracker.update(frame, t)
                w.writerow([index, f"{t:.6f}", _f(s.speed_mps), _f(s.raw_speed_mps),
                            _f(s.heading_deg), s.inliers, int(s.valid)])
                n += 1
                index += 1
            if n == 0:
                raise SourceError(f"{args.video}: no frames could be read")
    finally:
        cap.release()
    st = tracker.stats
    skipped = f", {len(bad)} unreadable frame(s) skipped (index {', '.join(map(str, bad))})" \
        if bad else ""
    print(f"{n} frames, {st.valid} valid, {st.no_estimate} without estimate, {st.faults} faults"
          f"{skipped} -> {args.csv}")
    return 0


def _f(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4f}"
