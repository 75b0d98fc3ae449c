"""Camera degradations of a photograph, as cheap cameras and real light produce them.

Each function takes and returns a ``uint8`` (H, W, 3) BGR frame.  They are test tools: the
vision must hold on photos degraded this way (issue 10's generalisation check).

- :func:`white_balance` -- the camera balanced for ``assumed_k`` while the light was
  ``actual_k``: per-channel gains in linear light, from the colour of a black body at each
  temperature (Planck's law integrated over rough sRGB channel bands).
- :func:`exposure` -- ``ev`` stops more or less light, in linear light, clipped at white.
- :func:`jpeg` -- a JPEG encode / decode round trip at ``quality``.
- :func:`motion_blur` -- a box blur of ``length_px`` along image ``axis`` (travel during the
  exposure).

:data:`DEGRADATIONS` applies them to a photo at the camera's own resolution, before the ECU
resizes it (a camera balances, exposes, blurs and compresses its own full frame).  The motion
blur there is 7 px of an 816 px wide photo of ~45 cm: 3.9 mm, 1.2 ms of exposure at 12 km/h.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

__all__ = ["white_balance", "exposure", "jpeg", "motion_blur", "DEGRADATIONS", "srgb_to_linear",
           "linear_to_srgb"]

# rough centre wavelengths (nm) of a camera's blue, green and red filters
_BANDS_NM = (np.linspace(400, 500, 11), np.linspace(500, 600, 11), np.linspace(600, 700, 11))


def srgb_to_linear(frame: np.ndarray) -> np.ndarray:
    """``uint8`` sRGB -> ``float32`` linear 0..1."""
    x = frame.astype(np.float32) / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(lin: np.ndarray) -> np.ndarray:
    """``float32`` linear (clipped to 0..1) -> ``uint8`` sRGB."""
    x = np.clip(lin, 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)


def _blackbody_bgr(kelvin: float) -> np.ndarray:
    """Relative B, G, R of a black body at ``kelvin`` (Planck, summed over each band)."""
    h, c, k = 6.626e-34, 2.998e8, 1.381e-23
    out = []
    for lam_nm in _BANDS_NM:
        lam = lam_nm * 1e-9
        out.append(float(np.sum(1.0 / (lam ** 5 * (np.exp(h * c / (lam * k * kelvin)) - 1.0)))))
    v = np.array(out)
    return v / v[1]


def white_balance(frame: np.ndarray, actual_k: float, assumed_k: float = 5500.0) -> np.ndarray:
    """The frame as a camera balanced for ``assumed_k`` records light of ``actual_k``."""
    gains = _blackbody_bgr(actual_k) / _blackbody_bgr(assumed_k)
    return linear_to_srgb(srgb_to_linear(frame) * gains.astype(np.float32))


def exposure(frame: np.ndarray, ev: float) -> np.ndarray:
    """``ev`` stops of exposure (linear light x 2**ev, clipped at white)."""
    return linear_to_srgb(srgb_to_linear(frame) * np.float32(2.0 ** ev))


def jpeg(frame: np.ndarray, quality: int = 50) -> np.ndarray:
    """JPEG round trip at ``quality`` (0..100)."""
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def motion_blur(frame: np.ndarray, length_px: int = 7, axis: str = "y") -> np.ndarray:
    """Box blur of ``length_px`` along image ``axis`` ('x' or 'y')."""
    n = int(length_px)
    return cv2.blur(frame, (n, 1) if axis == "x" else (1, n))


#: The degradations of issue 10's generalisation check, by name.
DEGRADATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "wb_warm_1000K": lambda f: white_balance(f, 4500.0),
    "wb_cool_1000K": lambda f: white_balance(f, 6500.0),
    "ev_minus_2": lambda f: exposure(f, -2.0),
    "ev_plus_1.5": lambda f: exposure(f, 1.5),
    "jpeg_q50": lambda f: jpeg(f, 50),
    "motion_blur_7px": lambda f: motion_blur(f, 7, "y"),
}
