"""Config sections of the vision pipeline (row cameras, plant segmentation, row offset, ground)."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, section, text


@dataclass(frozen=True)
class PlantConfig(Section):
    """BPPD plant segmentation: hue band (degrees, 0..360) and per-frame percentile bounds."""

    color_order: str = choice("bgr", ("bgr", "rgb"), "channel order of input frames")
    hue_min_deg: float = bounded(45.0, 0.0, 360.0, "deg")
    hue_max_deg: float = bounded(105.0, 0.0, 360.0, "deg")
    sat_lo_pct: float = bounded(33.0, 0.0, 100.0, "%")
    sat_hi_pct: float = bounded(99.0, 0.0, 100.0, "%")
    val_lo_pct: float = bounded(15.0, 0.0, 100.0, "%")
    val_hi_pct: float = bounded(95.0, 0.0, 100.0, "%")
    opening_kernel_px: int = bounded(3, 1, 15, "px", "elliptical opening kernel size (1 = off)")

    def cross_check(self) -> list[str]:
        out = []
        for lo, hi in (("hue_min_deg", "hue_max_deg"), ("sat_lo_pct", "sat_hi_pct"),
                       ("val_lo_pct", "val_hi_pct")):
            if getattr(self, lo) > getattr(self, hi):
                out.append(f"{lo}: must be <= {hi} ({getattr(self, hi)!r}), got {getattr(self, lo)!r}")
        return out


@dataclass(frozen=True)
class RowCameraConfig(Section):
    """One row camera: where frames come from and how pixels map to centimetres."""

    source: str = text("", "cv2.VideoCapture source: device index, video file or image pattern")
    cm_per_px: float = bounded(0.2, 0.001, 10.0, "cm/px")
    mount_offset_cm: float = bounded(0.0, -200.0, 200.0, "cm",
                                     "lateral offset of the camera's optical centre from the "
                                     "line where it should see its row (added to its offset)")
    width_px: int = bounded(320, 16, 4096, "px")
    height_px: int = bounded(240, 16, 4096, "px")


@dataclass(frozen=True)
class RowConfig(Section):
    """Row offset from the column-sum histogram, and the two-camera fusion rule."""

    travel_axis: str = choice("x", ("x", "y"), "image axis along the direction of travel")
    peak_percentile: float = bounded(95.0, 0.0, 100.0, "%")
    agree_px: float = bounded(30.0, 0.0, 4096.0, "px",
                              "offsets closer than this are averaged; else the stronger camera wins")
    min_plant_px: int = bounded(20, 1, 1_000_000, "px", "fewer mask pixels than this = no row")
    centroid: str = choice("band", ("thesis", "peak", "band"),
                           "thesis: centroid of all indices >= the percentile; peak: only those "
                           "within peak_band_px of the strongest smoothed column")
    peak_band_px: int = bounded(40, 1, 4096, "px", "band width around the peak ('peak' method)")
    band_frac: float = bounded(0.5, 0.0, 1.0, "", "band method: keep the contiguous band where "
                               "the smoothed sums are >= this fraction of their peak")
    smooth_px: int = bounded(9, 1, 255, "px", "box smoothing of the sums to find the peak")
    full_coverage: float = bounded(0.5, 0.01, 1.0, "", "plant fraction of the travel length at "
                                   "the row that counts as confidence 1")
    left: RowCameraConfig = section(RowCameraConfig)
    right: RowCameraConfig = section(RowCameraConfig)
