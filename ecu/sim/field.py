"""The simulated field and the hand-driven tractor (deterministic from a seed).

Rows are straight and parallel to x, ``row_spacing_cm`` apart (76 cm = 30 in), row ``k`` at
``y = k * spacing``.  The tractor is driven by hand, without auto-steer, at a set speed: its
hitch point wanders laterally as coloured noise (an Ornstein-Uhlenbeck process with standard
deviation ``wander_cm`` and correlation time ``wander_tau_s``) plus occasional larger
corrections (a Poisson process of smooth raised-cosine steps of about ``correction_cm`` over
``correction_s``, signs random, pulled back towards the row), and its speed drifts slowly by
``speed_jitter_pct``.  The whole path is drawn once at construction on a 100 Hz grid and read by
linear interpolation, so ``lateral_m(t)`` is a pure function of ``t``.
"""

from __future__ import annotations

import math

import numpy as np

from ecu.sim.config import DriverConfig, FieldConfig

GRID_HZ = 100.0


def nearest_row_m(y_m: float, spacing_m: float) -> float:
    """Lateral position (m) of the row nearest to ``y_m``."""
    return round(y_m / spacing_m) * spacing_m


def row_error_cm(y_m: float, spacing_m: float) -> float:
    """Lateral error (cm) of a point from its nearest row: point minus row, +y positive."""
    return (y_m - nearest_row_m(y_m, spacing_m)) * 100.0


class TractorPath:
    """Lateral position (m) and speed (m/s) of a hand-driven tractor over time (s).

    ``lateral_m(t)``, ``speed_mps(t)``, ``distance_m(t)`` for ``0 <= t <= duration_s``; beyond,
    the last value holds.
    """

    def __init__(self, driver: DriverConfig, duration_s: float, seed: int) -> None:
        self.cfg = driver
        self.duration_s = float(duration_s)
        rng = np.random.default_rng([int(seed), 0x7AC70])
        n = int(math.ceil(self.duration_s * GRID_HZ)) + 2
        dt = 1.0 / GRID_HZ
        self.t = np.arange(n) * dt
        # coloured lateral wander: exact OU discretisation
        sigma = driver.wander_cm / 100.0
        a = math.exp(-dt / driver.wander_tau_s)
        w = np.empty(n)
        w[0] = rng.normal(0.0, sigma)
        noise = rng.normal(0.0, sigma * math.sqrt(1.0 - a * a), n)
        for i in range(1, n):
            w[i] = a * w[i - 1] + noise[i]
        # occasional larger corrections (the driver notices the drift and steers back)
        corr = np.zeros(n)
        rate_hz = driver.correction_per_min / 60.0
        self.corrections: list[tuple[float, float]] = []
        level = 0.0
        t_ev = rng.exponential(1.0 / rate_hz) if rate_hz > 0 else math.inf
        dur = driver.correction_s
        while t_ev < self.duration_s:
            size = rng.normal(1.0, 0.3) * driver.correction_cm / 100.0
            # a correction moves towards the other side when already off to one side
            sign = -math.copysign(1.0, level) if abs(level) > 0.5 * driver.correction_cm / 100.0 \
                else rng.choice([-1.0, 1.0])
            step = sign * abs(size)
            self.corrections.append((float(t_ev), float(step)))
            i0 = int(t_ev * GRID_HZ)
            i1 = min(n, i0 + max(1, int(dur * GRID_HZ)))
            ramp = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, i1 - i0))
            # each correction adds its own smooth step (a sum of smooth steps is smooth, also
            # when one starts before the last one ended)
            corr[i0:i1] += step * ramp
            corr[i1:] += step
            level += step
            t_ev += rng.exponential(1.0 / rate_hz)
        # keep corrections from accumulating: they decay back over ~10 s
        if self.corrections:
            decay = math.exp(-dt / 10.0)
            out = np.empty(n)
            acc = 0.0
            prev = 0.0
            for i in range(n):
                acc = acc * decay + (corr[i] - prev)
                prev = corr[i]
                out[i] = acc
            corr = out
        self.y = w + corr
        # slowly drifting speed
        v0 = driver.speed_kmh / 3.6
        sj = v0 * driver.speed_jitter_pct / 100.0
        b = math.exp(-dt / 5.0)
        s = np.empty(n)
        s[0] = 0.0
        sn = rng.normal(0.0, sj * math.sqrt(1.0 - b * b), n)
        for i in range(1, n):
            s[i] = b * s[i - 1] + sn[i]
        self.v = np.maximum(0.05, v0 + s)
        self.x = np.concatenate([[0.0], np.cumsum(0.5 * (self.v[1:] + self.v[:-1]) * dt)])

    def _interp(self, arr: np.ndarray, t_s: float) -> float:
        f = min(max(t_s, 0.0), self.t[-1]) * GRID_HZ
        i = min(int(f), len(arr) - 2)
        r = f - i
        return float(arr[i] * (1.0 - r) + arr[i + 1] * r)

    def lateral_m(self, t_s: float) -> float:
        """Lateral position of the tractor's hitch point (m) at time ``t_s``."""
        return self._interp(self.y, t_s)

    def speed_mps(self, t_s: float) -> float:
        """True ground speed (m/s) at ``t_s``."""
        return self._interp(self.v, t_s)

    def distance_m(self, t_s: float) -> float:
        """Distance travelled (m) since t = 0."""
        return self._interp(self.x, t_s)


class Field:
    """Straight rows ``row_spacing_cm`` apart; a thin holder of the field settings."""

    def __init__(self, cfg: FieldConfig | None = None) -> None:
        self.cfg = cfg or FieldConfig()
        self.spacing_m = self.cfg.row_spacing_cm / 100.0

    def error_cm(self, y_m: float) -> float:
        """Lateral error of a tool-bar at ``y_m`` from its nearest row (cm, + = to +y)."""
        return row_error_cm(y_m, self.spacing_m)

    def crop_stage(self) -> str:
        """The thesis crop-stage label of this field: '<10', '10-15' or '>15' (cm)."""
        return crop_stage(self.cfg.crop_height_cm)


def crop_stage(height_cm: float) -> str:
    """Thesis crop-stage label for a crop height in cm."""
    if height_cm < 10.0:
        return "<10"
    if height_cm <= 15.0:
        return "10-15"
    return ">15"
