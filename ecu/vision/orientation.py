"""Pivot hitches: the tool-bar's orientation from the row cameras' own frames, and the
compensation of each camera's row offset for it (thesis appendix C).

Frames and signs (one convention for the math, the config and the simulator):

* the **pivot frame** (cm): ``x`` lateral, + towards the larger lateral pixel index of the row
  cameras (the simulator's field ``+y``); ``y`` along travel, + ahead.  The hitch pivot is the
  origin.  A camera sits at ``(rows.<cam>.pivot_lateral_cm, rows.<cam>.pivot_forward_cm)``,
  the guided line of the tool-bar at ``(0, orientation.tool_forward_cm)``.
* ``theta`` (rad; deg in the config and logs): the tool-bar's yaw from the travel axis, + when
  its forward axis turns towards ``+x`` (the simulator's ``ImplementState.yaw_rad``).

**C.1**, the rigid rotation about the pivot ``(x_p, y_p)`` (:func:`rotation_c1`)::

    M = [[ r, s, (1 - r) x_p - s y_p ],
         [-s, r, s x_p + (1 - r) y_p ]]      r = cos(theta), s = sin(theta)

maps a point of the un-turned tool-bar to where it is when the tool-bar has turned by
``theta``: ``x' = x_p + r (x - x_p) + s (y - y_p)``.

**C.2**, derived from C.1 (:func:`lateral_shift_cm`): take the image centroid as the origin of
the image's ground frame and ``(x_p, y_p)`` the pivot in that frame (``= -`` the camera's
position relative to the pivot).  C.1 moves the centroid to ``x' = (1 - r) x_p - s y_p``; with
``x_p = R cos(phi)``, ``y_p = R sin(phi)`` (``R = sqrt(x_p^2 + y_p^2)``, ``phi = atan2(y_p, x_p)``)
``r x_p + s y_p = R cos(theta - phi)``, so the positional error of the centroid is exactly::

    Vx = x_p - sqrt(x_p^2 + y_p^2) * sin(theta + pi/2 - atan2(y_p, x_p))         (C.2)

(the term the thesis text lost is ``pi/2``); for small angles ``Vx ~= theta^2 / 2 x_p - theta y_p``.
Example: a camera 200 cm lateral and 50 cm along travel from the pivot moves 3.60 cm
sideways at 5 deg (4.36 cm from the 50 cm arm, -0.76 cm from the 200 cm arm; 1.99 cm at 2.5 deg).

**Compensation** (:func:`compensate_cm`): a camera turned by ``theta`` measures the row along its
own, turned lateral axis: its offset (less its ``mount_offset_cm``) is the field-lateral
distance to its row divided by ``cos(theta)``.  The guided line moved sideways too, by
``s * tool_forward_cm``: what the hitch must correct is the row's offset from the guided line,
so the camera's offset becomes::

    o_tool = (o - mount) cos(theta) + mount + dVx

where ``dVx`` (:func:`false_lateral_cm`) is the lateral shift of the camera by C.1 minus that of
the guided line, ``x_c (r - 1) + (y_c - y_tool) s``: zero for a camera on the guided line.

**Orientation from the row cameras** (:class:`MotionOrientation`), two measurements fused:

* the frame's **rotation** from the previous frame: the ground shift ``(d_travel, d_lateral)``
  px by integral projections of the grey frames (:meth:`MotionOrientation.shift`), the lateral
  shift measured on each half (along travel) of the part both frames see; a turn moves the
  two halves sideways in opposite directions, so their difference over the halves' distance
  is the turn between the frames (0.02-0.03 deg rms a frame on rendered soy).  It carries the
  orientation from frame to frame, like a gyro, with no lag and a slow random walk;
* the **row line's angle** in the frame (:func:`ecu.vision.rows.row_angle_deg`, from the
  row detector's segment counts at each control step): the rows are drilled straight along
  the travel, so it is minus the camera's turn from them; about 1 deg of scatter a frame
  (the leaves), no drift.  It anchors the orientation: a running mean of the first
  ``1 / row_angle_gain`` angles, then a first-order filter of weight ``row_angle_gain``.

The direction of the ground motion ``atan2(d_lateral, d_travel)`` (median of the last
``median_frames``, filtered with ``filter_gain``) is the orientation only until the first row
angle: it includes the camera's crab (its sideways speed over its speed: the tractor
wandering, the hitch steering, the tool-bar turning), which the row angle does not.  Not valid:
shift below ``min_shift_px`` (too slow), correlation response below ``min_response``, a raw
angle beyond ``max_deg`` (until anchored; then such a frame's sideways jerk is left out of the
motion direction but its rotation counts); after ``hold_frames`` frames without a valid shift the orientation
is not valid and the offsets are not compensated.  The row angle is relative to the row: a
row that curves (the simulator's 1.5 cm meander over 8 m turns by up to 0.67 deg) moves it.

**Orientation from the bus** (source ``bus``, :meth:`RowOrientation.observe_bus`): a hitch angle
sensor on the pivot broadcasts the hitch angle, which on a tool-pivoting hitch is the
tool-bar's yaw ``theta`` in the convention above (``HitchAngle``, ``dbc/hitch_angle.dbc``,
every 20 ms; received by :class:`ecu.isobus.hitch_angle.HitchAngleReceiver`).  The newest
message decides validity: at most ``bus_timeout_s`` old, an angle (not the sensor's error /
not available) within ``max_deg``; else not valid until a good message comes.  The angle used
is the one at the capture time of the row frames being compensated, linear between the two
messages received around it (a frame is up to a frame period older than the newest angle:
on the simulated pivot this halves the orientation error at the frames' time, p95 0.27 ->
0.16 deg with an ideal sensor).  No filter: the sensor measures the angle itself.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import cv2
import numpy as np

from ecu.errors import InputError
from ecu.health import Health
from ecu.vision.config import OrientationConfig, RowCameraConfig

__all__ = ["rotation_c1", "apply_c1", "lateral_shift_cm", "false_lateral_cm", "compensate_cm",
           "OrientationSample", "MotionOrientation", "RowOrientation", "make_row_orientation"]


# ------------------------------------------------------------------------------ the math
def rotation_c1(theta_rad: float, x_p: float, y_p: float) -> np.ndarray:
    """C.1: the 2 x 3 matrix of the rotation by ``theta_rad`` about the pivot ``(x_p, y_p)``
    (same units as the points it maps; OpenCV's ``getRotationMatrix2D`` layout)."""
    r, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[r, s, (1.0 - r) * x_p - s * y_p],
                     [-s, r, s * x_p + (1.0 - r) * y_p]], dtype=np.float64)


