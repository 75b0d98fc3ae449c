"""`ecu bench rows`: per-stage and total ms per 320 x 240 frame of the row detector."""

from __future__ import annotations

import argparse
import dataclasses

from ecu.cli import count

NAME = "rows"
HELP = ("row detection: per-stage ms/frame (mask + offset), single camera and two-camera fused "
        "(about 20 s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=count(1), default=400, help="timed calls per stage")
    parser.add_argument("--seed", type=count(0), default=3)


def run(args: argparse.Namespace) -> dict:
    import cv2

    from ecu.bench import progress_of
    from ecu.bench import time_ms as _time_ms
    from ecu.sim.rowscene import RowField
    from ecu.vision import plants as P
    from ecu.vision import rows as R
    from ecu.vision.config import PlantConfig, RowConfig

    pc, rc = PlantConfig(), RowConfig()
    fl = RowField("soy", "5-10", "medium", seed=args.seed, length_m=2.0)
    fr = RowField("soy", "5-10", "medium", seed=args.seed + 1, length_m=2.0)
    left, _ = fl.frame(3.0, 0.5, 1.5, "normal")
    right, _ = fr.frame(3.0, 0.5, 1.5, "normal")
    n = args.repeat
    bar = progress_of(args, 21)     # the 20 timed stages, then the real photos

    def time_ms(fn, repeat):
        r = _time_ms(fn, repeat)
        bar.advance()
        return r

    tc = PlantConfig(method="thesis")
    hsv = P.to_hsv(left)
    lower, upper = P.hsv_bounds(hsv, tc)
    raw = P.threshold(hsv, lower, upper)
    idx = P.index_u8(left, pc.channels)
    thr = P.index_threshold(idx, left, pc.channels)
    mask = P.plant_mask(left, pc)
    sums = R.lateral_sums(mask, rc.travel_axis)
    el = R.estimate_camera(mask, rc.left, rc)
    er = R.estimate_camera(P.plant_mask(right, pc), rc.right, rc)
    det = R.RowDetector(pc, rc)
    stages = {
        "index": time_ms(lambda: P.index_u8(left, pc.channels), n),
        "index_threshold": time_ms(lambda: P.index_threshold(idx, left, pc.channels), n),
        "index_sharpen": time_ms(lambda: P.sharpen_index(idx, pc.psf_sigma_px), n),
        "index_binarise": time_ms(lambda: cv2.threshold(idx, thr, 255, cv2.THRESH_BINARY), n),
        "index_mask": time_ms(lambda: P.plant_mask(left, pc), n),
        "thesis_hsv": time_ms(lambda: P.to_hsv(left), n),
        "thesis_percentiles": time_ms(lambda: P.hsv_bounds(hsv, tc), n),
        "thesis_inrange": time_ms(lambda: P.threshold(hsv, lower, upper), n),
        "thesis_opening": time_ms(lambda: P.open_mask(raw, tc.opening_kernel_px), n),
        "thesis_mask": time_ms(lambda: P.plant_mask(left, tc), n),
        "colsum_offset": time_ms(lambda: R.estimate_camera(mask, rc.left, rc), n),
        "colsum_only": time_ms(lambda: R.lateral_sums(mask, rc.travel_axis), n),
        "fusion": time_ms(lambda: R.fuse(el, er, rc), n),
    }
    single = time_ms(lambda: det.estimate_one(left, rc.left), n)
    fused = time_ms(lambda: det.estimate(left, right), n)
    # worst case of the row stage: corn > 15 cm (largest plant mask), medium weeds
    cl_field = RowField("corn", ">15", "medium", seed=args.seed, length_m=2.0)
    cr_field = RowField("corn", ">15", "medium", seed=args.seed + 1, length_m=2.0)
    corn_l, _ = cl_field.frame(3.0, 0.5, 1.5, "normal")
    corn_r, _ = cr_field.frame(3.0, 0.5, 1.5, "normal")
    corn_single = time_ms(lambda: det.estimate_one(corn_l, rc.left), n)
    corn_fused = time_ms(lambda: det.estimate(corn_l, corn_r), n)
    # the same frames with RowConfig(crop='corn'): occupancy estimate + stem vote per camera
    rc_corn = dataclasses.replace(rc, crop="corn")
    det_corn = R.RowDetector(pc, rc_corn)
    corn_mask = P.plant_mask(corn_l, pc)
    corn_c0 = R.estimate_camera(corn_mask, rc.left, rc).centroid_px
    corn_mode_single = time_ms(lambda: det_corn.estimate_one(corn_l, rc_corn.left), n)
    corn_mode_fused = time_ms(lambda: det_corn.estimate(corn_l, corn_r), n)
    stem = (time_ms(lambda: R.stem_line(corn_mask, corn_c0), n) if corn_c0 is not None
            else {"median_ms": float("nan")})
    out = {
        "frame": {"height_px": int(left.shape[0]), "width_px": int(left.shape[1]),
                  "centroid": rc.centroid, "crop": rc.crop, "sums": int(sums.size)},
        "stages_ms": {k: round(v["median_ms"], 4) for k, v in stages.items()},
        "single_camera": {"median_ms": round(single["median_ms"], 4),
                          "mean_ms": round(single["mean_ms"], 4),
                          "p95_ms": round(single["p95_ms"], 4),
                          "fps": round(1000.0 / single["median_ms"], 1),
                          "budget_ms": 0.4, "within_budget": single["median_ms"] <= 0.4},
        "two_camera_fused": {"median_ms": round(fused["median_ms"], 4),
                             "mean_ms": round(fused["mean_ms"], 4),
                             "p95_ms": round(fused["p95_ms"], 4),
                             "fps": round(1000.0 / fused["median_ms"], 1),
                             "budget_ms": 1.0, "within_budget": fused["median_ms"] <= 1.0},
        "corn_gt15": {"single_camera_median_ms": round(corn_single["median_ms"], 4),
                      "single_camera_p95_ms": round(corn_single["p95_ms"], 4),
                      "two_camera_fused_median_ms": round(corn_fused["median_ms"], 4),
                      "two_camera_fused_p95_ms": round(corn_fused["p95_ms"], 4),
                      "within_budget": (corn_single["median_ms"] <= 0.4
                                        and corn_fused["median_ms"] <= 1.0),
                      "corn_mode": {
                          "crop": "corn",
                          "stem_line_ms": round(stem["median_ms"], 4),
                          "single_camera_median_ms": round(corn_mode_single["median_ms"], 4),
                          "single_camera_p95_ms": round(corn_mode_single["p95_ms"], 4),
                          "two_camera_fused_median_ms": round(corn_mode_fused["median_ms"], 4),
                          "two_camera_fused_p95_ms": round(corn_mode_fused["p95_ms"], 4),
                          "within_budget": (corn_mode_single["median_ms"] <= 0.4
                                            and corn_mode_fused["median_ms"] <= 1.0)}},
        "real_photos": _advanced(bar, real_photos(min(n, 50))),
        "repeat": n,
    }
    return out


def _advanced(bar, value):
    bar.advance()
    return value


def real_photos(repeat: int) -> dict:
    """Vegetation IoU on ``../shared/realdata/carrot-weed`` at 320 x 240 for the configured
    default, the same without the PSF sharpening, the thesis method and the ExG + Otsu
    baseline, and ms per photo frame."""
    import dataclasses

    from ecu.bench import time_ms
    from ecu.sim import realset
    from ecu.vision.config import PlantConfig
    from ecu.vision.plants import plant_mask

    try:
        photos = realset.load_carrot_weed()
    except FileNotFoundError as e:
        return {"available": False, "why": str(e)}
    pc, tc = PlantConfig(), PlantConfig(method="thesis")
    nir = PlantConfig(channels="rnr")
    out = {"available": True, "set": "carrot-weed", "frame": [320, 240],
           "default": {"method": pc.method, **realset.segmentation_scores(
               photos, lambda f: plant_mask(f, pc))},
           "index_unsharpened": realset.segmentation_scores(
               photos, lambda f: plant_mask(f, dataclasses.replace(pc, psf_sigma_px=0.0))),
           "exg_otsu_baseline": realset.segmentation_scores(photos, realset.exg_otsu_baseline),
           "thesis": realset.segmentation_scores(photos, lambda f: plant_mask(f, tc))}
    v = [realset.iou(plant_mask(realset.nir_false_colour(p), nir), p.plant) for p in photos]
    out["nir_false_colour_rnr"] = {"iou_mean": round(sum(v) / len(v), 4),
                                   "iou_min": round(min(v), 4)}
    frame = photos[0].frame
    out["default"]["mask_ms"] = round(time_ms(lambda: plant_mask(frame, pc), repeat)
                                      ["median_ms"], 4)
    return out
