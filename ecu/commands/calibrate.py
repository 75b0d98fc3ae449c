"""`ecu calibrate IMAGES... --squares 9x7 --square-mm 30 --out camera.toml`."""

from __future__ import annotations

import argparse

from ecu.errors import CalibrationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="camera calibration from checkerboard images")
    p.add_argument("images", nargs="+", help="images of the board lying on the ground plane")
    p.add_argument("--squares", default="9x7", help="board squares COLSxROWS (default 9x7)")
    p.add_argument("--square-mm", type=float, default=30.0, help="square size (mm)")
    p.add_argument("--out", required=True, help="output TOML")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import cv2

    from ecu.vision.calibration import calibrate, parse_squares

    from ecu.outputs import check_output_file

    check_output_file(args.out, "--out")
    squares = parse_squares(args.squares)
    imgs = []
    for path in args.images:
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{path}: cannot read image")
        imgs.append(img)
    cal = calibrate(imgs, squares, args.square_mm, names=args.images)
    cal.save(args.out)
    print(f"{cal.images} images, reprojection error {cal.rms_px:.3f} px, "
          f"fx {cal.fx:.1f} fy {cal.fy:.1f} cx {cal.cx:.1f} cy {cal.cy:.1f}, "
          f"k1 {cal.k1:.4f} k2 {cal.k2:.4f} k3 {cal.k3:.4f} p1 {cal.p1:.5f} p2 {cal.p2:.5f}, "
          f"{cal.mm_per_px:.4f} mm/px at the board plane -> {args.out}")
    return 0
