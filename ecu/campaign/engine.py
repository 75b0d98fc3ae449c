"""Running a campaign: where each run executes, where its results go, what is already done.

* **Executors.** ``workers=1``: every run in this process, one after another (the serial
  reference).  ``workers=N``: a :class:`distributed.LocalCluster` of N single-threaded worker
  processes on this machine.  ``scheduler="tcp://HOST:8786"``: a running Dask cluster (its
  workers import ``ecu`` from their installed package; start them with ``--nthreads 1``, a run
  is one CPU-bound Python thread).  All three call :func:`ecu.campaign.run.run_safe` with the
  same arguments, so they give the same numbers.
* **Store.** ``DIR/runs/<run id>/`` holds ``config.json`` (the resolved config), then either
  ``summary.json`` and ``trial.csv`` (done) or ``failed.json`` (status, error, traceback).
  ``summary.json`` is written last and atomically, so a run is done exactly when it exists: a
  rerun of the same spec skips those and runs the rest (failed runs again too).  An interrupt
  (Ctrl-C) loses only the runs in flight.
* **Table.** ``DIR/results.csv`` (and ``results.parquet`` when pyarrow is installed): one row per
  run of the spec, see :data:`TABLE_COLUMNS`; ``DIR/campaign.json`` describes the spec.
"""

from __future__ import annotations

import collections
import functools
import importlib.util
import json
import logging
import math
import os
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence, TextIO

from ecu.campaign.run import failure, run_safe
from ecu.campaign.spec import CampaignSpec, RunSpec, spec_summary
from ecu.errors import InputError

log = logging.getLogger(__name__)

#: Columns every results table has (the spec's axis columns come after ``status``).
SETTING_COLUMNS = ("seed", "speed_kmh", "crop", "crop_height_cm", "crop_stage", "weeds", "hitch",
                   "implement", "duration_s", "vision", "row_sensor", "field_difficulty",
                   "kp", "ki", "kd")
METRIC_COLUMNS = ("lateral_rmse_cm", "lateral_p95_cm", "lateral_max_cm", "est_rmse_cm",
                  "est_p95_cm", "row_valid_pct",
                  "speed_rmse_mps", "speed_p95_mps", "speed_valid_pct", "gnss_speed_p95_mps",
                  "health_events", "health_not_ok", "steps", "wall_s", "error")
TABLE_COLUMNS = ("run_id", "status", *SETTING_COLUMNS, *METRIC_COLUMNS)
POLL_S = 0.5                 # progress / hard-timeout check period of the Dask executor
HARD_TIMEOUT_FACTOR = 2.0    # a task still running past this x timeout_s (+30 s) is given up
BATCH_MAX = 4                # runs sharing a rendered scene per Dask task, at most
SCENE_DIR = ".scenes"        # under the campaign's folder: scenes its processes share
#: Dask settings of the LocalCluster of ``--workers N``.  With as many workers as cores, every
#: CPU second Dask spends on its own housekeeping is taken from the runs.  Measured on the
#: 2-core build machine (8 rendered 10 s runs on 2 workers, load 8, CPU seconds): the workers'
#: Dask threads used 5.4 s in 88 s with the defaults (~3 % of each core, 17 % on top of the
#: runs' CPU at that load), 0.7 s with these; the driver with scheduler and nannies 4.4 s vs
#: 1.8 s.
LOCAL_DASK_CONFIG = {
    # a worker holds only the task it runs (no queue of its own): a worker that dies
    # implicates that run alone, and a run is never stuck behind a long one
    "distributed.scheduler.worker-saturation": 1.0,
    # nothing waits in a worker's queue, so there is nothing to steal (the scan runs anyway)
    "distributed.scheduler.work-stealing": False,
    # the statistical profiler samples every thread's stack 100 times a second (for the
    # dashboard's profile page), interrupting the run's thread for the GIL each time
    "distributed.worker.profile.enabled": False,
    # event-loop health tick (only warns about a blocked loop): 50/s by default
    "distributed.admin.tick.interval": "500ms",
    # the dashboard's CPU / memory samples (2/s by default) and GIL sampling
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.gil.enabled": False,
    # the nanny's check of its worker's memory (10/s by default): a run uses < 1 GB, memory
    # grows over seconds, not tenths
    "distributed.worker.memory.monitor-interval": "1s",
}


