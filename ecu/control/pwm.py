"""Controller output -> volts -> 8-bit PWM duty for analog hitch controllers (Sukup Auto-Guide).

The Auto-Guide reads 0.10 V .. 8.0 V on a 9.7 V supply; ``centre_voltage`` means "row centred".
The AVR makes a 0-5 V PWM on OC2B that a MOSFET level shifter lifts to the supply, so the mean
output voltage is ``duty / 255 * supply``::

    volts = clamp(centre + u * volts_per_unit, min_voltage, max_voltage)
    duty  = round(volts / supply * 255)            (round half up)

then ``duty`` is kept within the duties whose voltage lies inside ``min..max`` (so rounding can
never produce a voltage outside the configured range).  ``volts_for_duty`` goes back for
logging.  All four voltages (supply, min, max, centre) come from :class:`PwmConfig`.

Hardware option: RC low-pass
----------------------------
Controllers that want a DC input (not a 490 Hz PWM) get a first-order RC low-pass after the
level shifter: series R, shunt C to ground, corner ``fc = 1 / (2 pi R C)``.  With R = 10 kOhm and
C = 4.7 uF, fc = 3.4 Hz and tau = 47 ms: the worst-case ripple (50 % duty, ``V T / (4 tau)``
with T = 2.04 ms) is about 0.1 V p-p on 9.7 V, and a step settles to 95 % in 3 tau = 141 ms
(about two control periods at 16 Hz).  R = 10 kOhm, C = 1 uF (fc = 16 Hz, tau = 10 ms, ripple
~0.5 V p-p) trades ripple for speed.  The controller's input impedance must be
>> R (>= 1 MOhm keeps the divider error < 1 %); otherwise buffer the filter with a rail-to-rail
op-amp follower powered from the supply.  Firmware and host mapping do not change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.control.config import PwmConfig
from ecu.errors import InputError, check_range

DUTY_MAX = 255


@dataclass(frozen=True)
class PwmCommand:
    """One mapped command: requested and applied volts (V), duty (0..255), clamped flag."""

    u: float
    volts_requested: float
    volts: float
    duty: int
    clamped: bool


def _round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))


def duty_limits(cfg: PwmConfig) -> tuple[int, int]:
    """The smallest and largest duty whose voltage lies within ``min..max_voltage``."""
    scale = DUTY_MAX / cfg.supply_voltage
    lo = math.ceil(cfg.min_voltage * scale - 1e-9)
    hi = math.floor(cfg.max_voltage * scale + 1e-9)
    return max(0, lo), min(DUTY_MAX, hi)


def duty_for_volts(volts: float, cfg: PwmConfig) -> int:
    """8-bit duty for a voltage in ``min..max_voltage`` (V); raises InputError outside it."""
    check_range("volts", volts, cfg.min_voltage, cfg.max_voltage, "V")
    lo, hi = duty_limits(cfg)
    return max(lo, min(hi, _round_half_up(volts / cfg.supply_voltage * DUTY_MAX)))


def volts_for_duty(duty: int, cfg: PwmConfig) -> float:
    """Mean output voltage (V) of a duty 0..255 after the level shifter."""
    if isinstance(duty, bool) or not isinstance(duty, int):
        raise InputError(f"duty: expected an integer 0..255, got {duty!r}")
    check_range("duty", duty, 0, DUTY_MAX)
    return duty * cfg.supply_voltage / DUTY_MAX


def volts_for_output(u: float, cfg: PwmConfig) -> tuple[float, float]:
    """(requested, clamped) volts for a controller output u (controller units)."""
    if not (isinstance(u, (int, float)) and math.isfinite(u)):
        raise InputError(f"u: expected a finite number, got {u!r}")
    req = cfg.centre_voltage + u * cfg.volts_per_unit
    return req, max(cfg.min_voltage, min(cfg.max_voltage, req))


def map_output(u: float, cfg: PwmConfig) -> PwmCommand:
    """Map a controller output to volts and duty (see the module docstring)."""
    req, volts = volts_for_output(u, cfg)
    duty = duty_for_volts(volts, cfg)
    return PwmCommand(u=u, volts_requested=req, volts=volts, duty=duty, clamped=req != volts)


def neutral_duty(cfg: PwmConfig) -> int:
    """The duty of the centre voltage (the hitch's "row centred" neutral)."""
    return duty_for_volts(cfg.centre_voltage, cfg)
