"""`ecu calibrate IMAGES... --squares 9x7 --square-mm 30 --out camera.toml`;
`ecu calibrate depth DOTS.csv [--fit-depth]`: the depth exponent P of thesis appendix D."""

from __future__ import annotations

import argparse

from ecu.cli import positive
from ecu.errors import CalibrationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="camera calibration from checkerboard images; "
                                         "`calibrate depth DOTS.csv`: depth exponent P",
                       description="Checkerboard: IMAGES of the board on the ground plane. "
                                   "Depth (thesis appendix D): `ecu calibrate depth DOTS.csv` "
                                   "fits d/D = f^P by Levenberg-Marquardt to laser-dot spacings "
                                   "(CSV columns depth_cm and spacing_px, or image to measure the "
                                   "two red dots in). A checkerboard takes well under a second "
                                   "per image found (a few s per image without a board); "
                                   "progress on stderr.")
    p.add_argument("images", nargs="+", help="images of the board lying on the ground plane, "
                                             "or: depth DOTS.csv")
    p.add_argument("--squares", default="9x7", help="board squares COLSxROWS (default 9x7)")
    p.add_argument("--square-mm", type=positive("mm"), default=30.0, help="square size (mm)")
    p.add_argument("--out", default=None, help="output TOML (required for the checkerboard)")
    p.add_argument("--fit-depth", action="store_true",
                   help="depth: fit D as well as P (default: D = the deepest depth, fixed)")
    p.add_argument("--calibration", default=None,
                   help="depth: camera TOML to undistort the dot images with")
    p.set_defaults(func=run)


def run_depth(args: argparse.Namespace) -> int:
    """`ecu calibrate depth DOTS.csv`: fit and print P (and D); --out writes them as TOML."""
    from pathlib import Path

    from ecu.configlib import to_toml
    from ecu.vision.calibration import CameraCalibration
    from ecu.vision.depth import fit_depth_exponent, read_dots_csv

    if len(args.images) != 2:
        raise CalibrationError(f"calibrate depth: expected one DOTS.csv, got {len(args.images) - 1}")
    cal = CameraCalibration.load(args.calibration) if args.calibration else None
    depth, spacing = read_dots_csv(args.images[1], cal)
    fit = fit_depth_exponent(depth, spacing, fit_depth=args.fit_depth)
    print(f"{fit.points} depths, P = {fit.exponent:.4f}, D = {fit.depth_cm:.2f} cm"
          f"{' (fitted)' if fit.fitted_depth else ' (fixed)'}, reference spacing "
          f"{fit.reference_px:.1f} px, R^2 = {fit.r2:.5f}, rms {fit.rms_px:.2f} px")
    if args.out:
        Path(args.out).write_text(to_toml({"depth": {
            "exponent": fit.exponent, "depth_cm": fit.depth_cm, "reference_px": fit.reference_px,
            "r2": fit.r2, "rms_px": fit.rms_px}}), encoding="utf-8")
    return 0


def run(args: argparse.Namespace) -> int:
    import cv2

    from ecu.vision.calibration import calibrate, parse_squares

    if args.images[0] == "depth":
        return run_depth(args)
    if not args.out:
        raise CalibrationError("--out: required for a checkerboard calibration")
    from ecu.outputs import check_output_file

    check_output_file(args.out, "--out")
    squares = parse_squares(args.squares)
    imgs = []
    for path in args.images:
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{path}: cannot read image")
        imgs.append(img)
    from ecu.progress import Progress

    with Progress("calibrate") as p:
        cal = calibrate(imgs, squares, args.square_mm, names=args.images, progress=p)
    cal.save(args.out)
    print(f"{cal.images} images, reprojection error {cal.rms_px:.3f} px, "
          f"fx {cal.fx:.1f} fy {cal.fy:.1f} cx {cal.cx:.1f} cy {cal.cy:.1f}, "
          f"k1 {cal.k1:.4f} k2 {cal.k2:.4f} k3 {cal.k3:.4f} p1 {cal.p1:.5f} p2 {cal.p2:.5f}, "
          f"{cal.mm_per_px:.4f} mm/px at the board plane -> {args.out}")
    return 0
