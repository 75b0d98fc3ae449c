"""``ecu bench simulate``: the scene set-up it times apart is the run's own scenes."""

from __future__ import annotations

import json

from ecu.cli import main


def test_bench_simulate_times_the_run_apart_from_the_scenes_it_uses(capsys):
    assert main(["bench", "simulate", "--json", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    r = json.loads(out)
    assert r["field_s"] == 2.0
    assert r["scene_setup_s"] > 0 and r["loop_wall_s"] > 0
    # the set-up rendered the fields the simulation then found in the cache
    assert r["scene_renders_in_loop"] == 0
    assert r["lateral_p95_cm"] == r["lateral_p95_cm"]   # a number, not NaN
