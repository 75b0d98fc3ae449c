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
import pkgutil
import sys
from typing import Sequence

from ecu import __version__
from ecu.errors import EcuError


def add_config_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE`` to a sub-command (it may also be given before the sub-command)."""
    parser.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                        help="ECU configuration (TOML); embedded defaults when omitted")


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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
