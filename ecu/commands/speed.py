"""`ecu speed VIDEO`: ground speed of a downward-camera video, one CSV row per frame."""

from __future__ import annotations

import argparse
import csv
import logging
import math

from ecu.cli import config_number, number
from ecu.vision.ground_config import GroundConfig
from ecu.errors import SourceError

log = logging.getLogger(__name__)

COLUMNS = ("frame", "t_s", "speed_mps", "raw_speed_mps", "heading_deg", "inliers", "valid",
           "reverse")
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
    p.add_argument("--fps", type=config_number(GroundConfig, "fps"), default=None,
                   help="frame rate (Hz); default config")
    p.add_argument("--mm-per-px", type=config_number(GroundConfig, "mm_per_px"), default=None,
                   help="ground sampling (mm/px)")
    p.add_argument("--csv", required=True, metavar="OUT", help="output CSV path")
    p.add_argument("--method", choices=METHODS, default=None)
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="camera TOML from `ecu calibrate` (undistortion; mm/px if not given)")
    p.add_argument("--crop-height-cm", type=number(float, 0, unit="cm"), default=None,
                   help="crop canopy height (cm) for the depth compensation (D - h^P) / D")
    p.add_argument("--match", choices=MATCHERS, default=None, help="feature matcher")
    add_config_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ecu.cli import config_from_args
    from ecu.outputs import atomic_output, check_output_file
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.tracking import make_tracker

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
    n = 0          # frames read
    bad: list[int] = []
    # a temporary file renamed on success: a failing run leaves an existing CSV as it was
    from ecu.progress import Progress

    with atomic_output(args.csv, newline="", encoding="utf-8") as fh, \
            Progress("speed", unit="frames") as bar:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for index, t, s in track_source(args.video, tracker, g.fps, bad):
            w.writerow([index, f"{t:.6f}", _f(s.speed_mps), _f(s.raw_speed_mps),
                        _f(s.heading_deg), s.inliers, int(s.valid), int(s.reverse)])
            n += 1
            bar.advance()
    st = tracker.stats
    skipped = f", {len(bad)} unreadable frame(s) skipped (index {', '.join(map(str, bad))})" \
        if bad else ""
    print(f"{n} frames, {st.valid} valid, {st.no_estimate} without estimate, {st.faults} faults"
          f"{skipped} -> {args.csv}")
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


def track_source(source: str, tracker, fps: float, bad: list[int] | None = None):
    """Yield ``(frame index, t_s, SpeedSample)`` for every readable frame of ``source``.

    Decodes no more than the method needs: the default method gets image files decoded
    reduced and grey (``cv2.IMREAD_REDUCED_GRAYSCALE_2``: JPEG scales in the DCT); the other
    methods (and any video, which has no reduced decode) get full BGR frames.  An unreadable
    frame keeps its slot in time and is appended to ``bad`` when a good frame follows;
    :data:`END_AFTER_BAD` in a row end the input.  Raises SourceError when the source cannot
    be opened or no frame could be read.
    """
    import cv2

    from ecu.vision.tracking import GroundTracker

    reduced = isinstance(tracker, GroundTracker)
    files = _pattern_files(source) if isinstance(source, str) else None
    cap = None
    if files is None:
        src = int(source) if isinstance(source, str) and source.isdigit() else source
        cap = cv2.VideoCapture(src)
        if not cap.isOpened():
            raise SourceError(f"{source}: cannot open video")
    flag = cv2.IMREAD_REDUCED_GRAYSCALE_2 if reduced else cv2.IMREAD_COLOR
    n = index = 0
    pending: list[int] = []
    try:
        while len(pending) < END_AFTER_BAD:
            if files is not None:
                if index >= len(files):
                    break
                frame = cv2.imread(files[index], flag)
            else:
                ok, frame = cap.read()
                if not ok:
                    frame = None
            if frame is None:
                pending.append(index)
                index += 1
                continue
            if pending:   # a good frame after unreadable ones: those were bad frames
                log.warning("%s: %d unreadable frame(s) skipped at index %s", source,
                            len(pending), ", ".join(map(str, pending)))
                if bad is not None:
                    bad.extend(pending)
                pending = []
            t = index / fps
            s = tracker.update(frame, t, px_scale=2) if reduced and files is not None \
                else tracker.update(frame, t)
            yield index, t, s
            n += 1
            index += 1
    finally:
        if cap is not None:
            cap.release()
    if n == 0:
        raise SourceError(f"{source}: no frames could be read")


def _f(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4f}"
