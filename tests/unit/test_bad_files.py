"""Bad input files (issue 13): a garbage or partly bad bus log, a binary or non-CSV trial,
a full disk under the plots: one clear line, never a traceback; what can be read is read."""

from __future__ import annotations

import errno
import os

from ecu.cli import main

GOOD = "(1.000000) can0 0CFE4980#0000000000000000\n"


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return rc, out, err


def test_monitor_skips_bad_lines_counts_them_and_decodes_the_rest(tmp_path, capsys):
    p = tmp_path / "bus.log"
    p.write_bytes(GOOD.encode() + b"garbage line\n" + b"(1.1) can0 0CFE4980#00ZZ\n"
                  + b"\xff\xfe\x00\x01\n" + b"(1.2) can0\n" + b"(1.3) can0 0CFE4980#"
                  + b"00" * 8 + b"\n" + b"(1.4) can0 0CFE4980##\n"
                  + b"(nan) can0 0CFE4980#" + b"00" * 8 + b"\n"
                  + b"(1e308) can0 0CFE4980#" + b"00" * 8)
    rc, out, err = _run(capsys, "monitor", str(p))
    assert rc == 0
    assert out.count("GroundBasedSpeedAndDistance (65097): GroundBasedSpeed=0 m/s") == 2
    assert "frames decoded: 2, malformed: 0" in out
    assert "lines skipped: 7 (first at line 2)" in out
    assert err.strip().splitlines() == [
        f"ecu monitor: warning: {p}: 7 of 9 lines are not can-utils frames, skipped "
        "(first: line 2: 'garbage line')"]


def test_monitor_on_a_binary_file_is_one_line(tmp_path, capsys):
    rnd = bytes((i * 7919 + 13) % 256 for i in range(20000))
    for name in ("bus.log", "bus.blf", "bus.asc"):
        (tmp_path / name).write_bytes(rnd)
        rc, out, err = _run(capsys, "monitor", str(tmp_path / name))
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert err.startswith("ecu monitor: error: ") and name in err
    (tmp_path / "long.log").write_bytes(b"x" * 100_000)   # one huge "line", not held whole
    rc, out, err = _run(capsys, "monitor", str(tmp_path / "long.log"))
    assert rc == 2 and "1 of 1 lines are not can-utils frames" in err


def test_analyze_on_a_binary_or_non_csv_file_is_one_line(tmp_path, capsys):
    rnd = bytes((i * 7919 + 13) % 256 for i in range(20000))
    (tmp_path / "trial.csv").write_bytes(rnd)
    (tmp_path / "notes.txt").write_text("hello\nworld\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "nul.csv").write_bytes(b"t_s,true_error_cm\n1,\x002\n")
    for name, why in (("trial.csv", "not a text file"), ("notes.txt", "not a trial CSV"),
                      ("empty.csv", "not a trial CSV"), ("nul.csv", "true_error_cm: expected a number")):
        rc, out, err = _run(capsys, "analyze", str(tmp_path / name))
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert err.startswith("ecu analyze: error: ") and name in err and why in err, err
        assert len(err) < 300, err


def _trial(tmp_path):
    from ecu.analysis import write_trial

    rows = [{"t_s": i * 0.05, "true_error_cm": 0.5, "est_offset_cm": 0.4, "est_valid": 1,
             "command": 0.0, "true_speed_mps": 1.7, "optical_speed_mps": 1.7,
             "gnss_speed_mps": 1.7, "crop": "soy", "crop_stage": "5-10", "set_speed_kmh": 6}
            for i in range(200)]
    p = tmp_path / "trial.csv"
    write_trial(p, rows)
    return p


def test_analyze_plot_on_a_full_disk_is_a_clear_error_and_exit_1(tmp_path, capsys,
                                                                  monkeypatch):
    import matplotlib.figure

    trial = _trial(tmp_path)

    def full(self, fh, *a, **kw):
        fh.write(b"\x89PNG")     # a half-written PNG, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    rc, out, err = _run(capsys, "analyze", str(trial), "--plot", str(tmp_path / "plots"))
    assert rc == 1
    assert "No space left on device" in err and len(err.strip().splitlines()) == 1, err
    assert "Lateral error per trial" in out      # the tables were printed before the plots
    assert os.listdir(tmp_path / "plots") == []   # no half PNG left behind


def test_a_binary_campaign_spec_or_depth_csv_is_one_line(tmp_path, capsys):
    rnd = bytes((i * 7919 + 13) % 256 for i in range(3000))
    (tmp_path / "spec.toml").write_bytes(rnd)
    (tmp_path / "dots.csv").write_bytes(rnd)
    for argv, what in ((["campaign", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o")],
                        "a campaign spec"),
                       (["calibrate", "depth", str(tmp_path / "dots.csv")], "a CSV of depth_cm"),
                       (["campaign", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")],
                        "not found; expected a campaign spec")):
        rc, out, err = _run(capsys, *argv)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and what in err, err
