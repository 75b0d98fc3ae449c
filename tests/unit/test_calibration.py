"""Calibration: recover a known lens from rendered boards, TOML round trip, errors, crop factor."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ecu.cli import main
from ecu.errors import CalibrationError, InputError
from ecu.vision.calibration import (CameraCalibration, calibrate, crop_height_factor,
                                    find_corners, parse_squares, render_checkerboard)

TRUE = CameraCalibration(640, 480, 520.0, 518.0, 322.0, 238.0, k1=-0.28, k2=0.09,
                         p1=0.001, p2=-0.0008, k3=0.0)


@pytest.fixture(scope="module")
def boards():
    rng = np.random.default_rng(1)
    out = []
    for _ in range(10):
        rv = rng.uniform(-0.35, 0.35, 3)
        t = [rng.uniform(-150, -60), rng.uniform(-110, -40), rng.uniform(380, 520)]
        out.append(render_checkerboard(TRUE, rv, t))
    return out


def test_calibration_recovers_a_known_distortion(boards):
    cal = calibrate(boards, (9, 7), 30.0)
    assert cal.images == 10 and len(cal.per_image_rms_px) == 10
    assert cal.rms_px < 0.5
    assert cal.fx == pytest.approx(TRUE.fx, rel=0.01) and cal.fy == pytest.approx(TRUE.fy, rel=0.01)
    assert cal.cx == pytest.approx(TRUE.cx, abs=3) and cal.cy == pytest.approx(TRUE.cy, abs=3)
    assert cal.k1 == pytest.approx(TRUE.k1, abs=0.03)
    # the whole radial model agrees where the board was seen (r up to ~0.6 normalised)
    for r in (0.2, 0.4, 0.6):
        true_f = 1 + TRUE.k1 * r**2 + TRUE.k2 * r**4 + TRUE.k3 * r**6
        got_f = 1 + cal.k1 * r**2 + cal.k2 * r**4 + cal.k3 * r**6
        assert got_f == pytest.approx(true_f, abs=0.005)
    assert 0.5 < cal.mm_per_px < 1.5


def test_undistortion_straightens_the_board(boards):
    und = TRUE.undistorter()
    img = boards[0]

    def line_residual(g):
        c = find_corners(g, (9, 7)).reshape(6, 8, 2)
        worst = 0.0
        for row in c:  # distance of corners from the straight line through the row's ends
            a, b = row[0], row[-1]
            n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
            worst = max(worst, float(np.max(np.abs((row - a) @ n))))
        return worst

    assert line_residual(img) > 2.0
    assert line_residual(und(img)) < 0.5
    with pytest.raises(InputError, match="frame size"):
        und(img[:100])


def test_toml_round_trip(tmp_path, boards):
    cal = calibrate(boards[:4])
    path = tmp_path / "camera.toml"
    cal.save(path)
    assert CameraCalibration.load(path) == cal
    (tmp_path / "bad.toml").write_text("[camera]\nwidth = 640\n")
    with pytest.raises(CalibrationError, match="camera.height: missing"):
        CameraCalibration.load(tmp_path / "bad.toml")
    with pytest.raises(CalibrationError, match="not found"):
        CameraCalibration.load(tmp_path / "none.toml")


def test_image_without_corners_is_named(boards):
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(CalibrationError, match="blank.png: checkerboard corners not found"):
        calibrate([boards[0], blank], names=["a.png", "blank.png"])


def test_calibrate_cli(tmp_path, boards, capsys):
    paths = []
    for i, b in enumerate(boards[:5]):
        p = tmp_path / f"b{i}.png"
        cv2.imwrite(str(p), b)
        paths.append(str(p))
    out = tmp_path / "camera.toml"
    assert main(["calibrate", *paths, "--squares", "9x7", "--square-mm", "30", "--out", str(out)]) == 0
    assert CameraCalibration.load(out).images == 5
    o, err = capsys.readouterr()
    assert "calibrate:" not in o and len(o.splitlines()) == 1          # the summary alone
    assert "calibrate: [####################] 6/6  fitting  done in " in err   # 5 images + fit
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    assert main(["calibrate", paths[0], str(blank), "--out", str(out)]) == 2
    assert "blank.png" in capsys.readouterr().err


def test_parse_squares():
    assert parse_squares("9x7") == (9, 7)
    with pytest.raises(InputError, match="squares"):
        parse_squares("9by7")
    with pytest.raises(InputError, match="squares rows: expected 3..50"):
        parse_squares("9x2")


@pytest.mark.parametrize("h,expect", [(0.0, 1.0), (10.0, (100 - 10 ** 1.0918) / 100),
                                      (50.0, (100 - 50 ** 1.0918) / 100)])
def test_crop_height_factor(h, expect):
    assert crop_height_factor(h, 100.0, 1.0918) == pytest.approx(expect)


def test_crop_height_factor_rejects_canopy_at_the_camera():
    with pytest.raises(InputError, match="crop_height_cm"):
        crop_height_factor(70.0, 100.0, 1.0918)  # 70^1.0918 > 100
    with pytest.raises(InputError, match="crop_height_cm: expected 0..300 cm"):
        crop_height_factor(-1.0)
