"""`ecu campaign SPEC.toml --out DIR`: many simulations on all cores or a Dask cluster."""

from __future__ import annotations

import argparse
import json
import tomllib
from typing import Any

from ecu.cli import add_config_option, count, positive
from ecu.errors import InputError


def add_execution_options(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler``, ``--timeout``, ``--retries`` (shared with
    ``ecu simulate --matrix``)."""
    p.add_argument("--workers", type=count(1), default=None, metavar="N",
                   help="local worker processes (default: all cores; 1 = in this process)")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786", default=None,
                   help="run on this Dask distributed scheduler instead (workers started with "
                        "`dask worker ADDRESS --nthreads 1` where rowsight-ecu is installed)")
    p.add_argument("--timeout", type=positive("s"), default=None, metavar="S",
                   help="wall-clock limit of one run in s (default: the spec's, else none)")
    p.add_argument("--retries", type=count(0), default=0, metavar="N",
                   help="Dask: retry a failed task N times (default 0: runs are deterministic)")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="simulation campaign over axes of options and config "
                                        "keys (local processes or a Dask cluster)")
    p.add_argument("spec", nargs="?", metavar="SPEC.toml", help="campaign spec (see "
                   "ecu.campaign.spec); or --matrix")
    p.add_argument("--matrix", action="store_true", help="the built-in thesis trial matrix")
    p.add_argument("--out", metavar="DIR", required=True, help="results directory (resumed "
                   "when it holds runs of the same configs)")
    p.add_argument("--seeds", type=count(1), default=None, metavar="N",
                   help="override the spec's seeds with 1..N")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed value for every run (an `ecu simulate` option such as "
                        "duration=20 or vision=truth, or a config key such as hitch.pid.kp=2); "
                        "VALUE is TOML (strings may be bare)")
    add_config_option(p)
    add_execution_options(p)
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=run)


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["duration=20", "vision=truth"]`` -> ``{"duration": 20, "vision": "truth"}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()
    return out


def execute(args: argparse.Namespace, spec) -> Any:
    """Run ``spec`` with the execution options of ``args``; returns the CampaignReport."""
    import logging

    from ecu.campaign import run_campaign

    return run_campaign(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                        timeout_s=args.timeout, retries=args.retries,
                        progress=not args.no_progress,
                        run_log_level=None if getattr(args, "verbose", 0) else logging.ERROR)


def run(args: argparse.Namespace) -> int:
    from ecu.campaign import builtin_spec, load_spec
    from ecu.campaign.spec import parse_spec

    if bool(args.spec) == bool(args.matrix):
        raise InputError("campaign: expected a SPEC.toml or --matrix (one of them)")
    spec = builtin_spec("matrix") if args.matrix else load_spec(args.spec)
    if args.seeds is not None:
        spec.seeds = tuple(range(1, args.seeds + 1))
    if args.set:
        extra = parse_spec({"fixed": parse_set(args.set)}).fixed
        spec.fixed.update(extra)
    if getattr(args, "config", None):
        from pathlib import Path

        spec.base_config = Path(args.config).resolve()
    rep = execute(args, spec)
    if args.json:
        print(json.dumps(rep.__dict__, indent=2, default=str))
    else:
        print(rep.text())
    return 0 if rep.failed == 0 else 1
