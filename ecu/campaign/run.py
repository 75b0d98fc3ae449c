"""The one function every campaign run goes through: ``run(config) -> result``.

It is pure given its config (the seed is in it): the same call gives the same numbers in this
process, in a process pool or on a Dask worker on another machine, which is what makes results
keyed by the config's hash (:func:`ecu.campaign.spec.run_id`) reusable.  Only ``wall_s`` (and
the per-step wall timings in ``runtime``) depend on the machine.
"""

from __future__ import annotations

import functools
import logging
import os
import socket
import time
import traceback
import uuid
from typing import Any

from ecu.errors import EcuError


#: what a failed run's error says instead of its private bus channel's random name
PRIVATE_CHANNEL = "<private>"


class RunTimeout(EcuError):
    """A run took longer than its wall-clock limit."""


def run(config: dict, timeout_s: float | None = None, channel: str | None = None) -> dict:
    """Simulate one trial of a resolved campaign config.

    :param config: ``{"ecu": <EcuConfig mapping, with its sim section>, "run": {"vision",
        "firmware", "interface"}}`` as :meth:`ecu.campaign.spec.CampaignSpec.runs` makes it.
    :param timeout_s: wall-clock limit (s); checked every simulated second, past it the run
        stops with :class:`RunTimeout` (its buses closed).
    :param channel: the run's private bus channel (default: a random name).
    :returns: ``{"summary": <SimResult.as_dict() without the private bus channel name>,
        "trial": [<one mapping per control step>], "timing": <CPU s of the set-up phases>}``
        (``timing``: ``import_cpu_s`` (the simulator's modules, the first run in a process
        only), ``config_cpu_s``, ``build_cpu_s`` (scenes, ECU, emulators), ``scene_renders`` /
        ``scene_cpu_s`` (scenes this run rendered, not found in the process's cache),
        ``scenes_loaded`` (scenes another process of the campaign had rendered),
        ``teardown_cpu_s``).
    """
    c0 = time.thread_time()
    from ecu.config import EcuConfig
    from ecu.sim import simulator
    from ecu.sim.simulator import Simulation

    c1 = time.thread_time()
    cfg = EcuConfig.from_dict(config["ecu"])
    c2 = time.thread_time()
    scenes0 = dict(simulator.SCENE_STATS)
    opts = config.get("run", {})
    start = time.monotonic()

    def watchdog(_frac: float) -> None:
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            raise RunTimeout(f"run: exceeded timeout_s {timeout_s:g} s of wall time")

    sim = Simulation(cfg.sim, cfg, interface=opts.get("interface", "virtual"),
                     channel=channel,
                     firmware=opts.get("firmware", "emu"), vision=opts.get("vision", "render"))
    r = sim.run(progress=watchdog)
    summary = r.as_dict()
    summary["settings"].pop("channel", None)     # a random private name, not a result
    timing = {"import_cpu_s": c1 - c0, "config_cpu_s": c2 - c1, "build_cpu_s": sim.build_cpu_s,
              "scene_renders": simulator.SCENE_STATS["renders"] - scenes0["renders"],
              "scene_cpu_s": simulator.SCENE_STATS["cpu_s"] - scenes0["cpu_s"],
              "scenes_loaded": simulator.SCENE_STATS["loaded"] - scenes0["loaded"],
              "teardown_cpu_s": sim.teardown_cpu_s}
    return {"summary": summary, "trial": r.trial, "timing": timing}


def run_safe(config: dict, timeout_s: float | None = None,
             log_level: int | None = None, scene_dir: str | None = None) -> dict:
    """:func:`run`, with a failure returned as ``{"status": "failed" | "timeout", "error",
    "traceback"}`` instead of raised (so a worker reports it with its traceback).

    :param log_level: level of the ``ecu`` loggers during the run (a campaign keeps the
        warnings every run logs at start-up, such as "no address claimed", out of the way:
        they are in each run's health events), restored afterwards.
    :param scene_dir: a folder the campaign's processes share rendered scenes through
        (:func:`ecu.sim.simulator.set_scene_dir`; best-effort, results do not depend on it).

    Either way the result has a ``timing`` mapping (machine-dependent, not a result of the
    run): ``worker`` (``host:pid``), ``start`` / ``end`` (epoch s), ``wall_s``, ``cpu_s`` (CPU
    of the thread that ran it), ``process_cpu_s`` (of its whole process meanwhile: the rest is
    what else the process did, e.g. a Dask worker's own threads), and :func:`run`'s phases.
    """
    _undo_malloc_trim()
    t0, c0, p0 = time.time(), time.thread_time(), time.process_time()
    channel = f"sim-{uuid.uuid4().hex[:8]}"      # as ecu.sim.simulator names its own
    import cv2

    # one run is one CPU-bound thread; a campaign's parallelism is across runs (processes)
    cv2.setNumThreads(1)
    logger = logging.getLogger("ecu")
    before = logger.level
    if log_level is not None:
        logger.setLevel(log_level)
    from ecu.sim import simulator

    simulator.set_scene_dir(scene_dir)
    try:
        out = run(config, timeout_s, channel)
        out["status"] = "ok"
    except Exception as e:  # noqa: BLE001 - any failure of one run is that run's result
        # the bus channel is a random private name: not part of the result (an error that
        # names it reads the same on every worker)
        out = {"status": "timeout" if isinstance(e, RunTimeout) else "failed",
               "error": f"{type(e).__name__}: {e}".replace(channel, PRIVATE_CHANNEL),
               "traceback": traceback.format_exc().replace(channel, PRIVATE_CHANNEL)}
    finally:
        logger.setLevel(before)
    t1 = time.time()
    out["timing"] = {"worker": f"{socket.gethostname()}:{os.getpid()}", "start": t0, "end": t1,
                     "wall_s": t1 - t0, "cpu_s": time.thread_time() - c0,
                     "process_cpu_s": time.process_time() - p0, **out.get("timing", {})}
    return out


#: glibc's largest dynamic mmap threshold on 64-bit (``DEFAULT_MMAP_THRESHOLD_MAX``): blocks
#: below it come from the heap and are reused, as in a process with glibc's defaults
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3      # mallopt parameters (malloc.h)


@functools.lru_cache(maxsize=1)
def _undo_malloc_trim() -> bool:
    """Give a process started with ``MALLOC_TRIM_THRESHOLD_`` set (a Dask nanny sets it to
    64 kB for its workers, to return memory to the OS quickly) glibc's default allocation of
    large blocks back.  Setting the trim threshold freezes glibc's mmap threshold at 128 kB, so
    every frame-sized array (a 640 x 480 frame is 0.9 MB, a simulation step makes several) is a
    fresh ``mmap`` whose pages fault in zeroed, and is unmapped when freed: a 60 s run took 12.4
    CPU-s in place of 10.4 (measured on the 2-core build machine, plain processes, same run).
    Raising both thresholds to the dynamic maximum serves those blocks from the heap again.
    True when it changed something (glibc only; elsewhere nothing to undo).  Once per process:
    the settings hold for the process's later runs."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1
        return libc.mallopt(_M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD_MAX) == 1 and ok
    except (OSError, AttributeError):       # no glibc: no such setting to undo
        return False


def failure(status: str, error: str, tb: str = "") -> dict[str, Any]:
    """A failure record made by the campaign driver (a lost worker, a cancelled task)."""
    return {"status": status, "error": error, "traceback": tb}
