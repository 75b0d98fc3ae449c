"""Camera views of the operator UI: tinted plant mask, row line, ground arrow, JPEG encoding,
and the encoder's bounds (only new frames, a bounded set of widths)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.ui.bridge import FrameView, Snapshot
from ecu.ui.frames import MAX_WIDTHS, FrameEncoder, encode_jpeg, ground_view, row_view
from ecu.vision.overlay import ROW_BGR
from ecu.vision.rows import RowEstimate
from ecu.vision.tracking import SpeedSample

CFG = EcuConfig()


def _field(row_y: int = 100) -> np.ndarray:
    """240 x 320 BGR brown soil with a green plant band along x (travel axis x) at row_y."""
    rng = np.random.default_rng(3)
    img = np.empty((240, 320, 3), np.uint8)
    img[...] = (60, 80, 110)
    img += rng.integers(0, 10, img.shape, dtype=np.uint8)
    img[row_y - 8:row_y + 8, :] = (40, 160, 110)
    return img


def _est(c: float | None) -> RowEstimate:
    if c is None:
        return RowEstimate.none(0.2, 0)
    return RowEstimate(True, 0.0, c - 120.0, c, 16, 5000, 0.9, 0.2)


def _is_row(px) -> bool:
    return bool(np.all(np.abs(px.astype(int) - np.array(ROW_BGR)) <= 40))


def test_row_view_tints_plants_and_draws_the_row_line():
    img = _field(100)
    view = row_view(img, _est(100.0), CFG.plants, CFG.rows)
    assert view.shape == img.shape and view.dtype == np.uint8
    assert _is_row(view[100, 7]) and _is_row(view[100, 300])   # the row line along x
    plant = view[94, 150].astype(int)               # a plant pixel off the line: tinted
    assert (plant != img[94, 150]).any()
    assert not _is_row(view[94, 150])
    assert (view[200, 150] == img[200, 150]).all()  # soil untouched
    assert (img == _field(100)).all()               # the runtime's frame is never written


def test_row_view_without_a_valid_row_draws_no_line():
    img = _field(100)
    view = row_view(img, _est(None), CFG.plants, CFG.rows)
    assert not _is_row(view[100, 300]) and not _is_row(view[100, 7])


def test_row_view_travel_axis_y_draws_a_vertical_line():
    img = np.ascontiguousarray(_field(100).transpose(1, 0, 2))   # the row along image y
    view = row_view(img, _est(100.0), CFG.plants, CFG.rows.replace(travel_axis="y"))
    assert _is_row(view[300, 100]) and not _is_row(view[300, 60])


def test_ground_view_arrow_only_for_a_valid_sample():
    img = np.full((240, 320, 3), 90, np.uint8)
    ok = SpeedSample(0.0, 2.0, 2.0, 90.0, 50, True)
    bad = SpeedSample(0.0, float("nan"), float("nan"), float("nan"), 0, False)
    assert (ground_view(img, bad) == img).all()
    v = ground_view(img, ok)
    changed = np.any(v != img, axis=2)
    ys, xs = np.nonzero(changed)
    assert ys.min() >= 115 and ys.max() > 160       # heading 90 deg = down the image
    assert abs(xs.mean() - 160) < 5


def test_encode_jpeg_scales_down_never_up():
    img = _field()
    small = cv2.imdecode(np.frombuffer(encode_jpeg(img, 160, 70), np.uint8), cv2.IMREAD_COLOR)
    assert small.shape == (120, 160, 3)
    same = cv2.imdecode(np.frombuffer(encode_jpeg(img, 640, 70), np.uint8), cv2.IMREAD_COLOR)
    assert same.shape == img.shape


def _snap(seq: int) -> Snapshot:
    fv = FrameView(_field(), 1.0, seq, estimate=_est(100.0))
    return Snapshot(seq, {}, {"left_camera": fv}, CFG)


def test_encoder_encodes_each_frame_once_per_width():
    snaps = [_snap(1)]
    enc = FrameEncoder(lambda: snaps[-1], fps=5.0, width_px=320, quality=70)
    assert enc.encode_once() == 1
    assert enc.encode_once() == 0                    # same frame: nothing to do
    snaps.append(_snap(2))
    assert enc.encode_once() == 1
    assert enc.view("left_camera").seq == 2
    assert enc.view("right_camera") is None


def test_encoder_bounds_the_widths_it_serves():
    enc = FrameEncoder(lambda: _snap(1), fps=5.0, width_px=320, quality=70)
    assert enc.width_for(None) == 320
    assert enc.width_for(9999) == 320
    assert enc.width_for(170) == 160                # rounded down to 40 px steps
    assert MAX_WIDTHS == 2
    assert enc.width_for(10) == 160                 # 80 would be a third variant: the nearest
    widths = {enc.width_for(w) for w in (90, 130, 210, 250)}
    assert widths <= {320, 160}                      # never more than MAX_WIDTHS variants
    enc.encode_once()
    assert {enc.view("left_camera", w).width_px for w in (320, 160)} == {320, 160}


@pytest.mark.parametrize("fps", [0.2, 5.0])
def test_encoder_period_is_the_configured_bound(fps):
    assert FrameEncoder(lambda: None, fps=fps, width_px=320, quality=70).period_s == 1.0 / fps


def test_encoder_encodes_only_the_cameras_asked():
    fv = FrameView(_field(), 1.0, 1, estimate=_est(100.0))
    snap = Snapshot(1, {}, {"left_camera": fv, "right_camera": fv}, CFG)
    enc = FrameEncoder(lambda: snap, fps=5.0, width_px=320, quality=70)
    assert enc.encode_once(("right_camera",)) == 1
    assert enc.view("left_camera") is None and enc.view("right_camera").seq == 1
    assert enc.encode_once() == 1                    # the left one; the right is current
