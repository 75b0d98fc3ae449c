"""`ecu bench orientation`: ms per row frame of the pivot-hitch orientation estimate, and its
error on rendered swings of the tool-bar (+-5 and +-10 deg) with the runtime's cadence."""

from __future__ import annotations

import argparse
import math

from ecu.cli import count, positive

NAME = "orientation"
HELP = ("pivot hitch: orientation from the row cameras' ground motion, ms per 320 x 240 frame "
        "and error p95 on rendered +-5 / +-10 deg swings at 6 and 12 km/h (about 30 s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=count(1), default=400, help="timed frames")
    parser.add_argument("--seed", type=count(0), default=3)
    parser.add_argument("--duration", type=positive("s"), default=8.0,
                        help="field time of each rendered swing, s")
    parser.add_argument("--period", type=positive("s"), default=4.0, help="swing period, s")


def swing_error(amplitude_deg: float, speed_kmh: float, duration_s: float, period_s: float,
                seed: int, fps: float = 25.0, control_hz: float = 16.0) -> dict:
    """Render a swing ``amplitude * sin(2 pi t / period)`` of the tool-bar about the pin (the
    tractor straight, the cameras where the default config puts them), run the row detector
    with the orientation hook at ``control_hz`` on the newest frames and the orientation on
    every frame; return the error statistics (deg) after the first second."""
    import numpy as np

    from ecu.config import EcuConfig
    from ecu.parts import row_orientation
    from ecu.sim.rowscene import RowField
    from ecu.vision.config import OrientationConfig, RowConfig
    from ecu.vision.orientation import false_lateral_cm
    from ecu.vision.rows import RowDetector

    rows = RowConfig(crop="soy")
    ocfg = OrientationConfig(source="row_cameras")
    det = RowDetector(rows=rows)
    ro = row_orientation(EcuConfig().replace(rows=rows, orientation=ocfg), det)  # hooked as the ECU does
    fields = {"left": RowField("soy", 8.0, "medium", seed=seed * 2 + 11, length_m=8.0,
                               meander_phase=0.7),
              "right": RowField("soy", 8.0, "medium", seed=seed * 2 + 12, length_m=8.0,
                                meander_phase=0.7)}
    rng = np.random.default_rng(seed)
    v = speed_kmh / 3.6
    n = int(duration_s * fps)
    next_ctl = 0.0
    latest: dict = {}
    errs = []
    for i in range(n):
        t = i / fps
        yaw = math.radians(amplitude_deg) * math.sin(2 * math.pi * t / period_s)
        for name, f in fields.items():
            cam = getattr(rows, name)
            c = false_lateral_cm(yaw, cam.pivot_lateral_cm, cam.pivot_forward_cm,
                                 ocfg.tool_forward_cm)
            img, _ = f.frame(c, v * t, v, rng=rng, yaw_rad=yaw)
            ro.observe(name, img, t)
            latest[name] = img
        if t + 1e-9 >= next_ctl:
            next_ctl += 1.0 / control_hz
            det.estimate(latest["left"], latest["right"])
            th = ro.theta_deg()
            if t >= 1.0 and th is not None:
                errs.append(th - math.degrees(yaw))
    e = np.abs(np.asarray(errs))
    steps = int(sum(1 for i in range(n) if i / fps >= 1.0) * control_hz / fps)
    return {"amplitude_deg": amplitude_deg, "speed_kmh": speed_kmh,
            "err_p95_deg": float(np.percentile(e, 95)) if e.size else None,
            "err_max_deg": float(e.max()) if e.size else None,
            "bias_deg": float(np.mean(errs)) if errs else None,
            "valid_pct": 100.0 * e.size / max(1, steps)}


def run(args: argparse.Namespace) -> dict:
    from ecu.bench import progress_of, time_ms
    from ecu.sim.rowscene import RowField
    from ecu.vision.config import OrientationConfig
    from ecu.vision.orientation import MotionOrientation

    f = RowField("soy", 8.0, "medium", seed=args.seed, length_m=2.0)
    a, _ = f.frame(0.0, 0.50, 2.5, yaw_rad=math.radians(4.0))
    b, _ = f.frame(0.0, 0.61, 2.5, yaw_rad=math.radians(4.0))
    est = MotionOrientation(OrientationConfig())
    frames = [a, b]
    k = [0]

    def one() -> None:
        k[0] ^= 1
        est.update(frames[k[0]], 0.0)

    from ecu.vision.config import RowConfig
    from ecu.vision.rows import RowDetector, occupancy_line, row_angle_deg, segment_counts

    rows = RowConfig(crop="soy")
    counts = segment_counts(RowDetector(rows=rows).mask(a), rows.segments, rows.travel_axis)
    centre = occupancy_line(counts, rows)[0]
    seg_px = a.shape[1] // counts.shape[1]

    def angle() -> None:
        row_angle_deg(counts, centre, seg_px, rows)

    bar = progress_of(args, 5)
    per_frame = time_ms(one, args.repeat)
    per_step = time_ms(angle, args.repeat)
    fps, control_hz = 25.0, 16.0
    swings = []
    for amp in (5.0, 10.0):
        for kmh in (6.0, 12.0):
            bar.advance(note=f"swing +-{amp:g} deg at {kmh:g} km/h")
            swings.append(swing_error(amp, kmh, args.duration, args.period, args.seed))
    bar.advance()
    # the row angle runs once per camera and control step, on the detector's segment counts
    total = per_frame["median_ms"] + per_step["median_ms"] * control_hz / fps
    return {"frame_320x240": per_frame, "row_angle_per_step": per_step,
            "per_row_frame_ms": total, "budget_ms": 0.3, "swings": swings,
            "swing_period_s": args.period, "swing_duration_s": args.duration}
