"""Closed loop: bus-off on the J1939 / CANopen hitch paths and a serial unplug on the PWM path
freeze the PID and hold neutral while the transport is down; the trial log shows no command
that did not go out; after the fault the command resumes from where it was (issue 13)."""

from __future__ import annotations

import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Fault, Simulation


@pytest.mark.parametrize("output,kind", [("j1939", "bus_off"), ("canopen", "bus_off"),
                                         ("pwm", "serial_unplug")])
def test_transport_fault_holds_neutral_and_resumes_bumplessly(output, kind):
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=output))
    r = Simulation(SimConfig().replace(duration_s=18.0), cfg, vision="truth",
                   faults=(Fault(kind, 8.0, 11.0),)).run()
    t = np.array([x["t_s"] for x in r.trial])
    err = np.abs([x["true_error_cm"] for x in r.trial])
    cmd = np.array([np.nan if x["command"] is None else x["command"] for x in r.trial])
    during = (t >= 8.2) & (t < 11.0)
    assert np.isnan(cmd[during]).all()          # nothing recorded that was not sent
    before = cmd[(t >= 4.0) & (t < 8.0)]
    after = cmd[(t >= 13.0)]
    assert np.isfinite(after).all()
    # the command after the fault is in the range it had before (no wind-up)
    span = np.nanmax(np.abs(before - np.nanmean(before)))
    assert np.nanmax(np.abs(after - np.nanmean(before))) <= 2.0 * span + 0.5
    assert err[t >= 13.0].max() <= max(1.5, 1.5 * err[(t >= 4.0) & (t < 8.0)].max())
