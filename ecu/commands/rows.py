"""`ecu rows LEFT [RIGHT] --csv OUT`: row offsets of one or two recordings; `ecu rows --demo`."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import sys
import time
from collections import defaultdict

import numpy as np

from ecu.cli import count, positive
from ecu.errors import InputError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    from ecu.cli import add_config_option

    p = sub.add_parser("rows", help="crop-row offsets from one or two row cameras (CSV), or "
                                    "--demo",
                       description="Read LEFT and, if given, RIGHT (camera index, video file "
                                   "or image pattern like left/%%05d.png) frame by frame and "
                                   "write the row offset per frame (pair) to --csv: the fused "
                                   "offset of two cameras, or the single-camera estimate of "
                                   "one. Prints how many frames had no plant or no row line.")
    p.add_argument("left", nargs="?", help="left (or the only) row camera source")
    p.add_argument("right", nargs="?", help="right row camera source (optional)")
    p.add_argument("--csv", metavar="OUT", help="output CSV (- for stdout)")
    p.add_argument("--cm-per-px", type=positive("cm/px"), default=None,
                   help="ground resolution of both cameras (cm/px; default from config, 0.2)")
    p.add_argument("--travel-axis", choices=("x", "y"), default=None,
                   help="image axis along the direction of travel (default from config, x)")
    p.add_argument("--max-frames", type=count(0), default=0,
                   help="stop after N frame pairs (0 = all)")
    p.add_argument("--demo", action="store_true",
                   help="render synthetic scenes across crop stages, weeds and light, run the "
                        "detector and print the 95th percentile |error| per condition (about "
                        "15 s with --frames 2 on a 2-core machine, rendering dominates; "
                        "progress on stderr)")
    p.add_argument("--frames", type=count(1), default=2, help="--demo: frames per condition")
    p.add_argument("--seed", type=count(0), default=1, help="--demo: scene seed")
    add_config_option(p)
    p.set_defaults(func=run)


def _configs(args: argparse.Namespace):
    from ecu.cli import config_from_args
    from ecu.configlib import check
    from ecu.errors import ConfigError

    cfg = config_from_args(args)
    rows = cfg.rows
    if args.cm_per_px is not None:
        rows = dataclasses.replace(rows, left=dataclasses.replace(rows.left, cm_per_px=args.cm_per_px),
                                   right=dataclasses.replace(rows.right, cm_per_px=args.cm_per_px))
    if args.travel_axis is not None:
        rows = dataclasses.replace(rows, travel_axis=args.travel_axis)
    problems = check(rows, "rows")
    if problems:
        raise ConfigError(problems)
    return cfg.plants, rows


def _fmt(v: float | None) -> str:
    return "" if v is None else f"{v:.3f}"


def run(args: argparse.Namespace) -> int:
    if args.demo:
        return demo(args)
    if not args.left or not args.csv:
        raise InputError("ecu rows: expected LEFT [RIGHT] --csv OUT (or --demo)")
    import contextlib

    from ecu.outputs import atomic_output, check_output_file
    from ecu.progress import Progress
    from ecu.vision.camera import open_source
    from ecu.vision.rows import NO_PLANT, FusedRow, FusionCase, RowDetector

    if args.csv != "-":
        check_output_file(args.csv, "--csv")

    plants, rows = _configs(args)
    det = RowDetector(plants, rows)
    sources = [open_source(args.left)]
    try:
        if args.right:
            sources.append(open_source(args.right))
    except Exception:
        sources[0].close()
        raise
    two = len(sources) == 2
    n = 0
    counts = {"no_plant_left": 0, "no_plant_right": 0, "no_row": 0}
    # a temporary file renamed on success: a failing run leaves an existing CSV as it was
    sink = atomic_output(args.csv, newline="", encoding="utf-8") if args.csv != "-" \
        else contextlib.nullcontext(sys.stdout)
    try:
        with sink as out, Progress("rows", unit="frame pairs" if two else "frames") as bar:
            w = csv.writer(out)
            w.writerow(["frame", "offset_cm", "left_offset_cm", "right_offset_cm", "fused",
                        "confidence", "valid", "reason"])
            while not args.max_frames or n < args.max_frames:
                frames = [src.read()[0] for src in sources]
                if any(f is None for f in frames):
                    break
                if two:
                    r = det.estimate(frames[0], frames[1])
                else:
                    e = det.estimate_one(frames[0], rows.left, "left")
                    r = FusedRow(e.offset_cm, e.offset_cm, None,
                                 FusionCase.LEFT_ONLY if e.valid else FusionCase.NONE,
                                 e.confidence, e.valid, e, None)
                for side, est in (("left", r.left), ("right", r.right)):
                    if est is not None and est.reason == NO_PLANT:
                        counts[f"no_plant_{side}"] += 1
                counts["no_row"] += 0 if r.valid else 1
                w.writerow([n, _fmt(r.offset_cm), _fmt(r.left_offset_cm),
                            _fmt(r.right_offset_cm), r.case.value if two else "single",
                            f"{r.confidence:.3f}", int(r.valid), r.reason])
                n += 1
                bar.advance()
            if n == 0:
                raise InputError(f"{args.left}: no frame could be read")
    finally:
        for src in sources:
            src.close()
    log.info("rows: %d frames", n)
    extra = f", {counts['no_plant_right']} with no plant (right)" if two else ""
    print(f"ecu rows: {n} frame{' pairs' if two else 's'} -> {args.csv}: {counts['no_row']} "
          f"without a row, {counts['no_plant_left']} with no plant (left){extra}",
          file=sys.stderr)
    return 0


def demo(args: argparse.Namespace) -> int:
    """Synthetic accuracy table: 95th percentile |offset error| (cm) per condition."""
    import cv2

    from ecu.progress import Progress
    from ecu.sim.rowscene import CROPS, LIGHTS, STAGES, row_pair_test_set
    from ecu.vision.rows import RowDetector

    cv2.setNumThreads(1)
    plants, rows = _configs(args)
    det = RowDetector(plants, rows)
    errs: dict[str, list[float]] = defaultdict(list)
    t_det = 0.0
    n = 0
    t0 = time.perf_counter()
    with Progress("rows --demo", len(CROPS) * len(STAGES) * 3 * len(LIGHTS) * args.frames) as bar:
        for p, left, right, truth in row_pair_test_set(max(1, args.frames), seed=args.seed):
            bar.advance(note=f"{p.crop} {p.stage} cm, weeds {p.weeds}")
            t1 = time.perf_counter()
            est = det.estimate(left, right)
            t_det += time.perf_counter() - t1
            n += 1
            e = abs(est.offset_cm - truth) if est.valid and est.offset_cm is not None else float("inf")
            for key in (f"crop {p.crop} {p.stage} cm", f"weeds {p.weeds}", f"light {p.light}", "all"):
                errs[key].append(e)
    print(f"fused two-camera row detection on {n} synthetic frame pairs (seed {args.seed}, method {rows.centroid}), "
          f"{time.perf_counter() - t0:.1f} s")
    print(f"{'condition':<24} {'frames':>6} {'p95 |err| cm':>13} {'median cm':>10} {'no row':>7}")
    for key in sorted(errs, key=lambda k: (k == "all", k)):
        v = np.array(errs[key])
        fin = np.isfinite(v)
        print(f"{key:<24} {v.size:>6} {np.percentile(np.where(fin, v, 1e9), 95):>13.2f} "
              f"{np.median(v):>10.2f} {int((~fin).sum()):>7}")
    print(f"detector: {1000.0 * t_det / max(n, 1):.3f} ms/frame pair (two cameras, masks + fused offset)")
    return 0
