"""Frame sources: image sequences, timestamps from the given clock, clear errors."""

import itertools

import cv2
import numpy as np
import pytest

from ecu.errors import SourceError
from ecu.vision.camera import SyntheticSource, open_source


def _write_seq(tmp_path, n=3):
    d = tmp_path / "left"
    d.mkdir()
    for i in range(n):
        img = np.full((24, 32, 3), 10 * i, np.uint8)
        cv2.imwrite(str(d / f"{i:05d}.png"), img)
    return str(d / "%05d.png")


def test_image_sequence_reads_in_order_with_clock(tmp_path):
    clock = itertools.count(100.0, 0.04).__next__
    src = open_source(_write_seq(tmp_path), clock=clock)
    got = []
    while True:
        f, t = src.read()
        if f is None:
            break
        got.append((int(f[0, 0, 0]), t))
    src.close()
    assert [g[0] for g in got] == [0, 10, 20]
    ts = [g[1] for g in got]
    assert ts == sorted(ts) and ts[0] == pytest.approx(100.0)


def test_missing_file_is_clear(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        open_source(str(tmp_path / "nope.avi"))
    with pytest.raises(SourceError, match="empty string"):
        open_source("")


def test_unreadable_file(tmp_path):
    p = tmp_path / "junk.avi"
    p.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="junk.avi"):
        open_source(str(p))


def test_synthetic_source_uses_clock_time():
    times = iter([1.0, 1.04])
    src = SyntheticSource(lambda t: np.full((2, 2, 3), int(t * 100) % 256, np.uint8),
                          clock=lambda: next(times))
    f, t = src.read()
    assert t == 1.0 and f[0, 0, 0] == 100
    f, t = src.read()
    assert t == 1.04 and f[0, 0, 0] == 104
