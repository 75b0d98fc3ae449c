"""Campaigns on Dask: `--workers 2` (a LocalCluster of two processes), a LocalCluster in another
process reached over TCP on 127.0.0.1 (`--scheduler`), each with a crashing run, give the same
numbers as one process; and a campaign interrupted with SIGINT resumes with only what is left.

The runs are 3 simulated s with truth-based sensors (every hitch path, the CANopen one with
its notifier threads), a fraction of a second each."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ecu.cli import main

pytest.importorskip("distributed")

SPEC = """
[campaign]
name = "dask-test"
seeds = [1, 2]

[fixed]
duration = 3
vision = "truth"

[[runs]]
hitch = "pwm"
speed_kmh = 6
[[runs]]
hitch = "j1939"
speed_kmh = 8
[[runs]]
hitch = "canopen"
speed_kmh = 10
[[runs]]
hitch = "pwm"
interface = "bogus"     # python-can has no such interface: this run crashes
"""
WAIT_S = 120.0   # generous bound for a cluster to come up on a loaded machine (not a timing check)


def _ecu(*args: str) -> list[str]:
    return [sys.executable, "-m", "ecu", *args]


def _table(out: Path) -> dict[str, dict]:
    """results.csv by run id, without the wall time (the one machine-dependent column)."""
    with (out / "results.csv").open(newline="") as fh:
        return {r["run_id"]: {k: v for k, v in r.items() if k != "wall_s"}
                for r in csv.DictReader(fh)}


def _same_as_serial(out: Path, serial: Path) -> None:
    got, want = _table(out), _table(serial)
    assert got == want
    ok = [rid for rid, r in want.items() if r["status"] == "ok"]
    bad = [r for r in want.values() if r["status"] == "failed"]
    assert len(ok) == 6 and len(bad) == 2
    assert all("Unknown interface" in r["error"] for r in bad)
    for rid in ok:   # every control step of every trial, byte for byte
        assert (out / "runs" / rid / "trial.csv").read_bytes() == \
            (serial / "runs" / rid / "trial.csv").read_bytes()


@pytest.fixture(scope="module")
def spec_and_serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    spec = d / "spec.toml"
    spec.write_text(SPEC)
    serial = d / "serial"
    assert main(["campaign", str(spec), "--out", str(serial), "--workers", "1",
                 "--no-progress"]) == 1          # 1: a run failed, the campaign finished
    return spec, serial


def test_two_local_workers_match_one_process(spec_and_serial, tmp_path, capsys):
    spec, serial = spec_and_serial
    assert main(["campaign", str(spec), "--out", str(tmp_path), "--workers", "2", "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["executor"].startswith("Dask, 2 worker thread(s), local processes")
    assert (rep["ran"], rep["ok"], rep["failed"]) == (8, 6, 2)
    _same_as_serial(tmp_path, serial)
    o = rep["overhead"]      # every run reported its worker; the workers' CPU was counted
    assert o["threads"] == 2 and o["runs"] == 8 and 1 <= len(o["per_worker"]) <= 2
    assert sum(w["runs"] for w in o["per_worker"].values()) == 8
    assert not any(w.endswith(f":{os.getpid()}") for w in o["per_worker"])
    assert o["children_cpu_s"] > o["run_cpu_s"] > 0 and o["startup_s"] > 0


def test_local_workers_run_without_dask_housekeeping():
    """The LocalCluster's workers get the campaign's Dask settings (no profiler sampling the
    run's stack, slow health ticks), and its scheduler has no work stealing."""
    from ecu.campaign.engine import LOCAL_DASK_CONFIG, DaskExecutor

    def settings():
        import dask
        return {k: dask.config.get(k) for k in LOCAL_DASK_CONFIG}

    ex = DaskExecutor.local(2)
    try:
        got = ex.client.run(settings)
        assert len(got) == 2 and all(v == LOCAL_DASK_CONFIG for v in got.values())
        assert LOCAL_DASK_CONFIG["distributed.worker.profile.enabled"] is False
        assert "stealing" not in ex.client.run_on_scheduler(
            lambda dask_scheduler: list(dask_scheduler.extensions))
    finally:
        ex.close()


def test_local_cluster_over_tcp_matches_one_process(spec_and_serial, tmp_path, capsys):
    """Scheduler and workers in their own processes (a LocalCluster started by another Python
    process, as `ecu bench campaign --cluster` starts it), the campaign a client over TCP on
    127.0.0.1, as on a real cluster."""
    from ecu.bench.campaign import start_cluster, stop_cluster

    spec, serial = spec_and_serial
    proc, address = start_cluster(2)
    try:
        assert address.startswith("tcp://127.0.0.1:"), address
        assert main(["campaign", str(spec), "--out", str(tmp_path), "--scheduler", address,
                     "--json"]) == 1
        rep = json.loads(capsys.readouterr().out)
        assert rep["executor"].startswith(f"Dask, 2 worker thread(s), {address}")
        assert (rep["ran"], rep["ok"], rep["failed"]) == (8, 6, 2)
        _same_as_serial(tmp_path, serial)
        # the workers are not this process's children: their CPU is not known here
        assert rep["overhead"]["children_cpu_s"] is None and rep["overhead"]["runs"] == 8
    finally:
        stop_cluster(proc)


def test_unreachable_scheduler_is_a_clear_error(tmp_path, spec_and_serial, capsys):
    spec, _ = spec_and_serial
    assert main(["campaign", str(spec), "--out", str(tmp_path), "--scheduler",
                 "127.0.0.1:1"]) == 2
    assert "--scheduler: expected an address like tcp://HOST:8786" in capsys.readouterr().err


RESUME_SPEC = """
[campaign]
seeds = 12
[fixed]
duration = 4
vision = "truth"
[axes]
speed_kmh = [6, 10]
"""


def _done(out: Path) -> int:
    return len(list(out.glob("runs/*/summary.json")))


def test_sigint_then_resume_runs_only_what_is_left(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(RESUME_SPEC)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # Ctrl-C as in a terminal: a CI job run in the background starts with SIGINT ignored,
    # which its children inherit (and a campaign started so keeps ignoring it, like nohup)
    proc = subprocess.Popen(_ecu("campaign", str(spec), "--out", str(out), "--workers", "2",
                                 "--no-progress"), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        end = time.monotonic() + WAIT_S
        while _done(out) < 2 and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    first = _done(out)
    assert 2 <= first < 24
    with (out / "results.csv").open(newline="") as fh:     # the table of what was done
        assert sum(r["status"] == "ok" for r in csv.DictReader(fh)) == first
    res = subprocess.run(_ecu("campaign", str(spec), "--out", str(out), "--workers", "2",
                              "--no-progress", "--json"), env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    assert (rep["total"], rep["skipped"], rep["ran"], rep["ok"]) == (24, first, 24 - first,
                                                                     24 - first)
    assert _done(out) == 24


def _dies_at_10_kmh(config: dict, timeout_s: float | None = None) -> dict:
    """run_safe, except that a 10 km/h run kills its worker process (a segfault, an OOM kill)."""
    from ecu.campaign.run import run_safe

    if config["ecu"]["sim"]["driver"]["speed_kmh"] == 10.0:
        os._exit(3)
    return run_safe(config, timeout_s)


def test_a_run_that_kills_its_worker_is_recorded_and_the_rest_go_on(spec_and_serial, tmp_path,
                                                                     monkeypatch):
    """Batched as if the runs of a seed shared one scene (seed 1: 2 runs a task, the 10 km/h
    run with the bogus-interface one; seed 2, the tail: one run a task; the two seeds' batches
    alternate), so the batch that
    loses its worker is split and its other run gets its own result."""
    import cloudpickle
    import dask

    import ecu.campaign.engine as engine
    from ecu.campaign import load_spec, run_campaign

    spec, serial = spec_and_serial
    monkeypatch.setattr(engine, "scene_key", lambda config: config["ecu"]["sim"]["seed"])
    assert [len(b) for b in engine.batches([(r.run_id, r.config) for r in
                                            load_spec(spec).runs()], 2)] == [2, 1, 2, 1, 1, 1]
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the workers lack tests/
    try:
        with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
            rep = run_campaign(load_spec(spec), tmp_path, workers=2, progress=False,
                               fn=_dies_at_10_kmh)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (rep.ran, rep.ok, rep.failed) == (8, 4, 4)
    killed = [f for f in rep.failures if "KilledWorker" in f["error"]]
    assert len(killed) == 2 and {f["labels"]["speed_kmh"] for f in killed} == {10}
    assert sum("Unknown interface" in f["error"] for f in rep.failures) == 2
    got, want = _table(tmp_path), _table(serial)
    for rid, row in got.items():
        if row["status"] == "ok":
            assert row == want[rid]


def test_machine_ceiling_runs_each_run_alone_then_together():
    """`ecu bench campaign --ceiling`: the runs in plain processes (no engine), one at a time,
    then two at once; the slow-down is the ratio of the mean walls, the ceiling 2 / it."""
    from ecu.bench.campaign import machine_ceiling
    from ecu.campaign import builtin_spec

    spec = builtin_spec("matrix")
    spec.fixed.update(duration=2, vision="truth")
    got = machine_ceiling([r.config for r in spec.runs()[:4]], 2)
    assert got["runs"] == 4 and got["at_once"] == 2
    assert len(got["alone_wall_s"]) == len(got["together_wall_s"]) == 4
    assert all(w > 0 for w in got["alone_wall_s"] + got["together_wall_s"])
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    assert got["slowdown"] == pytest.approx(mean(got["together_wall_s"]) /
                                            mean(got["alone_wall_s"]), rel=1e-2)
    assert got["ceiling_speedup"] == pytest.approx(2 / got["slowdown"])
