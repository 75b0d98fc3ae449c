"""Which command runs the ECU node in the vcan scenarios (inside the guest).

The ECU runs the real runtime without image processing (Python in the VM is far too slow for
the vision): ``ecu simulate --external-tractor --realtime --vision truth`` for the speed and
network tests; ``ecu run`` (no cameras, hitch output on vcan0) for the hitch paths, because
``ecu simulate`` brings its own hitch emulators.  ``VCAN_ECU_KIND=simulate|run`` forces one.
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


def ecu_argv(duration_s: float, speed_kmh: float = 6.0, hitch: str | None = None,
             kind: str | None = None) -> list[str]:
    """argv (after ``ecu``) of the ECU node on vcan0 for ``duration_s`` seconds."""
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
        if hitch:
            argv += ["--hitch", hitch]
        return argv
    fd, path = tempfile.mkstemp(suffix=".toml")
    with os.fdopen(fd, "w") as f:
        f.write(f'[isobus.bus]\ninterface = "socketcan"\nchannel = "{CHANNEL}"\n')
        if hitch:
            f.write(f'[hitch]\noutput = "{hitch}"\n')
    return ["-v", "--config", path, "run", "--duration", str(duration_s)]
