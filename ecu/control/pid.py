"""The row-following PID in the thesis form.

The thesis writes the controller per sample k, run at ``rate_hz`` (16 Hz)::

    u_k = Kp e_k + (Ki / N) * sum_{j=k-N+1..k} e_j + (Kd / M) * sum_{j=k-M+1..k} (e_j - e_{j-1})

with Kp = 1.0, Ki = 4.0, Kd = 0.5, N = 16, M = 8.  ``e`` is the row offset (cm, positive when the
row lies to the right of the implement centre); ``u`` is in controller units (the PWM map turns
one unit into ``hitch.pwm.volts_per_unit`` volts, the J1939 and CANopen outputs into
``hitch.j1939_percent_per_unit`` / ``hitch.canopen_percent_per_unit`` %).

How dt enters
-------------
The thesis form is per sample: at the nominal period ``T0 = 1 / rate_hz`` it is used exactly as
written.  When a sample arrives after ``dt != T0`` (a late camera frame) each stored sample is
weighted by its own ``dt``: an error contributes ``e_j * dt_j / T0`` to the integral window and a
difference contributes ``(e_j - e_{j-1}) * T0 / dt_j`` to the derivative window.  So the integral
term is ``Ki / (N T0)`` times a true integral over the last N samples and the derivative term is
the mean slope (per nominal period) over the last M samples; at ``dt == T0`` both reduce to the
thesis form bit for bit.

Clamps, freeze, reset
---------------------
* The integral term ``(Ki/N) sum`` is clamped to ``±integral_limit`` and the output to
  ``±output_limit`` (same units as u).
* :meth:`Pid.freeze` (the row is lost) holds the output and the windows: :meth:`Pid.update` then
  returns the last output and ignores its error.  After :meth:`Pid.unfreeze` the first sample
  adds no difference (no derivative kick across the gap).
* :meth:`Pid.reset` empties the windows and the output.

Holding a steady hitch angle
----------------------------
The thesis's "integral" is a mean over the last N samples (1 s): a proportional term seen
through a 1 s window, not an integral.  A hitch that must *hold* an angle to keep the tool-bar
off the tractor's line (the driver steering a few cm off the row for seconds, a side hill, the
soil's side force; a stabilizer or pivot hitch's linkage pulls the tool-bar back behind the
tractor) then needs a standing error: angle / (Kp + Ki) in cm.  ``ki_hold`` (units per cm of
error per second, 0 = the thesis form) adds a true integral beside the window,
``ki_hold * sum(e_j dt_j)``, which holds that angle with no standing error.  It is integrated
conditionally (not while the output is saturated the way the error pushes it: no wind-up at a
clamp), frozen with the rest, emptied by :meth:`Pid.reset`, kept by :meth:`Pid.retuned`, and
counted in the integral term (so ``integral_limit`` bounds both).  With ``ki = 0`` it is the
textbook PID, integral time ``Kp / ki_hold``.

The window also costs phase where it matters: a mean over the last second lags by half a second,
108 deg at 0.6 Hz, the frequency at which the row loop rings at 12 km/h, and passes half its
gain there (2 units per cm with Ki 4); a true integral lags 90 deg at every frequency and its
gain falls as 1 / f (0.2 units per cm at 0.6 Hz with ki_hold 0.75).  The pivot-hitch profile
(``examples/pivot-hitch.toml``) therefore adds the integral and lowers the window's Ki (4 -> 3);
doing without the window (Ki 0, ki_hold 2) was worse on the rendered runs
(``docs/campaigns/pivot-gains/``).

Gain scheduling
---------------
``PidConfig.schedule`` is a table of rows ``(speed_mps, kp, ki, kd)`` sorted by speed; the row
with the largest ``speed_mps <= speed`` gives the gains.  Below the first row, with no table, or
when no speed is known, the base gains ``kp, ki, kd`` apply.
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass

from ecu.control.config import PidConfig
from ecu.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Gains:
    """Kp (units/cm), Ki (units/cm), Kd (units/cm) of the thesis form."""

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class PidTerms:
    """One controller step for logging: the three terms, the clamped output, and flags."""

    p: float
    i: float
    d: float
    u: float
    saturated: bool
    frozen: bool
    gains: Gains


def gains_for_speed(cfg: PidConfig, speed_mps: float | None) -> Gains:
    """The gains for a ground speed (m/s) from ``cfg.schedule`` (base gains if none applies)."""
    gains = Gains(cfg.kp, cfg.ki, cfg.kd)
    if speed_mps is None or not cfg.schedule:
        return gains
    if math.isnan(speed_mps):
        raise InputError(f"speed_mps: expected a number, got {speed_mps!r}")
    for row in cfg.schedule:
        if row.speed_mps <= abs(speed_mps):
            gains = Gains(row.kp, row.ki, row.kd)
        else:
            break
    return gains


def _clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


class Pid:
    """The thesis PID (see the module docstring). Not thread-safe; one per control loop."""

    def __init__(self, cfg: PidConfig) -> None:
        self.cfg = cfg
        self.period_s = 1.0 / cfg.rate_hz
        # integral window: e_j * dt_j / T0; derivative window: (e_j - e_{j-1}) * T0 / dt_j
        self._ints: collections.deque[float] = collections.deque(maxlen=cfg.n_integral)
        self._diffs: collections.deque[float] = collections.deque(maxlen=cfg.m_derivative)
        self._prev_error: float | None = None
        self._hold = 0.0     # the true integral (units), ki_hold * sum(e dt)
        self._frozen = False
        self.last: PidTerms | None = None

    @property
    def frozen(self) -> bool:
        return self._frozen

    @property
    def output(self) -> float:
        """The last output u (0 before the first update and after a reset)."""
        return self.last.u if self.last else 0.0

    def retuned(self, cfg: PidConfig) -> "Pid":
        """A PID with new settings (gains, limits, schedule, N, M) that keeps this one's
        windows, last output and freeze, so a live retune does not kick the output (a smaller
        N or M keeps the newest samples)."""
        new = Pid(cfg)
        new._ints.extend(self._ints)
        new._diffs.extend(self._diffs)
        new._prev_error = self._prev_error
        new._hold = self._hold if cfg.ki_hold > 0 else 0.0
        new._frozen = self._frozen
        new.last = self.last
        return new

    def reset(self) -> None:
        """Forget all history; the next update starts from scratch."""
        self._ints.clear()
        self._diffs.clear()
        self._prev_error = None
        self._hold = 0.0
        self.last = None

    def freeze(self) -> None:
        """Hold the output and the windows (e.g. while the row is lost)."""
        if not self._frozen:
            log.debug("pid frozen at u=%.3f", self.output)
        self._frozen = True

    def unfreeze(self) -> None:
        """Resume; the first sample after the gap adds no derivative difference."""
        if self._frozen:
            self._prev_error = None
        self._frozen = False

    def update(self, error: float, dt_s: float, speed_mps: float | None = None) -> float:
        """One controller step.

        ``error``: row offset (cm); ``dt_s``: time since the previous sample (s, > 0; use
        ``1 / rate_hz`` for the thesis form); ``speed_mps``: ground speed for gain scheduling
        (None = base gains).  Returns u (controller units, within ±output_limit).
        """
        if self._frozen:
            gains = self.last.gains if self.last else gains_for_speed(self.cfg, speed_mps)
            u = self.output
            self.last = PidTerms(0.0, 0.0, 0.0, u, False, True, gains)
            return u
        if not (isinstance(error, (int, float)) and math.isfinite(error)):
            raise InputError(f"error: expected a finite number (cm), got {error!r}")
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise InputError(f"dt_s: expected > 0 s, got {dt_s!r}")
        g = gains_for_speed(self.cfg, speed_mps)
        t0 = self.period_s
        self._ints.append(error * dt_s / t0)
        if self._prev_error is not None:
            self._diffs.append((error - self._prev_error) * t0 / dt_s)
        self._prev_error = error
        p = g.kp * error
        window = g.ki / self.cfg.n_integral * sum(self._ints)
        d = g.kd / self.cfg.m_derivative * sum(self._diffs)
        ilim, olim = self.cfg.integral_limit, self.cfg.output_limit
        if self.cfg.ki_hold > 0:
            # conditional integration: not while a clamp holds the output the way the error
            # pushes it (the integral would wind up behind the clamp)
            hold = self._hold + self.cfg.ki_hold * error * dt_s
            i_raw, u_raw = window + hold, p + window + hold + d
            excess = i_raw if abs(i_raw) > ilim else u_raw if abs(u_raw) > olim else 0.0
            if excess * error <= 0:
                self._hold = hold
        i = _clamp(window + self._hold, ilim)
        raw = p + i + d
        u = _clamp(raw, olim)
        self.last = PidTerms(p, i, d, u, u != raw, False, g)
        return u
