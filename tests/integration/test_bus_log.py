"""`--bus-log X.log`: classic can-utils lines that python-can reads back and Wireshark's J1939
dissector decodes (issue 12: python-can's direction flag made Wireshark 4.0 refuse the file)."""

from __future__ import annotations

import re
import shutil
import subprocess

import can
import pytest

from ecu.config import EcuConfig
from ecu.sim.config import SimConfig
from ecu.sim.simulator import Simulation

CLASSIC = re.compile(r"^\(\d+\.\d{6}\) \S+ ([0-9A-F]{3}|[0-9A-F]{8})#(R|[0-9A-F]*)$")


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("buslog") / "ecu.log"
    cfg = EcuConfig()
    cfg = cfg.replace(hitch=cfg.hitch.replace(output="j1939"))
    Simulation(SimConfig().replace(duration_s=2.0), cfg, vision="truth",
               bus_log=str(path)).run()
    return path


def test_every_line_is_a_classic_candump_line_and_reads_back(bus_log):
    lines = bus_log.read_text().splitlines()
    assert len(lines) > 50
    bad = [ln for ln in lines if not CLASSIC.match(ln)]
    assert not bad, bad[:3]
    back = list(can.LogReader(str(bus_log)))
    assert len(back) == len(lines)
    assert [f"{m.arbitration_id:08X}" for m in back[:5]] == \
        [ln.split()[2].split("#")[0] for ln in lines[:5]]


def test_tshark_j1939_dissector_decodes_our_claim_and_ground_speed(bus_log):
    tshark = shutil.which("tshark")
    if tshark is None:
        pytest.skip("tshark not installed (Debian: apt-get install tshark; "
                    "tools/install-test-tools installs it when run as root)")
    out = subprocess.run([tshark, "-r", str(bus_log), "-d", "can.subdissector,j1939",
                          "-T", "fields", "-e", "j1939.pgn", "-e", "j1939.src_addr"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    seen = {tuple(int(x) for x in ln.split("\t")) for ln in out.stdout.splitlines()
            if ln.count("\t") == 1 and all(ln.split("\t"))}
    ours = EcuConfig().isobus.preferred_address
    assert (60928, ours) in seen, sorted(seen)          # our address claim
    assert (65097, ours) in seen, sorted(seen)          # our ground-based speed
    assert (59904, 254) in seen, sorted(seen)           # request for address claimed from null
