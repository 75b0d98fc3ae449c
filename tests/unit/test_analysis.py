"""Trial metrics, grouping, speed bins, Savitzky-Golay reference, CSV round trip and plots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.analysis import (TRIAL_COLUMNS, analyze, format_report, group_stats, load_trial,
                          p95_abs, plot, reference_speed, rmse, speed_bins, write_trial)
from ecu.cli import main
from ecu.errors import InputError


def _rows(n=160, err_cm=1.0, speed=1.67, crop="soy", stage="<10", kmh=6.0, gnss_noise=0.0,
          seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        yield {"t_s": i / 16, "true_error_cm": err_cm * math.sin(i / 5.0),
               "est_offset_cm": "" if i % 10 == 0 else err_cm, "est_valid": int(i % 10 != 0),
               "command": 4.05, "command_unit": "V", "true_speed_mps": speed,
               "optical_speed_mps": speed + 0.01, "gnss_speed_mps": speed + gnss_noise *
               rng.normal(), "crop": crop, "crop_stage": stage, "set_speed_kmh": kmh,
               "hitch": "pwm"}


def test_rmse_and_p95_against_numpy():
    x = np.array([1.0, -2.0, 3.0, math.nan, -4.0])
    assert rmse(x) == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4))
    assert p95_abs(x) == pytest.approx(np.percentile([1, 2, 3, 4], 95))
    assert math.isnan(rmse(np.array([math.nan])))


def test_csv_round_trip_and_stats(tmp_path):
    p = tmp_path / "t1.csv"
    assert write_trial(p, _rows()) == 160
    header = p.read_text().splitlines()[0].split(",")
    assert tuple(header) == TRIAL_COLUMNS
    t = load_trial(p)
    assert t.crop == "soy" and t.crop_stage == "<10" and t.set_speed_kmh == 6.0
    assert np.isnan(t.est_offset_cm[0]) and t.est_offset_cm[1] == 1.0
    rep = analyze([t])
    s = rep.trials[0]
    after = t.t_s >= 2.0            # 10 s at 16 Hz: scored after the 2 s warm-up (row 32 on)
    assert s.warmup_s == 2.0 and s.scored_steps == 128 == after.sum()
    assert s.rmse_cm == pytest.approx(rmse(t.true_error_cm[after]))
    assert s.row_valid_pct == pytest.approx(100.0 * 116 / 128)   # rows 40, 50 .. 150 invalid
    assert s.speed_p95_mps == pytest.approx(0.01, abs=1e-3)
    assert "soy" in format_report(rep)


def test_grouping_pools_trials_by_crop_stage_and_speed(tmp_path):
    trials = []
    for i, (crop, stage, kmh, err) in enumerate([("soy", "<10", 6, 1), ("soy", "<10", 6, 3),
                                                 ("soy", "<10", 12, 2), ("corn", ">15", 6, 4)]):
        p = tmp_path / f"t{i}.csv"
        write_trial(p, _rows(err_cm=err, crop=crop, stage=stage, kmh=kmh))
        trials.append(load_trial(p))
    g = group_stats(trials)
    keys = [(x.crop, x.crop_stage, x.set_speed_kmh, x.trials) for x in g]
    assert keys == [("corn", ">15", 6.0, 1), ("soy", "<10", 6.0, 2), ("soy", "<10", 12.0, 1)]
    pooled = np.concatenate([trials[0].true_error_cm[32:], trials[1].true_error_cm[32:]])
    assert g[1].p95_cm == pytest.approx(p95_abs(pooled))


def test_savgol_reference_smooths_gnss_noise(tmp_path):
    p = tmp_path / "n.csv"
    write_trial(p, _rows(n=400, gnss_noise=0.05, seed=2))
    t = load_trial(p)
    ref = reference_speed(t)
    assert np.std(ref - 1.67) < 0.5 * np.std(t.gnss_speed_mps - 1.67)


def test_speed_bins_are_one_mps_wide(tmp_path):
    trials = []
    for i, v in enumerate((1.5, 2.5, 2.7)):
        p = tmp_path / f"s{i}.csv"
        write_trial(p, _rows(speed=v))
        trials.append(load_trial(p))
    bins = speed_bins(trials)
    assert [(b.lo_mps, b.n) for b in bins] == [(1.0, 128), (2.0, 256)]   # after the warm-up
    assert bins[1].bias_mps == pytest.approx(0.01, abs=1e-3)


def test_bad_trial_files_are_clear_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a trial CSV"):
        load_trial(p)
    p.write_text("t_s,true_error_cm\n0,zz\n")
    with pytest.raises(InputError, match=r"bad.csv:2: true_error_cm: expected a number"):
        load_trial(p)
    with pytest.raises(InputError, match="cannot read trial"):
        load_trial(tmp_path / "missing.csv")


def test_plots_are_png(tmp_path):
    p = tmp_path / "t.csv"
    write_trial(p, _rows())
    t = load_trial(p)
    paths = plot([t], analyze([t]), tmp_path / "plots")
    assert {x.name for x in paths} == {"lateral_error.png", "error_histogram.png",
                                       "p95_by_speed.png"}
    for x in paths:
        assert x.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyze_command(tmp_path, capsys):
    p = tmp_path / "t.csv"
    write_trial(p, _rows())
    assert main(["analyze", str(p), "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["trials"][0]["crop"] == "soy"
    assert main(["analyze", str(tmp_path / "nope.csv")]) == 2


def test_thesis_comparison_pools_stages_after_the_warm_up_beside_table_3_2():
    from ecu.analysis import (THESIS_TABLE_3_2, Trial, format_thesis_comparison, p95_abs, rmse,
                              thesis_comparison)

    def trial(crop, stage, speed, est, true):
        t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 4.0, 6.0, 8.0])    # 8 s: a 2 s warm-up
        z = np.zeros(len(est))
        return Trial(f"{crop}{stage}{speed}", t, np.array(true, float), np.array(est, float),
                     z, z, z, z, crop=crop, crop_stage=stage, set_speed_kmh=speed)

    # the first 4 samples (t < 2 s) are the warm-up: huge values there must not count
    a = trial("soy", "<10", 6, [50, 50, 50, 50, 1, -2, np.nan, 3], [9, 9, 9, 9, 1, 1, -1, 1])
    b = trial("soy", "<10", 12, [50, 50, 50, 50, 4, -1, 2, 2], [9, 9, 9, 9, 2, 2, 2, -2])
    c = trial("corn", ">15", 6, [0, 0, 0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 1, 1, 1, 1])
    rows = thesis_comparison([c, a, b], "rods")
    assert [(r.crop, r.crop_stage, r.trials) for r in rows] == [("soy", "<10", 2),
                                                               ("corn", ">15", 1)]
    est = np.array([1, -2, np.nan, 3, 4, -1, 2, 2])
    assert rows[0].est_p95_cm == pytest.approx(p95_abs(est))
    assert rows[0].est_rmse_cm == pytest.approx(rmse(est))
    assert rows[0].true_rmse_cm == pytest.approx(rmse(np.array([1, 1, -1, 1, 2, 2, 2, -2])))
    assert (rows[0].thesis_rmse_cm, rows[0].thesis_p95_cm) == THESIS_TABLE_3_2[("soy", "<10")]["rods"]
    text = format_thesis_comparison(rows)
    assert "Table 3.2 (rods" in text and "6.80" in text and "4.13" in text
