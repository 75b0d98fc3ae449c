"""The `ecu` command line.

Each sub-command lives in its own module in :mod:`ecu.commands` and exposes
``register(subparsers)``, which adds a parser whose ``func(args) -> int`` runs it.  Benchmarks
live in :mod:`ecu.bench` (see :mod:`ecu.commands.bench`).  Only the CLI opens real buses,
ports and cameras, prints, and sets the logging level.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import os
import pkgutil
import sys
from typing import Callable, Sequence

from ecu import __version__
from ecu.errors import EcuError


def add_config_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE`` to a sub-command (it may also be given before the sub-command)."""
    parser.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                        help="ECU configuration (TOML); embedded defaults when omitted")


def number(kind: type, lo: float | None = None, hi: float | None = None, *,
           above: bool = False, unit: str = "") -> Callable[[str], float]:
    """An argparse ``type=`` for every numeric option: ``kind`` (``int`` or ``float``) within
    ``lo..hi`` (``above``: strictly greater than ``lo``); NaN and infinities are refused.
    A bad value is one line naming the option (argparse adds it), the value and the range:
    ``argument --max-frames: expected an integer >= 0, got -3``."""
    what = "an integer" if kind is int else "a number"
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        rng = f"{what} {lo:g}..{hi:g}{u}" if not above else f"{what} > {lo:g} and <= {hi:g}{u}"
    elif lo is not None:
        rng = f"{what} {'>' if above else '>='} {lo:g}{u}"
    elif hi is not None:
        rng = f"{what} <= {hi:g}{u}"
    else:
        rng = what

    def parse(text: str) -> float:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {rng}, got {text!r}") from None
        if (not math.isfinite(v) or (lo is not None and (v <= lo if above else v < lo))
                or (hi is not None and v > hi)):
            raise argparse.ArgumentTypeError(f"expected {rng}, got {text}")
        return v

    parse.expects = rng   # type: ignore[attr-defined]  (read by the tests)
    return parse


def config_number(section: type, name: str) -> Callable[[str], float]:
    """``number`` with the range and unit of the config key ``name`` of ``section`` (a field made
    by ``configlib.bounded``): an option that overrides a config key accepts what the key does."""
    import dataclasses
    f = next(f for f in dataclasses.fields(section) if f.name == name)
    kind = f.type if isinstance(f.type, type) else (int if f.type == "int" else float)
    return number(kind, f.metadata["lo"], f.metadata["hi"], unit=f.metadata.get("unit", ""))


def positive(unit: str = "") -> Callable[[str], float]:
    """``number(float, 0, above=True, unit=unit)``: a duration, a rate, a scale."""
    return number(float, 0, above=True, unit=unit)


def count(lo: int = 0, hi: int | None = None) -> Callable[[str], float]:
    """``number(int, lo, hi)``: frames, seeds, repeats, workers."""
    return number(int, lo, hi)


def config_from_args(args: argparse.Namespace):
    """The :class:`~ecu.config.EcuConfig` named by ``--config`` (or the defaults)."""
    from ecu.config import load_config

    return load_config(getattr(args, "config", None))


def _command_modules() -> list:
    import ecu.commands as pkg

    mods = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            mods.append(importlib.import_module(f"ecu.commands.{info.name}"))
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ecu", description="rowsight-ecu: camera row guidance and optical ground speed "
                                "for an implement on an ISOBUS / J1939 bus")
    parser.add_argument("--version", action="version", version=f"rowsight-ecu {__version__}")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="ECU configuration (TOML); embedded defaults when omitted")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _command_modules():
        mod.register(sub)
    return parser


#: OpenCV's and FFmpeg's own console lines ("[ WARN:0@0.3] ... can't open camera by index",
#: "moov atom not found"): off unless -vv, so a bad source is our one clear error line.  Both
#: are read when cv2 first logs, so they are set before anything imports cv2; a value already
#: in the environment is kept.
QUIET_NATIVE_LOGS = {"OPENCV_LOG_LEVEL": "SILENT", "OPENCV_FFMPEG_LOGLEVEL": "-8"}


def _native_logs(quiet: bool) -> None:
    """Silence (or, for -vv, restore) OpenCV's and FFmpeg's console logging."""
    for k, v in QUIET_NATIVE_LOGS.items():
        if quiet and k not in os.environ:
            os.environ[k] = os.environ[f"_ECU_SET_{k}"] = v
        elif not quiet and os.environ.pop(f"_ECU_SET_{k}", None) == os.environ.get(k):
            os.environ.pop(k, None)
    cv2 = sys.modules.get("cv2")      # imported already: its level is set, not read again
    if cv2 is not None and hasattr(cv2, "utils"):
        lg = cv2.utils.logging
        lg.setLogLevel(lg.LOG_LEVEL_SILENT if quiet else lg.LOG_LEVEL_WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    _native_logs(quiet=True)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:    # a bad argument (argparse printed it) or --help / --version
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    if args.verbose >= 2:
        _native_logs(quiet=False)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except EcuError as e:
        print(f"ecu {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
