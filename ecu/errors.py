"""The one exception tree of the package.

Every error the package raises on purpose derives from :class:`EcuError`. Messages name the
field, the value and the allowed range, e.g. ``hitch.max_voltage: expected 0.1..9.7 V, got 12.0``.
"""

from __future__ import annotations


class EcuError(Exception):
    """Base of every error raised by rowsight-ecu."""


class ConfigError(EcuError, ValueError):
    """A configuration is invalid. ``problems`` lists every problem found (all at once)."""

    def __init__(self, problems: list[str] | str) -> None:
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("; ".join(self.problems) if len(self.problems) == 1 else
                         f"{len(self.problems)} configuration problems:\n  " + "\n  ".join(self.problems))


class InputError(EcuError, ValueError):
    """An input value (a frame, an argument, a number) is outside what a function accepts."""


class SourceError(EcuError):
    """A frame source (camera, video file, image sequence) cannot be opened or read."""


class CalibrationError(EcuError):
    """Camera calibration failed (no corners found, bad file)."""


class UnsupportedError(EcuError):
    """A feature is not available in this build (e.g. SURF in a non-contrib OpenCV)."""


class BusError(EcuError):
    """A CAN bus problem (cannot open, bus-off, send failed)."""


class ProtocolError(EcuError):
    """A message or line does not follow its protocol (CAN payload, serial line)."""


class LinkError(EcuError):
    """The serial link to the hitch firmware is down or answers wrongly."""


def check_range(name: str, value: float, lo: float, hi: float, unit: str = "") -> float:
    """Return ``value`` if ``lo <= value <= hi``, else raise :class:`InputError` naming it."""
    if not (lo <= value <= hi):  # also rejects NaN
        u = f" {unit}" if unit else ""
        raise InputError(f"{name}: expected {lo:g}..{hi:g}{u}, got {value!r}")
    return value
