"""Crop rows composed from real photographs: real soil, real crop plants, real weeds.

A test tool for the row stage next to the procedural renderer (:mod:`ecu.sim.rowscene`): the
carrot-weed photos (:mod:`ecu.sim.realset`) have real light, soil, leaf shapes and weeds but
no single crop row with a known line.  :class:`PhotoRowScenes` cuts every crop plant and every
weed out of a set of photos (connected components of their labels, with their soft plant cover
as alpha), fills the plant pixels of each photo's soil by inpainting, and composes frames with
crop plants along a known row line and weeds anywhere:

- the row runs along image y (the travel axis), at lateral pixel ``row_px`` (x);
- crop plants every ``spacing_px`` (+-40 %, some left out as gaps), their centres scattered
  ``+-scatter_px`` about the line (seed drill wander), each turned by a random multiple of
  90 deg and mirrored at random;
- ``weeds`` weed plants (the carrot photos have 25-70 weeds per frame), patchy as weeds are
  in a field: ``clusters`` patch centres at random places, each weed ``N(0, cluster_px)``
  about one of them (``clusters = 0``: uniformly anywhere); ``in_row`` of them are set near the
  row line (intra-row weeds, which no lateral rule can tell from the crop);
- the truth is the row line and the composed vegetation mask (cover > 0.5).

Photos used for choosing anything and photos only measured are kept apart by building one
:class:`PhotoRowScenes` per :func:`ecu.sim.realset.split` half.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ecu.sim.realset import RealPhoto

__all__ = ["Sprite", "PhotoRowScene", "PhotoRowScenes"]


@dataclass(frozen=True)
class Sprite:
    """A plant cut from a photo: BGR ``uint8`` patch, ``float32`` alpha (its plant cover)."""

    patch: np.ndarray
    alpha: np.ndarray


@dataclass(frozen=True)
class PhotoRowScene:
    """One composed frame: BGR ``uint8`` (H, W, 3), the row's lateral px (image x), the
    vegetation truth (bool), the crop-only truth (bool) and the number of weeds placed."""

    frame: np.ndarray
    row_px: float
    plant: np.ndarray
    crop: np.ndarray
    weeds: int


def _sprites(photo: RealPhoto, label: int, min_px: int) -> list[Sprite]:
    lab = (photo.labels == label).astype(np.uint8)
    lab = cv2.dilate(lab, np.ones((3, 3), np.uint8))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(lab, connectivity=8)
    out = []
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i])
        if area < min_px:
            continue
        sel = comp[y:y + h, x:x + w] == i
        alpha = np.where(sel, photo.cover[y:y + h, x:x + w], 0.0).astype(np.float32)
        if float(alpha.sum()) < min_px / 2:
            continue
        out.append(Sprite(photo.frame[y:y + h, x:x + w].copy(), alpha))
    return out


def _soil(photo: RealPhoto) -> np.ndarray:
    """The photo with its plants inpainted away (soil texture and light kept)."""
    hole = cv2.dilate((photo.cover > 0.02).astype(np.uint8), np.ones((5, 5), np.uint8))
    return cv2.inpaint(photo.frame, hole, 5, cv2.INPAINT_TELEA)


class PhotoRowScenes:
    """Frames with a crop row composed from ``photos`` (see module doc)."""

    def __init__(self, photos: list[RealPhoto], min_sprite_px: int = 30) -> None:
        if not photos:
            raise ValueError("photos: expected at least one photo")
        self.soils = [_soil(p) for p in photos]
        self.crops = [s for p in photos for s in _sprites(p, 2, min_sprite_px)]
        self.weeds = [s for p in photos for s in _sprites(p, 1, 8)]
        if not self.crops or not self.weeds:
            raise ValueError("photos: expected crop (label 2) and weed (label 1) plants")
        self.shape = photos[0].frame.shape

    @staticmethod
    def _turned(s: Sprite, rng: np.random.Generator) -> Sprite:
        k = int(rng.integers(4))
        p, a = np.rot90(s.patch, k), np.rot90(s.alpha, k)
        if rng.random() < 0.5:
            p, a = p[:, ::-1], a[:, ::-1]
        return Sprite(np.ascontiguousarray(p), np.ascontiguousarray(a))

    @staticmethod
    def _paste(img: np.ndarray, cover: np.ndarray, s: Sprite, cx: float, cy: float) -> None:
        h, w = s.alpha.shape
        H, W = cover.shape
        x0, y0 = int(round(cx - w / 2)), int(round(cy - h / 2))
        xa, ya, xb, yb = max(0, x0), max(0, y0), min(W, x0 + w), min(H, y0 + h)
        if xa >= xb or ya >= yb:
            return
        a = s.alpha[ya - y0:yb - y0, xa - x0:xb - x0]
        p = s.patch[ya - y0:yb - y0, xa - x0:xb - x0].astype(np.float32)
        roi = img[ya:yb, xa:xb]
        roi[:] = roi * (1.0 - a[..., None]) + p * a[..., None]
        cover[ya:yb, xa:xb] = np.maximum(cover[ya:yb, xa:xb], a)

    def scene(self, rng: np.random.Generator, row_px: float, weeds: int = 30,
              spacing_px: float = 70.0, scatter_px: float = 4.0, gap_rate: float = 0.15,
              clusters: int = 3, cluster_px: float = 30.0, in_row: float = 0.1
              ) -> PhotoRowScene:
        """One frame with the row at lateral x ``row_px``; see the module doc for the rest."""
        H, W = self.shape[:2]
        img = self.soils[int(rng.integers(len(self.soils)))].astype(np.float32)
        cover = np.zeros((H, W), np.float32)
        centres = rng.uniform((0, 0), (W, H), (max(1, clusters), 2))
        for _ in range(int(weeds)):
            s = self._turned(self.weeds[int(rng.integers(len(self.weeds)))], rng)
            if rng.random() < in_row:
                x, y = row_px + rng.normal(0, 2 * scatter_px), rng.uniform(0, H)
            elif clusters > 0:
                x, y = centres[int(rng.integers(len(centres)))] + rng.normal(0, cluster_px, 2)
            else:
                x, y = rng.uniform(0, W), rng.uniform(0, H)
            self._paste(img, cover, s, x, y)
        crop_cover = np.zeros_like(cover)
        y = rng.uniform(0, spacing_px)
        while y < H + spacing_px / 2:
            if rng.random() >= gap_rate:
                s = self._turned(self.crops[int(rng.integers(len(self.crops)))], rng)
                cx = row_px + rng.uniform(-scatter_px, scatter_px)
                self._paste(img, crop_cover, s, cx, y)     # over the weeds
            y += spacing_px * rng.uniform(0.6, 1.4)
        frame = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return PhotoRowScene(frame, float(row_px), np.maximum(cover, crop_cover) > 0.5,
                             crop_cover > 0.5, int(weeds))
