"""`ecu bench campaign`: the thesis matrix as a campaign on 1 process, then on N workers.

The passes run the same built-in ``matrix`` spec (16 cells x ``--seeds`` x ``--duration``)
into fresh temporary directories: ``serial`` (this process), ``parallel`` (``--workers N``: a
LocalCluster started by the campaign, or ``--scheduler ADDRESS``) and with ``--cluster`` also
``cluster`` (a LocalCluster of N workers started in another process and reached over TCP on
127.0.0.1, as a real cluster is).  For each pass: the wall time, the speed-up over serial,
whether its results table equals the serial one (every column but the wall time), the
1-minute load average before and after (on a shared machine: what else was running), the
overhead report of :mod:`ecu.campaign.overhead` (per-run set-up CPU, run and driver CPU,
worker utilisation, the tail) and the speed-up explained as utilisation x per-run slow-down,
with the speed-up that model predicts for the full thesis matrix (80 runs) of such runs.

``--ceiling`` adds what the machine itself allows, without any campaign engine: the first
``2 x N`` runs of the matrix each in a plain process of its own, first one at a time, then N at
once; each run's wall time (from inside its process, so start-up is not in it) at once over
alone is the slow-down that N simulations cause each other on this machine's cores, caches and
memory, and N / that slow-down the best speed-up any engine can reach with these runs.
"""

from __future__ import annotations

import argparse

from ecu.cli import count, positive

NAME = "campaign"
HELP = ("thesis matrix campaign: 1 process vs --workers N (speed-up, identical results; the "
        "defaults run 80 trials of 60 s twice: an hour or more, --vision truth --seeds 1 minutes)")
CLUSTER_WAIT_S = 120.0     # for the --cluster LocalCluster to print its address
THESIS_RUNS = 16 * 5       # the thesis matrix: 16 cells x 5 seeds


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
    p.add_argument("--cluster", action="store_true",
                   help="a third pass on a LocalCluster of --workers processes started in "
                        "another process, reached over TCP")
    p.add_argument("--ceiling", action="store_true",
                   help="also the machine's own ceiling: 2 x --workers runs in plain "
                        "processes, alone and --workers at once (no engine)")


def run(args: argparse.Namespace) -> dict:
    import csv
    import os
    import tempfile
    import time
    from pathlib import Path

    from ecu.campaign import builtin_spec, run_campaign
    from ecu.campaign.overhead import explain

    spec = builtin_spec("matrix")
    spec.seeds = tuple(range(1, args.seeds + 1))
    spec.fixed.update(duration=args.duration, vision=args.vision)
    spec.axes["speed_kmh"] = spec.axes["speed_kmh"][:args.speeds]
    spec.axes["cell"] = spec.axes["cell"][:args.stages]

    def table(out: Path) -> dict:
        with (out / "results.csv").open(newline="") as fh:
            return {r["run_id"]: {k: v for k, v in r.items() if k != "wall_s"}
                    for r in csv.DictReader(fh)}

    plan = [("serial", {"workers": 1}),
            ("parallel", {"workers": args.workers, "scheduler": args.scheduler})]
    if args.cluster:
        plan.append(("cluster", {"cluster": True}))
    # each pass draws its own campaign bar on stderr (from code: none)
    bar_on = hasattr(args, "progress")
    passes: dict[str, dict] = {}
    tables: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="ecu-bench-campaign-") as tmp:
        for name, kw in plan:
            out = Path(tmp) / name
            load0 = os.getloadavg()[0]
            cluster = start_cluster(args.workers) if kw.pop("cluster", False) else None
            try:
                if cluster is not None:
                    kw["scheduler"] = cluster[1]
                t0 = time.perf_counter()
                rep = run_campaign(spec, out, progress=bar_on, **kw)
                wall = time.perf_counter() - t0
            finally:
                if cluster is not None:
                    stop_cluster(cluster[0])
            passes[name] = {"wall_s": wall, "runs": rep.ran, "failed": rep.failed,
                            "executor": rep.executor, "load1_before": load0,
                            "load1_after": os.getloadavg()[0],
                            "runs_per_min": rep.ran / wall * 60.0, "overhead": rep.overhead}
            tables[name] = table(out)
    serial = passes["serial"]
    for name in passes:
        if name == "serial":
            continue
        p = passes[name]
        p["speedup"] = serial["wall_s"] / p["wall_s"]
        p["identical_results"] = tables[name] == tables["serial"]
        # and what the same model predicts for the full thesis matrix (16 cells x 5 seeds) of
        # runs like these (same duration and vision)
        p["explained"] = explain(serial["overhead"], p["overhead"], runs=THESIS_RUNS)
    out = {}
    if args.ceiling:
        out["ceiling"] = machine_ceiling([r.config for r in spec.runs()[:2 * args.workers]],
                                         args.workers)
    return {"runs": serial["runs"],
            "cells": len(spec.axes["speed_kmh"]) * len(spec.axes["cell"]), "seeds": args.seeds,
            "duration_s": args.duration, "vision": args.vision, "workers": args.workers,
            **passes,
            "speedup": passes["parallel"]["speedup"],
            "identical_results": all(p.get("identical_results", True) for p in passes.values()),
            **out}


