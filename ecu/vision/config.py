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
                                     "lateral offset of the camera centre from the tool-bar centre")
    width_px: int = bounded(320, 16, 4096, "px")
    height_px: int = bounded(240, 16, 4096, "px")


@dataclass(frozen=True)
class RowConfig(Section):
    """Row offset from the column-sum histogram, and the two-camera fusion rule."""

    travel_axis: str = choice("x", ("x", "y"), "image axis along the direction of travel")
    peak_percentile: float = bounded(95.0, 0.0, 100.0, "%")
    agree_px: float = bounded(30.0, 0.0, 4096.0, "px",
                              "offsets closer than this are averaged; else the stronger camera wins")
    min_plant_px: int = bounded(1, 1, 1_000_000, "px", "fewer mask pixels than this = no row")
    left: RowCameraConfig = section(RowCameraConfig)
    right: RowCameraConfig = section(RowCameraConfig)
