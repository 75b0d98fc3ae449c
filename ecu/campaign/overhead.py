"""Where a campaign's time goes: the ``overhead`` report of ``ecu campaign --json`` and of
``ecu bench campaign``.

Every run reports its own timing (:func:`ecu.campaign.run.run_safe`: which worker, when, wall
and CPU seconds, the set-up phases); the driver adds what only it sees (how long the executor
took to start, its own CPU, the CPU of the worker processes it started).  From these:

* **utilisation**: the run wall time summed over runs / (worker threads x elapsed).  What a
  parallel campaign loses to starting the cluster, to gaps between tasks and to the tail (one
  worker still running when the others are done) is ``1 - utilisation``.
* **per-run slow-down**: the mean run wall time against the serial campaign's; its parts are
  the CPU a run needs (``run_cpu_s``: the same work costs more CPU when the other core is busy
  too: shared caches, memory bandwidth, turbo) and the time it waits for a core (``wall /
  cpu``: the driver, the Dask scheduler and other programs take cores from the workers).
* **the rest of the CPU**: the worker processes' CPU outside runs (start-up imports, Dask's
  own threads) and the driver's (scheduler, nannies, writing the results).

``speed-up = (N x utilisation_N / utilisation_1) x (run wall_1 / run wall_N)`` exactly (same
runs), which is how ``ecu bench campaign`` explains its number.
"""

from __future__ import annotations

from typing import Any, Iterable

#: Per-run CPU phases summed in the report (see :func:`ecu.campaign.run.run`).
PHASES = ("import_cpu_s", "config_cpu_s", "build_cpu_s", "scene_cpu_s", "teardown_cpu_s")


def summarise(timings: Iterable[dict], *, threads: int, t0: float, elapsed_s: float,
              startup_s: float, driver_cpu_s: float, driver_save_cpu_s: float,
              children_cpu_s: float | None) -> dict[str, Any]:
    """The overhead report of one campaign invocation.

    :param timings: the ``timing`` mapping of every run that reported one.
    :param threads: worker threads of the executor (1 for the serial one).
    :param t0: epoch s when the campaign started (runs' ``start`` / ``end`` are epoch s).
    :param elapsed_s: wall s from ``t0`` to the last result.
    :param startup_s: wall s to start the executor (a LocalCluster, a client).
    :param driver_cpu_s: CPU s of this process over the campaign (a LocalCluster's scheduler
        and nannies run in it too).
    :param driver_save_cpu_s: of which writing the runs' results.
    :param children_cpu_s: CPU s of the processes this one started and that ended (a
        LocalCluster's workers, their whole life); None when the workers are elsewhere.
    """
    ts = [t for t in timings if t]
    n = len(ts)
    total = {k: sum(t.get(k, 0.0) or 0.0 for t in ts) for k in
             ("wall_s", "cpu_s", "process_cpu_s", *PHASES)}
    workers: dict[str, dict] = {}
    for t in sorted(ts, key=lambda t: t["start"]):
        w = workers.setdefault(t["worker"], {"runs": 0, "busy_s": 0.0,
                                             "first_start_s": t["start"] - t0, "last_end_s": 0.0})
        w["runs"] += 1
        w["busy_s"] += t["wall_s"]
        w["last_end_s"] = max(w["last_end_s"], t["end"] - t0)
    ends = [w["last_end_s"] for w in workers.values()]
    if len(ends) < threads:     # a worker that got no run idled the whole campaign
        ends.append(0.0)
    tail = max(ends) - min(ends)
    out: dict[str, Any] = {
        "threads": threads,
        "runs": n,
        "elapsed_s": elapsed_s,
        "startup_s": startup_s,
        "first_run_start_s": min((w["first_start_s"] for w in workers.values()), default=None),
        "tail_s": tail,
        "utilisation": total["wall_s"] / (threads * elapsed_s) if elapsed_s > 0 else None,
        "run_wall_s": total["wall_s"],
        "run_cpu_s": total["cpu_s"],
        "run_process_cpu_s": total["process_cpu_s"],
        # what the worker processes did besides the run while it ran (Dask's own threads)
        "worker_threads_cpu_s": total["process_cpu_s"] - total["cpu_s"],
        "setup_cpu_s": sum(total[k] for k in ("import_cpu_s", "config_cpu_s", "build_cpu_s")),
        **{k: total[k] for k in PHASES},
        "scene_renders": sum(int(t.get("scene_renders", 0) or 0) for t in ts),
        # scenes a run found rendered by another process of the campaign (the shared folder)
        "scenes_loaded": sum(int(t.get("scenes_loaded", 0) or 0) for t in ts),
        "mean_run_wall_s": total["wall_s"] / n if n else None,
        "mean_run_cpu_s": total["cpu_s"] / n if n else None,
        "driver_cpu_s": driver_cpu_s,
        "driver_save_cpu_s": driver_save_cpu_s,
        "children_cpu_s": children_cpu_s,
        "per_worker": workers,
    }
    return out