def dask_environment() -> dict[str, str]:
    """:data:`LOCAL_DASK_CONFIG` as the ``DASK_*`` environment variables that set it for a
    ``dask scheduler`` / ``dask worker`` started by hand (``env $(...) dask worker ...``)."""
    return {"DASK_" + k.upper().replace(".", "__").replace("-", "_"): str(v)
            for k, v in LOCAL_DASK_CONFIG.items()}


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# ---------------------------------------------------------------------------------- store
class Store:
    """The campaign directory (see the module docstring)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.runs_dir = self.out / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)

    def run_dir(self, rid: str) -> Path:
        return self.runs_dir / rid

    def done(self, rid: str) -> bool:
        """True when the run finished (its summary exists)."""
        return (self.run_dir(rid) / "summary.json").is_file()

    def summary(self, rid: str) -> dict | None:
        p = self.run_dir(rid) / "summary.json"
        return json.loads(p.read_text(encoding="utf-8")) if p.is_file() else None

    def failure(self, rid: str) -> dict | None:
        p = self.run_dir(rid) / "failed.json"
        return json.loads(p.read_text(encoding="utf-8")) if p.is_file() else None

    def begin(self, run: RunSpec) -> None:
        d = self.run_dir(run.run_id)
        d.mkdir(parents=True, exist_ok=True)
        _write_atomic(d / "config.json", json.dumps(run.config, indent=1, sort_keys=True))

    def save(self, run: RunSpec, result: dict) -> None:
        """Store one outcome of :func:`run_safe` (done or failed)."""
        from ecu.analysis import write_trial

        d = self.run_dir(run.run_id)
        d.mkdir(parents=True, exist_ok=True)
        if result.get("status") == "ok":
            tmp = d / "trial.csv.tmp"
            write_trial(tmp, result["trial"])
            os.replace(tmp, d / "trial.csv")
            (d / "failed.json").unlink(missing_ok=True)
            summary = {**result["summary"], "timing": result.get("timing")}
            _write_atomic(d / "summary.json", json.dumps(summary, indent=1))
        else:
            _write_atomic(d / "failed.json", json.dumps(
                {k: result.get(k) for k in ("status", "error", "traceback", "timing")},
                indent=1))

    def write_manifest(self, spec: CampaignSpec, runs: Sequence[RunSpec]) -> None:
        data = spec_summary(spec)
        data["runs"] = [{"run_id": r.run_id, "labels": r.labels} for r in runs]
        _write_atomic(self.out / "campaign.json", json.dumps(data, indent=1, default=str))


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------- table
def table_rows(spec: CampaignSpec, runs: Sequence[RunSpec], store: Store) -> list[dict]:
    """One row per run of ``runs``: its axis values, settings and metrics (or its failure)."""
    from ecu.sim.field import crop_stage

    axis_cols = [c for c in spec.axis_columns() if c not in TABLE_COLUMNS]
    rows = []
    for r in runs:
        ecu, sim = r.config["ecu"], r.config["ecu"]["sim"]
        pid = ecu["hitch"]["pid"]
        row: dict[str, Any] = {"run_id": r.run_id}
        s = store.summary(r.run_id)
        f = None if s is not None else store.failure(r.run_id)
        row["status"] = "ok" if s is not None else (f["status"] if f else "not run")
        for c in axis_cols:
            row[c] = r.labels.get(c)
        row.update(seed=sim["seed"], speed_kmh=sim["driver"]["speed_kmh"],
                   crop=sim["field"]["crop"], crop_height_cm=sim["field"]["crop_height_cm"],
                   crop_stage=crop_stage(sim["field"]["crop_height_cm"]),
                   weeds=sim["field"]["weeds"], hitch=ecu["hitch"]["output"],
                   implement=sim["implement"]["hitch"], duration_s=sim["duration_s"],
                   vision=r.config["run"]["vision"], row_sensor=sim.get("row_sensor"),
                   field_difficulty=sim.get("disturbance", {}).get("difficulty"),
                   kp=pid["kp"], ki=pid["ki"], kd=pid["kd"])
        if s is not None:
            for k in ("lateral_rmse_cm", "lateral_p95_cm", "lateral_max_cm", "est_rmse_cm",
                      "est_p95_cm", "row_valid_pct",
                      "speed_rmse_mps", "speed_p95_mps", "speed_valid_pct",
                      "gnss_speed_p95_mps", "steps", "wall_s"):
                row[k] = s.get(k)
            ev = s.get("health_events", [])
            row["health_events"] = s.get("health_events_total") or len(ev)   # older results
            row["health_not_ok"] = sum(1 for e in ev if e.get("state") != "ok")
        else:
            row["error"] = f["error"] if f else None
        rows.append(row)
    return rows


def write_table(out: Path, rows: list[dict]) -> list[Path]:
    """Write ``results.csv`` (and ``results.parquet`` when pyarrow is importable)."""
    import csv

    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    order = [c for c in ("run_id", "status") if c in cols] + \
        [c for c in cols if c not in TABLE_COLUMNS] + [c for c in TABLE_COLUMNS[2:] if c in cols]
    paths = [out / "results.csv"]
    tmp = out / "results.csv.tmp"
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=order)
        w.writeheader()
        for r in rows:
            w.writerow({c: _cell(r.get(c)) for c in order})
    os.replace(tmp, paths[0])
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        log.info("pyarrow not installed: no results.parquet")
        return paths
    table = pa.Table.from_pylist([{c: _arrow(r.get(c), c, rows) for c in order} for r in rows])
    pq.write_table(table, out / "results.parquet")
    paths.append(out / "results.parquet")
    return paths


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def _arrow(v: Any, col: str, rows: list[dict]) -> Any:
    """One Parquet type per column: a column with any float holds floats, with any str strs."""
    kinds = {type(r.get(col)) for r in rows if r.get(col) is not None}
    if v is None:
        return None
    if str in kinds or bool in kinds and len(kinds) > 1:
        return str(v)
    if float in kinds:
        return float(v)
    return v


# ---------------------------------------------------------------------------------- progress
class ProgressBar:
    """``[#####     ] 12/80  ok 11  failed 1  running 2  ETA 3m20s`` on a stream (stderr),
    through :class:`ecu.progress.Progress` (redrawn in place on a terminal, otherwise a line at
    most every ``period_s`` and at the end).  The ETA is the remaining runs times the mean time
    between completions in this session (so it already accounts for the parallelism)."""

    def __init__(self, total: int, skipped: int = 0, stream: TextIO | None = None,
                 width: int = 30, period_s: float = 10.0) -> None:
        from ecu.progress import Progress

        self.total, self.skipped = total, skipped
        self.bar = Progress(total=total, done=skipped, stream=stream, period_s=period_s,
                            width=width)
        self.ok = self.failed = self.running = 0

    def text(self) -> str:
        return self.bar.text()

    def update(self, ok: int, failed: int, running: int, final: bool = False) -> None:
        self.ok, self.failed, self.running = ok, failed, running
        skip = f"  skipped {self.skipped}" if self.skipped else ""
        self.bar.update(self.skipped + ok + failed,
                        f"ok {ok}  failed {failed}  running {running}{skip}", final=final)


# ---------------------------------------------------------------------------------- executors
Job = tuple[str, dict]          # (run id, resolved config)
RunFn = Callable[[dict, float | None], dict]


class SerialExecutor:
    """Every run in this process, one after another."""

    label = "1 worker (this process)"

    def results(self, fn: RunFn, jobs: Sequence[Job], timeout_s: float | None,
                on_tick: Callable[[int], None]) -> Iterator[tuple[str, dict]]:
        for rid, cfg in jobs:
            on_tick(1)
            yield rid, fn(cfg, timeout_s)

    def close(self) -> None:
        pass


class DaskExecutor:
    """Runs as tasks on a Dask cluster (:class:`distributed.Client`).

    Runs that render the same scenes go together in one task of up to ``BATCH_MAX`` runs
    (:func:`batches`), others one task each, keyed ``ecu-run-<first run id>[+N]``; one task
    per worker thread is in flight at a time (:meth:`results`).  A run that
    raises, a task that runs past ``HARD_TIMEOUT_FACTOR`` x the timeout (per run), or a run
    whose worker dies more often than the scheduler allows (``KilledWorker``) is recorded as
    failed; a batch that lost its worker is tried again run by run, so only the run that
    kills its worker fails.  The others go on.
    """

    def __init__(self, client: Any, cluster: Any = None, retries: int = 0) -> None:
        self.client, self.cluster, self.retries = client, cluster, retries
        n = self.threads = sum(client.nthreads().values())
        where = "local processes" if cluster is not None else client.scheduler.address
        self.label = f"Dask, {n} worker thread(s), {where}"
        link = getattr(client, "dashboard_link", None)
        if link and importlib.util.find_spec("bokeh") is not None:   # dashboard needs bokeh
            self.label += f", dashboard {link}"

    @classmethod
    def local(cls, workers: int, retries: int = 0) -> "DaskExecutor":
        """A LocalCluster of ``workers`` single-threaded processes on 127.0.0.1."""
        import dask
        from distributed import Client, LocalCluster

        _quiet_dask()
        # Ctrl-C goes to the whole process group: the worker processes ignore it (they inherit
        # SIG_IGN), this process stops the campaign and closes the cluster
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            # the nannies hand the settings to the worker processes they start
            with dask.config.set(LOCAL_DASK_CONFIG):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=":0",
                                       silence_logs=_dask_level())
        finally:
            if main:
                signal.signal(signal.SIGINT, old)
        return cls(Client(cluster), cluster, retries)

    @classmethod
    def connect(cls, address: str, retries: int = 0) -> "DaskExecutor":
        """A client of the scheduler at ``address`` (``tcp://HOST:PORT``)."""
        from distributed import Client

        _quiet_dask()
        if "://" not in address:
            raise InputError(f"--scheduler: expected an address like tcp://HOST:8786, got "
                             f"{address!r}")
        try:
            client = Client(address, timeout="20s")
        except OSError as e:
            raise InputError(f"--scheduler: cannot reach {address}: {e}") from None
        return cls(client, None, retries)

    def results(self, fn: RunFn, jobs: Sequence[Job], timeout_s: float | None,
                on_tick: Callable[[int], None]) -> Iterator[tuple[str, dict]]:
        """Tasks in the order of :func:`batches`, at most one per worker thread in flight: a
        worker never holds a second task (so a worker that dies implicates only its run, and
        the shrinking tail batches go to whichever worker is free first), whatever Dask's
        queuing heuristics make of a few tasks of one group."""

        from distributed import wait

        def submit(batch: list[Job]) -> Any:
            key = f"ecu-run-{batch[0][0]}" + (f"+{len(batch) - 1}" if len(batch) > 1 else "")
            fut = self.client.submit(run_batch, fn, [cfg for _, cfg in batch], timeout_s,
                                     key=key, pure=False, retries=self.retries)
            futs[fut] = batch
            started[fut] = time.monotonic()
            return fut

        todo = collections.deque(batches(jobs, self.threads))
        futs: dict[Any, list[Job]] = {}
        started: dict[Any, float] = {}
        pending: set = set()
        try:
            while todo or pending:
                while todo and len(pending) < max(1, self.threads):
                    pending.add(submit(todo.popleft()))
                try:
                    done, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done = set()
                on_tick(len(pending) + len(done))
                for fut in done:
                    batch = futs.pop(fut)
                    started.pop(fut, None)
                    outs = self._outcome(fut, len(batch))
                    if outs is None:
                        # the batch's worker died: each run again alone (first), so that only
                        # the run that kills its worker is recorded as failed
                        todo.extendleft([job] for job in reversed(batch))
                        continue
                    for (rid, _), out in zip(batch, outs, strict=True):
                        yield rid, out
                if done:
                    self.threads = self._threads()
                if timeout_s is not None:
                    now = time.monotonic()
                    for fut in [f for f in pending if now - started[f] >
                                (timeout_s * HARD_TIMEOUT_FACTOR + 30.0) * len(futs[f])]:
                        pending.discard(fut)
                        fut.cancel()
                        started.pop(fut, None)
                        for rid, _ in futs.pop(fut):
                            yield rid, failure("timeout", "RunTimeout: no result long after "
                                               "the task started (worker hung?)")
        finally:
            for fut in pending:
                fut.cancel()

    def _threads(self) -> int:
        """Worker threads of the cluster now (workers come and go); the last count on error."""
        try:
            return sum(self.client.nthreads().values()) or self.threads
        except Exception:  # noqa: BLE001 - keep going with the last count
            return self.threads

    @staticmethod
    def _outcome(fut: Any, n: int) -> list[dict] | None:
        """The batch's results; None when a batch of several runs lost its worker."""
        try:
            out = fut.result()
        except Exception as e:  # noqa: BLE001 - a lost worker, a cancelled task
            if n > 1 and type(e).__name__ == "KilledWorker":
                out = None
            else:
                out = [failure("failed", f"{type(e).__name__}: {e}")] * n
        fut.release()
        return out

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def run_batch(fn: RunFn, configs: Sequence[dict], timeout_s: float | None) -> list[dict]:
    """``fn`` on each config in turn (one Dask task for runs that share a scene)."""
    return [fn(c, timeout_s) for c in configs]


def scene_key(config: dict) -> str | None:
    """What the rendered scenes of a run depend on (the simulator builds them once per
    process and field/seed, a few seconds); None with truth-based sensors (no scenes)."""
    if config.get("run", {}).get("vision") != "render":
        return None
    e = config["ecu"]
    sim = e["sim"]
    return json.dumps([sim["field"], sim["seed"], sim["ground_width_px"],
                       sim["ground_height_px"], e.get("rows"), e.get("ground")],
                      sort_keys=True, default=str)


def _scene_groups(items: Sequence[Any], config_of: Callable[[Any], dict]) -> list[list[Any]]:
    """``items`` grouped by the :func:`scene_key` of their config, in order of first appearance;
    an item without scenes is a group of its own."""
    groups: dict[Any, list[Any]] = {}
    for k, item in enumerate(items):
        key = scene_key(config_of(item))
        groups.setdefault(("item", k) if key is None else key, []).append(item)
    return list(groups.values())


def ground_key(config: dict) -> str | None:
    """What the ground scene of a run depends on (one per seed and surface, shared by the runs
    of every crop stage); None without rendered scenes."""
    if config.get("run", {}).get("vision") != "render":
        return None
    e = config["ecu"]
    sim = e["sim"]
    return json.dumps([sim["field"].get("surface"), sim["seed"], sim["ground_width_px"],
                       sim["ground_height_px"], (e.get("ground") or {}).get("mm_per_px")],
                      sort_keys=True, default=str)


def interleave_ground(runs: Sequence[RunSpec]) -> list[RunSpec]:
    """``runs`` (grouped by :func:`scene_key`) with the groups reordered so that consecutive
    groups have different ground scenes: s1a s2a s3a s1b s2b s3b ... instead of s1a s1b s2a
    ..., for seeds s and crop stages a, b.  Workers that start groups at the same time then
    render different ground scenes, and a later group of the same seed loads its ground scene
    from the campaign's shared scene folder instead of rendering it again."""
    rank: dict[Any, int] = {}
    first: dict[Any, int] = {}
    keyed = []
    for g in _scene_groups(runs, lambda r: r.config):
        gk = ground_key(g[0].config)
        first.setdefault(gk, len(first))
        keyed.append(((rank.get(gk, 0), first[gk]), g))
        rank[gk] = rank.get(gk, 0) + 1
    keyed.sort(key=lambda kg: kg[0])          # stable: ties keep their order
    return [r for _, g in keyed for r in g]


def batches(jobs: Sequence[Job], threads: int) -> list[list[Job]]:
    """Runs grouped by :func:`scene_key` (in order of first appearance) so that a worker renders
    a scene once for all the runs of a batch; runs without scenes are one batch each.

    Batch sizes follow guided self-scheduling: a batch is at most ``BATCH_MAX`` runs and at
    most ``ceil(runs left / (2 x threads))`` (a group is cut into near-equal parts under that
    limit), so batches shrink towards the end and the last ones are single runs.  The Dask
    executor hands them out in this order to whichever worker is free, so the workers finish
    within about one run of each other instead of one whole batch (the runs of one scene cost
    alike, those of different scenes do not).  The parts of a cut group are not next to each
    other where another group's batch can go between.
    """
    left = len(jobs)
    out = []
    for g in _scene_groups(jobs, lambda job: job[1]):
        i = 0
        while i < len(g):
            limit = max(1, min(BATCH_MAX, math.ceil(left / max(1, 2 * threads))))
            rest = len(g) - i
            size = math.ceil(rest / math.ceil(rest / limit))
            out.append(g[i:i + size])
            i += size
            left -= size
    # the parts of a cut group apart (g1 h1 g2 h2, not g1 g2 h1 h2): batches next to each other
    # start at about the same time on two workers, which would render the same scene at once;
    # apart, the second part finds it rendered (in its worker or in the shared scene folder).
    # Greedy: each next batch is the first one left of another scene than the last one.
    left_b = collections.deque((scene_key(b[0][1]), b) for b in out)
    out, last = [], object()
    while left_b:
        k = next((i for i, (key, _) in enumerate(left_b) if key is None or key != last), 0)
        last, b = left_b[k]
        del left_b[k]
        out.append(b)
    return out


def _dask_level() -> int:
    """Dask logs errors only (a lost worker is a failed run in the table), INFO with -v."""
    root = logging.getLogger().getEffectiveLevel()
    return logging.INFO if root <= logging.INFO else logging.ERROR


def _quiet_dask() -> None:
    for name in ("distributed", "distributed.scheduler", "distributed.nanny",
                 "distributed.core", "distributed.worker", "distributed.http.proxy"):
        logging.getLogger(name).setLevel(_dask_level())


def make_executor(workers: int | None = None, scheduler: str | None = None,
                  retries: int = 0) -> SerialExecutor | DaskExecutor:
    """``scheduler`` -> that cluster; ``workers`` 1 -> this process; N -> a LocalCluster."""
    if scheduler:
        return DaskExecutor.connect(scheduler, retries)
    n = default_workers() if workers is None else workers
    if n < 1:
        raise InputError(f"--workers: expected 1 or more, got {n}")
    return SerialExecutor() if n == 1 else DaskExecutor.local(n, retries)


# ---------------------------------------------------------------------------------- campaign
@dataclass
class CampaignReport:
    """What one invocation of a campaign did."""

    out: str
    executor: str
    total: int
    skipped: int
    ran: int = 0
    ok: int = 0
    failed: int = 0
    elapsed_s: float = 0.0
    interrupted: bool = False
    tables: list[str] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)
    #: where the time went (:func:`ecu.campaign.overhead.summarise`)
    overhead: dict = field(default_factory=dict)

    def text(self) -> str:
        lines = [f"campaign: {self.total} runs, {self.skipped} already done, ran {self.ran} "
                 f"({self.ok} ok, {self.failed} failed) in {self.elapsed_s:.1f} s on "
                 f"{self.executor}" + ("; interrupted" if self.interrupted else "")]
        for f in self.failures[:20]:
            lines.append(f"  failed {f['run_id']} ({f['status']}): {f['error']}")
        if len(self.failures) > 20:
            lines.append(f"  ... {len(self.failures) - 20} more failures")
        lines += [f"results: {t}" for t in self.tables]
        return "\n".join(lines)


def run_campaign(spec: CampaignSpec, out: str | Path, *, workers: int | None = None,
                 scheduler: str | None = None, timeout_s: float | None = None,
                 retries: int = 0, progress: bool = True, stream: TextIO | None = None,
                 run_log_level: int | None = logging.ERROR,
                 fn: RunFn | None = None) -> CampaignReport:
    """Run every run of ``spec`` not done yet under ``out``; write the results table.

    ``timeout_s`` (default: the spec's) limits each run's wall time; ``run_log_level`` is the
    level of the ``ecu`` loggers inside a run (None: unchanged); ``fn`` replaces
    :func:`~ecu.campaign.run.run_safe` (tests).  A KeyboardInterrupt stops the campaign after
    writing the table of what is done, then propagates.
    """
    runs = spec.runs()
    store = Store(out)
    store.write_manifest(spec, runs)
    todo = [r for r in runs if not store.done(r.run_id)]
    # runs that render the same scenes one after another (each process builds them once)
    order = {k: i for i, k in enumerate(dict.fromkeys(scene_key(r.config) for r in todo))}
    todo.sort(key=lambda r: order[scene_key(r.config)])
    by_id = {r.run_id: r for r in todo}
    rep = CampaignReport(str(out), "", len(runs), len(runs) - len(todo))
    timeout_s = spec.timeout_s if timeout_s is None else timeout_s
    t0, epoch0, cpu0 = time.monotonic(), time.time(), time.process_time()
    children0 = _children_cpu()
    bar = ProgressBar(len(runs), rep.skipped, stream) if progress else None
    executor = make_executor(workers, scheduler, retries) if todo else SerialExecutor()
    # several processes: each scene is rendered by one of them and loaded by the others from
    # a folder of this campaign's, removed at its end (one process keeps its own in memory)
    scene_dir = Path(out).resolve() / SCENE_DIR if isinstance(executor, DaskExecutor) else None
    if scene_dir is not None:
        scene_dir.mkdir(parents=True, exist_ok=True)
        todo = interleave_ground(todo)
    if fn is None:
        fn = functools.partial(run_safe, log_level=run_log_level,
                               scene_dir=None if scene_dir is None else str(scene_dir))
    startup_s = time.monotonic() - t0
    rep.executor = executor.label
    running = [0]
    timings: list[dict] = []
    save_cpu = 0.0
    last = t0

    # Ctrl-C latches: the Python-level KeyboardInterrupt can land inside Dask's client code
    # and be lost there (the campaign then ran to its end and exited 0), so it is raised again
    # at the loop's next tick or result
    interrupted = threading.Event()
    main = threading.current_thread() is threading.main_thread()

    def on_sigint(signum: int, frame: Any) -> None:
        interrupted.set()
        raise KeyboardInterrupt

    # only where Ctrl-C raises KeyboardInterrupt (not under nohup, which ignores it)
    main = main and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    old_handler = signal.signal(signal.SIGINT, on_sigint) if main else None

    def check() -> None:
        if interrupted.is_set():
            raise KeyboardInterrupt

    def tick(n: int) -> None:
        check()
        running[0] = n
        if bar:
            bar.update(rep.ok, rep.failed, n)

    try:
        for r in todo:
            store.begin(r)
        for rid, result in executor.results(fn, [(r.run_id, r.config) for r in todo],
                                            timeout_s, tick):
            run = by_id[rid]
            last = time.monotonic()
            c = time.thread_time()
            store.save(run, result)
            save_cpu += time.thread_time() - c
            if result.get("timing"):
                timings.append(result["timing"])
            rep.ran += 1
            if result.get("status") == "ok":
                rep.ok += 1
            else:
                rep.failed += 1
                rep.failures.append({"run_id": rid, "status": result.get("status"),
                                     "error": result.get("error"), "labels": run.labels})
                log.warning("run %s %s: %s", rid, result.get("status"), result.get("error"))
            if bar:
                bar.update(rep.ok, rep.failed, max(0, running[0] - 1))
            check()
    except KeyboardInterrupt:
        rep.interrupted = True
        raise
    finally:
        if main:
            signal.signal(signal.SIGINT, old_handler)
        threads = getattr(executor, "threads", 1)
        local = scheduler is None
        executor.close()
        if scene_dir is not None:
            shutil.rmtree(scene_dir, ignore_errors=True)
        rep.elapsed_s = time.monotonic() - t0
        if bar:
            bar.update(rep.ok, rep.failed, 0, final=True)
        rep.tables = [str(p) for p in write_table(Path(out), table_rows(spec, runs, store))]
        from ecu.campaign.overhead import summarise

        rep.overhead = summarise(
            timings, threads=threads, t0=epoch0, elapsed_s=last - t0, startup_s=startup_s,
            driver_cpu_s=time.process_time() - cpu0, driver_save_cpu_s=save_cpu,
            children_cpu_s=_children_cpu() - children0 if local else None)
    return rep


def _children_cpu() -> float:
    """CPU s of the ended child processes of this one (a LocalCluster's workers, once closed)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime
