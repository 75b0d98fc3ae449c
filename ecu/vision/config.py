"""Config sections of the vision pipeline (row cameras, plant segmentation, row offset, ground)."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, flag, section, text
from ecu.errors import InputError

BANDS = "bgrn"   # letters of PlantConfig.channels: blue, green, red, near-infrared


def parse_channels(channels: str) -> str:
    """``channels`` checked: three letters from ``b g r n`` naming each channel of the frame in
    order (``"bgr"`` as OpenCV decodes, ``"rgb"``, ``"rnr"`` for a red/NIR/red camera), with
    a green or a NIR band and something to compare it with."""
    c = str(channels).lower()
    if len(c) != 3 or any(ch not in BANDS for ch in c):
        raise InputError(f"plants.channels: expected 3 letters from b, g, r, n (one per frame "
                         f"channel, e.g. 'bgr', 'rgb', 'rnr'), got {channels!r}")
    if "n" not in c and "g" not in c:
        raise InputError(f"plants.channels: expected a green (g) or near-infrared (n) band, got "
                         f"{channels!r}")
    target = "n" if "n" in c else "g"
    if all(ch == target for ch in c):
        raise InputError(f"plants.channels: expected a reference band besides {target!r}, got "
                         f"{channels!r}")
    return c


@dataclass(frozen=True)
class PlantConfig(Section):
    """Plant segmentation (see :mod:`ecu.vision.plants`): the method, the frame's bands, and the
    thesis band-pass bounds (used only by ``method = "thesis"``)."""

    RENAMED = {"color_order": "channels"}

    method: str = choice("index", ("index", "thesis"),
                         "index: vegetation index (ExG without a NIR band, NIR - red with one) "
                         "with Otsu's per-frame threshold above a physical floor; thesis: the "
                         "thesis HSV band-pass with per-frame percentiles and a 3x3 opening")
    channels: str = text("bgr", "what each channel of the decoded frame holds, in order, three "
                         "letters from b g r n (n = near-infrared): bgr (OpenCV's decode), "
                         "rgb, or e.g. rnr for a red/NIR/red false-colour camera")
    psf_sigma_px: float = bounded(0.8, 0.0, 2.0, "px", "index method: standard deviation of the "
                                  "camera's blur (optics, sensor, demosaicing, compression) at "
                                  "the frame's resolution, as a Gaussian point spread "
                                  "function; the index is sharpened by the first-order inverse "
                                  "of that blur before the threshold (0 = off; 0.7-0.9 px "
                                  "measured on the carrot-weed photos at 320 x 240)")
    hue_min_deg: float = bounded(45.0, 0.0, 360.0, "deg", "thesis method: lowest plant hue")
    hue_max_deg: float = bounded(105.0, 0.0, 360.0, "deg", "thesis method: highest plant hue")
    sat_lo_pct: float = bounded(33.0, 0.0, 100.0, "%", "thesis method: saturation floor, this "
                                "percentile of the frame's saturation (thesis 33)")
    sat_hi_pct: float = bounded(99.0, 0.0, 100.0, "%", "thesis method: saturation ceiling "
                                "percentile (thesis 99)")
    val_lo_pct: float = bounded(15.0, 0.0, 100.0, "%", "thesis method: value floor percentile "
                                "(thesis 15)")
    val_hi_pct: float = bounded(95.0, 0.0, 100.0, "%", "thesis method: value ceiling "
                                "percentile (thesis 95)")
    opening_kernel_px: int = bounded(3, 1, 15, "px", "thesis method: elliptical opening kernel "
                                     "(1 = off); the index method never opens (it would erase "
                                     "leaves 1-2 px wide)")

    def cross_check(self) -> list[str]:
        out = []
        for lo, hi in (("hue_min_deg", "hue_max_deg"), ("sat_lo_pct", "sat_hi_pct"),
                       ("val_lo_pct", "val_hi_pct")):
            if getattr(self, lo) > getattr(self, hi):
                out.append(f"{lo}: must be <= {hi} ({getattr(self, hi)!r}), got {getattr(self, lo)!r}")
        try:
            parse_channels(self.channels)
        except InputError as e:
            out.append(str(e).removeprefix("plants."))
        if self.method == "thesis" and self.channels not in ("bgr", "rgb"):
            out.append(f"channels: the thesis method needs a true-colour frame (bgr or rgb), "
                       f"got {self.channels!r}")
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
    pivot_lateral_cm: float = bounded(0.0, -1000.0, 1000.0, "cm",
                                      "pivot hitches (orientation.source not none): the "
                                      "camera's optical centre relative to the hitch pivot, "
                                      "across travel, + towards the larger lateral pixel index")
    pivot_forward_cm: float = bounded(-70.0, -1000.0, 1000.0, "cm",
                                      "the same along travel, + ahead of the pivot (default: "
                                      "the simulator's rig, cameras 50 cm ahead of a tool-bar "
                                      "120 cm behind the hitch pivot)")


@dataclass(frozen=True)
class RowConfig(Section):
    """Row offset from the column-sum histogram, and the two-camera fusion rule."""

    REMOVED = {"peak_band_px": "the 'peak' centroid was removed: it was never better than "
                               "'band' or 'occupancy' on rendered or real-photo rows"}

    travel_axis: str = choice("x", ("x", "y"), "image axis along the direction of travel")
    crop: str = choice("generic", ("generic", "soy", "corn"),
                       "the crop in the field (the farmer knows it): generic and soy use the "
                       "occupancy estimate as is at full resolution; corn runs the pipeline "
                       "on the frame downsampled 2x and adds the stem vote (rows.stem_line) "
                       "around the estimate, which locates the stem line of tall corn whose "
                       "canopy mass is not centred on the stems (fused p95 |err| on rendered "
                       "scenes, seed 2: 1.24 -> 0.67 cm, at about the same cost per camera)")
    peak_percentile: float = bounded(95.0, 0.0, 100.0, "%", "thesis centroid: the lateral "
                                     "indices whose plant count is at or above this "
                                     "percentile of the counts make the row (thesis 95)")
    agree_px: float = bounded(30.0, 0.0, 4096.0, "px", "two cameras agree when their offsets "
                              "differ by at most this (30 px = 6 cm at 0.2 cm/px, half a "
                              "seedling's spread): averaged; else the stronger camera wins")
    min_plant_px: int = bounded(60, 1, 1_000_000, "px", "fewer mask pixels than this = no plant "
                                "in view, no row (60 px = 2.4 cm^2 at 0.2 cm/px: about one corn "
                                "leaf at 0-5 cm)")
    centroid: str = choice("occupancy", ("thesis", "band", "occupancy"),
                           "thesis: count-weighted centroid of the indices at or above the "
                           "peak_percentile; band: the contiguous band around the strongest "
                           "smoothed index, above band_frac of it; occupancy (default, best on "
                           "rendered and real-photo rows): the line the plants recur on along "
                           "the travel (segment occupancy), then line_estimator around it")
    band_frac: float = bounded(0.25, 0.0, 1.0, "", "band: the row's band ends where the "
                               "smoothed plant count falls below this fraction of its peak "
                               "(leaves thin out away from the stems)")
    smooth_px: int = bounded(9, 1, 255, "px", "box smoothing of the lateral profiles (9 px = "
                             "1.8 cm at 0.2 cm/px: a stem and its jitter about the line)")
    segments: int = bounded(16, 1, 256, "", "occupancy: the travel length is cut into this many "
                            "pieces (16 of 320 px = 4 cm each at 0.2 cm/px); a row recurs in "
                            "most, a weed only in the few it spans")
    occ_dilate_px: int = bounded(9, 1, 255, "px", "occupancy: a piece counts for a lateral "
                                 "index when it has plant pixels within +-occ_dilate_px/2 (the "
                                 "plants' scatter about the seed line)")
    line_band_px: int = bounded(40, 1, 4096, "px", "occupancy: width of the row's band about "
                                "the occupancy peak (40 px = 8 cm at 0.2 cm/px: a seedling "
                                "row's leaves); also how far the next candidate line must be "
                                "for the confidence's distinctness")
    line_min_px: int = bounded(3, 1, 100000, "px", "occupancy, median: a piece needs this many "
                               "plant pixels in the band to give a centroid")
    line_estimator: str = choice("band", ("median", "band"), "occupancy: band (default): the "
                                 "count-weighted centroid of the band about the occupancy "
                                 "peak; median: the median of the pieces' centroids in it")
    joint_peak: bool = flag(True, "occupancy: locate the row on the sum of both cameras' "
                            "occupancy profiles (the row recurs in both, weeds do not)")
    fusion_strength: str = choice("occupancy", ("column_sum", "occupancy"),
                                  "disagreeing cameras: the winner has the larger column_sum "
                                  "(thesis: plant pixels in the column at the centroid) or the "
                                  "larger occupancy (pieces with plants at the centroid)")
    full_coverage: float = bounded(0.5, 0.01, 1.0, "", "plant fraction of the travel length at "
                                   "the row that counts as full coverage in the confidence")
    left: RowCameraConfig = section(RowCameraConfig)
    right: RowCameraConfig = section(RowCameraConfig)


@dataclass(frozen=True)
class OrientationConfig(Section):
    """Tool-bar orientation for pivot hitches and the compensation of the row offsets (thesis
    appendix C; see :mod:`ecu.vision.orientation`).  Angles: + = the tool-bar turned from the
    travel axis towards the larger lateral pixel index at its front (the simulator's yaw_rad).
    Sources: ``row_cameras`` and ``ground_camera`` estimate it from images, ``bus`` reads a hitch
    angle sensor (:mod:`ecu.isobus.hitch_angle`), ``none`` does not compensate."""

    REMOVED = {"crab_steps": "the row's direction now comes from the row line's angle in each "
                             "frame (orientation.row_angle_gain), not a fit of row offsets over "
                             "control steps",
               "crab_gain": "replaced by orientation.row_angle_gain"}

    source: str = choice("none", ("none", "row_cameras", "ground_camera", "bus"),
                         "none: no compensation (stabilizer and sideshift hitches, whose "
                         "tool-bar does not turn); row_cameras: direction of the ground motion "
                         "in the row cameras' own frames; ground_camera: the ground tracker's "
                         "motion heading (only when the ground camera is on the tool-bar); bus: "
                         "a hitch angle sensor on the pivot broadcasting the implement's yaw "
                         "(HitchAngle, Proprietary B PGN 65353, dbc/hitch_angle.dbc; see "
                         "bus_address and bus_timeout_s)")
    tool_forward_cm: float = bounded(-120.0, -1000.0, 1000.0, "cm",
                                     "the guided line of the tool-bar (whose lateral error is "
                                     "steered to 0) relative to the pivot along travel, "
                                     "+ ahead; it lies on the implement's centre line")
    min_shift_px: float = bounded(4.0, 0.0, 1000.0, "px", "row_cameras: a ground shift along "
                                  "travel below this (full-resolution px per frame) is too slow "
                                  "to give a direction: not valid")
    min_response: float = bounded(0.6, 0.0, 1.0, "", "row_cameras: a normalised correlation "
                                  "peak of the ground profiles below this (texture-less or "
                                  "blurred ground, a frame that does not follow): not valid")
    max_deg: float = bounded(20.0, 1.0, 45.0, "deg", "a raw direction beyond +-max_deg is "
                             "implausible for a pivot hitch: not valid")
    median_frames: int = bounded(3, 1, 15, "", "robust median over the last valid raw angles")
    filter_gain: float = bounded(0.6, 0.01, 1.0, "", "first-order filter: weight of the new "
                                 "median per frame (1 = no smoothing)")
    row_angle_gain: float = bounded(0.03, 0.001, 1.0, "", "row_cameras: weight per control "
                                    "step of the row line's angle in the image (straight-"
                                    "drilled rows: minus the camera's turn, about 1 deg of "
                                    "scatter a frame from the leaves) against the orientation "
                                    "carried from frame to frame by the frames' rotation")
    hold_frames: int = bounded(6, 1, 100, "", "consecutive frames without a valid direction "
                               "after which the orientation is not valid (no compensation)")
    bus_address: int = bounded(-1, -1, 253, "", "bus: the source address (0..253) of the "
                               "hitch angle sensor whose HitchAngle is used; -1 = any sender "
                               "that claimed an address on the bus (with two sensors, the "
                               "newest frame wins: set the address)")
    # 3 cycles of HitchAngle's 20 ms (dbc/hitch_angle.dbc GenMsgCycleTime; the lower bound is
    # one cycle: tests/unit/test_orientation_bus.py checks both against the DBC), as ISO
    # 11783-7 receivers treat the 100 ms speed messages as stale after 300 ms
    bus_timeout_s: float = bounded(0.06, 0.02, 5.0, "s", "bus: a hitch angle older than this "
                                   "(default 3 cycles of the sensor's 20 ms) is stale: not "
                                   "valid, no compensation, until a new one arrives")

