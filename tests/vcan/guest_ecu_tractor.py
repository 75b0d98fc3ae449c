"""Scenario run *inside* the vcan guest: the ECU, the tractor emulator and an independent
python-can-j1939 node as separate processes on vcan0, recorded by ``candump -L``.

    guest_ecu_tractor.py OUTDIR [--ecu-seconds S]

Writes into OUTDIR: ``candump.out`` (the bus, can-utils log format), ``ecu-bus.log`` (the
ECU's own log of what it received and sent, on its own clock), ``ecu.out/.err``,
``tractor.out/.err``, ``j1939.out/.err`` (JSON lines) and ``timeline.json`` (what was started
and stopped when; wall-clock seconds like candump's).  The host-side test
(test_ecu_tractor.py) makes the assertions.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from guest_launch import CHANNEL, Launcher, clock_probe, preimport  # noqa: E402
from guest_nodes import ecu_argv  # noqa: E402

OUR_NAME_HEX = "0100E0AF0081"  # first bytes of the ECU's default NAME, as candump shows them


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("outdir")
    ap.add_argument("--ecu-seconds", type=float, default=12.0)
    ap.add_argument("--tractor-kmh", type=float, default=6.0)
    a = ap.parse_args()
    t_import = time.monotonic()
    preimport()
    import guest_j1939_node

    L = Launcher(a.outdir)
    L.mark("preimported", seconds=time.monotonic() - t_import)
    try:
        dump = L.candump()
        probe = L.call("probe", clock_probe)
        # the node's own give-up limit is far beyond the ECU's run (it is stopped by SIGTERM
        # when the ECU has ended): a loaded guest runs the --realtime ECU slower than real time
        node = L.call("j1939", guest_j1939_node.run, CHANNEL, max(60.0, 5 * a.ecu_seconds))
        ecu = L.ecu("ecu", ecu_argv(a.ecu_seconds, speed_kmh=a.tractor_kmh,
                                    bus_log=str(Path(a.outdir) / "ecu-bus.log")))
        # the tractor joins a running bus: once the ECU has claimed (its request for address
        # claimed must then be answered)
        deadline = time.monotonic() + 60.0
        log = Path(a.outdir) / "candump.out"
        while time.monotonic() < deadline and ecu.poll() is None and \
                not any("18EEFF" in l and "#" + OUR_NAME_HEX in l for l in log.read_text().splitlines()):
            time.sleep(0.05)
        L.mark("ecu_claimed")
        tractor = L.ecu("tractor", ["tractor", "-i", "socketcan", "-c", CHANNEL,
                                    "--speed-kmh", str(a.tractor_kmh), "--seed", "7",
                                    "--duration", str(a.ecu_seconds - 4.0)])
        L.wait(tractor, a.ecu_seconds + 30.0)
        L.wait(ecu, 30.0)
        L.stop(node, signal.SIGTERM)
        L.stop(probe, signal.SIGTERM)
        time.sleep(0.3)
        L.stop(dump, signal.SIGTERM)
    finally:
        L.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
