"""`ecu speed` on an image sequence with a corrupt frame in the middle: the frame is counted,
skipped and reported, the rest decoded; an existing --csv is replaced only by a finished run."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np

ECU = [sys.executable, "-m", "ecu", "speed"]


def _sequence(tmp_path, n: int = 10, bad: int = 5) -> str:
    rng = np.random.default_rng(1)
    base = (rng.random((200, 260)) * 255).astype(np.uint8)
    for i in range(n):
        img = np.roll(base, 3 * i, axis=0)[:120, :160]
        cv2.imwrite(str(tmp_path / f"img_{i:04d}.png"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    (tmp_path / f"img_{bad:04d}.png").write_bytes(b"not a png" * 20)
    return str(tmp_path / "img_%04d.png")


def test_corrupt_frame_is_skipped_counted_and_reported(tmp_path):
    seq = _sequence(tmp_path)
    out = tmp_path / "s.csv"
    p = subprocess.run(ECU + [seq, "--csv", str(out), "--mm-per-px", "0.5"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "9 frames" in p.stdout and "1 unreadable frame(s) skipped (index 5)" in p.stdout
    idx = [int(line.split(",")[0]) for line in out.read_text().splitlines()[1:]]
    assert idx == [0, 1, 2, 3, 4, 6, 7, 8, 9]


def test_existing_csv_is_kept_when_the_input_cannot_be_read(tmp_path):
    out = tmp_path / "s.csv"
    out.write_text("precious\n")
    (tmp_path / "img_0000.png").write_bytes(b"garbage")
    p = subprocess.run(ECU + [str(tmp_path / "img_%04d.png"), "--csv", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert out.read_text() == "precious\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["img_0000.png", "s.csv"]
