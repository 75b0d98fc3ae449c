"""`ecu rows LEFT [RIGHT] --csv OUT` and `ecu segment` end to end on image sequences."""

import csv

import cv2
import pytest

from ecu.cli import main
from ecu.sim.rowscene import RowField


def _sequence(tmp_path, name, field, lateral_cm, n=4):
    d = tmp_path / name
    d.mkdir()
    truths = []
    for i in range(n):
        img, t = field.frame(lateral_cm, 0.3 + 0.2 * i, 1.0, "normal")
        cv2.imwrite(str(d / f"{i:05d}.png"), img)
        truths.append(t)
    return str(d / "%05d.png"), truths


def test_rows_csv(tmp_path):
    lf = RowField("soy", "10-15", "low", seed=21, length_m=1.5, meander_phase=0.0)
    rf = RowField("soy", "10-15", "low", seed=22, length_m=1.5, meander_phase=0.0)
    left, lt = _sequence(tmp_path, "left", lf, 5.0)
    right, rt = _sequence(tmp_path, "right", rf, 5.0)
    out = tmp_path / "rows.csv"
    assert main(["rows", left, right, "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["frame", "offset_cm", "left_offset_cm", "right_offset_cm", "fused",
                             "confidence", "valid", "reason"]
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    for r, a, b in zip(rows, lt, rt):
        assert r["valid"] == "1" and r["fused"] == "mean"
        assert float(r["offset_cm"]) == pytest.approx((a + b) / 2, abs=1.5)
        assert 0.0 <= float(r["confidence"]) <= 1.0


def test_rows_cm_per_px_and_axis_options(tmp_path):
    lf = RowField("corn", ">15", "none", seed=23, length_m=1.0)
    left, lt = _sequence(tmp_path, "l", lf, -4.0, n=2)
    out1, out2 = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["rows", left, left, "--csv", str(out1)]) == 0
    assert main(["rows", left, left, "--csv", str(out2), "--cm-per-px", "0.4"]) == 0
    a = [float(r["offset_cm"]) for r in csv.DictReader(out1.open())]
    b = [float(r["offset_cm"]) for r in csv.DictReader(out2.open())]
    assert b == pytest.approx([2 * v for v in a], abs=1e-3)


def test_rows_unreadable_input(tmp_path, capsys):
    bad = tmp_path / "junk.avi"
    bad.write_bytes(b"junk")
    assert main(["rows", str(bad), str(bad), "--csv", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "junk.avi" in err and "error" in err
    assert main(["rows", str(tmp_path / "missing/%05d.png"), "0", "--csv",
                 str(tmp_path / "o.csv")]) == 2


def test_rows_bad_cm_per_px(tmp_path, capsys):
    lf = RowField("soy", "5-10", "none", seed=1, length_m=1.0)
    left, _ = _sequence(tmp_path, "l", lf, 0.0, n=1)
    assert main(["rows", left, left, "--csv", str(tmp_path / "o.csv"), "--cm-per-px", "99"]) == 2
    assert "cm_per_px" in capsys.readouterr().err


def test_rows_one_camera_and_no_plant_frames_are_counted(tmp_path, capsys):
    """One camera gives the single-camera estimate; frames of bare soil are counted and named."""
    import numpy as np

    lf = RowField("soy", "10-15", "low", seed=21, length_m=1.5, meander_phase=0.0)
    left, lt = _sequence(tmp_path, "left", lf, -4.0)
    soil = np.clip(np.random.default_rng(1).normal((90, 118, 150), 4, (240, 320, 3)), 0, 255)
    for i in (4, 5):
        cv2.imwrite(str(tmp_path / "left" / f"{i:05d}.png"), soil.astype("uint8"))
    out = tmp_path / "one.csv"
    assert main(["rows", left, "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 6 and {r["fused"] for r in rows} == {"single"}
    for r, t in zip(rows[:4], lt):
        assert r["valid"] == "1" and float(r["offset_cm"]) == pytest.approx(t, abs=1.5)
        assert r["right_offset_cm"] == "" and r["reason"] == ""
    assert [(r["valid"], r["reason"]) for r in rows[4:]] == [("0", "no plant in view")] * 2
    assert "2 without a row, 2 with no plant (left)" in capsys.readouterr().err


def test_segment_writes_masks_and_overlays(tmp_path, capsys):
    """`ecu segment`: one PNG per image (0 / 255, the image's size), overlays on request; a
    pattern writes numbered masks."""
    import numpy as np

    field = RowField("soy", "10-15", "low", seed=3, length_m=1.5)
    paths = []
    for i, size in enumerate(((320, 240), (160, 120))):
        img, _ = field.frame(2.0, 0.3 + 0.3 * i, 1.0, "normal")
        p = tmp_path / f"shot{i}.jpg"
        cv2.imwrite(str(p), cv2.resize(img, size, interpolation=cv2.INTER_AREA))
        paths.append(str(p))
    out = tmp_path / "masks"
    assert main(["segment", *paths, "--out", str(out), "--overlay"]) == 0
    for i, (w, h) in enumerate(((320, 240), (160, 120))):
        m = cv2.imread(str(out / f"shot{i}.png"), cv2.IMREAD_UNCHANGED)
        assert m.shape == (h, w) and set(np.unique(m)) == {0, 255}
        assert cv2.imread(str(out / f"shot{i}_overlay.jpg")).shape == (h, w, 3)
    assert "ms/frame" in capsys.readouterr().err
    seq, _ = _sequence(tmp_path, "seq", field, 0.0, n=3)
    assert main(["segment", seq, "--out", str(tmp_path / "m2")]) == 0
    assert sorted(p.name for p in (tmp_path / "m2").iterdir()) == ["00000.png", "00001.png",
                                                                  "00002.png"]
    assert main(["segment", str(tmp_path / "none.png"), "--out", str(out)]) == 2
