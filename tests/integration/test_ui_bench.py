"""`ecu bench ui --json` runs and reports what the issue asks for (numbers are not judged here:
speed is measured by the benchmark, never asserted by a test)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_ui_reports_with_and_without_clients():
    out = subprocess.run([sys.executable, "-m", "ecu.cli", "bench", "ui", "--json",
                          "--segment-s", "1.5", "--pairs", "1"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    res = json.loads(out)
    for mode in ("without_clients", "with_clients"):
        r = res[mode]
        assert {"p50_ms", "p99_ms", "steps_per_s"} <= set(r)
        assert r["n"] > 0 and r["p50_ms"] > 0 and r["p99_ms"] >= r["p50_ms"]
        assert r["steps_per_s"] > 0
    w = res["with_clients"]
    assert w["clients"] == 2
    assert w["per_client_states_per_s"] > 0 and w["per_client_views_per_s"] > 0
    assert set(res["ratio"]) == {"p50_ms", "p99_ms", "steps_per_s", "control_step_p50_ms"}
    assert res["machine"]["cores"] >= 1
