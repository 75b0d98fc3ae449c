"""Crop-canopy height from optical and reference (GNSS / wheel) speed (thesis appendix D).

Over a canopy of height h the downward camera sees a surface at d = D - h instead of D, which
looks bigger: the optical speed reads ``v_cv = v * f`` with ``d / D = f ** P``.  With the
true speed v on the bus, eq. D.1 gives ``h = D (1 - (v_cv / v) ** P)``.

:class:`CanopyEstimator` filters over distance, not time: it keeps the optical and the
reference distance over the last ``filter_distance_m`` (exponential forgetting per metre
driven) and takes their ratio as f -- only while both speeds are valid, above
``min_speed_mps`` and the reference is not accelerating harder than ``max_accel_mps2`` (a
GNSS speed lags).  It corrects the optical speed (``v = v_cv / f``) and keeps the last f when
the reference drops out.  Time is an argument (``now``, s).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ecu.errors import InputError, check_range
from ecu.vision.depth import THESIS_P


class CanopyState(enum.IntEnum):
    """CanopyHeightState in ``dbc/canopy.dbc``."""

    ESTIMATING = 0
    HELD = 1
    LEARNING = 2
    ERROR = 14
    NOT_AVAILABLE = 15


@dataclass(frozen=True)
class CanopyEstimate:
    """One output: height (cm, None while learning), scale factor f (1.0 while learning),
    state, distance (m) the estimate rests on, corrected optical speed (m/s, None when the
    optical speed is not valid)."""

    height_cm: float | None
    factor: float
    state: CanopyState
    distance_m: float
    speed_mps: float | None


class CanopyEstimator:
    """Canopy height and optical-speed correction (see the module docstring).

    ``depth_cm`` D camera height over bare ground, ``exponent`` P (< 0), ``learn_distance_m``
    distance with a valid reference before the height is reported.
    """

    def __init__(self, depth_cm: float = 100.0, exponent: float = THESIS_P,
                 filter_distance_m: float = 5.0, learn_distance_m: float = 5.0,
                 min_speed_mps: float = 0.5, max_accel_mps2: float = 0.5) -> None:
        check_range("depth_cm", depth_cm, 1.0, 1000.0, "cm")
        if not -5.0 <= exponent < 0:
            raise InputError(f"exponent: expected -5..0 (exclusive), got {exponent!r}")
        check_range("filter_distance_m", filter_distance_m, 0.5, 1000.0, "m")
        check_range("learn_distance_m", learn_distance_m, 0.0, 1000.0, "m")
        check_range("min_speed_mps", min_speed_mps, 0.0, 10.0, "m/s")
        check_range("max_accel_mps2", max_accel_mps2, 0.01, 20.0, "m/s^2")
        self.depth_cm = float(depth_cm)
        self.exponent = float(exponent)
        self.filter_distance_m = float(filter_distance_m)
        self.learn_distance_m = float(learn_distance_m)
        self.min_speed_mps = float(min_speed_mps)
        self.max_accel_mps2 = float(max_accel_mps2)
        self.reset()

    @classmethod
    def from_config(cls, g) -> "CanopyEstimator":
        """From a :class:`~ecu.vision.ground_config.GroundConfig` (D = subject_depth_cm)."""
        return cls(g.subject_depth_cm, g.canopy_exponent, g.canopy_filter_distance_m,
                   g.canopy_learn_distance_m, g.canopy_min_speed_mps, g.canopy_max_accel_mps2)

    def reset(self) -> None:
        """Forget everything (back to learning, f = 1)."""
        self._a = 0.0  # optical distance, forgetting per metre (m)
        self._b = 0.0  # reference distance, same weights (m)
        self._dist = 0.0
        self._t: float | None = None
        self._ref_prev: tuple[float, float] | None = None
        self._accel = 0.0
        self.factor = 1.0
        self.height_cm: float | None = None
        self.state = CanopyState.LEARNING

    def update(self, now: float, optical_mps: float | None, reference_mps: float | None
               ) -> CanopyEstimate:
        """One step at ``now`` (s): the optical speed as measured (over the canopy; None or
        NaN when not valid) and the reference speed (None or NaN when not valid)."""
        v_cv = _valid(optical_mps)
        v_ref = _valid(reference_mps)
        dt = 0.0 if self._t is None else now - self._t
        self._t = now
        if v_ref is not None:
            if self._ref_prev is not None and now > self._ref_prev[0]:
                a = (v_ref - self._ref_prev[1]) / (now - self._ref_prev[0])
                self._accel = 0.7 * self._accel + 0.3 * a
            self._ref_prev = (now, v_ref)
        else:
            self._ref_prev = None
            self._accel = 0.0
        usable = (v_cv is not None and v_ref is not None and 0 < dt <= 1.0
                  and v_cv >= self.min_speed_mps and v_ref >= self.min_speed_mps
                  and abs(self._accel) <= self.max_accel_mps2)
        if usable:
            ds = v_ref * dt
            keep = math.exp(-ds / self.filter_distance_m)
            self._a = keep * self._a + v_cv * dt
            self._b = keep * self._b + ds
            self._dist += ds
            if self._dist >= self.learn_distance_m and self._b > 0:
                ratio = self._a / self._b
                h = self.depth_cm * (1.0 - ratio ** self.exponent)
                self.height_cm = min(max(h, 0.0), 0.95 * self.depth_cm)
                self.factor = ((self.depth_cm - self.height_cm) / self.depth_cm) \
                    ** (1.0 / self.exponent)
                self.state = CanopyState.ESTIMATING
        elif self.height_cm is not None and v_ref is None:
            self.state = CanopyState.HELD
        elif self.height_cm is not None:
            self.state = CanopyState.ESTIMATING  # reference valid, this step gated out
        speed = v_cv / self.factor if v_cv is not None else None
        return CanopyEstimate(self.height_cm, self.factor, self.state, self._dist, speed)


def _valid(v: float | None) -> float | None:
    if v is None or not math.isfinite(v) or v < 0:
        return None
    return float(v)
