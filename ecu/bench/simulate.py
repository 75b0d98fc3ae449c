"""`ecu bench simulate`: closed-loop simulator throughput (field seconds per wall second)."""

from __future__ import annotations

import argparse

from ecu.cli import positive

NAME = "simulate"
HELP = ("closed-loop simulator throughput with all three cameras at 25 fps (about 30 s for the "
        "default 60 field s on a quiet machine)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive("s"), default=60.0,
                   help="field time in s (default 60)")
    p.add_argument("--hitch", choices=("pwm", "j1939", "canopen"), default="pwm")
    p.add_argument("--speed-kmh", type=positive("km/h"), default=6.0)


def run(args: argparse.Namespace) -> dict:
    import time

    from ecu.bench import progress_of
    from ecu.config import EcuConfig
    from ecu.sim.config import SimConfig
    from ecu.sim.disturbance import plant_scatter_cm
    from ecu.sim.simulator import SCENE_STATS, Simulation, _ground_scene, _row_field

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=args.hitch))
    sim = SimConfig(duration_s=args.duration)
    sim = sim.replace(driver=sim.driver.replace(speed_kmh=args.speed_kmh))
    t0 = time.perf_counter()
    f = sim.field
    _ground_scene(f.surface, sim.seed, cfg.ground.mm_per_px,
                  (sim.ground_width_px, sim.ground_height_px))
    scatter = plant_scatter_cm(sim.disturbance, f.crop_height_cm)   # the simulator's own fields
    _row_field(f.crop, f.crop_height_cm, f.weeds, sim.seed * 2 + 11, f.row_spacing_cm,
               cfg.rows.left.cm_per_px, scatter)
    _row_field(f.crop, f.crop_height_cm, f.weeds, sim.seed * 2 + 12, f.row_spacing_cm,
               cfg.rows.right.cm_per_px, scatter)
    setup = time.perf_counter() - t0
    renders = SCENE_STATS["renders"]
    t1 = time.perf_counter()
    bar = progress_of(args, int(round(args.duration)))
    bar.label += " (field s)"
    r = Simulation(sim, cfg).run(progress=lambda f: bar.update(int(f * bar.total)))
    loop = time.perf_counter() - t1
    # the set-up above must have rendered the very scenes the run uses (else loop_wall_s
    # would hide a render): 0 here
    renders_in_loop = SCENE_STATS["renders"] - renders
    return {"field_s": args.duration, "scene_setup_s": setup, "loop_wall_s": loop,
            "total_wall_s": setup + loop, "scene_renders_in_loop": renders_in_loop, "realtime_factor": args.duration / (setup + loop),
            "row_fps": sim.row_fps, "ground_fps": sim.ground_fps,
            "ground_frame_px": [sim.ground_width_px, sim.ground_height_px],
            "hitch": args.hitch, "lateral_p95_cm": r.lateral_p95_cm,
            "ms_per_control_step": loop / max(r.steps, 1) * 1000.0}
