"""`ecu bench NAME [--json]`: run a benchmark from :mod:`ecu.bench`."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil


def _bench_modules() -> dict:
    import ecu.bench as pkg

    mods = {}
    for info in pkgutil.iter_modules(pkg.__path__):
        if not info.name.startswith("_"):
            mod = importlib.import_module(f"ecu.bench.{info.name}")
            mods[mod.NAME] = mod
    return mods


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure speed (JSON output with --json)")
    bsub = p.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, mod in sorted(_bench_modules().items()):
        bp = bsub.add_parser(name, help=mod.HELP)
        bp.add_argument("--json", action="store_true", help="print one JSON object")
        mod.add_arguments(bp)
        bp.set_defaults(func=lambda args, mod=mod: _run(mod, args))


def _run(mod, args: argparse.Namespace) -> int:
    from ecu.bench import machine, single_thread
    from ecu.progress import Progress

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    single_thread()
    # on stderr (the JSON stays alone on stdout); a benchmark sets its total and advances it
    with Progress(f"bench {mod.NAME}") as args.progress:
        result = mod.run(args)
    result.setdefault("machine", machine())
    if args.json:
        print(json.dumps(result, indent=2, sort_keys=True))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0
