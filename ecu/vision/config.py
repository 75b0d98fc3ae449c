"""Config sections of the vision pipeline (row cameras, plant segmentation, row offset, ground)."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, flag, section, text


@dataclass(frozen=True)
class PlantConfig(Section):
    """BPPD plant segmentation: hue band (degrees, 0..360) and per-frame percentile bounds."""

    color_order: str = choice("bgr", ("bgr", "rgb"), "channel order of input frames")
    hue_min_deg: float = bounded(45.0, 0.0, 360.0, "deg")
    hue_max_deg: float = bounded(105.0, 0.0, 360.0, "deg")
    sat_lo_pct: float = bounded(45.0, 0.0, 100.0, "%", "thesis/issue value 33; 45 by default "
                                "(fused p95 on seeds 1..5 and 7: 1.36 -> 1.29 cm with the value "
                                "bounds below): rejects more low-saturation soil and straw")
    sat_hi_pct: float = bounded(100.0, 0.0, 100.0, "%", "thesis/issue value 99; 100 by default "
                                "because with plants under 1 % of the frame (corn 0-5 cm) the "
                                "99th percentile lies inside the plant pixels and removes them")
    val_lo_pct: float = bounded(1.0, 0.0, 100.0, "%", "thesis/issue value 15; 1 by default: "
                                "when plants cover more than 15 % of the frame and are darker "
                                "than the soil (over-exposure clips the soil to white, an "
                                "implement shadow darkens part of the row) the 15th percentile "
                                "lies inside the plant pixels and removes them")
    val_hi_pct: float = bounded(100.0, 0.0, 100.0, "%", "thesis/issue value 95; 100 by default: "
                                "with plants over 5 % of the frame and brighter than the soil "
                                "(corn > 10 cm) the 95th percentile cuts the brightest leaves")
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
    crop: str = choice("generic", ("generic", "soy", "corn"),
                       "the crop in the field (the farmer knows it): generic and soy use the "
                       "occupancy estimate as is at full resolution; corn runs the pipeline "
                       "on the frame downsampled 2x and adds the stem vote (rows.stem_line) "
                       "around the estimate, which locates the stem line of tall corn whose "
                       "canopy mass is not centred on the stems (fused p95 |err| on rendered "
                       "scenes, seed 2: 1.24 -> 0.67 cm, at about the same cost per camera)")
    peak_percentile: float = bounded(95.0, 0.0, 100.0, "%")
    agree_px: float = bounded(30.0, 0.0, 4096.0, "px",
                              "offsets closer than this are averaged; else the stronger camera wins")
    min_plant_px: int = bounded(60, 1, 1_000_000, "px", "fewer mask pixels than this = no row "
                                "(60 px = 2.4 cm^2 at 0.2 cm/px: about one corn leaf at 0-5 cm)")
    centroid: str = choice("occupancy", ("thesis", "peak", "band", "occupancy"),
                           "thesis: centroid of all indices >= the percentile; peak: only those "
                           "within peak_band_px of the strongest smoothed column; band: "
                           "contiguous band above band_frac of the peak; occupancy: peak of the "
                           "segment-occupancy profile, then the median of per-segment centroids")
    peak_band_px: int = bounded(40, 1, 4096, "px", "band width around the peak ('peak' method)")
    band_frac: float = bounded(0.25, 0.0, 1.0, "", "band method: keep the contiguous band where "
                               "the smoothed sums are >= this fraction of their peak")
    smooth_px: int = bounded(9, 1, 255, "px", "box smoothing of the sums to find the peak")
    segments: int = bounded(16, 1, 256, "", "occupancy: travel-axis segments of the window")
    occ_dilate_px: int = bounded(9, 1, 255, "px", "occupancy: a segment counts for a lateral "
                                 "index when it has plant pixels within +-occ_dilate_px/2")
    line_band_px: int = bounded(40, 1, 4096, "px", "occupancy: band around the occupancy peak "
                                "in which the per-segment centroids are taken")
    line_min_px: int = bounded(3, 1, 100000, "px", "occupancy: a segment needs this many plant "
                               "pixels in the band to give a centroid")
    line_estimator: str = choice("band", ("median", "wmedian", "mean", "band"), "occupancy: "
                                 "median / count-weighted median of per-segment centroids, mean "
                                 "of the band, or the band method around the occupancy peak")
    joint_peak: bool = flag(True, "occupancy: locate the row on the sum of both cameras' "
                            "occupancy profiles (the row recurs in both, weeds do not)")
    fusion_strength: str = choice("occupancy", ("column_sum", "occupancy"),
                                  "disagreeing cameras: the winner has the larger column_sum "
                                  "(thesis: plant pixels in the column at the centroid) or the "
                                  "larger occupancy (segments with plants at the centroid)")
    full_coverage: float = bounded(0.5, 0.01, 1.0, "", "plant fraction of the travel length at "
                                   "the row that counts as confidence 1")
    left: RowCameraConfig = section(RowCameraConfig)
    right: RowCameraConfig = section(RowCameraConfig)
