"""Field disturbances of the closed-loop simulator (deterministic from a seed).

A real field is not the straight rows and smooth ride of an ideal simulation.  Each model here
has one amplitude in :class:`ecu.sim.config.DisturbanceConfig` (``[sim.disturbance]``), scaled
together by the ``difficulty`` preset; the shapes (spectra) are fixed by their physics:

**Soil side force** (``soil_force_cm``, ``soil_wavelength_m``).  The tines or shanks of a
cultivator meet soil of varying strength (clods, compacted patches, wheel tracks, moisture);
the side force on the tool-bar is the imbalance between its left and right tools, so it varies
over the length of those patches.  The linkage and the stabilizer discs are compliant: a side
force F moves the tool-bar by F / k.  Modelled as a lateral displacement of the point the
linkage pulls the tool-bar back to (``Implement.step``'s ``side_m``), a band-limited random
process in *distance* with its power at the wavelength ``soil_wavelength_m`` (one octave wide,
log-normal in wavenumber): in time its frequency is ``v / wavelength``, so a faster pass shakes
the tool-bar faster.  The wavelength is the soil texture's: loose sand crumbles into short
patches, clay breaks into large clods and long compacted streaks.  (Floating tool-bars only, the
stabilizer rig and a pivot hitch on its loose arms: a side-shift cylinder holds the tool-bar
rigidly.)

**Row irregularity.**  ``row_wander_cm``: the seed drill itself wandered when the field was
sown (its hitch sways, the driver corrected), so the row line deviates from straight by a
band-limited process in distance with its power at :data:`ROW_WANDER_WAVELENGTH_M` (a drill's
sway at sowing speed), on top of the renderer's slow meander.  ``plant_offset_cm``: stems scatter
about the row line (seeds bounce in the furrow).  ``plant_lean_deg``: plants lean from vertical
(wind, light, wheel wash), so the canopy a camera sees from above sits ``height x tan(lean)``
beside its stem: the taller the crop, the more the visible row scatters (both go to the
renderer's per-plant lateral scatter, :func:`plant_scatter_cm`).

**Camera view from bounce** (``roll_deg``).  The tool-bar bounces on its tyres and gauge wheels
over rough ground (a narrow-band oscillation at the natural frequency :data:`BOUNCE_HZ` of a
mounted implement); the bounce rolls it a little, and a camera at height h, tilted
:data:`CAMERA_TILT_DEG` from vertical, sees the ground move sideways by
``h * roll / cos^2(tilt)`` (1.16 cm per 0.5 deg at the thesis's 1.0 m and 30 deg).  The tool-bar
does not move: only what the cameras see does (both the same way: the tool-bar is rigid).

**Valve and hoses** (``[sim.analog] valve_lag_s``, :class:`ecu.sim.dynamics.Cylinder`): the flow
follows the solenoid with a first-order lag, so the bang-bang analog controller overshoots.

The driver's steering corrections are :class:`ecu.sim.field.TractorPath` (``[sim.driver]``).
"""

from __future__ import annotations

import math

import numpy as np

from ecu.sim.config import DisturbanceConfig

#: wavelength (m) of the seed drill's sway at sowing, the row wander's spectral peak
ROW_WANDER_WAVELENGTH_M = 8.0
#: natural frequency (Hz) of a mounted tool-bar bouncing on its tyres / gauge wheels
BOUNCE_HZ = 2.0
#: the thesis rig's row cameras: height above the ground (m) and tilt from vertical (deg)
CAMERA_HEIGHT_M = 1.0
CAMERA_TILT_DEG = 30.0
#: grid of the spatial processes (m) and of the time processes (s)
DX_M = 0.02
DT_S = 0.01
#: log-normal band: standard deviation of ln(frequency) (about one octave full width)
BAND_SIGMA = 0.35


def band_noise(rng: np.random.Generator, n: int, step: float, peak: float, rms: float,
               sigma: float = BAND_SIGMA) -> np.ndarray:
    """``n`` samples, ``step`` apart, of zero-mean Gaussian noise whose power spectrum is a
    log-normal band about ``peak`` (1/step units: cycles per m or Hz) with ``sigma`` the standard
    deviation of ln(f), scaled to ``rms`` exactly.  All zeros when ``rms`` is 0."""
    if rms <= 0.0 or n < 4:
        return np.zeros(max(n, 0))
    m = 1 << int(math.ceil(math.log2(n)))      # a power of two: the FFT is fast
    f = np.fft.rfftfreq(m, step)
    with np.errstate(divide="ignore"):
        shape = np.exp(-0.5 * (np.log(np.where(f > 0, f, 1e-300) / peak) / sigma) ** 2)
    shape[0] = 0.0
    spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * np.sqrt(shape)
    x = np.fft.irfft(spec, m)[:n]
    x -= x.mean()
    s = float(np.sqrt(np.mean(x * x)))
    return x * (rms / s) if s > 0 else x


def plant_scatter_cm(cfg: DisturbanceConfig, height_cm: float) -> float:
    """Lateral scatter (1 sigma, cm) of the plants seen from above about the row line: stem
    offset and canopy lean (``height x tan(lean)``) together, times the difficulty."""
    k = cfg.scale()
    lean = height_cm * math.tan(math.radians(cfg.plant_lean_deg * k))
    return float(math.hypot(cfg.plant_offset_cm * k, lean))


class FieldDisturbances:
    """The disturbance signals of one trial, drawn once from ``seed``.

    ``soil_m(x)`` (lateral displacement of the linkage's pull point, m) and ``row_m(x)`` (the row
    line's deviation, m) at along-track distance ``x`` (m); ``view_cm(t)`` (sideways move of
    the row cameras' view, cm) at time ``t`` (s).  Beyond the drawn range the last value holds.
    """

    def __init__(self, cfg: DisturbanceConfig, distance_m: float, duration_s: float,
                 seed: int) -> None:
        self.cfg = cfg
        k = cfg.scale()
        rng = np.random.default_rng([int(seed), 0xD157])
        nx = int(math.ceil(max(distance_m, 1.0) / DX_M)) + 2
        nt = int(math.ceil(max(duration_s, 1.0) / DT_S)) + 2
        self.soil = band_noise(rng, nx, DX_M, 1.0 / cfg.soil_wavelength_m,
                               cfg.soil_force_cm * k / 100.0)
        self.row = band_noise(rng, nx, DX_M, 1.0 / ROW_WANDER_WAVELENGTH_M,
                              cfg.row_wander_cm * k / 100.0)
        roll = band_noise(rng, nt, DT_S, BOUNCE_HZ, math.radians(cfg.roll_deg * k),
                          sigma=0.15)
        cos_t = math.cos(math.radians(CAMERA_TILT_DEG))
        self.view = CAMERA_HEIGHT_M * 100.0 * np.tan(roll) / (cos_t * cos_t)

    @staticmethod
    def _at(arr: np.ndarray, u: float, step: float) -> float:
        f = min(max(u / step, 0.0), len(arr) - 1.000001)
        i = int(f)
        r = f - i
        return float(arr[i] * (1.0 - r) + arr[i + 1] * r)

    def soil_m(self, x_m: float) -> float:
        """Lateral displacement (m) of the linkage's pull point by the soil at ``x_m``."""
        return self._at(self.soil, x_m, DX_M)

    def row_m(self, x_m: float) -> float:
        """Deviation (m, + = to +y) of the row line from straight at ``x_m``."""
        return self._at(self.row, x_m, DX_M)

    def view_cm(self, t_s: float) -> float:
        """Sideways move (cm, + = to +y) of the row cameras' view at ``t_s``."""
        return self._at(self.view, t_s, DT_S)
