"""examples/pivot-hitch.toml, the pivot hitch's profile: it loads, simulates a pivot hitch with
the orientation compensation on, and its true integral (hitch.pid.ki_hold) holds the hitch
angle a tractor off the row line needs with less standing error than the thesis's window."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ecu.config import EcuConfig, load_config
from ecu.sim.simulator import Simulation

PROFILE = Path(__file__).resolve().parents[2] / "examples" / "pivot-hitch.toml"

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


def test_profile_is_a_pivot_hitch_with_compensation_and_a_true_integral():
    cfg = load_config(PROFILE)
    assert cfg.orientation.source == "row_cameras"
    assert cfg.sim.implement.hitch == "pivot"
    assert cfg.hitch.pid.ki_hold > 0
    # the profile stays inside what the shipped limits allow
    assert cfg.hitch.pid.output_limit == EcuConfig().hitch.pid.output_limit


def _standing_error_cm(cfg: EcuConfig, seed: int) -> float:
    """RMS of the 2 s means of the tool-bar's error (the part that stands), 9 km/h, a driver
    who holds his line but for corrections of ~12 cm every ~10 s (the tool-bar must then hold
    a hitch angle to stay on the row), truth-based sensors."""
    sim = cfg.sim.replace(duration_s=40.0, seed=seed,
                          implement=cfg.sim.implement.replace(hitch="pivot"),
                          driver=cfg.sim.driver.replace(wander_cm=0.0, correction_per_min=6.0,
                                                        correction_cm=12.0, speed_kmh=9.0))
    r = Simulation(sim, cfg, vision="truth").run()
    t = np.array([x["t_s"] for x in r.trial])
    e = np.array([x["true_error_cm"] for x in r.trial])[t > 2.0]
    k = int(round(2.0 * cfg.hitch.pid.rate_hz))
    means = e[: e.size // k * k].reshape(-1, k).mean(axis=1)
    return float(np.sqrt(np.mean(means ** 2)))


@pytest.mark.parametrize("seed", [1, 2])
def test_profile_holds_the_hitch_angle_with_less_standing_error(seed):
    thesis = _standing_error_cm(EcuConfig(), seed)
    profile = _standing_error_cm(load_config(PROFILE), seed)
    assert profile < 0.85 * thesis, (profile, thesis)


def test_simulating_a_pivot_on_the_thesis_gains_points_to_the_profile(capsys):
    from ecu.cli import main

    base = ["simulate", "--vision", "truth", "--duration", "1", "--json", "--no-progress"]
    assert main(base + ["--implement", "pivot"]) == 0
    assert "examples/pivot-hitch.toml is the pivot hitch's profile" in capsys.readouterr().err
    assert main(base + ["--config", str(PROFILE)]) == 0
    assert "pivot-hitch.toml" not in capsys.readouterr().err
    assert main(base + ["--implement", "stabilizer"]) == 0
    assert "pivot-hitch.toml" not in capsys.readouterr().err
