"""`ecu segment IMAGE... --out DIR [--overlay]`: the plant mask of each input, as PNG."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ecu.cli import count
from ecu.errors import InputError, SourceError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def register(sub: argparse._SubParsersAction) -> None:
    from ecu.cli import add_config_option

    p = sub.add_parser(
        "segment", help="plant masks of images or a video (PNG, 0 = soil, 255 = plant)",
        description="Segment each IMAGE with the configured plant method ([plants] method, "
                    "channels) and write its mask as DIR/<image stem>.png, the size of the "
                    "image. A video file, camera or image pattern (e.g. left/%%05d.png) writes "
                    "DIR/%%05d.png per frame. --overlay also writes DIR/<stem>_overlay.jpg "
                    "with the plants tinted and the row line and offset drawn. Prints ms per "
                    "frame and how many frames had no plant.")
    p.add_argument("inputs", nargs="+", metavar="IMAGE", help="image files, or one video / "
                   "image pattern / camera index")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--overlay", action="store_true", help="also write <stem>_overlay.jpg")
    p.add_argument("--camera", choices=("left", "right"), default="left",
                   help="whose [rows.left|right] settings (cm/px, mount offset) the overlay's "
                        "row offset uses (default left)")
    p.add_argument("--max-frames", type=count(0), default=0,
                   help="video / pattern: stop after N frames (0 = all)")
    add_config_option(p)
    p.set_defaults(func=run)


def _frames(inputs: list[str], max_frames: int):
    """(output stem, frame) for every input: image files by their stem, a video / pattern /
    camera by frame number."""
    import cv2

    from ecu.vision.camera import open_source

    if all(Path(s).suffix.lower() in IMAGE_SUFFIXES and "%" not in s for s in inputs):
        for s in inputs:
            img = cv2.imread(s, cv2.IMREAD_COLOR)
            if img is None:
                raise SourceError(f"{s}: cannot read the image (missing, or not an image)")
            yield Path(s).stem, img
        return
    if len(inputs) != 1:
        raise InputError("ecu segment: expected image files, or exactly one video / image "
                         f"pattern / camera, got {len(inputs)} inputs that are not all images")
    src = open_source(inputs[0])
    try:
        n = 0
        while not max_frames or n < max_frames:
            frame, _ = src.read()
            if frame is None:
                break
            yield f"{n:05d}", frame
            n += 1
    finally:
        src.close()


def run(args: argparse.Namespace) -> int:
    import cv2

    from ecu.cli import config_from_args
    from ecu.progress import Progress
    from ecu.vision.overlay import draw_overlay
    from ecu.vision.plants import plant_mask
    from ecu.vision.rows import estimate_camera

    cfg = config_from_args(args)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out: cannot create {out}: {e.strerror}") from None
    cam = cfg.rows.left if args.camera == "left" else cfg.rows.right
    n = empty = 0
    t_seg = 0.0
    bar = Progress("segment", unit="frames")
    for stem, frame in _frames(args.inputs, args.max_frames):
        bar.advance()
        t0 = time.perf_counter()
        mask = plant_mask(frame, cfg.plants)
        t_seg += time.perf_counter() - t0
        n += 1
        if cv2.countNonZero(mask) < cfg.rows.min_plant_px:
            empty += 1
        if not cv2.imwrite(str(out / f"{stem}.png"), mask):
            raise SourceError(f"{out / (stem + '.png')}: cannot write the mask")
        if args.overlay:
            est = estimate_camera(mask, cam, cfg.rows)
            vis = draw_overlay(frame, mask, est, cfg.rows.travel_axis)
            if not cv2.imwrite(str(out / f"{stem}_overlay.jpg"), vis):
                raise SourceError(f"{out / (stem + '_overlay.jpg')}: cannot write the overlay")
    bar.close()
    if n == 0:
        raise SourceError(f"{args.inputs[0]}: no frame could be read")
    print(f"ecu segment: {n} frames -> {out}/ (method {cfg.plants.method}, channels "
          f"{cfg.plants.channels}): {1000.0 * t_seg / n:.3f} ms/frame segmentation; "
          f"{empty} with no plant (< rows.min_plant_px = {cfg.rows.min_plant_px} px)",
          file=sys.stderr)
    return 0
