"""Depth from apparent size (thesis appendix D): P fit on Table D.1, laser-dot spacing from
images, eq. D.1, and `ecu calibrate depth`."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ecu.cli import main
from ecu.errors import CalibrationError, InputError
from ecu.vision.depth import (TABLE_D1, THESIS_P, fit_depth_exponent, height_from_speeds,
                              measure_dot_spacing, read_dots_csv, scale_factor)


def _table():
    d, s = zip(*TABLE_D1)
    return np.array(d, float), np.array(s, float)


def test_table_d1_gives_the_thesis_exponent():
    fit = fit_depth_exponent(*_table())
    assert fit.exponent == pytest.approx(THESIS_P, abs=0.002)
    assert fit.depth_cm == 100.0 and fit.reference_px == 80.0 and fit.r2 > 0.9998
    both = fit_depth_exponent(*_table(), fit_depth=True)
    assert both.exponent == pytest.approx(THESIS_P, abs=0.002)
    assert both.depth_cm == pytest.approx(100.0, abs=1.0)


def test_fit_recovers_a_synthetic_exponent_and_names_bad_input():
    d = np.array([100.0, 80, 60, 40, 20])
    s = 80.0 * (d / 100.0) ** (1 / -1.2)
    assert fit_depth_exponent(d, s).exponent == pytest.approx(-1.2, abs=1e-6)
    with pytest.raises(InputError, match="spacing_px: expected > 0"):
        fit_depth_exponent(d, np.r_[s[:4], -1.0])
    with pytest.raises(CalibrationError, match="depth points"):
        fit_depth_exponent(d[:2], s[:2])


def test_eq_d1_inverts_the_scale_factor():
    for h in (0.0, 10.0, 35.0, 60.0):
        f = scale_factor(h, 100.0)
        assert f >= 1.0
        assert height_from_speeds(2.0 * f, 2.0, 100.0) == pytest.approx(h, abs=1e-9)
    assert scale_factor(50.0, 100.0) == pytest.approx(150.1 / 80.0, rel=0.01)  # Table D.1
    with pytest.raises(InputError, match="height_cm"):
        scale_factor(100.0, 100.0)
    with pytest.raises(InputError, match="speeds"):
        height_from_speeds(1.0, 0.0, 100.0)


def _dots_image(spacing_px, seed=0, offset=(0.0, 0.0)):
    rng = np.random.default_rng(seed)
    img = rng.integers(60, 140, (480, 640, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    cx, cy = 319.5 + offset[0], 239.5 + offset[1]
    for x in (cx - spacing_px / 2, cx + spacing_px / 2):
        cv2.circle(img, (int(round(x * 16)), int(round(cy * 16))), 5 * 16, (20, 20, 235), -1,
                   cv2.LINE_AA, 4)
    cv2.circle(img, (100, 60), 6, (20, 20, 235), -1)  # a red thing far off the axis
    return img


@pytest.mark.parametrize("spacing", [80.0, 137.0, 451.9])
def test_dot_spacing_is_measured_from_an_image(spacing):
    assert measure_dot_spacing(_dots_image(spacing, offset=(3.0, -12.0))) == \
        pytest.approx(spacing, abs=0.3)


def test_missing_dots_are_named():
    img = _dots_image(100.0)
    img[200:280] = 90
    with pytest.raises(CalibrationError, match="laser dots"):
        measure_dot_spacing(img)


def test_calibrate_depth_cli_from_images_and_numbers(tmp_path, capsys):
    rows = ["depth_cm,image"]
    for k, (d, s) in enumerate(TABLE_D1[::3]):
        cv2.imwrite(str(tmp_path / f"dots_{k}.png"), _dots_image(s, seed=k))
        rows.append(f"{d},dots_{k}.png")
    (tmp_path / "dots.csv").write_text("\n".join(rows) + "\n")
    d, s = read_dots_csv(tmp_path / "dots.csv")
    assert s == pytest.approx([sp for _, sp in TABLE_D1[::3]], abs=0.3)
    out = tmp_path / "depth.toml"
    assert main(["calibrate", "depth", str(tmp_path / "dots.csv"), "--out", str(out)]) == 0
    assert "P = -1.0" in capsys.readouterr().out and "exponent = -1.0" in out.read_text()
    (tmp_path / "bad.csv").write_text("depth_cm,spacing_px\n100,80\nabc,90\n")
    assert main(["calibrate", "depth", str(tmp_path / "bad.csv")]) == 2
    assert "depth_cm: expected a number, got 'abc'" in capsys.readouterr().err