_ONE_RUN = ("import json, logging, sys\n"
            "from ecu.campaign.run import run_safe\n"
            "r = run_safe(json.load(sys.stdin), log_level=logging.ERROR)\n"
            "print(json.dumps({'status': r['status'], 'wall_s': r['timing']['wall_s'], "
            "'cpu_s': r['timing']['cpu_s']}))\n")


def machine_ceiling(configs: list[dict], n: int) -> dict:
    """Each of ``configs`` as one run in a plain process of its own (``run_safe``), one at a
    time, then ``n`` at once: per-run wall and CPU alone and together, the slow-down (mean wall
    together / mean wall alone) and the ceiling ``n`` / slow-down (see the module docstring)."""
    import json
    import subprocess
    import sys

    def start(cfg: dict) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-c", _ONE_RUN], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        p.stdin.write(json.dumps(cfg))
        p.stdin.close()
        return p

    def finish(p: subprocess.Popen) -> dict:
        r = json.loads(p.stdout.read())
        p.wait()
        if r["status"] != "ok":
            raise RuntimeError(f"bench campaign --ceiling: a run ended {r['status']}")
        return r

    alone = [finish(start(c)) for c in configs]
    together: list[dict] = []
    for i in range(0, len(configs), n):
        procs = [start(c) for c in configs[i:i + n]]
        together += [finish(p) for p in procs]
    mean = lambda rs, k: sum(r[k] for r in rs) / len(rs)  # noqa: E731
    slow = mean(together, "wall_s") / mean(alone, "wall_s")
    return {"runs": len(configs), "at_once": n,
            "alone_wall_s": [round(r["wall_s"], 3) for r in alone],
            "together_wall_s": [round(r["wall_s"], 3) for r in together],
            "cpu_factor": mean(together, "cpu_s") / mean(alone, "cpu_s"),
            "slowdown": slow, "ceiling_speedup": n / slow}


def start_cluster(workers: int):
    """A LocalCluster of ``workers`` one-thread processes in a child process (scheduler and
    workers apart from this process, as on a real cluster), with the campaign's recommended
    Dask settings (:data:`ecu.campaign.engine.LOCAL_DASK_CONFIG` as ``DASK_*`` environment
    variables); returns (process, scheduler address)."""
    import os
    import subprocess
    import sys
    import threading

    from ecu.campaign.engine import dask_environment
    from ecu.errors import InputError

    code = ("import sys\n"
            "from distributed import LocalCluster\n"
            f"c = LocalCluster(n_workers={workers}, threads_per_worker=1, processes=True,\n"
            "                 host='127.0.0.1', scheduler_port=0, dashboard_address=None,\n"
            "                 protocol='tcp')\n"
            "print(c.scheduler_address, flush=True)\n"
            "sys.stdin.read()\n"
            "c.close()\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True,
                            env={**os.environ, **dask_environment()})
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(CLUSTER_WAIT_S)
    address = line[0].strip() if line else ""
    if not address.startswith("tcp://"):
        stop_cluster(proc)
        raise InputError(f"--cluster: the LocalCluster did not start within "
                         f"{CLUSTER_WAIT_S:g} s (printed {address!r})")
    return proc, address


def stop_cluster(proc) -> None:
    """Close the LocalCluster of :func:`start_cluster` (kill it if it does not end)."""
    import subprocess

    try:
        proc.stdin.close()
        proc.wait(timeout=CLUSTER_WAIT_S)
    except (OSError, subprocess.TimeoutExpired):
        proc.kill()
        proc.wait()
