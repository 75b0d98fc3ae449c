"""The simulated field and the hand-driven tractor (deterministic from a seed).

Rows are straight and parallel to x, ``row_spacing_cm`` apart (76 cm = 30 in), row ``k`` at
``y = k * spacing``.  The tractor is driven by hand, without auto-steer, at a set speed.

**Lateral wander.**  A tractor cannot move sideways by itself: its lateral speed is
``u = v sin(heading)``, and the heading changes only as fast as the driver turns the wheel and the
tyres follow.  So the coloured process is the lateral speed, and the position is its integral::

    du/dt = -u / tau_u + noise          (Ornstein-Uhlenbeck, sd sigma_u, time tau_u = heading_tau_s)
    dy/dt =  u - y / T                  (the driver pulls the drift back over T = wander_tau_s)

``u`` is the heading's small steering errors (continuous: the heading does not jump), ``-y / T``
the driver's slow steering back towards the row he aims at.  ``y`` is the output of two
first-order lags in series, so it is smooth (its slope is the continuous ``u``); its standard
deviation is ``wander_cm`` (``sigma_u = sigma_y sqrt((tau_u + T) / (tau_u T^2))``, e.g. 3 cm,
T = 2 s, tau_u = 0.5 s: sigma_u = 3.4 cm/s, a heading of 1.2 deg rms at 6 km/h).  The
position's sd is the same at every speed (a driver holds the row to a distance, not to an
angle); the heading it implies is ``asin(u / v)`` (:meth:`TractorPath.heading_rad`).

On top come occasional larger corrections (a Poisson process of smooth raised-cosine steps of
about ``correction_cm`` over ``correction_s``, signs random, pulled back towards the row), and
the speed drifts slowly by ``speed_jitter_pct``.  The whole path is drawn once at construction on
a 100 Hz grid and read by linear interpolation, so ``lateral_m(t)`` is a pure function of ``t``.
The wander, the corrections and the speed each draw from their own random stream of the seed,
so a shorter trial is the start of a longer one with the same seed.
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


def wander_lateral_speed_sd(driver: DriverConfig) -> float:
    """Standard deviation (m/s) of the wander's lateral speed ``u`` that gives the position
    standard deviation ``wander_cm`` (see the module docstring)."""
    tu, tp = driver.heading_tau_s, driver.wander_tau_s
    return driver.wander_cm / 100.0 * math.sqrt((tu + tp) / (tu * tp * tp))


def wander(driver: DriverConfig, n: int, dt: float,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The wander's lateral speed ``u`` (m/s) and position ``y`` (m) on ``n`` steps of ``dt``:
    ``u`` an exact OU discretisation, ``y`` the exact response of ``dy/dt = u - y / T`` to ``u``
    linear over each step, both started in their joint stationary distribution."""
    tu, tp = driver.heading_tau_s, driver.wander_tau_s
    su = wander_lateral_speed_sd(driver)
    sy = driver.wander_cm / 100.0
    u = np.zeros(n)
    y = np.zeros(n)
    if sy == 0.0 or n == 0:
        return u, y
    a = math.exp(-dt / tu)
    z0 = rng.normal()                          # first, so the rest is a prefix of a longer path
    noise = rng.normal(0.0, su * math.sqrt(1.0 - a * a), n)
    # stationary start: cov(u, y) = su^2 tu T / (tu + T)
    c_uy = su * su * tu * tp / (tu + tp)
    u[0] = noise[0] / math.sqrt(1.0 - a * a)
    y0_sd = math.sqrt(max(0.0, sy * sy - c_uy * c_uy / (su * su)))
    y[0] = c_uy / (su * su) * u[0] + z0 * y0_sd
    for i in range(1, n):
        u[i] = a * u[i - 1] + noise[i]
    # y' = u - y/T with u linear between samples: exact step
    b = math.exp(-dt / tp)
    k1 = tp * (1.0 - b)                       # weight of a constant u over the step
    k2 = tp - tp * tp * (1.0 - b) / dt        # extra weight of its linear change
    for i in range(1, n):
        y[i] = b * y[i - 1] + k1 * u[i - 1] + k2 * (u[i] - u[i - 1])
    return u, y


class TractorPath:
    """Lateral position (m) and speed (m/s) of a hand-driven tractor over time (s).

    ``lateral_m(t)``, ``speed_mps(t)``, ``distance_m(t)`` for ``0 <= t <= duration_s``; beyond,
    the last value holds.
    """

    def __init__(self, driver: DriverConfig, duration_s: float, seed: int) -> None:
        self.cfg = driver
        self.duration_s = float(duration_s)
        # one random stream per component (each draws its numbers in time order), so the
        # first seconds of a path do not depend on the trial's duration
        rng_w, rng = (np.random.default_rng([int(seed), 0x7AC70, k]) for k in (1, 2))
        rng_v = np.random.default_rng([int(seed), 0x7AC70, 3])
        n = int(math.ceil(self.duration_s * GRID_HZ)) + 2
        dt = 1.0 / GRID_HZ
        self.t = np.arange(n) * dt
        self.u, w = wander(driver, n, dt, rng_w)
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
        sn = rng_v.normal(0.0, sj * math.sqrt(1.0 - b * b), n)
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

    def lateral_speed_mps(self, t_s: float) -> float:
        """Lateral speed of the wander (m/s) at ``t_s``, without the corrections' steps."""
        return self._interp(self.u, t_s)

    def heading_rad(self, t_s: float) -> float:
        """The tractor's heading from the rows (rad) that the wander's lateral speed implies."""
        v = self.speed_mps(t_s)
        return math.asin(max(-1.0, min(1.0, self.lateral_speed_mps(t_s) / v)))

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
