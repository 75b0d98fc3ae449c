"""The simulated field and the hand-driven tractor (deterministic from a seed).

Rows are straight and parallel to x, ``row_spacing_cm`` apart (76 cm = 30 in), row ``k`` at
``y = k * spacing``.  The tractor is driven by hand, without auto-steer, at a set speed.

**Lateral wander.**  A tractor cannot move sideways by itself: its lateral speed is
``dy/dt = v sin(heading)``, the heading turns at the yaw rate ``v tan(steer) / wheelbase``, and
the steering angle changes only as fast as the driver's hands move the wheel.  So the random
part is the driver's steering error, and heading and position follow from it through the
driver's own corrections (three first-order lags in series, all speeds as ``v sin(angle)``)::

    ds/dt = -s / tau_s + noise      steering error, correlation time tau_s = steering_tau_s
    du/dt = (s - u) / tau_h         heading follows the steering; the driver straightens it
                                    over tau_h = heading_tau_s
    dy/dt =  u - y / T              position: the heading's integral, the driver steering a
                                    drift back to his line over T = wander_tau_s

Position, lateral speed and lateral acceleration (``v`` x yaw rate) are all continuous: the
path is as smooth as a tractor's.  The noise is scaled so the position's standard deviation is
``wander_cm`` at every speed (a driver holds the row to a distance, not to an angle); the lateral
speed's sd follows (:func:`wander_lateral_speed_sd`: 2.4 cm/s at the defaults, a heading of
0.8 deg rms at 6 km/h, 0.4 deg at 12 km/h; :meth:`TractorPath.heading_rad`).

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
import scipy.linalg

from ecu.sim.config import DriverConfig, FieldConfig

GRID_HZ = 100.0


def nearest_row_m(y_m: float, spacing_m: float) -> float:
    """Lateral position (m) of the row nearest to ``y_m``."""
    return round(y_m / spacing_m) * spacing_m


def row_error_cm(y_m: float, spacing_m: float) -> float:
    """Lateral error (cm) of a point from its nearest row: point minus row, +y positive."""
    return (y_m - nearest_row_m(y_m, spacing_m)) * 100.0


def _wander_system(driver: DriverConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wander's linear system ``x' = A x + B w`` (state steering, heading, position; ``w``
    unit white noise) with the noise gain that gives the position sd ``wander_cm``, and its
    stationary covariance ``P``, as (A, B, P)."""
    ts, th, tp = driver.steering_tau_s, driver.heading_tau_s, driver.wander_tau_s
    A = np.array([[-1.0 / ts, 0.0, 0.0],
                  [1.0 / th, -1.0 / th, 0.0],
                  [0.0, 1.0, -1.0 / tp]])
    B = np.array([[1.0], [0.0], [0.0]])
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    k = driver.wander_cm / 100.0 / math.sqrt(P[2, 2])
    return A, B * k, P * (k * k)


def wander_covariance(driver: DriverConfig) -> np.ndarray:
    """Stationary covariance of (steering, heading, position, lateral speed) of the wander, in
    m/s and m (heading and steering as the lateral speed they ask for, ``v sin(angle)``)."""
    _, _, P = _wander_system(driver)
    # lateral speed dy/dt = heading - position / T: a linear read-out of the state
    c = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, -1.0 / driver.wander_tau_s]])
    return c @ P @ c.T


def wander_lateral_speed_sd(driver: DriverConfig) -> float:
    """Standard deviation (m/s) of the wander's lateral speed ``dy/dt``."""
    return math.sqrt(wander_covariance(driver)[3, 3])


def wander(driver: DriverConfig, n: int, dt: float,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The wander's heading term ``u`` (m/s, ``v sin(heading)`` before the pull-back) and
    position ``y`` (m) on ``n`` steps of ``dt``: the exact discretisation of the linear system
    (Van Loan: transition ``expm(A dt)``, noise covariance over the step), started in its
    stationary distribution."""
    u = np.zeros(n)
    y = np.zeros(n)
    if driver.wander_cm == 0.0 or n == 0:
        return u, y
    A, B, P = _wander_system(driver)
    m = A.shape[0]
    # Van Loan: expm([[-A, BB'], [0, A']] dt) holds the step's transition and noise covariance
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = -A
    M[:m, m:] = B @ B.T
    M[m:, m:] = A.T
    E = scipy.linalg.expm(M * dt)
    F = E[m:, m:].T
    Q = F @ E[:m, m:]
    Lq = np.linalg.cholesky(0.5 * (Q + Q.T) + 1e-30 * np.eye(m))
    z = rng.normal(size=(n, m))                # one draw per step, in time order
    x = np.empty((n, m))
    x[0] = np.linalg.cholesky(P) @ z[0]
    kick = z @ Lq.T
    for i in range(1, n):
        x[i] = F @ x[i - 1] + kick[i]
    return x[:, 1].copy(), x[:, 2].copy()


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
        #: the wander's lateral speed dy/dt (m/s): v sin(heading)
        self.vy = self.u - w / driver.wander_tau_s if driver.wander_cm > 0 else np.zeros(n)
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
            n_ramp = max(1, int(dur * GRID_HZ))
            i1 = min(n, i0 + n_ramp)
            # the whole step's shape, cut at the end of the trial (so it is the same in a
            # longer trial of the seed)
            ramp = (0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, n_ramp)))[:i1 - i0]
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
        return self._interp(self.vy, t_s)

    def heading_rad(self, t_s: float) -> float:
        """The tractor's heading from the rows (rad) that the wander's lateral speed implies
        (``asin(dy/dt / v)``)."""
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
