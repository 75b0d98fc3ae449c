"""Real annotated field photographs as test inputs (``../shared/realdata``, never in the repo).

:func:`realdata_dir` finds the folder (``$ROWSIGHT_REALDATA``, else ``<repo>/../shared/realdata``);
:func:`load_carrot_weed` reads the carrot-weed set at the ECU's frame size: per photo the frame
(area-resized, what a lower-resolution sensor integrates), the vegetation truth (a pixel is a
plant when more than half of its area is plant in the full-resolution mask) and the labels
(0 soil, 1 weed, 2 carrot; nearest).  :func:`nir_false_colour` builds the frame a red / NIR / red
camera would give of the same scene, by a documented reflectance model.

Holding out: :func:`split` gives the photos used to choose anything (``"tune"``, even positions
in name order) and the ones only measured (``"holdout"``, odd positions).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = ["RealPhoto", "realdata_dir", "load_carrot_weed", "nir_false_colour", "split", "iou",
           "exg_otsu_baseline", "segmentation_scores",
           "NIR_LEAF_PER_GREEN", "NIR_SOIL_PER_RED"]

#: NIR reflectance model of :func:`nir_false_colour`.  A green leaf reflects about 3x more
#: near-infrared (~45 %) than green (~15 %); soil reflects NIR about 1.2x its red (its spectrum
#: rises slowly with wavelength).
NIR_LEAF_PER_GREEN = 3.0
NIR_SOIL_PER_RED = 1.2


@dataclass(frozen=True)
class RealPhoto:
    """One photo at the ECU's frame size: ``frame`` BGR ``uint8`` (H, W, 3); ``plant`` bool
    (H, W) vegetation truth; ``cover`` float32 (H, W) plant fraction of each pixel's area;
    ``labels`` uint8 (H, W) 0 soil / 1 weed / 2 crop."""

    name: str
    frame: np.ndarray
    plant: np.ndarray
    cover: np.ndarray
    labels: np.ndarray


def realdata_dir() -> Path:
    """The shared real-data folder (it may not exist: callers skip with a clear message)."""
    env = os.environ.get("ROWSIGHT_REALDATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "realdata"


def load_carrot_weed(size: tuple[int, int] = (320, 240), root: Path | None = None
                     ) -> list[RealPhoto]:
    """Every photo of ``carrot-weed`` at ``size`` (width, height), in name order.

    Raises FileNotFoundError naming the folder when the set is not there."""
    base = (root or realdata_dir()) / "carrot-weed"
    names = sorted(p.stem for p in (base / "images").glob("*.jpg"))
    if not names:
        raise FileNotFoundError(f"{base}: no carrot-weed photos (images/*.jpg)")
    out = []
    for n in names:
        img = cv2.imread(str(base / "images" / f"{n}.jpg"), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(base / "masks" / f"{n}.png"), cv2.IMREAD_GRAYSCALE)
        lab = cv2.imread(str(base / "masks" / f"{n}_labels.png"), cv2.IMREAD_GRAYSCALE)
        if img is None or mask is None or lab is None:
            raise FileNotFoundError(f"{base}: {n}: image, mask or labels unreadable")
        cover = cv2.resize((mask > 127).astype(np.float32), size, interpolation=cv2.INTER_AREA)
        out.append(RealPhoto(n, cv2.resize(img, size, interpolation=cv2.INTER_AREA), cover > 0.5,
                             cover, cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)))
    return out


def full_resolution(photo_name: str, root: Path | None = None) -> np.ndarray:
    """The photo as stored (BGR ``uint8``), for degradations applied at the camera's own size."""
    p = (root or realdata_dir()) / "carrot-weed" / "images" / f"{photo_name}.jpg"
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{p}: unreadable")
    return img


def nir_false_colour(photo: RealPhoto) -> np.ndarray:
    """The (red, NIR, red) frame a false-colour NIR camera would give of ``photo``'s scene.

    Per pixel, with ``c`` its plant cover (0..1, from the full-resolution truth: mixed pixels
    mix): NIR = c * NIR_LEAF_PER_GREEN * green + (1 - c) * NIR_SOIL_PER_RED * red (the leaf's
    NIR follows its green, which carries its lighting), clipped to 255; red is the photo's red.
    """
    b, g, r = cv2.split(photo.frame.astype(np.float32))
    c = photo.cover
    nir = np.clip(c * NIR_LEAF_PER_GREEN * g + (1.0 - c) * NIR_SOIL_PER_RED * r, 0, 255)
    red = photo.frame[..., 2]
    return np.dstack([red, np.rint(nir).astype(np.uint8), red])


def split(photos: list[RealPhoto], part: str) -> list[RealPhoto]:
    """``"tune"``: the photos at even positions (what choices were made on); ``"holdout"``:
    the odd ones (only measured)."""
    if part not in ("tune", "holdout"):
        raise ValueError(f"part: expected tune or holdout, got {part!r}")
    return photos[0::2] if part == "tune" else photos[1::2]


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean (or 0/255) masks (1.0 when both are empty)."""
    p, t = pred > 0, truth > 0
    union = int(np.count_nonzero(p | t))
    return 1.0 if union == 0 else int(np.count_nonzero(p & t)) / union


def exg_otsu_baseline(frame: np.ndarray) -> np.ndarray:
    """The classic two-line baseline: ExG = 2G - R - B of a BGR frame, Otsu's threshold on its
    min-max scaled histogram; bool mask."""
    f = frame.astype(np.float32)
    e = 2 * f[..., 1] - f[..., 2] - f[..., 0]
    u = cv2.normalize(e, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    t, _ = cv2.threshold(u, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return u > t


def segmentation_scores(photos: list[RealPhoto], segment) -> dict:
    """Vegetation IoU of ``segment(frame) -> mask`` on ``photos``: mean, min, per photo."""
    v = np.array([iou(segment(p.frame), p.plant) for p in photos])
    return {"iou_mean": round(float(v.mean()), 4), "iou_min": round(float(v.min()), 4),
            "photos": len(photos)}
