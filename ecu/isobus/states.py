"""Typed J1939 / ISO 11783 states and the raw value ranges (valid / error / not available).

Application code uses these enums, never magic 0xFF values.  The classification functions
work on raw (unscaled) integers of a given bit length, as J1939-71 defines them:

* 2-bit states: 0/1 valid, 2 error, 3 not available;
* 8-bit: 0..250 valid, 254 error, 255 not available;
* 16-bit: 0..0xFAFF valid, 0xFExx error, 0xFFxx not available;
* 32-bit: 0..0xFAFFFFFF valid, 0xFExxxxxx error, 0xFFxxxxxx not available.
"""

from __future__ import annotations

import enum


class Direction(enum.IntEnum):
    """Direction of travel (2-bit state of the speed messages)."""

    REVERSE = 0
    FORWARD = 1
    ERROR = 2
    NOT_AVAILABLE = 3


class KeySwitchState(enum.IntEnum):
    OFF = 0
    NOT_OFF = 1
    ERROR = 2
    NOT_AVAILABLE = 3


class ImplementStartStop(enum.IntEnum):
    STOP_DISABLE = 0
    START_ENABLE = 1
    ERROR = 2
    NOT_AVAILABLE = 3


class OperatorDirectionReversed(enum.IntEnum):
    NOT_REVERSED = 0
    REVERSED = 1
    ERROR = 2
    NOT_AVAILABLE = 3


class SpeedSource(enum.IntEnum):
    """Speed source of the machine selected speed (3 bits)."""

    WHEEL_BASED = 0
    GROUND_BASED = 1
    NAVIGATION_BASED = 2
    BLENDED = 3
    SIMULATED = 4
    NOT_AVAILABLE = 7


class LimitStatus(enum.IntEnum):
    """Limit status of the machine selected speed (3 bits)."""

    NOT_LIMITED = 0
    OPERATOR_LIMITED = 1
    LIMITED_HIGH = 2
    LIMITED_LOW = 3
    NON_RECOVERABLE_FAULT = 6
    NOT_AVAILABLE = 7


class AckControl(enum.IntEnum):
    """Control byte of the Acknowledgement message (PGN 59392)."""

    ACK = 0
    NACK = 1
    ACCESS_DENIED = 2
    CANNOT_RESPOND = 3


class Range(enum.Enum):
    """Where a raw J1939 value falls."""

    VALID = "valid"
    RESERVED = "reserved"
    ERROR = "error"
    NOT_AVAILABLE = "not available"


def classify_raw(raw: int, bits: int) -> Range:
    """Classify a raw unsigned J1939 parameter of ``bits`` length (2, 8, 16, 24 or 32)."""
    if bits <= 2:
        return (Range.VALID, Range.VALID, Range.ERROR, Range.NOT_AVAILABLE)[raw & 3]
    if bits < 8:
        top = (1 << bits) - 1
        return Range.NOT_AVAILABLE if raw == top else Range.ERROR if raw == top - 1 else Range.VALID
    hi = raw >> (bits - 8)
    if hi == 0xFF:
        return Range.NOT_AVAILABLE
    if hi == 0xFE:
        return Range.ERROR
    if bits == 8:
        return Range.VALID if raw <= 250 else Range.RESERVED
    return Range.VALID if hi <= 0xFA else Range.RESERVED
