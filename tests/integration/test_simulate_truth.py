"""`ecu simulate --vision truth`: the real runtime, PID, hitch and bus with truth-based sensor
models (no rendering, no image processing), closed loop."""

from __future__ import annotations

import pytest

from ecu.errors import InputError
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Simulation


@pytest.mark.parametrize("hitch", ["pwm", "j1939", "canopen"])
def test_truth_mode_guides_the_toolbar_and_broadcasts_speed_without_rendering(hitch):
    from ecu.config import EcuConfig

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=hitch))
    s = Simulation(SimConfig().replace(duration_s=8.0), cfg, vision="truth")
    r = s.run()
    assert s.row_left is None and s.ground_scene is None      # no scene was built
    assert r.row_valid_pct > 95.0
    assert r.lateral_p95_cm < 3.0                             # the loop closes through the hitch
    assert r.speed_p95_mps is not None and r.speed_p95_mps < 0.03
    counts = r.bus.get("counts") or r.bus.get("per_pgn") or {}
    text = repr(r.bus)
    assert "GroundBasedSpeedAndDistance" in text, counts


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_j1939_loop_is_stable_across_seeds(seed):
    """Regression: at 1 %/unit (1.5 x the analog path's gain) the J1939 loop rate-saturated the
    22 deg/s cylinder and grew into a +-20 cm oscillation on seeds 1 and 2 (truth mode)."""
    from ecu.config import EcuConfig

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="j1939"))
    r = Simulation(SimConfig().replace(duration_s=30.0, seed=seed), cfg, vision="truth").run()
    assert r.lateral_p95_cm < 2.5, r.lateral_p95_cm
    late = [abs(row["true_error_cm"]) for row in r.trial if row["t_s"] >= 20.0]
    assert max(late) < 4.0                    # no oscillation building up late in the run


def test_j1939_at_two_percent_per_unit_oscillates():
    """The failure the default gain avoids (shows the test above can fail).  Since the PID is
    frozen while the output is held at neutral (no wind-up before the address claim, issue 13)
    1 %/unit no longer gets the start-up kick that made seed 2 oscillate; 2 %/unit does."""
    from ecu.config import EcuConfig

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="j1939", j1939_percent_per_unit=2.0))
    r = Simulation(SimConfig().replace(duration_s=30.0, seed=2), cfg, vision="truth").run()
    assert r.lateral_p95_cm > 5.0


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_canopen_loop_is_stable_across_seeds(seed):
    """The CANopen valve in axis position control with the rig's 22 deg/s cylinder (before,
    the emulated actual value slewed at 300 deg/s and hid the rate limit) at the analog
    path's gain (hitch.canopen_percent_per_unit 0.67): no growing oscillation (truth mode)."""
    from ecu.config import EcuConfig

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="canopen"))
    r = Simulation(SimConfig().replace(duration_s=30.0, seed=seed), cfg, vision="truth").run()
    assert r.lateral_p95_cm < 2.5, r.lateral_p95_cm
    late = [abs(row["true_error_cm"]) for row in r.trial if row["t_s"] >= 20.0]
    assert max(late) < 4.0                    # no oscillation building up late in the run


def test_canopen_at_two_percent_per_unit_oscillates():
    """The failure the default gain avoids with the rate-limited cylinder (the test above can
    fail).  2 %/unit: with the PID frozen while the output is at neutral (no start-up wind-up,
    issue 13) 1 %/unit no longer oscillates on seed 2."""
    from ecu.config import EcuConfig

    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="canopen", canopen_percent_per_unit=2.0))
    r = Simulation(SimConfig().replace(duration_s=30.0, seed=2), cfg, vision="truth").run()
    assert r.lateral_p95_cm > 5.0


def test_unknown_vision_mode_is_rejected():
    with pytest.raises(InputError, match="vision: expected one of render, truth, got 'x'"):
        Simulation(SimConfig(), vision="x")


def test_truth_models_follow_their_truth():
    from ecu.sim.sensors import TruthGroundTracker, TruthRowDetector

    now = [0.0]
    det = TruthRowDetector(lambda t: 2.0 * t, lambda: now[0])
    img = object()
    assert not det.estimate(None, None).valid
    now[0] = 1.5
    both = det.estimate(img, img)
    assert both.valid and both.offset_cm == pytest.approx(3.0) and both.case.value == "mean"
    left = det.estimate(img, None)
    assert left.right_offset_cm is None and left.case.value == "left_only"
    tr = TruthGroundTracker(lambda t: -1.0 - t)
    s = tr.update(img, 0.5)
    assert s.valid and s.speed_mps == pytest.approx(1.5)


def test_simulated_operator_sets_the_crop_unless_the_config_does():
    """The simulator configures the ECU for the field's crop (rows.crop), as an operator
    would; an explicit rows.crop in the ECU config is kept."""
    from ecu.config import EcuConfig

    sim = SimConfig()
    corn = sim.replace(field=sim.field.replace(crop="corn"))
    assert Simulation(corn, vision="truth").ecu_cfg.rows.crop == "corn"
    assert Simulation(sim, vision="truth").ecu_cfg.rows.crop == "soy"
    cfg = EcuConfig()
    cfg = cfg.replace(rows=cfg.rows.replace(crop="soy"))
    assert Simulation(corn, cfg, vision="truth").ecu_cfg.rows.crop == "soy"
