"""`ecu analyze TRIAL.csv` and `ecu simulate`'s summary score one trial the same way: one
warm-up definition (:func:`ecu.analysis.scores`), stated in both outputs."""

from __future__ import annotations

import json

import pytest

from ecu.analysis import WARMUP_S
from ecu.cli import main


@pytest.mark.parametrize("duration", [8.0, 4.0])   # 4 s: the short-trial warm-up (30 %)
def test_analyze_of_a_simulated_trial_gives_the_simulators_numbers(tmp_path, capsys, duration):
    csv = tmp_path / "trial.csv"
    assert main(["simulate", "--vision", "truth", "--duration", str(duration), "--seed", "3",
                 "--trial-csv", str(csv), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["analyze", str(csv), "--json"]) == 0
    ana = json.loads(capsys.readouterr().out)["trials"][0]
    expect_warmup = min(WARMUP_S, 0.3 * (duration - 1.0 / 16))
    assert sim["warmup_s"] == pytest.approx(expect_warmup, abs=0.07)
    assert ana["warmup_s"] == pytest.approx(sim["warmup_s"], abs=1e-6)
    assert ana["scored_steps"] == sim["scored_steps"] < sim["steps"]
    # the CSV keeps 5 significant digits: equal to that
    for a, s in (("rmse_cm", "lateral_rmse_cm"), ("p95_cm", "lateral_p95_cm"),
                 ("max_cm", "lateral_max_cm"), ("row_valid_pct", "row_valid_pct"),
                 ("speed_vs_true_p95_mps", "speed_p95_mps"),
                 ("speed_vs_true_rmse_mps", "speed_rmse_mps"),
                 ("speed_valid_pct", "speed_valid_pct")):
        assert ana[a] == pytest.approx(sim[s], rel=1e-3, abs=1e-4), (a, ana[a], sim[s])


def test_both_outputs_state_the_warm_up(tmp_path, capsys):
    csv = tmp_path / "run1.csv"
    assert main(["simulate", "--vision", "truth", "--duration", "8", "--trial-csv",
                 str(csv)]) == 0
    sim_text = capsys.readouterr().out
    assert main(["analyze", str(csv)]) == 0
    ana_text = capsys.readouterr().out
    assert "scored after a 2.0 s warm-up" in sim_text
    assert "scored after a 2.0 s warm-up" in ana_text
    rmse_sim = sim_text.split("RMSE ")[1].split(" cm")[0]
    row = next(line for line in ana_text.splitlines() if line.startswith("run1 "))
    assert row.split()[5] == rmse_sim            # the same RMSE printed by both
