"""Pivot hitch in the simulator: the row frames turn with the tool-bar about the hitch pivot, the trial
log carries the true and estimated yaw, and stabilizer runs are not touched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.errors import InputError
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Simulation
from ecu.vision.config import OrientationConfig
from ecu.vision.orientation import MotionOrientation, false_lateral_cm

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


def _sim(hitch: str, source: str = "none", duration: float = 3.0) -> Simulation:
    sim = SimConfig(duration_s=duration, seed=2)
    sim = sim.replace(implement=sim.implement.replace(hitch=hitch))
    cfg = EcuConfig()
    cfg = cfg.replace(orientation=cfg.orientation.replace(source=source))
    return Simulation(sim, cfg)


def test_pivot_row_frames_turn_with_the_tool_bar_about_the_pin():
    s = _sim("pivot")
    s._build()
    try:
        imp = s.rig.implement.state
        imp.yaw_rad = math.radians(7.0)
        cam = s.ecu_cfg.rows.left
        # the tool-bar from the (wandering) row line, the view moved by the bounce, and the
        # camera's sideways move about the pivot
        base = s._row_lateral_cm() + s.disturb.view_cm(s.t)
        want = base + false_lateral_cm(
            imp.yaw_rad, cam.pivot_lateral_cm, cam.pivot_forward_cm,
            -100.0 * s.sim.implement.pivot_distance_m)
        assert s._camera_lateral_cm("left") == pytest.approx(want)
        assert abs(want - base) > 5.0     # 50 cm arm x sin 7 deg
        est = MotionOrientation(OrientationConfig())
        for i in range(6):                      # the camera moves straight along the rows
            imp.x_m = 1.0 + 0.07 * i
            s._render_rows(0.04 * i, 1.75)
            for fr in s.cams["left"].grab(0.0):
                out = est.update(fr.image, fr.t_s)
        assert out.valid and out.theta_deg == pytest.approx(7.0, abs=0.3)
    finally:
        s._teardown()


def test_pivot_trial_logs_true_and_estimated_yaw():
    r = _sim("pivot", "row_cameras", duration=4.0).run()
    rows = [x for x in r.trial if x["t_s"] >= 1.0]
    true = np.array([x["true_yaw_deg"] for x in rows])
    est = np.array([np.nan if x["est_yaw_deg"] is None else x["est_yaw_deg"] for x in rows])
    assert np.max(np.abs(true)) > 0.3                      # the pivot tool-bar does turn
    assert np.isfinite(est).mean() > 0.9
    ok = np.isfinite(est)
    assert np.median(np.abs(est[ok] - true[ok])) < 1.0
    assert any(x["yaw_correction_cm"] for x in rows)
    assert "orientation" in {e["component"] for e in r.health_events}


def test_stabilizer_runs_have_no_orientation():
    s = _sim("stabilizer", duration=2.0)
    r = s.run()
    assert s.ecu.orientation is None and s.ecu.detector.correct is None
    assert all(x["true_yaw_deg"] == 0.0 and x["est_yaw_deg"] is None for x in r.trial)


def test_truth_orientation_feeds_the_true_yaw_to_the_compensation():
    # sim only: the ceiling of the compensation; it needs a compensation to feed
    sim = SimConfig(duration_s=2.0, seed=2)
    sim = sim.replace(implement=sim.implement.replace(hitch="pivot"))
    cfg = EcuConfig()
    with pytest.raises(InputError, match="orientation.source row_cameras"):
        Simulation(sim, cfg, orientation_truth=True)
    cfg = cfg.replace(orientation=cfg.orientation.replace(source="row_cameras"))
    r = Simulation(sim, cfg, orientation_truth=True).run()
    rows = [x for x in r.trial if x["t_s"] >= 0.5]
    assert max(abs(x["true_yaw_deg"]) for x in rows) > 0.1
    # the yaw the frames were taken at (tests/unit/test_orientation.py checks it exactly): the
    # yaw of the step within what the hitch swings in a frame's age (2 control periods + 0.1 s)
    swing = sim.implement.pivot_rate_deg_s * (2 / cfg.hitch.pid.rate_hz + 0.1)
    diff = [abs(x["est_yaw_deg"] - x["true_yaw_deg"]) for x in rows]
    assert max(diff) <= swing and sum(diff) / len(diff) < 0.2
    assert any(x["yaw_correction_cm"] for x in rows)
