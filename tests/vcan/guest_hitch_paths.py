"""Scenario run *inside* the vcan guest: the hitch paths across processes on vcan0.

    guest_hitch_paths.py OUTDIR [--phase canopen|j1939]...

Each phase: ``candump -L`` records the bus, a device emulator (``ecu emulate valve`` or
``ecu emulate hitch``) and the ECU commanding it run as separate processes (J1939: the simulator
with truth-based row input, ``--external-hitch``, so it commands real set-points; CANopen:
``ecu run``, neutral commands); the device process is
SIGKILLed (the ECU must report it lost and go neutral) and restarted (the ECU must recover);
in the J1939 phase the ECU is SIGKILLed at the end as well (command loss: the controller must
go neutral by itself).  Files per phase ``<phase>-candump.out``, ``<phase>-ecu.out/.err``,
``<phase>-dev1.out``, ``<phase>-dev2.out`` and ``timeline.json`` (wall-clock marks).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from guest_launch import CHANNEL, Launcher, clock_probe, preimport  # noqa: E402
from guest_nodes import ecu_argv, hitch_kind  # noqa: E402

# seconds after the ECU's address claim is on the bus
KILL_AT = 6.0
RESTART_AT = 9.0
# seconds the ECU runs with the restarted device once that device is up (its emulator wrote
# its start line): set up again / claimed and commanded again, then the ECU stops (CANopen:
# SIGTERM, a clean stop) or dies (J1939: SIGKILL, the controller must go neutral alone).  The
# schedule follows the processes, not the launch times: a loaded guest takes seconds to start
# a Python process (a restarted device once came up after a fixed-length ECU had ended).
RECOVER_S = 4.0
ECU_SECONDS = 120.0     # the ECU's own limit, far beyond the schedule (it is stopped by signal)
DEVICE_UP_WAIT_S = 60.0


OUR_NAME_HEX = "0100E0AF0081"  # first bytes of the ECU's default NAME, as candump shows them


def phase(L: Launcher, kind: str) -> None:
    dev = ["emulate", "valve", "-i", "socketcan", "-c", CHANNEL, "--node-id", "16"] \
        if kind == "canopen" else \
        ["emulate", "hitch", "-i", "socketcan", "-c", CHANNEL, "--seed", "3"]
    L.mark("phase", phase=kind)
    dump = L.exec(f"{kind}-candump", ["candump", "-L", CHANNEL])
    probe = L.call(f"{kind}-probe", clock_probe)
    time.sleep(0.5)
    d1 = L.ecu(f"{kind}-dev1", dev)
    time.sleep(0.3)
    ecu_kind = hitch_kind(kind)
    L.mark("ecu-kind", phase=kind, kind=ecu_kind)
    ecu = L.ecu(f"{kind}-ecu", ecu_argv(ECU_SECONDS, hitch=kind, kind=ecu_kind))
    # the schedule starts when the ECU is on the bus (its address claim in candump's log), not
    # when it was launched: a loaded guest may take seconds to import it
    log = L.out / f"{kind}-candump.out"
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and ecu.poll() is None and not any(
            "18EEFF" in ln and "#" + OUR_NAME_HEX in ln
            for ln in (log.read_text().splitlines() if log.exists() else [])):
        time.sleep(0.05)
    L.mark("ecu_claimed", phase=kind)
    t0 = time.monotonic()
    time.sleep(max(0.0, t0 + KILL_AT - time.monotonic()))
    L.stop(d1, signal.SIGKILL)
    time.sleep(max(0.0, t0 + RESTART_AT - time.monotonic()))
    d2 = L.ecu(f"{kind}-dev2", dev)
    up = L.out / f"{kind}-dev2.out"
    deadline = time.monotonic() + DEVICE_UP_WAIT_S
    while time.monotonic() < deadline and d2.poll() is None and not (
            up.exists() and '"event": "start"' in up.read_text()):
        time.sleep(0.05)
    L.mark("device_up", phase=kind)
    time.sleep(RECOVER_S)
    if kind == "j1939":
        L.stop(ecu, signal.SIGKILL)
        time.sleep(1.5)
    else:
        L.stop(ecu, signal.SIGTERM, 30.0)
        time.sleep(1.5)  # the valve alone: RPDO timeout -> neutral by itself
    L.stop(d2, signal.SIGTERM)
    L.stop(probe, signal.SIGTERM)
    time.sleep(0.2)
    L.stop(dump, signal.SIGTERM)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("outdir")
    ap.add_argument("--phase", action="append", choices=("canopen", "j1939"))
    a = ap.parse_args()
    t_import = time.monotonic()
    preimport()
    L = Launcher(a.outdir)
    L.mark("preimported", seconds=time.monotonic() - t_import)
    try:
        for kind in a.phase or ["canopen", "j1939"]:
            phase(L, kind)
    finally:
        L.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
