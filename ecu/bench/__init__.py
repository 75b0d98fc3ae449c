"""Benchmarks for `ecu bench NAME`.

Each module exposes ``NAME`` (str), ``HELP`` (str, with how long it takes), ``add_arguments(parser)``
and ``run(args) -> dict`` returning JSON-able results (milliseconds, frames per second, machine).
Benchmarks run single-threaded unless they say otherwise.  ``args.progress`` (see
:func:`progress_of`) is an :class:`ecu.progress.Progress` on stderr: a benchmark sets its
``total`` and advances it per phase.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Callable


def machine() -> dict:
    """Facts about the machine a benchmark ran on."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "system": platform.platform()}


def progress_of(args, total: int):
    """The benchmark's :class:`~ecu.progress.Progress` (silent when called from code), its
    total steps set."""
    from ecu.progress import SILENT

    p = getattr(args, "progress", SILENT)
    p.total = total
    return p


def single_thread() -> None:
    """Make OpenCV run on one thread (numpy/BLAS threads are set by env in `ecu bench`)."""
    import cv2

    cv2.setNumThreads(1)


def time_ms(fn: Callable[[], object], repeat: int, warmup: int = 3) -> dict:
    """Call ``fn`` ``repeat`` times; return mean/median/p95 milliseconds per call."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1000.0)
    samples.sort()
    n = len(samples)
    return {"mean_ms": sum(samples) / n, "median_ms": samples[n // 2],
            "p95_ms": samples[min(n - 1, int(0.95 * n))], "n": n}
