"""`ecu evaluate speed`: accuracy of every ground-speed method on rendered ground scenes.

Renders the six surfaces of :mod:`ecu.sim.groundscene` with yaw, bounce, blur, exposure
changes, noise and implement parts on, at the thesis acceleration of 0.25 m/s^2 over 1-5 m/s
(four segments per surface, one per 1 m/s bin, ``--frames`` frames per surface in total), runs
each method (feature methods with both matchers) and prints a table like the thesis's
Table 4.1: 95th percentile of the absolute error and RMSE, total and per 1 m/s bin, invalid
frames and the process rate (frames/s, single-threaded).  ``--conditions`` adds the field
conditions (relief, vibration, standstill, reverse, shadow, dirt, sparse, and ``field`` = all
together over a 0-4.5 m/s schedule with standstill, creep and reverse), one table each, with
the standstill p99 and the reverse segments detected within 0.3 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ecu.cli import count, number, positive
from ecu.errors import InputError, UnsupportedError
from ecu.progress import SILENT, Progress

log = logging.getLogger(__name__)

BINS = ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0))
FIELD_BINS = ((0.0, 1.0),) + BINS
"""Speed bins (m/s): the thesis ramps score 1-5; standstill/reverse/field schedules also 0-1."""
WARMUP_S = 1.0
"""Unscored lead-in before each ramp segment (s): the ECU's tracker runs continuously, so the
evaluation starts scoring once smoothing and bounce estimation have settled."""
SCHEDULE_LEAD_S = 0.2
"""Unscored start of a standstill/reverse/field schedule (s): the first frames have no
previous frame."""
REVERSE_WITHIN_S = 0.3
"""A reverse segment counts as detected when the output says reverse within this (s)."""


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


def summarise(err: np.ndarray, truth: np.ndarray, bins: tuple = BINS) -> dict:
    """p95 of |error| and RMSE (m/s), total and per speed bin (the last bin includes its top)."""
    def stats(e: np.ndarray) -> dict:
        if e.size == 0:
            return {"p95_mps": math.nan, "rmse_mps": math.nan, "n": 0}
        a = np.abs(e)
        return {"p95_mps": float(np.percentile(a, 95)), "rmse_mps": float(np.sqrt(np.mean(e * e))),
                "n": int(e.size)}
    out = {"total": stats(err)}
    for lo, hi in bins:
        sel = (truth >= lo) & ((truth < hi) if hi < bins[-1][1] else (truth <= hi + 1e-9))
        out[f"{lo:g}-{hi:g}"] = stats(err[sel])
    return out


def reverse_delays(t_s: np.ndarray, truth_rev: np.ndarray, est_rev: np.ndarray,
                   valid: np.ndarray) -> list[float]:
    """Per reverse segment of the truth: seconds until the output first said reverse (inf if
    never within the segment).  Arrays are per frame of one continuous run."""
    out = []
    i, n = 0, len(t_s)
    while i < n:
        if not truth_rev[i]:
            i += 1
            continue
        j = i
        while j < n and truth_rev[j]:
            j += 1
        hit = np.flatnonzero(est_rev[i:j] & valid[i:j])
        out.append(float(t_s[i + hit[0]] - t_s[i]) if hit.size else math.inf)
        i = j
    return out


class _Acc:
    """Per-variant accumulator of one condition."""

    def __init__(self) -> None:
        self.err: list[float] = []
        self.truth: list[float] = []
        self.still: list[float] = []
        self.surf: dict[str, list[float]] = {}
        self.invalid = 0
        self.frames = 0
        self.ms = 0.0
        self.updates = 0
        self.rev_delays: list[float] = []


def _runs(condition: str, surface: str, si: int, frames: int, seed: int, fps: float):
    """(profile, n_frames, lead frames, motion seed) of each run of one condition/surface."""
    from ecu.sim.groundscene import CONDITION_SCHEDULES, Profile

    sched = CONDITION_SCHEDULES.get(condition)
    if sched is not None:
        return [(sched, int(sched.duration_s() * fps), int(round(SCHEDULE_LEAD_S * fps)),
                 seed * 1000 + si * 10 + 7)]
    seg = frames // 4
    lead = int(round(WARMUP_S * fps))
    # the tracker is already running: WARMUP_S of lead-in at the same acceleration
    return [(Profile(lo - 0.25 * WARMUP_S, 7.0, 0.25), seg + lead, lead, seed * 1000 + si * 10 + b)
            for b, (lo, _hi) in enumerate(BINS)]


def _single_threaded(fn):
    """Run ``fn`` with OpenCV single-threaded (the process rate is per core) and restore the
    thread count afterwards: OpenCV's results can depend on it, and other work in the same
    process (a campaign's serial reference) must not inherit it."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import cv2

        n = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return fn(*args, **kwargs)
        finally:
            cv2.setNumThreads(n)
    return wrapper


@_single_threaded
def evaluate_speed(methods: list[str], frames: int = 400, seed: int = 1, fps: float = 25.0,
                   surfaces: tuple[str, ...] | None = None, size: tuple[int, int] = (640, 480),
                   texture_px: int = 2048, conditions: tuple[str, ...] = ("flat",),
                   progress: Progress = SILENT) -> dict:
    """Run the evaluation; returns a JSON-able dict.

    Per condition of :data:`ecu.sim.groundscene.CONDITIONS` and per variant: totals, bins,
    per surface, invalid frames, standstill p99 and reverse detection.  Ramp conditions use
    ``frames`` per surface (>= 8), split into four segments starting at 1, 2, 3 and 4 m/s, each
    after an unscored lead-in of :data:`WARMUP_S`; ``standstill``, ``reverse`` and ``field``
    drive their schedules.  Frames are rendered once and fed to every variant in lockstep.
    ``results`` is the first condition's (as before conditions existed).  ``progress``
    advances by one per rendered frame (all variants run on it).
    """
    from ecu.sim.groundscene import (
        CONDITION_SCHEDULES,
        CONDITIONS,
        SURFACES,
        ground_sequence,
    )
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    if frames < 8:
        raise InputError(f"frames: expected >= 8 per surface, got {frames}")
    for c in conditions:
        if c not in CONDITIONS:
            raise InputError(f"conditions: expected names from {', '.join(CONDITIONS)}, got {c!r}")
    surfaces = surfaces or SURFACES
    vs = variants(methods)
    skipped: dict[str, str] = {}
    out_conditions: dict[str, dict] = {}
    progress.total = sum(n for cond in conditions for si, surface in enumerate(surfaces)
                         for _p, n, _l, _s in _runs(cond, surface, si, frames, seed, fps))
    for cond in conditions:
        fc = CONDITIONS[cond]
        cfg = GroundConfig(fps=fps, subject_depth_cm=fc.camera_height_mm / 10.0)
        trackers = {}
        for v in vs:
            try:
                trackers[v] = make_tracker(v.method, cfg, match=v.match)
            except UnsupportedError as e:
                skipped[v.label] = str(e)
        acc = {v: _Acc() for v in trackers}
        for si, surface in enumerate(surfaces):
            for prof, n, lead, mseed in _runs(cond, surface, si, frames, seed, fps):
                for tr in trackers.values():
                    tr.reset()
                rec = {v: ([], [], [], []) for v in trackers}  # t, truth rev, est rev, valid
                for img, truth in ground_sequence(surface, prof, fps, seed * 100 + si, size=size,
                                                  texture_px=texture_px, n_frames=n,
                                                  motion_seed=mseed, conditions=fc):
                    progress.advance(note=f"{cond} / {surface}")
                    for v, tr in trackers.items():
                        a = acc[v]
                        t0 = time.perf_counter()
                        smp = tr.update(img, truth.t_s)
                        a.ms += (time.perf_counter() - t0) * 1000.0
                        a.updates += 1
                        if truth.frame < lead:
                            continue
                        a.frames += 1
                        r = rec[v]
                        r[0].append(truth.t_s)
                        r[1].append(truth.reverse)
                        r[2].append(bool(smp.reverse))
                        r[3].append(bool(smp.valid))
                        if not smp.valid:
                            a.invalid += 1
                            continue
                        e = smp.speed_mps - truth.speed_mps
                        a.err.append(e)
                        a.truth.append(truth.speed_mps)
                        a.surf.setdefault(surface, []).append(e)
                        if truth.speed_mps == 0.0:
                            a.still.append(abs(smp.speed_mps))
                for v, r in rec.items():
                    acc[v].rev_delays += reverse_delays(*(np.array(x) for x in r))
            log.info("evaluated %s / %s", cond, surface)
        bins = FIELD_BINS if cond in CONDITION_SCHEDULES else BINS
        results: dict[str, dict] = {}
        for v, a in acc.items():
            r = summarise(np.array(a.err), np.array(a.truth), bins)
            r["invalid"] = a.invalid
            r["frames"] = a.frames
            r["valid_fraction"] = 1.0 - a.invalid / a.frames if a.frames else math.nan
            r["ms_per_frame"] = a.ms / a.updates if a.updates else math.nan
            r["fps"] = 1000.0 * a.updates / a.ms if a.ms > 0 else math.inf
            r["p95_by_surface_mps"] = {
                k: float(np.percentile(np.abs(e), 95)) for k, e in a.surf.items()}
            r["standstill_p99_mps"] = (float(np.percentile(a.still, 99)) if a.still
                                       else math.nan)
            d = a.rev_delays
            r["reverse_segments"] = len(d)
            r["reverse_detected"] = sum(1 for x in d if x <= REVERSE_WITHIN_S + 1e-9)
            r["reverse_max_delay_s"] = max(d) if d else math.nan
            results[v.label] = r
        out_conditions[cond] = {"results": results, "bins": [f"{lo:g}-{hi:g}" for lo, hi in bins]}
    first = out_conditions[conditions[0]]["results"]
    return {"results": first, "conditions": out_conditions, "skipped": skipped,
            "frames_per_surface": (frames // 4) * 4, "surfaces": list(surfaces), "fps": fps,
            "size": list(size), "seed": seed}


def format_table(res: dict, condition: str | None = None) -> str:
    """Thesis Table 4.1 layout: p95 / RMSE (m/s) total and per bin, invalid frames, process
    rate; per condition (all of them when ``condition`` is None), with standstill p99 and
    reverse detection where the condition has them."""
    conds = res.get("conditions") or {"flat": {"results": res["results"],
                                               "bins": [f"{lo:g}-{hi:g}" for lo, hi in BINS]}}
    names = [condition] if condition else list(conds)
    lines: list[str] = []
    for name in names:
        c = conds[name]
        cols = ["total"] + c["bins"]
        head = f"{'method':<18}" + "".join(f"{k + ' p95/rmse':>18}" for k in cols) + \
            f"{'invalid':>11}{'ms/frame':>10}{'fps':>7}{'still p99':>11}{'reverse':>9}"
        lines += [f"condition: {name}", head, "-" * len(head)]
        for label, r in c["results"].items():
            cells = "".join(f"{r[k]['p95_mps']:>9.3f}/{r[k]['rmse_mps']:<8.3f}" for k in cols)
            still = r.get("standstill_p99_mps", math.nan)
            rev = (f"{r['reverse_detected']}/{r['reverse_segments']}"
                   if r.get("reverse_segments") else "-")
            lines.append(f"{label:<18}{cells}{r['invalid']:>6}/{r['frames']:<4}"
                         f"{r['ms_per_frame']:>10.2f}{r['fps']:>7.0f}"
                         f"{still:>11.3f}{rev:>9}")
        lines.append("")
    for label, why in res["skipped"].items():
        lines.append(f"{label:<18}skipped: {why}")
    lines.append(f"({res['frames_per_surface']} frames per surface and ramp condition x "
                 f"{len(res['surfaces'])} surfaces, {res['size'][0]}x{res['size'][1]} at "
                 f"{res['fps']:g} fps, seed {res['seed']}; errors in m/s of the output speed; "
                 f"reverse = segments detected within {REVERSE_WITHIN_S:g} s)")
    return "\n".join(lines)


@_single_threaded
def evaluate_canopy(heights_cm: tuple[float, ...] = (0, 10, 20, 30, 40, 50, 60),
                    gnss_s: float = 12.0, lost_s: float = 60.0, seed: int = 1,
                    fps: float = 25.0, surface: str = "pasture", camera_cm: float = 100.0,
                    gnss_noise_mps: float = 0.03, texture_px: int = 2048,
                    progress: Progress = SILENT) -> dict:
    """Canopy height from speed on rendered canopy (thesis appendix D).

    Per height: a canopy of that height under a camera ``camera_cm`` over bare ground, driven
    at 1.5-2.0 m/s; the GNSS speed (truth + ``gnss_noise_mps`` noise, 10 Hz) is valid for
    ``gnss_s`` then lost for ``lost_s``.  Reports the p95 height error once 10 m were driven
    with GNSS, and the p95 / max error of the corrected optical speed while GNSS is lost.
    ``progress`` advances by one per frame.
    """
    from ecu.sim.groundscene import FieldConditions, Profile, ground_sequence
    from ecu.vision.canopy import CanopyEstimator
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    cfg = GroundConfig(fps=fps, subject_depth_cm=camera_cm)
    rng = np.random.default_rng(seed)
    out: dict = {"heights": {}, "camera_cm": camera_cm, "gnss_s": gnss_s, "lost_s": lost_s}
    h_err: list[float] = []
    v_err: list[float] = []
    progress.total = len(heights_cm) * int((gnss_s + lost_s) * fps)
    for h in heights_cm:
        cond = FieldConditions(camera_height_mm=camera_cm * 10.0, canopy_cm=float(h))
        tr = make_tracker("default", cfg)
        est = CanopyEstimator.from_config(cfg)
        n = int((gnss_s + lost_s) * fps)
        gnss = None
        he, ve = [], []
        driven = 0.0
        for img, g in ground_sequence(surface, Profile(1.5, 2.0, 0.05), fps, seed + int(h),
                                      n_frames=n, conditions=cond, texture_px=texture_px):
            progress.advance(note=f"canopy {h:g} cm")
            s = tr.update(img, g.t_s)
            if g.t_s <= gnss_s:
                if g.frame % max(1, int(round(fps / 10))) == 0:
                    gnss = g.speed_mps + float(rng.normal(0.0, gnss_noise_mps))
                driven += g.speed_mps / fps
            else:
                gnss = None
            e = est.update(g.t_s, s.speed_mps if s.valid else None, gnss)
            if gnss is not None and driven >= 10.0 and e.height_cm is not None:
                he.append(e.height_cm - h)
            if gnss is None and e.speed_mps is not None:
                ve.append(e.speed_mps - g.speed_mps)
        a, b = np.abs(he), np.abs(ve)
        out["heights"][f"{h:g}"] = {
            "height_p95_cm": float(np.percentile(a, 95)) if a.size else math.nan,
            "final_height_cm": est.height_cm,
            "speed_p95_after_loss_mps": float(np.percentile(b, 95)) if b.size else math.nan,
            "speed_max_after_loss_mps": float(b.max()) if b.size else math.nan}
        h_err += he
        v_err += ve
    out["height_p95_cm"] = float(np.percentile(np.abs(h_err), 95)) if h_err else math.nan
    out["speed_p95_after_loss_mps"] = float(np.percentile(np.abs(v_err), 95)) if v_err else math.nan
    out["speed_max_after_loss_mps"] = float(np.abs(v_err).max()) if v_err else math.nan
    return out


def register(sub: argparse._SubParsersAction) -> None:
    from ecu.vision.tracking import METHODS

    p = sub.add_parser("evaluate", help="evaluate accuracy on rendered scenes")
    esub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    sp = esub.add_parser("speed", help="ground speed: every method on the six rendered surfaces",
                         description="Every ground-speed method on the six rendered surfaces "
                                     "(thesis Table 4.1). Slow: 3000 rendered 640 x 480 frames "
                                     "with the defaults, each run by 8 trackers (SIFT is most "
                                     "of it): roughly 20-30 min on a quiet 2-core machine, "
                                     "several times that under load; --quick about 2 min, "
                                     "--methods default,phase a few min; each further "
                                     "--conditions entry adds about as much. Progress and ETA "
                                     "on stderr.")
    sp.add_argument("--frames", type=count(8), default=400,
                    help="frames per surface (4 segments at 0.25 m/s^2 from 1, 2, 3, 4 m/s)")
    sp.add_argument("--quick", action="store_true", help="40 frames per surface, fewer methods")
    sp.add_argument("--methods", default=",".join(m for m in METHODS if m != "flow"),
                    help="comma-separated methods")
    sp.add_argument("--seed", type=count(0), default=1)
    sp.add_argument("--fps", type=positive("Hz"), default=25.0)
    sp.add_argument("--conditions", default="flat",
                    help="comma-separated conditions, or 'all' (" + ", ".join(_condition_names())
                         + ")")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=_run_speed)
    cp = esub.add_parser("canopy", help="canopy height from speed on rendered canopy 0-60 cm "
                                        "(thesis appendix D), and the speed after GNSS loss",
                         description="Canopy height from speed on rendered canopy 0-60 cm "
                                     "(thesis appendix D). 7 heights x (gnss-s + lost-s) x 25 "
                                     "frames: about 10 min with the defaults on a 2-core "
                                     "machine. Progress and ETA on stderr.")
    cp.add_argument("--gnss-s", type=positive("s"), default=12.0, help="seconds with GNSS")
    cp.add_argument("--lost-s", type=number(float, 0, unit="s"), default=60.0,
                    help="seconds after GNSS is lost")
    cp.add_argument("--seed", type=count(0), default=1)
    cp.set_defaults(func=_run_canopy)


def _run_canopy(args: argparse.Namespace) -> int:
    with Progress("evaluate canopy") as p:
        res = evaluate_canopy(gnss_s=args.gnss_s, lost_s=args.lost_s, seed=args.seed, progress=p)
    print(json.dumps(res, indent=2, sort_keys=True))
    return 0


def _condition_names() -> list[str]:
    from ecu.sim.groundscene import CONDITIONS

    return list(CONDITIONS)


def _run_speed(args: argparse.Namespace) -> int:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    frames = args.frames
    if args.quick:
        frames = 40
        methods = [m for m in methods if m not in ("sift",)]
    names = _condition_names()
    conds = names if args.conditions.strip() == "all" else \
        [c.strip() for c in args.conditions.split(",") if c.strip()]
    with Progress("evaluate speed") as p:
        res = evaluate_speed(methods, frames=frames, seed=args.seed, fps=args.fps,
                             conditions=tuple(conds), progress=p)
    if args.json:
        print(json.dumps(res, indent=2, sort_keys=True))
    else:
        print(format_table(res))
    return 0
