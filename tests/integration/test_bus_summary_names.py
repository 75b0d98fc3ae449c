"""The simulator's bus summary names every message the DBCs name (issue 13: no bare PGNs like
61184 or -1 for the CANopen frames)."""

from __future__ import annotations

import re

import pytest

from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Simulation


@pytest.mark.parametrize("output,expect", [("j1939", "HitchCommand"),
                                           ("canopen", "CANopen (11-bit)")])
def test_bus_summary_names_the_messages(output, expect):
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output=output))
    r = Simulation(SimConfig().replace(duration_s=2.0), cfg, vision="truth").run()
    names = list(r.bus["per_message"])
    assert expect in names
    assert not [n for n in names if re.fullmatch(r"-?\d+", n)], names