def explain(serial: dict, parallel: dict, runs: int | None = None) -> dict[str, Any]:
    """The speed-up of ``parallel`` over ``serial`` (two :func:`summarise` reports of the same
    runs) as the product of its factors (see the module docstring).

    With ``runs``: the speed-up this model predicts for a campaign of that many runs of the
    same kind (duration, vision): each pass's wall time as its fixed part (``elapsed x (1 -
    utilisation)``: start-up, gaps, tail, which do not grow with the runs) plus the runs'
    wall time / threads.  From a small campaign this errs low: its share of runs that render
    a scene again on another worker is larger than a big campaign's."""
    n = parallel["threads"]
    u1, un = serial["utilisation"], parallel["utilisation"]
    w1, wn = serial["mean_run_wall_s"], parallel["mean_run_wall_s"]
    c1, cn = serial["mean_run_cpu_s"], parallel["mean_run_cpu_s"]
    if not (u1 and un and w1 and wn and c1 and cn and _loop_cpu(serial)):
        return {}
    cpu_total_1 = serial["driver_cpu_s"] + (serial["children_cpu_s"] or 0.0)
    cpu_total_n = parallel["driver_cpu_s"] + (parallel["children_cpu_s"] or 0.0)
    out = {
        "speedup": serial["elapsed_s"] / parallel["elapsed_s"],
        "ideal": n,
        # N x (un / u1) x (w1 / wn) == speedup (up to the driver's work after the last run)
        "utilisation_factor": un / u1,
        "run_slowdown": wn / w1,
        "run_cpu_factor": cn / c1,             # the same run's CPU, parallel / serial
        # the same without set-up (scenes a worker rendered again, imports): what sharing the
        # machine's cores, caches and memory costs the simulation itself
        "loop_cpu_factor": _loop_cpu(parallel) / _loop_cpu(serial),
        "extra_setup_cpu_s": parallel["setup_cpu_s"] - serial["setup_cpu_s"],
        "extra_scene_renders": parallel["scene_renders"] - serial["scene_renders"],
        "run_wait_factor": (wn / cn) / (w1 / c1),   # waiting for a core, parallel / serial
        "predicted": n * (un / u1) * (w1 / wn),
        "fixed_s": parallel["elapsed_s"] * (1.0 - un),
        "cpu_total_serial_s": cpu_total_1,
        "cpu_total_parallel_s": cpu_total_n if parallel["children_cpu_s"] is not None else None,
    }
    if runs:
        fixed_1, fixed_n = serial["elapsed_s"] * (1.0 - u1), parallel["elapsed_s"] * (1.0 - un)
        out["runs"] = runs
        out["predicted_for_runs"] = (fixed_1 + runs * w1) / (fixed_n + runs * wn / n)
    return out


def _loop_cpu(rep: dict) -> float:
    """Mean CPU s of a run without its set-up (imports, config, scenes, ECU)."""
    return (rep["run_cpu_s"] - rep["setup_cpu_s"]) / rep["runs"] if rep["runs"] else 0.0
