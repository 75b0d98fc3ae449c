"""Which command runs the ECU node in the vcan scenarios (inside the guest).

The ECU runs the real runtime without image processing (Python in the VM is far too slow for
the vision): ``ecu simulate --external-tractor --realtime --vision truth`` for the speed and
network tests; for the J1939 hitch path ``ecu simulate --external-tractor --external-hitch
--hitch j1939 --realtime --vision truth`` (truth-based row input, so the commands are not
neutral, against the controller in another process); ``ecu run`` (no cameras, neutral commands)
for the CANopen path, or when ``simulate`` has no ``--external-hitch``.
``VCAN_ECU_KIND=simulate|run`` forces one.
"""

from __future__ import annotations

import os
import tempfile

CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")
SIM_PHYSICS_HZ = float(os.environ.get("VCAN_SIM_PHYSICS_HZ", "50"))


def _simulate_has(option: str) -> bool:
    import ecu.cli

    parser = ecu.cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    sim = sub.choices.get("simulate")
    return sim is not None and any(option in a.option_strings for a in sim._actions)


def ecu_kind(hitch: str | None = None) -> str:
    """'simulate' or 'run' (plain `ecu run`, no sensors: speed not available, hitch neutral)."""
    forced = os.environ.get("VCAN_ECU_KIND")
    if forced:
        return forced
    if hitch is None and _simulate_has("--vision"):
        return "simulate"
    return "run"


def hitch_kind(hitch: str) -> str:
    """The ECU command for a hitch phase: 'simulate' (external hitch, row input) for j1939 when
    ``ecu simulate`` has ``--external-hitch``, else 'run'."""
    forced = os.environ.get("VCAN_ECU_KIND")
    if forced:
        return forced
    return "simulate" if hitch == "j1939" and _simulate_has("--external-hitch") else "run"


def ecu_argv(duration_s: float, speed_kmh: float = 6.0, hitch: str | None = None,
             kind: str | None = None, bus_log: str | None = None) -> list[str]:
    """argv (after ``ecu``) of the ECU node on vcan0 for ``duration_s`` seconds; with a
    ``hitch`` and kind 'simulate' the simulator commands an external controller
    (``--external-hitch``) and logs its health changes (``-v``).  ``bus_log``: the ECU's own
    can-utils log of the frames it received and sent, stamped with its own clock."""
    kind = kind or ecu_kind(hitch)
    if kind == "simulate":
        # 50 Hz physics instead of 200: the VM cannot do 200 steps/s of Python when the host is
        # busy, and a --realtime simulation that falls behind sends late, then compressed
        # periods while it catches up
        fd, path = tempfile.mkstemp(suffix=".toml")
        with os.fdopen(fd, "w") as f:
            f.write(f"[sim]\nphysics_hz = {SIM_PHYSICS_HZ}\n")
        argv = ["simulate", "--config", path, "--external-tractor", "--realtime", "--vision", "truth",
                "-i", "socketcan", "-c", CHANNEL, "--duration", str(duration_s),
                "--speed-kmh", str(speed_kmh), "--json"]
        if bus_log:
            argv += ["--bus-log", str(bus_log)]
        if hitch:
            argv = ["-v"] + argv + ["--hitch", hitch, "--external-hitch"]
        return argv
    fd, path = tempfile.mkstemp(suffix=".toml")
    with os.fdopen(fd, "w") as f:
        f.write(f'[isobus.bus]\ninterface = "socketcan"\nchannel = "{CHANNEL}"\n')
        if bus_log:
            f.write(f'log_file = "{bus_log}"\n')
        if hitch:
            f.write(f'[hitch]\noutput = "{hitch}"\n')
    return ["-v", "--config", path, "run", "--duration", str(duration_s)]
