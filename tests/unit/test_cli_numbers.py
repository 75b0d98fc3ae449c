"""Numeric command-line options (issue 13): every one goes through ``ecu.cli.number``, so a
negative count or duration is refused at once, naming the option, the value and the range."""

from __future__ import annotations

import argparse

import pytest

from ecu.cli import build_parser, number


def _numeric_actions(parser, path=("ecu",)):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _numeric_actions(sp, path + (name,))
        elif a.type in (int, float) or hasattr(a.type, "expects") or (
                isinstance(a.default, (int, float)) and not isinstance(a.default, bool)
                and a.nargs != 0):
            yield " ".join(path), a


def test_every_numeric_option_of_every_sub_command_has_a_range():
    found = list(_numeric_actions(build_parser()))
    assert len(found) > 60          # the walk reaches the sub-commands and the benchmarks
    bare = [f"{cmd} {a.option_strings or a.dest}" for cmd, a in found
            if not hasattr(a.type, "expects")]
    assert bare == []


@pytest.mark.parametrize("argv,option,expects", [
    (["rows", "a", "b", "--max-frames", "-3"], "--max-frames", "an integer >= 0"),
    (["segment", "a", "--out", "d", "--max-frames", "-1"], "--max-frames", "an integer >= 0"),
    (["rows", "--demo", "--frames", "-2"], "--frames", "an integer >= 1"),
    (["evaluate", "speed", "--frames", "-5"], "--frames", "an integer >= 8"),
    (["bench", "speed", "--frames", "-1"], "--frames", "an integer >= 2"),
    (["simulate", "--duration", "-3"], "--duration", "a number > 0 s"),
    (["run", "--duration", "-1"], "--duration", "a number > 0 s"),
    (["monitor", "--duration", "-1", "x.log"], "--duration", "a number > 0 s"),
    (["tractor", "--duration", "0"], "--duration", "a number > 0 s"),
    (["bench", "isobus", "--duration", "-10"], "--duration", "a number > 0 s"),
    (["simulate", "--duration", "nan"], "--duration", "a number > 0 s"),
    (["simulate", "--seed", "-1"], "--seed", "an integer >= 0"),
    (["emulate", "valve", "--node-id", "200"], "--node-id", "an integer 1..127"),
    (["firmware", "set", "300", "--port", "x"], "duty", "an integer 0..255"),
    (["tractor", "--speed-kmh", "-60"], "--speed-kmh", "a number -50..230 km/h"),
    (["campaign", "--matrix", "--out", "d", "--retries", "-1"], "--retries", "an integer >= 0"),
    (["rows", "--demo", "--frames", "two"],
     "--frames", "an integer >= 1"),
])
def test_a_bad_number_names_the_option_value_and_range(argv, option, expects, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    value = argv[argv.index(option) + 1] if option in argv else argv[2]
    got = f"got {value!r}" if value == "two" else f"got {value}"
    assert f"argument {option}: expected {expects}, {got}" in err, err
    assert "Traceback" not in err


def test_number_bounds_are_inclusive_unless_above():
    n = number(int, 0, 3)
    assert [n(x) for x in ("0", "3")] == [0, 3]
    for bad in ("-1", "4", "1.5", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            n(bad)
    p = number(float, 0, above=True, unit="s")
    assert p("0.001") == 0.001 and p("1e3") == 1000.0
    for bad in ("0", "-0.5", "inf", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"expected a number > 0 s"):
            p(bad)
