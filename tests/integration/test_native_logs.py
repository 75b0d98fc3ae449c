"""OpenCV's and FFmpeg's own console lines (issue 13): a corrupt video or a missing camera is
our one clear error line on stderr, without "moov atom not found" or "[ WARN:0@...]" next to
it; -vv shows them again (the control that they would be there)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

ECU = [sys.executable, "-m", "ecu"]
NATIVE = ("moov atom", "[ WARN:", "[ERROR:", "[ INFO:", "@ 0x")


@pytest.fixture(scope="module")
def corrupt_mp4(tmp_path_factory):
    import cv2

    d = tmp_path_factory.mktemp("video")
    good = d / "good.mp4"
    w = cv2.VideoWriter(str(good), cv2.VideoWriter_fourcc(*"mp4v"), 25, (64, 48))
    if not w.isOpened():
        pytest.skip("this OpenCV build writes no mp4")
    for i in range(10):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    data = good.read_bytes()
    cut = d / "cut.mp4"                    # a recording cut off before its index (moov atom)
    cut.write_bytes(data[:data.find(b"moov") - 4])
    return cut


def _ecu(args, cwd):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENCV_", "_ECU_"))}
    return subprocess.run(ECU + args, capture_output=True, text=True, timeout=120, cwd=cwd,
                          env=env)


@pytest.mark.parametrize("cmd", [["speed", "{src}", "--csv", "o.csv"],     # its own opener
                                 ["segment", "{src}", "--out", "seg"]])   # ecu.vision.camera
@pytest.mark.parametrize("source", ["corrupt", "camera"])
def test_a_bad_source_is_one_line_without_opencv_or_ffmpeg_lines(cmd, source, corrupt_mp4,
                                                                   tmp_path):
    src = str(corrupt_mp4) if source == "corrupt" else "57"     # no /dev/video57 here
    if source == "camera" and os.path.exists("/dev/video57"):
        pytest.skip("a camera 57 exists")
    args = [a.format(src=src) for a in cmd]
    p = _ecu(args, tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ecu {cmd[0]}: error: ") and src in lines[0], \
        p.stderr
    loud = _ecu(["-vv"] + args, tmp_path)        # the control: the lines are there with -vv
    assert loud.returncode == 2
    if not any(n in loud.stderr for n in NATIVE):
        pytest.skip("this OpenCV / FFmpeg build prints nothing for this source")
    assert not any(n in p.stderr for n in NATIVE)
