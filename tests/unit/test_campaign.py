"""Campaign specs (axes, joint axes, explicit runs, seeds, errors), run ids, the serial executor
with resume, failures and timeouts, the results table, `ecu analyze DIR` and the matrix spec.

Runs are a few simulated seconds with ``vision = "truth"`` (no rendering), so each costs
about 0.1-0.3 s of CPU."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time

import numpy as np
import pytest

from ecu.campaign import builtin_spec, parse_spec, run_campaign
from ecu.campaign.engine import TABLE_COLUMNS, ProgressBar, Store
from ecu.campaign.run import failure
from ecu.campaign.report import CRITERIA, analyze_campaign, format_campaign, load_results
from ecu.campaign.spec import run_id
from ecu.cli import main
from ecu.errors import ConfigError, InputError

FAST = {"duration": 2.5, "vision": "truth"}


def _spec(axes=None, runs=None, seeds=(1,), fixed=None):
    data = {"campaign": {"name": "t", "seeds": list(seeds)}, "fixed": {**FAST, **(fixed or {})}}
    if axes:
        data["axes"] = axes
    if runs:
        data["runs"] = runs
    return parse_spec(data)


def test_product_of_axes_and_seeds_resolves_every_value():
    spec = _spec({"speed_kmh": [6, 10], "hitch": {"pid": {"kp": [0.5, 2.0]}}}, seeds=(1, 2, 3))
    runs = spec.runs()
    assert len(runs) == 2 * 2 * 3
    assert spec.axis_columns() == ["speed_kmh", "hitch.pid.kp"]
    got = {(r.config["ecu"]["sim"]["driver"]["speed_kmh"], r.config["ecu"]["hitch"]["pid"]["kp"],
            r.config["ecu"]["sim"]["seed"]) for r in runs}
    assert got == {(v, kp, s) for v in (6.0, 10.0) for kp in (0.5, 2.0) for s in (1, 2, 3)}
    assert all(r.config["ecu"]["sim"]["duration_s"] == 2.5 for r in runs)
    assert all(r.config["run"] == {"vision": "truth", "firmware": "emu", "interface": "virtual"}
               for r in runs)
    assert len({r.run_id for r in runs}) == len(runs)


def test_joint_axis_and_explicit_runs():
    spec = _spec({"cell": [{"label": "soy small", "crop": "soy", "height_cm": 8},
                           {"crop": "corn", "height_cm": 20}]},
                 runs=[{"hitch": "pwm"}, {"hitch": "j1939", "hitch.pid.kd": 0.0}])
    runs = spec.runs()
    assert len(runs) == 4
    cells = {(r.labels["cell"], r.config["ecu"]["sim"]["field"]["crop"],
              r.config["ecu"]["sim"]["field"]["crop_height_cm"], r.config["ecu"]["hitch"]["output"],
              r.config["ecu"]["hitch"]["pid"]["kd"]) for r in runs}
    assert cells == {("soy small", "soy", 8.0, "pwm", 0.5), ("crop=corn height_cm=20", "corn", 20.0,
                                                             "pwm", 0.5),
                     ("soy small", "soy", 8.0, "j1939", 0.0),
                     ("crop=corn height_cm=20", "corn", 20.0, "j1939", 0.0)}


def test_seed_count_means_one_to_n():
    spec = parse_spec({"campaign": {"seeds": 3}, "fixed": FAST})
    assert [r.config["ecu"]["sim"]["seed"] for r in spec.runs()] == [1, 2, 3]


def test_run_id_is_a_hash_of_the_resolved_config_only():
    a = _spec({"hitch.pid.kp": [1]}).runs()[0]
    b = _spec({"hitch.pid.kp": [1.0]}).runs()[0]       # int and float resolve alike
    c = _spec({"hitch.pid.kp": [1.0]}, seeds=(2,)).runs()[0]
    assert a.run_id == b.run_id == run_id(a.config)
    assert len(a.run_id) == 16 and c.run_id != a.run_id
    assert a.run_id != _spec({"hitch.pid.kp": [1.0]}, fixed={"vision": "render"}).runs()[0].run_id


def test_bad_spec_reports_every_problem_with_field_and_range():
    with pytest.raises(ConfigError) as e:
        parse_spec({"campaign": {"seeds": "x", "bogus": 1}, "fixed": {"realtime": True},
                    "axes": {"speed_kmh": []}, "extra": {}})
    msg = str(e.value)
    for part in ("campaign.seeds", "campaign.bogus: unknown key", "fixed.realtime",
                 "axes.speed_kmh: expected a non-empty list", "extra: unknown table"):
        assert part in msg
    spec = _spec({"speed_kmh": [6, 99]}, fixed={"vision": "lidar", "hitch.pid.kpp": 1})
    with pytest.raises(ConfigError) as e:
        spec.runs()
    msg = str(e.value)
    assert "sim.driver.speed_kmh: expected 0.5..40 km/h, got 99" in msg
    assert "vision: expected render, truth, got 'lidar'" in msg
    assert "hitch.pid.kpp: unknown key" in msg
    with pytest.raises(ConfigError, match="speedy: not an `ecu simulate` option"):
        _spec({"speedy": [1]}).runs()


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_serial_campaign_table_resume_and_failure(tmp_path):
    spec = _spec({"speed_kmh": [6, 10]}, runs=[{"interface": "virtual"}, {"interface": "bogus"}])
    buf = io.StringIO()
    rep = run_campaign(spec, tmp_path, workers=1, stream=buf)
    assert (rep.total, rep.ran, rep.ok, rep.failed, rep.skipped) == (4, 4, 2, 2, 0)
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 4
    header = list(rows[0])
    assert header[:3] == ["run_id", "status", "interface"]
    assert set(TABLE_COLUMNS) <= set(header)
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] == "failed"]
    assert {r["interface"] for r in bad} == {"bogus"} and len(ok) == 2
    assert all("Unknown interface" in r["error"] for r in bad)
    assert all(float(r["lateral_p95_cm"]) > 0 and r["error"] == "" for r in ok)
    store = Store(tmp_path)
    for r in ok:
        summary = json.loads((tmp_path / "runs" / r["run_id"] / "summary.json").read_text())
        assert summary["lateral_p95_cm"] == pytest.approx(float(r["lateral_p95_cm"]))
        assert (tmp_path / "runs" / r["run_id"] / "trial.csv").is_file()
        assert store.done(r["run_id"])
    fail = store.failure(bad[0]["run_id"])
    assert fail["status"] == "failed" and "Traceback" in fail["traceback"]
    assert "ok 2  failed 2" in buf.getvalue()
    # a rerun skips the done runs and tries the failed ones again
    rep2 = run_campaign(spec, tmp_path, workers=1, progress=False)
    assert (rep2.skipped, rep2.ran, rep2.failed) == (2, 2, 2)
    assert _rows(tmp_path / "results.csv")[0]["lateral_p95_cm"] == rows[0]["lateral_p95_cm"]


def test_timeout_is_recorded_and_the_campaign_goes_on(tmp_path):
    spec = _spec({"speed_kmh": [6, 8]})
    rep = run_campaign(spec, tmp_path, workers=1, timeout_s=1e-6, progress=False)
    assert (rep.ran, rep.failed) == (2, 2)
    rows = _rows(tmp_path / "results.csv")
    assert {r["status"] for r in rows} == {"timeout"}
    assert all("exceeded timeout_s" in r["error"] for r in rows)


def test_batches_group_runs_of_one_scene():
    from ecu.campaign.engine import BATCH_MAX, batches, scene_key

    spec = _spec({"speed_kmh": [6, 8, 10, 12, 14, 16], "crop": ["soy", "corn"]},
                 fixed={"vision": "render"}, seeds=(1, 2))
    runs = spec.runs()
    jobs = [(r.run_id, r.config) for r in runs]
    got = batches(jobs, threads=2)
    assert sorted(j for b in got for j, _ in b) == sorted(r.run_id for r in runs)
    assert all(len({scene_key(c) for _, c in b}) == 1 for b in got)   # one scene a batch
    # 4 scenes x 6 runs: a scene's 6 runs in two halves (at most BATCH_MAX = 4 a task), then
    # smaller towards the end (at most runs left / (2 x threads)), the last 2 x threads single
    assert BATCH_MAX == 4
    # (the parts of one scene apart where another scene's batch can go between)
    assert [len(b) for b in got] == [3, 3, 3, 3, 3, 2, 3, 1, 1, 1, 1]
    keys = [scene_key(b[0][1]) for b in got]
    assert [keys[k] == keys[k - 1] for k in range(1, len(keys))] == [False] * 7 + [True] * 3
    assert [len(b) for b in batches(jobs[:8], threads=2)] == [2, 2, 1, 1, 1, 1]
    assert [len(b) for b in batches(jobs, threads=6)] == [2] * 6 + [1] * 12
    truth = [(r.run_id, r.config) for r in _spec({"speed_kmh": [6, 8]}).runs()]
    assert scene_key(truth[0][1]) is None and [len(b) for b in batches(truth, 2)] == [1, 1]


def test_groups_of_different_ground_scenes_alternate():
    from ecu.campaign.engine import ground_key, interleave_ground, scene_key

    spec = _spec({"speed_kmh": [6, 8], "crop": ["soy", "corn"]}, fixed={"vision": "render"},
                 seeds=(1, 2, 3))
    runs = spec.runs()
    got = interleave_ground(runs)
    assert sorted(r.run_id for r in got) == sorted(r.run_id for r in runs)
    # the runs of one scene stay together
    keys = [scene_key(r.config) for r in got]
    assert [k for i, k in enumerate(keys) if i == 0 or k != keys[i - 1]] == \
        list(dict.fromkeys(keys))
    # seed by group: every seed once before any seed again (each one's ground scene is
    # rendered by the worker that starts it, and loaded by the next)
    seeds = [got[i].config["ecu"]["sim"]["seed"] for i in range(0, len(got), 2)]
    assert seeds == [1, 2, 3, 1, 2, 3]
    assert len({ground_key(r.config) for r in runs}) == 3
    assert ground_key(_spec({"speed_kmh": [6]}).runs()[0].config) is None    # truth: no scene


def test_scene_rendered_in_one_process_is_loaded_by_another(tmp_path, monkeypatch):
    """With a shared scene folder, a process that has not rendered a scene loads the one
    another process saved (the same frames), and renders it again only when the renderer's code
    differs or the folder is missing or cannot be written."""
    import ecu.sim.simulator as simulator

    monkeypatch.setattr(simulator, "_GROUND_CACHE", {})
    monkeypatch.setattr(simulator, "SCENE_DIR", None)
    # a folder that does not exist (a worker on another machine): rendered, nothing made
    simulator.set_scene_dir(tmp_path / "elsewhere")
    stats0 = dict(simulator.SCENE_STATS)
    simulator._ground_scene("asphalt", 3, 1.0, (64, 48))
    assert simulator.SCENE_STATS["renders"] - stats0["renders"] == 1
    assert not (tmp_path / "elsewhere").exists()
    simulator._GROUND_CACHE.clear()
    (tmp_path / "scenes").mkdir()
    simulator.set_scene_dir(tmp_path / "scenes")
    stats0 = dict(simulator.SCENE_STATS)
    a = simulator._ground_scene("asphalt", 3, 1.0, (64, 48))
    assert simulator.SCENE_STATS["renders"] - stats0["renders"] == 1
    assert len(list((tmp_path / "scenes").glob("ground-*.pickle"))) == 1
    simulator._GROUND_CACHE.clear()                     # "another process": nothing in memory
    b = simulator._ground_scene("asphalt", 3, 1.0, (64, 48))
    assert b is not a
    assert simulator.SCENE_STATS["renders"] - stats0["renders"] == 1
    assert simulator.SCENE_STATS["loaded"] - stats0["loaded"] == 1
    np.testing.assert_array_equal(a.frame(1.0, 0.2, 0.01, rng=np.random.default_rng(4)),
                                  b.frame(1.0, 0.2, 0.01, rng=np.random.default_rng(4)))
    # other renderer code: not loaded
    simulator._GROUND_CACHE.clear()
    monkeypatch.setattr(simulator, "_renderer_version", lambda: "other code")
    simulator._ground_scene("asphalt", 3, 1.0, (64, 48))
    assert simulator.SCENE_STATS["renders"] - stats0["renders"] == 2
    # a folder that cannot be written (a file is in the way): rendered, nothing breaks
    (tmp_path / "file").write_text("x")
    simulator.set_scene_dir(tmp_path / "file")
    simulator._GROUND_CACHE.clear()
    simulator._ground_scene("asphalt", 3, 1.0, (64, 48))
    assert simulator.SCENE_STATS["renders"] - stats0["renders"] == 3
    simulator.set_scene_dir(None)


def test_progress_bar_counts_and_eta():
    buf = io.StringIO()
    bar = ProgressBar(10, skipped=2, stream=buf, width=10, period_s=0.0)
    assert "ETA ?" in bar.text()
    bar.update(3, 1, 2)
    line = buf.getvalue().strip()
    assert line.startswith("[######    ] 6/10  ok 3  failed 1  running 2  skipped 2  ETA ")
    assert "ETA ?" not in line
    bar.update(7, 1, 0, final=True)
    assert buf.getvalue().splitlines()[-1].endswith("running 0  skipped 2  done in 0s")


def test_analyze_campaign_pivots_and_best_gains(tmp_path):
    spec = _spec({"speed_kmh": [6, 10], "hitch.pid.kp": [0.3, 1.0], "hitch.pid.ki": [0.0, 4.0]},
                 seeds=(1, 2))
    run_campaign(spec, tmp_path, workers=1, progress=False)
    a = analyze_campaign(tmp_path, tmp_path / "plots", "p95")
    rows, _ = load_results(tmp_path)
    assert a.by == ["speed_kmh", "hitch.pid.kp", "hitch.pid.ki"] and len(a.groups) == 8
    g = next(g for g in a.groups if g.key == {"speed_kmh": 6.0, "hitch.pid.kp": 0.3,
                                               "hitch.pid.ki": 4.0})
    x = [r["lateral_p95_cm"] for r in rows if (r["speed_kmh"], r["kp"], r["ki"]) == (6, 0.3, 4)]
    assert g.n == 2 and g.mean["lateral_p95_cm"] == pytest.approx(np.mean(x))
    assert g.std["lateral_p95_cm"] == pytest.approx(np.std(x, ddof=1))
    # the best gain set is the one with the lowest mean p95 over seeds and speeds
    scores: dict[tuple, list[float]] = {}
    for r in rows:
        scores.setdefault((r["kp"], r["ki"], r["kd"]), []).append(r["lateral_p95_cm"])
    want = min(scores, key=lambda k: np.mean(scores[k]))
    best = a.best["pwm"]
    assert (best["kp"], best["ki"], best["kd"]) == want
    assert best["score"] == pytest.approx(np.mean(scores[want]))
    assert a.criterion.startswith("p95: " + CRITERIA["p95"][1])
    assert {p.rsplit("/", 1)[-1] for p in a.plots} == {"p95_vs_speed.png", "gain_heatmap_pwm.png"}
    text = format_campaign(a)
    assert "Best gain set per hitch" in text and "by set speed" in text
    # the CLI writes the same to DIR/analysis.txt
    assert main(["analyze", str(tmp_path), "--criterion", "rmse", "--json"]) == 0
    assert "Best gain set per hitch (rmse" in (tmp_path / "analysis.txt").read_text()


def test_failed_gain_set_is_not_eligible(tmp_path):
    spec = _spec(runs=[{"hitch.pid.kp": 0.5}, {"hitch.pid.kp": 2.0, "interface": "bogus"}])
    run_campaign(spec, tmp_path, workers=1, progress=False)
    a = analyze_campaign(tmp_path)
    ranked = a.ranking["pwm"]
    assert [r["kp"] for r in ranked] == [0.5, 2.0]
    assert ranked[1]["eligible"] is False and math.isnan(ranked[1]["score"])
    assert a.best["pwm"]["kp"] == 0.5


def test_analyze_rejects_a_directory_that_is_no_campaign(tmp_path):
    with pytest.raises(InputError, match="not a campaign directory"):
        load_results(tmp_path)


def test_matrix_spec_is_the_16_cells(tmp_path):
    spec = builtin_spec("matrix")
    spec.seeds = (1, 2, 3, 4, 5)
    spec.fixed.update(FAST)
    runs = spec.runs()
    assert len(runs) == 80 and len({r.run_id for r in runs}) == 80
    cells = {(r.config["ecu"]["sim"]["field"]["crop"],
              r.config["ecu"]["sim"]["field"]["crop_height_cm"],
              r.config["ecu"]["sim"]["driver"]["speed_kmh"]) for r in runs}
    assert cells == {(c, h, v) for c, h in (("soy", 8.0), ("soy", 12.0), ("soy", 20.0),
                                            ("corn", 20.0)) for v in (6.0, 8.0, 10.0, 12.0)}
    with pytest.raises(InputError, match="built-in campaign: expected one of matrix"):
        builtin_spec("nope")


def test_simulate_matrix_runs_as_a_campaign(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["simulate", "--matrix", "--duration", "2", "--vision", "truth", "--workers",
                 "1", "--no-progress", "--out", str(out)]) == 0
    rows = _rows(out / "results.csv")
    assert len(rows) == 16 and {r["status"] for r in rows} == {"ok"}
    assert {(r["cell"], r["speed_kmh"]) for r in rows} == {
        (c, v) for c in ("soy <10", "soy 10-15", "soy >15", "corn >15")
        for v in ("6.0", "8.0", "10.0", "12.0")}
    assert (out / "tables.txt").is_file() and (out / "p95_by_speed.png").is_file()
    assert "16 runs, 0 already done, ran 16" in capsys.readouterr().out
    assert main(["simulate", "--matrix", "--speed-kmh", "6", "--out", str(out)]) == 2
    assert "--matrix: sweeps speed, crop and height itself; got --speed-kmh 6" in \
        capsys.readouterr().err


def test_simulate_matrix_compensates_a_pivot_hitch_as_a_single_run_does(tmp_path, monkeypatch,
                                                                         capsys):
    import ecu.commands.campaign as campaign_cmd

    seen = []

    class Stop(Exception):
        pass

    def execute(args, spec):
        seen.append({r.config["ecu"]["orientation"]["source"] for r in spec.runs()})
        raise Stop

    monkeypatch.setattr(campaign_cmd, "execute", execute)
    for extra, want in ((["--implement", "pivot"], {"row_cameras"}),
                        (["--implement", "pivot", "--orientation", "none"], {"none"}),
                        ([], {"none"})):
        with pytest.raises(Stop):
            main(["simulate", "--matrix", "--vision", "truth", "--out", str(tmp_path / "m"),
                  *extra])
        assert seen.pop() == want
    assert main(["simulate", "--matrix", "--implement", "pivot", "--orientation", "truth",
                 "--out", str(tmp_path / "m")]) == 2
    assert "--orientation truth is for a single run" in capsys.readouterr().err


def test_campaign_cli_set_and_exit_code(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('[campaign]\nseeds = [4]\n[axes]\ninterface = ["virtual", "bogus"]\n')
    rc = main(["campaign", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
               "--set", "duration=2", "--set", "vision=truth", "--no-progress", "--json"])
    assert rc == 1                       # a run failed; the campaign still finished
    rep = json.loads(capsys.readouterr().out)
    assert (rep["total"], rep["ok"], rep["failed"]) == (2, 1, 1)
    rows = _rows(tmp_path / "o" / "results.csv")
    assert {r["seed"] for r in rows} == {"4"} and {r["duration_s"] for r in rows} == {"2.0"}
    assert main(["campaign", "--out", str(tmp_path / "o")]) == 2     # neither spec nor --matrix
    assert "expected a SPEC.toml or --matrix" in capsys.readouterr().err


def test_parquet_table_matches_the_csv(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet", reason="pyarrow not installed: no Parquet")
    spec = _spec({"cell": [{"label": "soy", "crop": "soy", "height_cm": 8}]},
                 runs=[{"interface": "virtual"}, {"interface": "bogus"}])
    rep = run_campaign(spec, tmp_path, workers=1, progress=False)
    assert rep.tables == [str(tmp_path / "results.csv"), str(tmp_path / "results.parquet")]
    table = pq.read_table(tmp_path / "results.parquet").to_pylist()
    rows = _rows(tmp_path / "results.csv")
    assert [r["run_id"] for r in table] == [r["run_id"] for r in rows]
    for got, want in zip(table, rows, strict=True):
        assert got["status"] == want["status"] and got["cell"] == want["cell"] == "soy"
        if want["status"] == "ok":
            assert got["lateral_p95_cm"] == pytest.approx(float(want["lateral_p95_cm"]))
            assert got["seed"] == int(want["seed"]) == 1
        else:
            assert got["lateral_p95_cm"] is None and "bogus" in got["error"]


def test_overhead_report_of_a_serial_campaign(tmp_path):
    """Every run reports where its time went; the campaign sums it per worker."""
    spec = _spec({"speed_kmh": [6, 10]}, runs=[{"interface": "virtual"}, {"interface": "bogus"}])
    rep = run_campaign(spec, tmp_path, workers=1, progress=False)
    o = rep.overhead
    assert (o["threads"], o["runs"]) == (1, 4)          # the failed runs report their time too
    (wid, w), = o["per_worker"].items()                 # all in this process
    assert w["runs"] == 4 and wid.endswith(f":{os.getpid()}")
    assert 0 < o["run_cpu_s"] <= o["run_process_cpu_s"] and o["build_cpu_s"] > 0
    assert o["setup_cpu_s"] >= o["build_cpu_s"] + o["config_cpu_s"]
    assert o["scene_renders"] == 0 and o["scene_cpu_s"] == 0     # truth-based sensors
    assert o["tail_s"] == 0 and 0 < o["utilisation"] <= 1.0
    assert o["children_cpu_s"] == 0 and o["driver_cpu_s"] >= o["run_cpu_s"]
    ok = [r for r in _rows(tmp_path / "results.csv") if r["status"] == "ok"]
    timing = json.loads((tmp_path / "runs" / ok[0]["run_id"] / "summary.json").read_text())[
        "timing"]
    assert timing["worker"] == wid and timing["end"] >= timing["start"]


def test_overhead_explains_the_speedup():
    """speed-up = N x utilisation ratio x per-run wall ratio, exactly, for the same runs."""
    from ecu.campaign.overhead import explain, summarise

    def t(worker, start, wall, cpu):
        return {"worker": worker, "start": start, "end": start + wall, "wall_s": wall,
                "cpu_s": cpu, "process_cpu_s": cpu * 1.1, "build_cpu_s": 0.5}

    kw = dict(t0=0.0, startup_s=0.0, driver_save_cpu_s=0.0)
    ser = summarise([t("a", 2.0 * i, 2.0, 2.0) for i in range(4)], threads=1, elapsed_s=8.0,
                    driver_cpu_s=8.0, children_cpu_s=0.0, **kw)
    par = summarise([t("b", 1.0, 2.2, 2.1), t("b", 3.2, 2.2, 2.1), t("c", 1.0, 2.2, 2.1),
                     t("c", 3.2, 1.8, 1.7)], threads=2, elapsed_s=5.4, driver_cpu_s=0.5,
                    children_cpu_s=9.0, **kw)
    assert par["tail_s"] == pytest.approx(0.4) and par["first_run_start_s"] == 1.0
    assert par["utilisation"] == pytest.approx(8.4 / 10.8)
    assert par["worker_threads_cpu_s"] == pytest.approx(0.8)
    assert {k: w["runs"] for k, w in par["per_worker"].items()} == {"b": 2, "c": 2}
    e = explain(ser, par)
    assert e["speedup"] == pytest.approx(8.0 / 5.4) == pytest.approx(e["predicted"])
    assert e["run_slowdown"] == pytest.approx(2.1 / 2.0)      # mean run wall 2.1 s vs 2.0 s
    assert e["run_cpu_factor"] == pytest.approx(1.0)          # mean run CPU 2.0 s on both
    assert e["loop_cpu_factor"] == pytest.approx(1.0) and e["extra_setup_cpu_s"] == 0
    assert e["utilisation_factor"] == pytest.approx(8.4 / 10.8)
    assert e["fixed_s"] == pytest.approx(5.4 - 8.4 / 2)      # start-up, gaps and the tail
    # the same model for the same number of runs gives the measured speed-up back; for many
    # more runs the fixed part weighs less
    assert explain(ser, par, runs=4)["predicted_for_runs"] == pytest.approx(8.0 / 5.4)
    assert explain(ser, par, runs=400)["predicted_for_runs"] == pytest.approx(
        800.0 / (1.2 + 400 * 2.1 / 2))
    assert e["cpu_total_parallel_s"] == 9.5 and e["cpu_total_serial_s"] == 8.0
    # a worker thread that never got a run idles the whole campaign
    one = summarise([t("b", 0.0, 3.0, 3.0)], threads=2, elapsed_s=3.0, driver_cpu_s=0.1,
                    children_cpu_s=None, **kw)
    assert one["tail_s"] == 3.0 and one["utilisation"] == pytest.approx(0.5)


def test_scene_renders_are_counted_once_per_scene(monkeypatch):
    import ecu.sim.groundscene as groundscene
    import ecu.sim.simulator as simulator

    monkeypatch.setattr(groundscene, "GroundScene", lambda *a: object())
    monkeypatch.setattr(simulator, "_GROUND_CACHE", {})
    before = simulator.SCENE_STATS["renders"]
    a = simulator._ground_scene("asphalt", 1, 0.5, (64, 48))
    assert simulator._ground_scene("asphalt", 1, 0.5, (64, 48)) is a     # from the cache
    simulator._ground_scene("asphalt", 2, 0.5, (64, 48))
    assert simulator.SCENE_STATS["renders"] - before == 2


def test_ctrl_c_swallowed_inside_a_run_still_stops_the_campaign(tmp_path):
    """A Ctrl-C whose KeyboardInterrupt is caught by code below the campaign loop (as Dask's
    client code can) is latched and raised at the loop's next result: the campaign stops with
    the table of what is done instead of running on to the end."""
    import signal

    spec = _spec({"speed_kmh": [6, 7, 8, 9]})
    calls = []

    def fn(config, timeout_s=None):
        calls.append(config["ecu"]["sim"]["driver"]["speed_kmh"])
        if len(calls) == 2:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)         # the handler runs here and raises ...
            except KeyboardInterrupt:
                pass                    # ... and this swallows it
        return failure("failed", "not run (test)")

    # as in a terminal (a CI job in the background may start with SIGINT ignored)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_campaign(spec, tmp_path, workers=1, progress=False, fn=fn)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    finally:
        signal.signal(signal.SIGINT, before)
    assert len(calls) == 2                                  # stopped after the second run
    assert len(_rows(tmp_path / "results.csv")) == 4        # the table was written


def test_a_run_in_a_dask_worker_allocates_frames_as_a_plain_process_does():
    """A Dask nanny starts its workers with MALLOC_TRIM_THRESHOLD_ set, which freezes glibc's
    mmap threshold at 128 kB: every frame-sized array is then a fresh mapping whose pages fault
    in (a 60 s run ~18 % slower).  ``run_safe`` undoes it: after that, allocating and freeing
    1 MB arrays reuses the heap instead of faulting new pages in each time."""
    import subprocess
    import sys

    code = (
        "import resource, numpy as np\n"
        "from ecu.campaign.run import _undo_malloc_trim\n"
        "def faults():\n"
        "    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "    for _ in range(50):\n"
        "        a = np.ones(1_000_000, np.uint8)\n"
        "        del a\n"
        "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0\n"
        "before = faults()\n"
        "changed = _undo_malloc_trim()\n"
        "faults()\n"
        "print(before, changed, faults())\n")
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    before, changed, after = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                            capture_output=True, text=True).stdout.split()
    assert changed == "True"
    assert int(before) > 50 * 100            # ~245 pages of each 1 MB array faulted in
    assert int(after) < int(before) / 10
    env.pop("MALLOC_TRIM_THRESHOLD_")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True,
                         text=True).stdout.split()
    assert out[1] == "False"                 # a plain process: nothing to undo