def apply_c1(m: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """``m @ (x, y, 1)``: where the point ``(x, y)`` goes."""
    out = m @ np.array([x, y, 1.0])
    return float(out[0]), float(out[1])


def lateral_shift_cm(theta_rad: float, x_p: float, y_p: float) -> float:
    """C.2, exact: the lateral positional error (cm) of the image centroid when the pivot lies
    at ``(x_p, y_p)`` cm from it (lateral, along travel) and the tool-bar turns by ``theta``."""
    return x_p - math.hypot(x_p, y_p) * math.sin(theta_rad + math.pi / 2 - math.atan2(y_p, x_p))


def false_lateral_cm(theta_rad: float, cam_lateral_cm: float, cam_forward_cm: float,
                     tool_forward_cm: float) -> float:
    """How far (cm, lateral) a camera at ``(cam_lateral, cam_forward)`` from the pivot moves
    sideways relative to the guided line at ``(0, tool_forward)`` when the tool-bar turns by
    ``theta``: C.2 of the camera minus C.2 of the guided line (pivot = minus the position)."""
    return (lateral_shift_cm(theta_rad, -cam_lateral_cm, -cam_forward_cm)
            - lateral_shift_cm(theta_rad, 0.0, -tool_forward_cm))


def compensate_cm(offset_cm: float, theta_rad: float, cam: RowCameraConfig,
                  tool_forward_cm: float) -> float:
    """A camera's row offset (cm, as :func:`ecu.vision.rows.offset_cm` gives it) turned into the
    offset of the row from the guided line of an un-turned tool-bar (see the module doc)."""
    seen = (offset_cm - cam.mount_offset_cm) * math.cos(theta_rad)
    return seen + cam.mount_offset_cm + false_lateral_cm(
        theta_rad, cam.pivot_lateral_cm, cam.pivot_forward_cm, tool_forward_cm)


# ------------------------------------------------------------------------------ estimation
@dataclass(frozen=True)
class OrientationSample:
    """One camera's orientation after a frame.

    ``theta_deg`` filtered (NaN when not valid), ``raw_deg`` this frame's direction (NaN when
    none), ``shift_px`` ground motion along travel this frame (full-resolution px),
    ``response`` the phase-correlation peak, ``valid``, ``reason`` why not ('' when valid).
    """

    t_s: float
    theta_deg: float
    raw_deg: float
    shift_px: float
    response: float
    valid: bool
    reason: str = ""


TOO_SLOW = "too slow for a direction"
LOW_RESPONSE = "low correlation response"
IMPLAUSIBLE = "implausible direction"
NO_FRAME = "no previous frame"


def ncc_lags(a: np.ndarray, b: np.ndarray, lags: int, n: int) -> np.ndarray:
    """Normalised cross-correlation of ``b[:n]`` with ``a[k:k + n]`` for ``k = 0..lags - 1``
    (1-D ``float32`` arrays, ``a.size >= lags + n - 1``): one value in -1..1 per lag, up to
    rounding (OpenCV's ``TM_CCOEFF_NORMED``; 0 where a window or ``b`` is flat)."""
    img = np.asarray(a[:lags + n - 1], dtype=np.float32).reshape(1, -1)
    tpl = np.asarray(b[:n], dtype=np.float32).reshape(1, -1)
    lo, hi = cv2.minMaxLoc(tpl)[:2]
    lo2, hi2 = cv2.minMaxLoc(img)[:2]
    if lo == hi or lo2 == hi2:
        return np.zeros(lags, dtype=np.float32)
    c = cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED).ravel()
    bad = np.isnan(c)
    if bad.any():
        c[bad] = 0.0
    return c


