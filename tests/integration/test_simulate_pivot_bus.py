"""`ecu simulate --implement pivot --orientation bus`: the simulated pivot hitch carries a hitch
angle sensor on the bus; the ECU compensates with its angle, degrades while the sensor is
stopped and recovers by itself."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from ecu.cli import main
from ecu.config import EcuConfig
from ecu.errors import InputError
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Fault, Simulation

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")

STOP = (2.0, 2.6)      # the sensor stops broadcasting (simulated s)


def _num(v: str) -> float:
    return float(v) if v not in ("", None) else float("nan")


def test_pivot_run_compensates_with_the_bus_angle_degrades_and_recovers(tmp_path, capsys):
    trial = tmp_path / "trial.csv"
    assert main(["simulate", "--implement", "pivot", "--orientation", "bus", "--duration", "4",
                 "--seed", "2", "--json", "--trial-csv", str(trial),
                 "--fault", f"angle_sensor_stopped:{STOP[0]}:{STOP[1]}"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader(trial.open()))
    t = np.array([_num(r["t_s"]) for r in rows])
    true = np.array([_num(r["true_yaw_deg"]) for r in rows])
    est = np.array([_num(r["est_yaw_deg"]) for r in rows])
    corr = np.array([_num(r["yaw_correction_cm"]) for r in rows])
    valid_row = np.array([r["est_valid"] == "1" for r in rows])
    imp, cfg = SimConfig().implement, EcuConfig().orientation
    # the angle is used once the sensor and the ECU have claimed their addresses
    before = (t >= 1.0) & (t < STOP[0])
    after = (t >= STOP[1] + 0.2)
    for part in (before, after):
        assert np.isfinite(est[part]).all()
        assert np.isfinite(corr[part & valid_row]).all() and (corr[part & valid_row] != 0).any()
    assert np.max(np.abs(true[before | after])) > 0.5         # the pivot does turn
    # what the ECU used is the sensor's reading (the truth + zero error + noise) at the
    # capture time of the row frames it compensated: at most a frame period and two physics
    # steps before the step the log's true yaw is from (the cylinder swings at most
    # pivot_rate_deg_s)
    sim = SimConfig()
    lag_deg = imp.pivot_rate_deg_s * (1.0 / sim.row_fps + 2.0 / sim.physics_hz)
    err = est[before | after] - true[before | after] - imp.angle_sensor_offset_deg
    assert np.max(np.abs(err)) <= lag_deg + 5 * imp.angle_sensor_noise_deg + 0.001
    # stopped: no angle once the last one is older than bus_timeout_s (a control step later)
    gone = (t > STOP[0] + cfg.bus_timeout_s + 1 / 16) & (t < STOP[1])
    assert gone.sum() >= 5 and np.isnan(est[gone]).all() and np.isnan(corr[gone]).all()
    ev = [(e["t_s"], e["state"], e["reason"]) for e in out["health_events"]
          if e["component"] == "orientation"]
    down = [e for e in ev if STOP[0] < e[0] < STOP[1]]
    assert down and down[0][1] == "degraded" and "stale" in down[0][2]
    assert any(s == "ok" and STOP[1] <= t_ < STOP[1] + 0.2 for t_, s, _ in ev)
    assert out["runtime"]["hitch_angle"]["received"] > 100
    assert out["bus"]["per_message"]["HitchAngle"] == out["runtime"]["hitch_angle"]["received"]


def test_angle_sensor_faults_need_the_bus_source():
    sim = SimConfig(duration_s=1.0)
    sim = sim.replace(implement=sim.implement.replace(hitch="pivot"))
    cfg = EcuConfig()
    cfg = cfg.replace(orientation=cfg.orientation.replace(source="row_cameras"))
    with pytest.raises(InputError, match="angle_sensor_stopped: .* orientation.source bus"):
        Simulation(sim, cfg, faults=(Fault("angle_sensor_stopped", 0.5, 0.8),))
