"""Guiding rods: the mechanical row feeler the thesis compared its vision system with.

Two spring-centred rods hang from the tool-bar either side of the row and trail along it over
:data:`CONTACT_LENGTH_CM`; the stems between them push them sideways and a potentiometer on
their pivot gives the analog hitch controller its guidance voltage (no ECU in the loop).

What they feel (``[sim.rods]``, :class:`ecu.sim.config.RodsConfig`):

* a plant shorter than ``contact_height_cm`` passes under the rods: unfelt;
* a taller one pushes with a stiffness that grows with its height, ``k = r (h - contact) /
  (stiff - contact)`` clipped to 0..1 (a young stem bends under the rod; from
  ``stiff_height_cm`` on a soybean stem holds it; ``r`` is :data:`STEM_STIFFNESS`, the crop's
  stem against a soybean stem of the same height), against the rods' centring spring
  (stiffness 1 = one stiff stem): the deflection is ``sum(k_i y_i) / (1 + sum(k_i))`` with ``y_i`` each stem's lateral
  offset from the rods' centre, so few or soft stems pull the reading towards "centred";
* weeds within the rods' reach push too (:data:`WEED_STIFFNESS` of a crop stem of their height;
  weeds grow with the crop: heights exponential with mean :data:`WEED_HEIGHT_FRACTION` of the
  crop's), so weeds deflect the reading;
* stems beyond ``span_cm`` are out of reach; the rods swing with the lag :data:`ROD_LAG_S`.

Voltage: the rods' full reach is the controller's full swing, ``V = centre_voltage + deflection x
(max_voltage - centre_voltage) / span_cm`` (the sign asks the hitch to move towards the row).
The plants are the row renderer's own (:class:`ecu.sim.rowscene.RowField`'s ``plant_x_cm``,
``plant_y_cm`` and ``weed_xy_cm``): the rods feel the stems the cameras see.
"""

from __future__ import annotations

import math

import numpy as np

from ecu.sim.config import AnalogControllerConfig, RodsConfig

CONTACT_LENGTH_CM = 30.0     # length of row the rods trail along
ROD_LAG_S = 0.05             # rods' swing (mass on a spring, friction in the pivot)
WEED_STIFFNESS = 0.3         # a weed stem's stiffness relative to a crop stem of its height
WEED_HEIGHT_FRACTION = 0.5   # mean weed height / crop height
PLANT_VIGOUR = (0.7, 1.3)    # plant height spread about the crop height (uniform factor)
#: bending stiffness of a crop's stem against a soybean stem of the same height.  A stem bends
#: as a cantilever, stiffness ~ E d^4 / h^3: a soybean stem is 3-5 mm thick at 15-25 cm, a young
#: corn stalk (its rolled leaf sheaths) 10-15 mm, so (d_corn / d_soy)^4 is 16-250; 20 means a
#: corn plant holds the rods as soon as it reaches them (as the thesis found: rods do better in
#: tall stiff crops)
STEM_STIFFNESS = {"soy": 1.0, "corn": 20.0}


class GuidingRods:
    """The rods over one row (see the module docstring).

    :param field: the row renderer's field (plant and weed positions, tiled every
        ``field.length_m``).
    :param crop_height_cm: the crop's height; plant heights scatter by :data:`PLANT_VIGOUR`.
    """

    def __init__(self, cfg: RodsConfig, analog: AnalogControllerConfig, field,
                 crop_height_cm: float, seed: int) -> None:
        self.cfg = cfg
        self.centre_v = analog.centre_voltage
        self.volts_per_cm = (analog.max_voltage - analog.centre_voltage) / cfg.span_cm
        self.period_cm = float(field.length_m) * 100.0
        rng = np.random.default_rng([int(seed), 0x20D5])
        px, py = np.asarray(field.plant_x_cm, float), np.asarray(field.plant_y_cm, float)
        ph = crop_height_cm * rng.uniform(*PLANT_VIGOUR, px.size)
        w = np.asarray(field.weed_xy_cm, float).reshape(-1, 2)
        wh = crop_height_cm * rng.exponential(WEED_HEIGHT_FRACTION, len(w))
        x = np.concatenate([px, w[:, 0]])
        y = np.concatenate([py, w[:, 1]])
        crop_k = self.stiffness(ph, STEM_STIFFNESS.get(getattr(field, "crop", "soy"), 1.0))
        k = np.concatenate([crop_k, WEED_STIFFNESS * self.stiffness(wh)])
        keep = k > 0
        x, y, k = x[keep], y[keep], k[keep]
        order = np.argsort(x)
        x, y, k = x[order], y[order], k[order]
        # one period before and after, so a window never wraps
        p = self.period_cm
        self._x = np.concatenate([x - p, x, x + p])
        self._y = np.concatenate([y, y, y])
        self._k = np.concatenate([k, k, k])
        self.deflection = 0.0

    def stiffness(self, height_cm: np.ndarray, ratio: float = 1.0) -> np.ndarray:
        """Stem stiffness (0..1) against the rods of stems ``height_cm`` tall, ``ratio`` times
        as stiff as soybean stems of that height (:data:`STEM_STIFFNESS`)."""
        c = self.cfg
        return np.clip(ratio * (np.asarray(height_cm, float) - c.contact_height_cm) /
                       (c.stiff_height_cm - c.contact_height_cm), 0.0, 1.0)

    def feel_cm(self, along_cm: float, lateral_cm: float) -> float:
        """The rods' static deflection (cm, + = the row lies to +y of their centre) with their
        tips at ``along_cm`` and their centre at ``lateral_cm`` (the renderer's strip frame)."""
        a = along_cm % self.period_cm
        i0, i1 = np.searchsorted(self._x, (a - CONTACT_LENGTH_CM, a))
        dy = self._y[i0:i1] - lateral_cm
        k = self._k[i0:i1]
        near = np.abs(dy) < self.cfg.span_cm
        kk = k[near]
        d = float(np.dot(kk, dy[near])) / (1.0 + float(kk.sum()))
        return max(-self.cfg.span_cm, min(self.cfg.span_cm, d))

    def step(self, dt_s: float, along_cm: float, lateral_cm: float) -> float:
        """Advance the rods by ``dt_s``; returns the guidance voltage (V)."""
        target = self.feel_cm(along_cm, lateral_cm)
        self.deflection += (target - self.deflection) * (1.0 - math.exp(-dt_s / ROD_LAG_S))
        return self.centre_v + self.deflection * self.volts_per_cm
