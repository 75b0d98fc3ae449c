"""What the ECU sees, drawn for a person: the plant mask tinted over the frame, the row line
and its offset.  ``uint8`` BGR in, ``uint8`` BGR out (a new array)."""

from __future__ import annotations

import cv2
import numpy as np

from ecu.vision.rows import RowEstimate

__all__ = ["draw_overlay"]

PLANT_TINT_BGR = (255, 0, 255)   # magenta: stands out from both leaves and soil
ROW_BGR = (0, 255, 255)          # yellow row line
CENTRE_BGR = (255, 255, 255)     # the image centre line (offset 0)


def draw_overlay(frame: np.ndarray, mask: np.ndarray, est: RowEstimate | None,
                 travel_axis: str = "x", alpha: float = 0.45) -> np.ndarray:
    """``frame`` (BGR, any channels shown as they are) with plant pixels (``mask`` > 0) tinted,
    the centre line, the detected row line (``est.centroid_px`` along the lateral axis), and the
    offset (cm) and confidence written in a corner; "no row" when ``est`` is not valid."""
    out = frame.copy()
    sel = mask > 0
    if np.any(sel):
        tint = np.empty_like(out)
        tint[:] = PLANT_TINT_BGR
        blend = cv2.addWeighted(out, 1.0 - alpha, tint, alpha, 0.0)
        out[sel] = blend[sel]
    h, w = out.shape[:2]

    def line(pos: float, colour: tuple[int, int, int], width: int) -> None:
        p = int(round(pos))
        if travel_axis == "x":     # the row runs along image x: a horizontal line at y = pos
            cv2.line(out, (0, p), (w - 1, p), colour, width, cv2.LINE_AA)
        else:
            cv2.line(out, (p, 0), (p, h - 1), colour, width, cv2.LINE_AA)

    line((h if travel_axis == "x" else w) / 2.0, CENTRE_BGR, 1)
    if est is not None and est.valid and est.centroid_px is not None:
        line(est.centroid_px, ROW_BGR, 2)
        text = f"{est.offset_cm:+.1f} cm  conf {est.confidence:.2f}"
    else:
        text = "no row"
    scale = max(0.35, min(1.0, w / 640.0))
    cv2.putText(out, text, (4, int(16 * scale / 0.5)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (4, int(16 * scale / 0.5)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (255, 255, 255), 1, cv2.LINE_AA)
    return out
