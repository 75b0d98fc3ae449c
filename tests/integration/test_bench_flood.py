"""`ecu bench isobus --flood MIX` runs and reports the issue-13 fields (the figures themselves
are benchmark output, not asserted here: no wall-clock asserts in tests)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ecu.isobus.node import ANSWER_BURST, ANSWER_RATE_HZ


@pytest.mark.parametrize("mix", ["requests", "claims"])
def test_flood_bench_reports_the_fields_and_answers_a_storm_without_a_flood(mix):
    out = subprocess.run([sys.executable, "-m", "ecu", "bench", "isobus", "--flood", mix,
                          "--duration", "1", "--json"], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    r = json.loads(out)
    assert set(r["gbsd_period_ms"]) >= {"p50", "p99", "max"}
    assert r["control_rate_ratio"] > 0 and r["cpu_pct"] > 0
    f = r["flooded"]
    assert f["flood"]["frames"] > 100 and f["rx_frames"] > 100
    assert f["address_at_end"] == 128            # hostile claims never take our address
    if mix == "requests":
        assert f["requests_answered"] <= 2 * ANSWER_BURST + ANSWER_RATE_HZ * f["wall_s"] + 2
        assert f["requests_coalesced"] > 0


def test_flood_bench_rejects_an_unknown_mix():
    p = subprocess.run([sys.executable, "-m", "ecu", "bench", "isobus", "--flood", "nope"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "claims" in p.stderr
