"""`ecu speed VIDEO`: ground speed of a downward-camera video, one CSV row per frame."""

from __future__ import annotations

import argparse
import csv
import logging
import math

from ecu.errors import SourceError

log = logging.getLogger(__name__)

COLUMNS = ("frame", "t_s", "speed_mps", "raw_speed_mps", "heading_deg", "inliers", "valid",
           "reverse")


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
    from ecu.cli import config_from_args
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.tracking import make_tracker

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
    with open(args.csv, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for n, t, s in track_source(args.video, tracker, g.fps):
            w.writerow([n, f"{t:.6f}", _f(s.speed_mps), _f(s.raw_speed_mps), _f(s.heading_deg),
                        s.inliers, int(s.valid), int(s.reverse)])
    st = tracker.stats
    print(f"{st.frames} frames, {st.valid} valid, {st.no_estimate} without estimate, "
          f"{st.faults} faults -> {args.csv}")
    return 0


def _pattern_files(source: str) -> list[str] | None:
    """The files of an image pattern like ``img_%04d.png`` (from index 0 or 1), else None."""
    import os

    if "%" not in source:
        return None
    try:
        first = 0 if os.path.exists(source % 0) else 1
        if not os.path.exists(source % first):
            return None
        files = []
        i = first
        while os.path.exists(source % i):
            files.append(source % i)
            i += 1
        return files
    except (TypeError, ValueError):
        return None


def track_source(source: str, tracker, fps: float):
    """Yield ``(frame index, t_s, SpeedSample)`` for every frame of ``source``.

    Decodes no more than the method needs: the default method gets image files decoded
    reduced and grey (``cv2.IMREAD_REDUCED_GRAYSCALE_2``: JPEG scales in the DCT) and video
    frames converted to grey at half size; the other methods get full BGR frames.  Raises
    SourceError when nothing can be read.
    """
    import cv2

    from ecu.vision.tracking import GroundTracker

    reduced = isinstance(tracker, GroundTracker)
    files = _pattern_files(source) if isinstance(source, str) else None
    n = 0
    if files is not None:
        flag = cv2.IMREAD_REDUCED_GRAYSCALE_2 if reduced else cv2.IMREAD_COLOR
        for path in files:
            img = cv2.imread(path, flag)
            if img is None:
                raise SourceError(f"{path}: cannot read image")
            t = n / fps
            yield n, t, (tracker.update(img, t, px_scale=2) if reduced else tracker.update(img, t))
            n += 1
    else:
        src = int(source) if isinstance(source, str) and source.isdigit() else source
        cap = cv2.VideoCapture(src)
        if not cap.isOpened():
            raise SourceError(f"{source}: cannot open video")
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                t = n / fps
                yield n, t, tracker.update(frame, t)
                n += 1
        finally:
            cap.release()
    if n == 0:
        raise SourceError(f"{source}: no frames could be read")


def _f(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4f}"
