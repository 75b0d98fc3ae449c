"""Acceptance: the default method's 95th percentile error <= 0.05 m/s over 1-5 m/s on all six
rendered surfaces (yaw, bounce, blur, exposure changes, noise and implement parts on), fixed seed.
Uses the smaller 1024-texel texture period to keep the test fast; `ecu evaluate speed` runs the
full-size version."""

from __future__ import annotations

import pytest

from ecu.commands.evaluate import evaluate_speed, format_table


@pytest.fixture(scope="module")
def result():
    return evaluate_speed(["default"], frames=40, seed=1, texture_px=1024)


def test_default_meets_the_accuracy_target_on_every_surface(result):
    r = result["results"]["default"]
    assert r["total"]["p95_mps"] <= 0.05, format_table(result)
    for surface, p95 in r["p95_by_surface_mps"].items():
        assert p95 <= 0.05, f"{surface}: {p95:.3f} m/s\n" + format_table(result)
    for b in ("1-2", "2-3", "3-4", "4-5"):
        assert r[b]["n"] > 0
    assert r["invalid"] <= 0.02 * r["frames"]


def test_table_lists_bins_and_rate(result):
    text = format_table(result)
    assert "1-2 p95/rmse" in text and "4-5 p95/rmse" in text and "default" in text
