"""`ecu speed` on an image-sequence video, `ecu evaluate speed` quick mode, `ecu bench speed`."""

from __future__ import annotations

import csv
import json
import math

import cv2
import pytest

from ecu.cli import main
from ecu.commands.speed import COLUMNS
from ecu.sim.groundscene import Profile, ground_sequence


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    d = tmp_path_factory.mktemp("vid")
    truth = []
    for f, g in ground_sequence("pasture", Profile(2.0, 6.0, 0.25), 25.0, 4, n_frames=10,
                                texture_px=1024):
        cv2.imwrite(str(d / f"img_{g.frame:03d}.png"), f)
        truth.append(g)
    return str(d / "img_%03d.png"), truth


@pytest.mark.parametrize("method", ["default", "clorb"])
def test_speed_csv(video, tmp_path, method, capsys):
    pattern, truth = video
    out = tmp_path / "s.csv"
    assert main(["speed", pattern, "--fps", "25", "--mm-per-px", "1.0", "--csv", str(out),
                 "--method", method, "--match", "ratio"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == 10
    assert rows[0]["valid"] == "0" and rows[0]["speed_mps"] == "nan"
    good = [(r, g) for r, g in zip(rows[1:], truth[1:]) if r["valid"] == "1"]
    assert len(good) >= 8
    tol = 0.05 if method == "default" else 0.2
    errs = sorted(abs(float(r["raw_speed_mps"]) - g.speed_mps) for r, g in good)
    assert errs[len(errs) // 2] < tol
    assert "10 frames" in capsys.readouterr().out


def test_speed_errors_exit_2(tmp_path, capsys):
    assert main(["speed", str(tmp_path / "none_%03d.png"), "--csv", str(tmp_path / "o.csv")]) == 2
    assert "none_%03d.png: cannot open video" in capsys.readouterr().err
    assert main(["speed", "x.avi", "--csv", str(tmp_path / "o.csv"), "--fps", "0"]) == 2
    assert "argument --fps: expected a number 1..1000 Hz, got 0" in capsys.readouterr().err
    assert main(["speed", "x.avi", "--csv", str(tmp_path / "o.csv"), "--fps", "5000"]) == 2
    assert "argument --fps: expected a number 1..1000 Hz, got 5000" in capsys.readouterr().err


def test_evaluate_quick_json(capsys, monkeypatch):
    import ecu.commands.evaluate as ev

    calls = {}
    real = ev.evaluate_speed

    def small(methods, frames, seed, fps, conditions, progress):
        calls["methods"] = methods
        calls["conditions"] = conditions
        return real(["default", "phase"], frames=8, seed=seed, fps=fps,
                    surfaces=("gravel",), texture_px=1024, progress=progress)

    monkeypatch.setattr(ev, "evaluate_speed", small)
    assert main(["evaluate", "speed", "--quick", "--json"]) == 0
    out, err = capsys.readouterr()
    res = json.loads(out)                       # stdout: the JSON alone
    # progress on stderr: a frame a step (4 segments of 2 frames after 1 s of lead-in each)
    assert "evaluate speed: [####################] 108/108  flat / gravel  done in " in err
    assert "sift" not in calls["methods"] and "clorb" in calls["methods"]
    assert calls["conditions"] == ("flat",)
    r = res["results"]["default"]
    assert r["frames"] > 0 and math.isfinite(r["total"]["p95_mps"]) and r["fps"] > 0


def test_evaluate_per_condition_reports_standstill_and_reverse():
    import numpy as np

    from ecu.commands.evaluate import evaluate_speed, format_table, reverse_delays

    res = evaluate_speed(["default"], frames=8, surfaces=("gravel",), texture_px=1024,
                         size=(320, 240), conditions=("reverse",))
    c = res["conditions"]["reverse"]
    assert c["bins"][0] == "0-1"
    r = c["results"]["default"]
    assert r["reverse_segments"] == 2 and r["reverse_detected"] == 2
    assert r["standstill_p99_mps"] <= 0.02 and r["valid_fraction"] == 1.0
    text = format_table(res)
    assert "condition: reverse" in text and "0-1 p95/rmse" in text and " 2/2" in text
    t = np.arange(8) * 0.1
    truth = np.array([0, 1, 1, 1, 0, 1, 1, 0], bool)
    est = np.array([0, 0, 0, 1, 0, 0, 0, 0], bool)
    assert reverse_delays(t, truth, est, np.ones(8, bool)) == [pytest.approx(0.2), math.inf]