def ncc_peak(c: np.ndarray) -> tuple[float, float, bool]:
    """(sub-sample lag of the maximum by a parabola through its neighbours, the maximum, whether
    it lies inside the range rather than at an end); the maximum clipped to 1 (rounding)."""
    k = int(np.argmax(c))
    inside = 0 < k < c.size - 1
    top = float(c[k])
    if inside:
        cl, cr = float(c[k - 1]), float(c[k + 1])
        den = cl - 2.0 * top + cr
        if den < 0:
            return k + 0.5 * (cl - cr) / den, min(1.0, top), True
    return float(k), min(1.0, top), inside


#: largest ground motion along travel searched, as a fraction of the travel length of the frame
MAX_TRAVEL_FRAC = 0.5
#: largest lateral shift searched, px either way (20 deg at 67 px of travel per frame)
MAX_LATERAL_PX = 40


class MotionOrientation:
    """Orientation of one row camera from the ground motion between its consecutive frames
    (see the module doc).  ``update(frame, t_s) -> OrientationSample``.

    The global shift comes from integral projections of the grey frame: the column sums give
    the motion along travel (NCC of the two frames' profiles over lags ``0..W/2``); the row sums
    of the part both frames see give the lateral shift (NCC over ``+-MAX_LATERAL_PX``); each
    peak is refined by a parabola.  The peak NCC values are the ``response`` (the smaller).

    ``travel_axis``: ``rows.travel_axis``; ``cam_forward_cm`` / ``cm_per_px``: the camera's
    position along travel from the pivot and its ground resolution (for the correction of its
    sideways speed when the tool-bar turns).
    """

    def __init__(self, cfg: OrientationConfig | None = None, travel_axis: str = "x",
                 cam_forward_cm: float = 0.0, cm_per_px: float = 0.2) -> None:
        if travel_axis not in ("x", "y"):
            raise InputError(f"rows.travel_axis: expected one of x, y, got {travel_axis!r}")
        self.cfg = cfg or OrientationConfig()
        self.travel_axis = travel_axis
        self.cam_forward_cm = float(cam_forward_cm)
        self.cm_per_px = float(cm_per_px)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self._raw: deque[float] = deque(maxlen=self.cfg.median_frames)
        self._motion: float | None = None    # rad, filtered direction of the ground motion
        self._theta: float | None = None     # rad, the orientation (rotation + row angle)
        self._anchored = False               # _theta has seen a row angle since it started
        self._refs = 0                       # row angles since it was anchored
        self._misses = 0
        self.last: OrientationSample | None = None
        self.frames = 0
        self.valid_frames = 0

    def reset(self) -> None:
        """Forget the previous frame and the filter (after a camera fault)."""
        self._prev = None
        self._raw.clear()
        self._motion = None
        self._theta = None
        self._anchored = False
        self._misses = 0

    def row_angle(self, angle_deg: float | None) -> None:
        """The row line's direction (deg, :func:`ecu.vision.rows.row_angle_deg`) the detector
        found in the newest frame fed to :meth:`update` (None or NaN: no row).  The rows are
        drilled straight along the travel, so the row's angle in the image is minus the
        camera's turn from it: the orientation moves towards it by ``row_angle_gain`` (by
        ``1 / n`` for the ``n``-th angle while that is larger: a mean of the first ones)."""
        if angle_deg is None or not math.isfinite(angle_deg) or self._theta is None:
            return
        ref = -math.radians(float(angle_deg))
        if abs(ref) > math.radians(self.cfg.max_deg):
            return
        # a running mean of the first 1 / row_angle_gain angles (each carried along by the
        # rotation since), then the first-order filter
        self._refs = self._refs + 1 if self._anchored else 1
        self._anchored = True
        self._theta += max(self.cfg.row_angle_gain, 1.0 / self._refs) * (ref - self._theta)
        if self.last is not None and self.last.valid:
            self.last = dataclasses.replace(self.last, theta_deg=math.degrees(self._theta))

    def _grey(self, frame: np.ndarray) -> np.ndarray:
        """Grey ``uint8`` frame with travel along axis 1."""
        if frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8:
            g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        elif frame.ndim == 2 and frame.dtype == np.uint8:
            g = frame
        else:
            raise InputError(f"frame: expected uint8 (H, W, 3) or (H, W), got {frame.dtype} "
                             f"{tuple(frame.shape)}")
        return np.ascontiguousarray(g.T) if self.travel_axis == "y" else g

    def shift(self, prev: tuple[np.ndarray, np.ndarray], g: np.ndarray,
              col: np.ndarray) -> tuple[float, float, float, float, bool, float]:
        """(ground motion against travel px, lateral px, rotation rad, response, peaks inside
        the ranges, response of the lateral shifts alone) from the previous (grey, column profile) to this grey frame and its column
        profile.  The lateral shift is measured on each half (along travel) of the part both
        frames see: their mean is the lateral shift, their difference over the halves'
        distance the frame's rotation (a turn moves the two halves sideways in opposite
        directions about the image centre)."""
        pg, pcol = prev
        h, w = g.shape
        dmax = int(w * MAX_TRAVEL_FRAC)
        d, r1, in1 = ncc_peak(ncc_lags(pcol, col, dmax + 1, w - dmax))
        di = min(dmax, max(0, int(round(d))))
        lat = min(MAX_LATERAL_PX, (h - 8) // 2)
        half = (w - di) // 2
        out = []
        for a in (0, half):
            rc = cv2.reduce(g[:, a:a + half], 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
            rp = cv2.reduce(pg[:, a + di:a + di + half], 1, cv2.REDUCE_SUM,
                            dtype=cv2.CV_32F).ravel()
            # this frame's row v shows the previous frame's row v - e
            out.append(ncc_peak(ncc_lags(rp, rc[lat:], 2 * lat + 1, h - 2 * lat)))
        (k1, ra, ia), (k2, rb, ib) = out
        e1, e2 = lat - k1, lat - k2
        return (d, 0.5 * (e1 + e2), -(e2 - e1) / max(1, half), min(r1, ra, rb),
                in1 and ia and ib, min(ra, rb))

    def update(self, frame: np.ndarray, t_s: float) -> OrientationSample:
        """Feed the next frame (``uint8``); returns the orientation after it."""
        cfg = self.cfg
        g = self._grey(frame)
        col = cv2.reduce(g, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
        self.frames += 1
        prev, self._prev = self._prev, (g, col)
        raw = shift = resp = math.nan
        turn = 0.0
        why = NO_FRAME
        if prev is not None and prev[0].shape == g.shape:
            d_trav, d_lat, turn, resp, inside, resp_lat = self.shift(prev, g, col)
            shift = d_trav
            # a sideways jerk brings new ground in at the side, which lowers the travel
            # profiles' correlation, not the halves': once anchored, the halves' response
            # judges the rotation (a wrong travel shift would misalign the halves too)
            jerk = self._anchored and resp_lat >= cfg.min_response
            if d_trav < cfg.min_shift_px:
                why = TOO_SLOW
            elif resp < cfg.min_response and not jerk:
                why = LOW_RESPONSE
            elif not inside:
                why = IMPLAUSIBLE
            else:
                a = math.atan2(d_lat, d_trav)
                if abs(math.degrees(a)) <= cfg.max_deg and resp >= cfg.min_response:
                    raw, why = a, ""
                elif self._anchored:
                    why = ""      # a sideways jerk (crab), but the rotation holds
                else:
                    why = IMPLAUSIBLE
        if not why:
            if math.isfinite(raw):
                self._raw.append(raw)
                med = statistics.median(self._raw)
                old = self._motion
                self._motion = med if old is None else old + cfg.filter_gain * (med - old)
            # the frame's rotation carries the orientation from frame to frame; until a row
            # angle anchors it, the direction of the ground motion stands in (with the crab)
            self._theta = self._theta + turn if self._anchored else self._motion
            self._misses = 0
        else:
            self._misses += 1
            if self._misses >= cfg.hold_frames:
                self._theta = self._motion = None
                self._anchored = False
                self._raw.clear()
        valid = self._theta is not None
        if valid:
            self.valid_frames += 1
        s = OrientationSample(t_s, math.degrees(self._theta) if valid else math.nan,
                              math.degrees(raw) if math.isfinite(raw) else math.nan,
                              float(shift), float(resp) if math.isfinite(resp) else math.nan,
                              valid, "" if valid else why)
        self.last = s
        return s


NO_BUS_MESSAGE = "no hitch angle message (HitchAngle, PGN 65353)"


def _angle_at(recent: Any, t_s: float, latest_deg: float) -> float:
    """The hitch angle at ``t_s`` (s) from ``recent`` messages (oldest first): linear between
    the two with angles received on either side of it; ``latest_deg`` when ``t_s`` is not
    between two of them."""
    prev = None
    for m in recent:
        if m.angle_deg is None:
            continue
        if m.t_s >= t_s:
            if m.t_s == t_s or (prev is not None and m.t_s <= prev.t_s):
                return float(m.angle_deg)
            if prev is None:            # older than every message kept
                return latest_deg
            w = (t_s - prev.t_s) / (m.t_s - prev.t_s)
            return float(prev.angle_deg + w * (m.angle_deg - prev.angle_deg))
        prev = m
    return latest_deg


class RowOrientation:
    """The tool-bar orientation of a pivot hitch and the compensation of the row offsets.

    ``observe(camera, frame, t_s)`` (``camera`` 'left' or 'right') feeds every row frame
    (source ``row_cameras``); ``observe_heading(heading_deg, valid, t_s)`` the ground tracker's
    motion heading (source ``ground_camera``); ``observe_bus(msg, now)`` the newest hitch angle
    from the bus at each control step (source ``bus``).  ``theta_deg()`` is the mean of the
    valid cameras (one rigid tool-bar), the ground camera's or the sensor's angle, or None;
    :meth:`correct` is the hook :class:`ecu.vision.rows.RowDetector` applies to each camera's
    estimate before fusion.
    """

    def __init__(self, cfg: OrientationConfig, left: RowCameraConfig, right: RowCameraConfig,
                 travel_axis: str = "x") -> None:
        self.cfg = cfg
        self.cams = {"left": left, "right": right}
        self.estimators = {name: MotionOrientation(cfg, travel_axis, c.pivot_forward_cm,
                                                   c.cm_per_px)
                           for name, c in self.cams.items()}
        self._heading: OrientationSample | None = None
        self._heading_ref: float | None = None
        self._bus: OrientationSample | None = None
        self._bus_degraded = False        # the sensor says its angle is less accurate
        self.applied = 0
        self.last_correction_cm: dict[str, float] = {}
        #: the capture time (s) of the row frames the present control step compensates (set
        #: by the row-guidance part before each estimate; None when unknown)
        self.frames_at_s: float | None = None
        #: sim only (``ecu simulate --orientation truth``): a callable giving the true yaw
        #: (deg) at a capture time (None: now), used instead of the estimate, to measure the
        #: ceiling of the compensation
        self.truth: Callable[[float | None], float] | None = None

    def observe(self, camera: str, frame: np.ndarray, t_s: float) -> OrientationSample | None:
        """Feed one row frame of ``camera`` ('left' / 'right'); None when the source is not
        ``row_cameras``."""
        if self.cfg.source != "row_cameras":
            return None
        return self.estimators[camera].update(frame, t_s)

    def observe_heading(self, heading_deg: float, valid: bool, t_s: float) -> None:
        """Feed the ground tracker's ground-motion heading (deg, 0..360 in its image).  The
        heading of straight travel is taken as the first valid heading's nearest multiple of
        90 deg; the orientation is the difference (source ``ground_camera``)."""
        if self.cfg.source != "ground_camera":
            return
        ok = bool(valid) and math.isfinite(heading_deg)
        if ok and self._heading_ref is None:
            self._heading_ref = 90.0 * round(heading_deg / 90.0)
        th = math.nan
        if ok and self._heading_ref is not None:
            th = (heading_deg - self._heading_ref + 180.0) % 360.0 - 180.0
            ok = abs(th) <= self.cfg.max_deg
        self._heading = OrientationSample(t_s, th if ok else math.nan, th, math.nan, math.nan,
                                          ok, "" if ok else "no valid ground-camera heading")

    def observe_bus(self, msg: Any, now: float, at_s: float | None = None,
                    recent: Any = ()) -> OrientationSample | None:
        """The newest hitch angle from the bus as of ``now`` (s): ``msg`` an
        :class:`ecu.isobus.hitch_angle.HitchAngleMsg` (``angle_deg`` None when the sensor sent
        error / not available, ``reason``, ``t_s`` received, ``degraded``) or None before the
        first.  Valid while it is at most ``bus_timeout_s`` old, has an angle and that angle is
        within ``max_deg``; a later good message makes it valid again (source ``bus``; None
        for the other sources).

        ``at_s``: the capture time (s) of the row frames this control step compensates, and
        ``recent`` the last messages (oldest first): the orientation is then the angle at
        ``at_s``, linear between the two messages received around it (a frame is up to a
        frame period older than the newest angle, and the hitch swings up to
        ``pivot_rate_deg_s``), else the newest angle."""
        if self.cfg.source != "bus":
            return None
        cfg = self.cfg
        th, why, t = math.nan, "", now
        self._bus_degraded = False
        if msg is None:
            why = NO_BUS_MESSAGE
        else:
            t = float(msg.t_s)
            age = now - t
            th = math.nan if msg.angle_deg is None else float(msg.angle_deg)
            if age > cfg.bus_timeout_s + 1e-9:
                why = (f"hitch angle stale (no message for {age:.2f} s, timeout "
                       f"{cfg.bus_timeout_s:g} s)")
            elif not math.isfinite(th):
                why = msg.reason or "hitch angle not available"
            else:
                if at_s is not None:
                    th = _angle_at(recent, at_s, th)
                if abs(th) > cfg.max_deg:
                    why = f"hitch angle {th:+.1f} deg beyond +-{cfg.max_deg:g} deg (max_deg)"
                else:
                    self._bus_degraded = bool(getattr(msg, "degraded", False))
        ok = not why
        self._bus = OrientationSample(t, th if ok else math.nan, th, math.nan, math.nan, ok, why)
        return self._bus

    def samples(self) -> dict[str, OrientationSample | None]:
        """The newest sample per source ('left', 'right', 'ground' or 'bus')."""
        if self.cfg.source == "ground_camera":
            return {"ground": self._heading}
        if self.cfg.source == "bus":
            return {"bus": self._bus}
        return {k: e.last for k, e in self.estimators.items()}

    def theta_deg(self) -> float | None:
        """The tool-bar orientation (deg): the mean of the valid samples, or None."""
        if self.truth is not None:
            return float(self.truth(self.frames_at_s))
        vals = [s.theta_deg for s in self.samples().values() if s is not None and s.valid]
        return float(np.mean(vals)) if vals else None

    def health(self) -> Health:
        """OK while an orientation is valid; degraded with the reason of each source when not."""
        if self.theta_deg() is not None:
            if self._bus_degraded:              # set by observe_bus (source bus) only
                return Health.degraded("hitch angle sensor reports degraded accuracy "
                                       "(compensating with it)")
            return Health.good()
        none = NO_BUS_MESSAGE if self.cfg.source == "bus" else "no frames"
        why = sorted({(s.reason if s is not None else none) for s in self.samples().values()})
        return Health.degraded("orientation not valid: " + "; ".join(why)
                               + " (row offsets not compensated)")

    def correct(self, camera: str, est: Any) -> Any:
        """``est`` (a :class:`~ecu.vision.rows.RowEstimate`) with its ``offset_cm`` compensated
        for the present orientation; unchanged when it has no row or no orientation is valid."""
        th = self.theta_deg()
        row_cams = self.cfg.source == "row_cameras"
        if est is None or not est.valid or est.offset_cm is None or th is None:
            self.last_correction_cm.pop(camera, None)
            return est
        cam = self.cams[camera]
        if row_cams:
            self.estimators[camera].row_angle(getattr(est, "angle_deg", None))
            th = self.theta_deg() or th
        new = compensate_cm(est.offset_cm, math.radians(th), cam, self.cfg.tool_forward_cm)
        self.applied += 1
        self.last_correction_cm[camera] = new - est.offset_cm
        return dataclasses.replace(est, offset_cm=new)


def make_row_orientation(cfg: OrientationConfig, left: RowCameraConfig, right: RowCameraConfig,
                         travel_axis: str = "x") -> RowOrientation | None:
    """A :class:`RowOrientation` for ``cfg.source``, or None for ``none`` (no compensation)."""
    if cfg.source == "none":
        return None
    return RowOrientation(cfg, left, right, travel_axis)


Corrector = Callable[[str, Any], Any]
