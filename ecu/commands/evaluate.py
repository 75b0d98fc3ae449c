"""`ecu evaluate speed`: accuracy of every ground-speed method on rendered ground scenes.

Renders the six surfaces of :mod:`ecu.sim.groundscene` with yaw, bounce, blur, exposure
changes, noise and implement parts on, at the thesis acceleration of 0.25 m/s^2 over 1-5 m/s
(four segments per surface, one per 1 m/s bin, ``--frames`` frames per surface in total), runs
each method (feature methods with both matchers) and prints a table like the thesis's
Table 4.1: 95th percentile of the absolute error and RMSE, total and per 1 m/s bin, invalid
frames and the process rate (frames/s, single-threaded).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ecu.errors import InputError, UnsupportedError

log = logging.getLogger(__name__)

BINS = ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0))
WARMUP_S = 1.0
"""Unscored lead-in before each segment (s): the ECU's tracker runs continuously, so the
evaluation starts scoring once smoothing and bounce estimation have settled."""


@dataclass(frozen=True)
class Variant:
    """One evaluated tracker: method and matcher (None for non-feature methods)."""

    method: str
    match: str | None = None

    @property
    def label(self) -> str:
        return self.method + (f"/{self.match}" if self.match else "")


def variants(methods: list[str]) -> list[Variant]:
    """Feature methods once per matcher, the others once."""
    out = []
    for m in methods:
        if m in ("clorb", "orb", "sift", "surf"):
            out += [Variant(m, "crosscheck"), Variant(m, "ratio")]
        else:
            out.append(Variant(m))
    return out


def summarise(err: np.ndarray, truth: np.ndarray) -> dict:
    """p95 of |error| and RMSE (m/s), total and per 1 m/s bin."""
    def stats(e: np.ndarray) -> dict:
        if e.size == 0:
            return {"p95_mps": math.nan, "rmse_mps": math.nan, "n": 0}
        a = np.abs(e)
        return {"p95_mps": float(np.percentile(a, 95)), "rmse_mps": float(np.sqrt(np.mean(e * e))),
                "n": int(e.size)}
    out = {"total": stats(err)}
    for lo, hi in BINS:
        sel = (truth >= lo) & ((truth < hi) if hi < BINS[-1][1] else (truth <= hi + 1e-9))
        out[f"{lo:g}-{hi:g}"] = stats(err[sel])
    return out


def evaluate_speed(methods: list[str], frames: int = 400, seed: int = 1, fps: float = 25.0,
                   surfaces: tuple[str, ...] | None = None, size: tuple[int, int] = (640, 480),
                   texture_px: int = 2048) -> dict:
    """Run the evaluation; returns a JSON-able dict (per variant: totals, bins, per surface).

    ``frames`` per surface (>= 8), split into four segments starting at 1, 2, 3 and 4 m/s, each
    after an unscored lead-in of :data:`WARMUP_S` (the tracker in the ECU runs continuously).
    Frames are rendered once per surface segment and fed to every variant.
    """
    import cv2

    from ecu.sim.groundscene import SURFACES, Profile, ground_sequence
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    if frames < 8:
        raise InputError(f"frames: expected >= 8 per surface, got {frames}")
    cv2.setNumThreads(1)
    surfaces = surfaces or SURFACES
    cfg = GroundConfig(fps=fps)
    vs = variants(methods)
    results: dict[str, dict] = {}
    trackers = {}
    skipped = {}
    for v in vs:
        try:
            trackers[v] = make_tracker(v.method, cfg, match=v.match)
        except UnsupportedError as e:
            skipped[v.label] = str(e)
    errs = {v: [] for v in trackers}
    truths = {v: [] for v in trackers}
    per_surface = {v: {} for v in trackers}
    invalid = {v: 0 for v in trackers}
    counted = {v: 0 for v in trackers}
    ms = {v: 0.0 for v in trackers}
    seg = frames // 4
    for si, surface in enumerate(surfaces):
        s_err = {v: [] for v in trackers}
        for b, (lo, _hi) in enumerate(BINS):
            # the tracker is already running: WARMUP_S of lead-in at the same acceleration
            lead = int(round(WARMUP_S * fps))
            prof = Profile(lo - 0.25 * WARMUP_S, 7.0, 0.25)
            seq = list(ground_sequence(surface, prof, fps, seed * 100 + si, size=size,
                                       texture_px=texture_px, n_frames=seg + lead,
                                       motion_seed=seed * 1000 + si * 10 + b))
            for v, tr in trackers.items():
                tr.reset()
                for img, truth in seq:
                    t0 = time.perf_counter()
                    smp = tr.update(img, truth.t_s)
                    ms[v] += (time.perf_counter() - t0) * 1000.0
                    if truth.frame <= lead:
                        continue
                    counted[v] += 1
                    if not smp.valid:
                        invalid[v] += 1
                        continue
                    e = smp.speed_mps - truth.speed_mps
                    errs[v].append(e)
                    truths[v].append(truth.speed_mps)
                    s_err[v].append(e)
        for v in trackers:
            a = np.abs(np.array(s_err[v]))
            per_surface[v][surface] = float(np.percentile(a, 95)) if a.size else math.nan
        log.info("evaluated %s", surface)
    n_frames = (seg + int(round(WARMUP_S * fps))) * 4 * len(surfaces)
    for v in trackers:
        r = summarise(np.array(errs[v]), np.array(truths[v]))
        r["invalid"] = invalid[v]
        r["frames"] = counted[v]
        r["ms_per_frame"] = ms[v] / n_frames
        r["fps"] = 1000.0 * n_frames / ms[v] if ms[v] > 0 else math.inf
        r["p95_by_surface_mps"] = per_surface[v]
        results[v.label] = r
    return {"results": results, "skipped": skipped, "frames_per_surface": seg * 4,
            "surfaces": list(surfaces), "fps": fps, "size": list(size), "seed": seed}


def format_table(res: dict) -> str:
    """Thesis-style table: p95 / RMSE (m/s) total and per bin, invalid frames, process rate."""
    cols = ["total"] + [f"{lo:g}-{hi:g}" for lo, hi in BINS]
    head = f"{'method':<18}" + "".join(f"{c + ' p95/rmse':>18}" for c in cols) + \
        f"{'invalid':>9}{'ms/frame':>10}{'fps':>8}"
    lines = [head, "-" * len(head)]
    for label, r in res["results"].items():
        cells = "".join(f"{r[c]['p95_mps']:>9.3f}/{r[c]['rmse_mps']:<8.3f}" for c in cols)
        lines.append(f"{label:<18}{cells}{r['invalid']:>5}/{r['frames']:<4}"
                     f"{r['ms_per_frame']:>9.2f}{r['fps']:>8.0f}")
    for label, why in res["skipped"].items():
        lines.append(f"{label:<18}skipped: {why}")
    lines.append(f"({res['frames_per_surface']} frames per surface x {len(res['surfaces'])} "
                 f"surfaces, {res['size'][0]}x{res['size'][1]} at {res['fps']:g} fps, "
                 f"seed {res['seed']}; errors in m/s of the smoothed output)")
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    from ecu.vision.tracking import METHODS

    p = sub.add_parser("evaluate", help="evaluate accuracy on rendered scenes")
    esub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    sp = esub.add_parser("speed", help="ground speed: every method on the six rendered surfaces")
    sp.add_argument("--frames", type=int, default=400,
                    help="frames per surface (4 segments at 0.25 m/s^2 from 1, 2, 3, 4 m/s)")
    sp.add_argument("--quick", action="store_true", help="40 frames per surface, fewer methods")
    sp.add_argument("--methods", default=",".join(m for m in METHODS if m != "flow"),
                    help="comma-separated methods")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--fps", type=float, default=25.0)
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=_run_speed)


def _run_speed(args: argparse.Namespace) -> int:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    frames = args.frames
    if args.quick:
        frames = 40
        methods = [m for m in methods if m not in ("sift",)]
    res = evaluate_speed(methods, frames=frames, seed=args.seed, fps=args.fps)
    if args.json:
        print(json.dumps(res, indent=2, sort_keys=True))
    else:
        print(format_table(res))
    return 0
