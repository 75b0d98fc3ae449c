"""`ecu bench campaign`: the thesis matrix as a campaign on 1 process, then on N workers.

Both passes run the same built-in ``matrix`` spec (16 cells x ``--seeds`` x ``--duration``)
into fresh temporary directories; the result is each pass's wall time, the speed-up, whether
the two results tables agree (every column but the wall time), and the 1-minute load average
before and after each pass (on a shared machine: what else was running).
"""

from __future__ import annotations

import argparse

from ecu.cli import count, positive

NAME = "campaign"
HELP = ("thesis matrix campaign: 1 process vs --workers N (speed-up, identical results; the "
        "defaults run 80 trials of 60 s twice: an hour or more, --vision truth --seeds 1 minutes)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=count(1), default=2, help="workers of the parallel pass")
    p.add_argument("--seeds", type=count(1), default=5, help="seeds per cell (default 5)")
    p.add_argument("--duration", type=positive("s"), default=60.0,
                   help="field s per run (default 60)")
    p.add_argument("--vision", choices=("render", "truth"), default="render")
    p.add_argument("--speeds", type=count(1, 4), default=4, choices=(1, 2, 3, 4),
                   help="a subset: the first N of the 4 speeds (default all)")
    p.add_argument("--stages", type=count(1, 4), default=4, choices=(1, 2, 3, 4),
                   help="a subset: the first N of the 4 crop cells (default all)")
    p.add_argument("--scheduler", default=None,
                   help="the parallel pass on this Dask scheduler instead of local workers")


def run(args: argparse.Namespace) -> dict:
    import csv
    import os
    import tempfile
    import time
    from pathlib import Path

    from ecu.campaign import builtin_spec, run_campaign

    spec = builtin_spec("matrix")
    spec.seeds = tuple(range(1, args.seeds + 1))
    spec.fixed.update(duration=args.duration, vision=args.vision)
    spec.axes["speed_kmh"] = spec.axes["speed_kmh"][:args.speeds]
    spec.axes["cell"] = spec.axes["cell"][:args.stages]

    def table(out: Path) -> dict:
        with (out / "results.csv").open(newline="") as fh:
            return {r["run_id"]: {k: v for k, v in r.items() if k != "wall_s"}
                    for r in csv.DictReader(fh)}

    # each pass draws its own campaign bar on stderr (from code: none)
    bar_on = hasattr(args, "progress")
    passes = {}
    with tempfile.TemporaryDirectory(prefix="ecu-bench-campaign-") as tmp:
        for name, kw in (("serial", {"workers": 1}),
                         ("parallel", {"workers": args.workers, "scheduler": args.scheduler})):
            out = Path(tmp) / name
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            rep = run_campaign(spec, out, progress=bar_on, **kw)
            wall = time.perf_counter() - t0
            passes[name] = {"wall_s": wall, "runs": rep.ran, "failed": rep.failed,
                            "executor": rep.executor, "load1_before": load0,
                            "load1_after": os.getloadavg()[0],
                            "runs_per_min": rep.ran / wall * 60.0}
            passes[name]["table"] = table(out)
        same = passes["serial"].pop("table") == passes["parallel"].pop("table")
    return {"runs": passes["serial"]["runs"],
            "cells": len(spec.axes["speed_kmh"]) * len(spec.axes["cell"]), "seeds": args.seeds,
            "duration_s": args.duration, "vision": args.vision, "workers": args.workers,
            "serial": passes["serial"], "parallel": passes["parallel"],
            "speedup": passes["serial"]["wall_s"] / passes["parallel"]["wall_s"],
            "identical_results": same}

