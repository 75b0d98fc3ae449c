"""`ecu bench speed`: milliseconds per frame by stage, and frames/s, of every ground-speed method."""

from __future__ import annotations

import argparse
import time

from ecu.cli import count

NAME = "speed"
HELP = ("ground-speed tracking: ms per frame by stage and fps per method (single-threaded; "
        "about 1-2 min)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=count(2), default=120, help="frames per method")
    parser.add_argument("--surface", default="gravel")
    parser.add_argument("--size", default="640x480", help="frame size WxH")
    parser.add_argument("--methods", default="default,phase,clorb,orb,sift",
                        help="comma-separated methods")
    parser.add_argument("--e2e-frames", type=count(0), default=100,
                        help="JPEG frames for the end-to-end (decode + track) default vs clorb "
                             "comparison; 0 skips it")


def run(args: argparse.Namespace) -> dict:
    from ecu.bench import progress_of
    from ecu.errors import UnsupportedError
    from ecu.sim.groundscene import Profile, ground_sequence
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    w, h = (int(x) for x in args.size.lower().split("x"))
    frames = [f for f, _ in ground_sequence(args.surface, Profile(1.0, 5.0, 0.25), 25.0, 7,
                                            frames=args.frames, size=(w, h))]
    out: dict = {"frames": len(frames), "size": [w, h], "surface": args.surface, "methods": {}}
    cfg = GroundConfig()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bar = progress_of(args, 2 * len(methods) + (1 if args.e2e_frames > 0 else 0))
    for method in methods:
        try:
            tr = make_tracker(method, cfg)
        except UnsupportedError as e:
            out["methods"][method] = {"unsupported": str(e)}
            continue
        stages: dict[str, float] = {}
        total = []
        for rep in range(2):  # first pass warms caches; second is measured
            bar.advance(note=method)
            tr.reset()
            for i, f in enumerate(frames):
                t0 = time.perf_counter()
                tr.update(f, i / 25.0)
                dt = (time.perf_counter() - t0) * 1000.0
                if rep == 1 and i > 0:
                    total.append(dt)
                    for k, v in tr.stage_ms.items():
                        stages[k] = stages.get(k, 0.0) + v
        n = len(total)
        total.sort()
        mean = sum(total) / n
        out["methods"][method] = {
            "mean_ms": mean, "median_ms": total[n // 2], "p95_ms": total[min(n - 1, int(0.95 * n))],
            "fps": 1000.0 / mean,
            "stages_ms": {k: v / n for k, v in stages.items()}}
    if args.e2e_frames > 0:
        bar.update(note="end to end")
        out["end_to_end"] = end_to_end(args.surface, (w, h), int(args.e2e_frames))
        bar.advance()
    return out


def end_to_end(surface: str, size: tuple[int, int], frames: int) -> dict:
    """``ecu speed``'s loop (decode included) on the same JPEG files: default vs clorb.

    Frames are written as JPEG (quality 90) to a temporary directory; each method's whole
    pass (decode as :func:`ecu.commands.speed.track_source` does + track) is timed twice, the
    faster pass counts.  Returns ms per frame of each and the ratio clorb / default.
    """
    import tempfile
    from pathlib import Path

    import cv2

    from ecu.commands.speed import track_source
    from ecu.sim.groundscene import Profile, ground_sequence
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    res: dict = {"frames": frames, "format": "jpeg q90"}
    with tempfile.TemporaryDirectory() as d:
        for f, g in ground_sequence(surface, Profile(1.0, 5.0, 0.25), 25.0, 8, frames=frames,
                                    size=size):
            cv2.imwrite(str(Path(d) / f"f_{g.frame:05d}.jpg"), f, [cv2.IMWRITE_JPEG_QUALITY, 90])
        pattern = str(Path(d) / "f_%05d.jpg")
        for method in ("default", "clorb"):
            best = float("inf")
            for _ in range(2):
                tr = make_tracker(method, GroundConfig())
                t0 = time.perf_counter()
                for _n, _t, _s in track_source(pattern, tr, 25.0):
                    pass
                best = min(best, (time.perf_counter() - t0) * 1000.0 / frames)
            res[f"{method}_ms_per_frame"] = best
    res["clorb_over_default"] = res["clorb_ms_per_frame"] / res["default_ms_per_frame"]
    return res
