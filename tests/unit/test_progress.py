"""Progress of long commands (:mod:`ecu.progress`): on stderr only, a redrawn line on a terminal,
occasional plain lines otherwise; stdout (JSON, tables) stays clean."""

from __future__ import annotations

import io
import json

import pytest

from ecu.cli import main
from ecu.progress import FIRST_LINE_S, SILENT, Progress


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_are_occasional_with_a_rate_eta_and_a_last_line():
    clock, buf = Clock(), io.StringIO()
    p = Progress("job", 100, stream=buf, period_s=10.0, clock=clock)
    clock.t += 1.0                       # set-up before the first step (not in the rate)
    p.advance(note="a")
    for _ in range(3):                   # 0.5 s a step from here on
        clock.t += 0.5
        p.advance()
    assert buf.getvalue() == ""          # nothing before FIRST_LINE_S: a quick job stays quiet
    clock.t += 0.5
    p.advance()                          # t0 + 3 s
    assert FIRST_LINE_S == 3.0
    assert buf.getvalue().splitlines() == ["job: [#                   ] 5/100  a  ETA 48s"]
    for _ in range(19):                  # 9.5 s more: within the 10 s period, no new line
        clock.t += 0.5
        p.advance()
    assert len(buf.getvalue().splitlines()) == 1
    clock.t += 0.5
    p.advance(note="b")                  # t0 + 13 s: the next line
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2 and lines[1] == "job: [#####               ] 25/100  b  ETA 38s"
    clock.t += 8.0
    p.close()
    assert buf.getvalue().splitlines()[-1] == "job: [#####               ] 25/100  b  done in 21s"
    p.advance()                          # after close: nothing more
    assert len(buf.getvalue().splitlines()) == 3


def test_a_terminal_gets_one_line_redrawn_in_place():
    clock, tty = Clock(), Tty()
    with Progress("job", 4, stream=tty, clock=clock) as p:
        for _ in range(4):
            clock.t += 1.0
            p.advance()
    out = tty.getvalue()
    assert out.count("\n") == 1 and out.endswith("done in 4s\033[K\n")
    assert out.count("\r") == 5                       # 4 redraws + the last line
    assert "\rjob: [##########          ] 2/4  ETA 2s" in out


def test_unknown_total_counts_and_an_error_ends_the_line():
    clock, tty = Clock(), Tty()
    with pytest.raises(RuntimeError):
        with Progress("read", unit="frames", stream=tty, clock=clock) as p:
            clock.t += 2.0
            p.advance(5)
            assert tty.getvalue() == "\rread: 5 frames  2s\033[K"
            raise RuntimeError("bad input")
    assert tty.getvalue().endswith("\n") and "done" not in tty.getvalue()


def test_silent_shows_nothing(capsys):
    SILENT.total = 3
    SILENT.advance()
    SILENT.close()
    assert capsys.readouterr() == ("", "")


def test_evaluate_speed_advances_once_per_rendered_frame():
    from ecu.commands.evaluate import evaluate_speed

    buf = io.StringIO()
    p = Progress("evaluate speed", stream=buf, period_s=0.0)
    res = evaluate_speed(["phase"], frames=8, surfaces=("gravel",), size=(160, 120),
                         texture_px=1024, progress=p)
    p.close()
    assert p.total == p.done == 4 * (2 + 25)          # 4 segments of 2 frames after 1 s lead-in
    assert res["results"]["phase"]["frames"] == 8
    assert buf.getvalue().splitlines()[-1].startswith(
        "evaluate speed: [####################] 108/108  flat / gravel  done in ")


def test_rows_to_stdout_is_pure_csv_with_progress_on_stderr(tmp_path, capsys):
    import csv

    import cv2

    from ecu.sim.rowscene import RowField

    f = RowField("soy", "10-15", "low", seed=21, length_m=1.5, meander_phase=0.0)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:05d}.png"), f.frame(2.0, 0.3 + 0.2 * i, 1.0)[0])
    assert main(["rows", str(tmp_path / "%05d.png"), "--csv", "-"]) == 0
    out, err = capsys.readouterr()
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0][0] == "frame" and [r[0] for r in rows[1:]] == ["0", "1", "2"]
    assert "rows: 3 frames  done in " in err


@pytest.mark.parametrize("argv, label", [
    (["bench", "rows", "--repeat", "2", "--json"], "bench rows"),
    (["simulate", "--vision", "truth", "--duration", "2", "--json"], "simulate (field s)"),
], ids=lambda a: a if isinstance(a, str) else " ".join(a[:2]))
def test_progress_goes_to_stderr_and_stdout_stays_json(capsys, argv, label):
    assert main(argv) == 0
    out, err = capsys.readouterr()
    json.loads(out)                                   # nothing but the JSON on stdout
    assert label not in out
    last = [line for line in err.splitlines() if line.startswith(label + ": [")][-1]
    assert "done in " in last


def test_simulate_no_progress_is_quiet(capsys):
    assert main(["simulate", "--vision", "truth", "--duration", "2", "--json",
                 "--no-progress"]) == 0
    assert "simulate (field s)" not in capsys.readouterr().err
