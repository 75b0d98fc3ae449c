"""`ecu analyze TRIAL.csv... [--plot DIR] [--json]`: lateral and speed error tables of trials;
`ecu analyze DIR`: the pivots, plots and best gains of a campaign (:mod:`ecu.campaign.report`)."""

from __future__ import annotations

import argparse
import dataclasses
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="RMSE / 95th percentile tables (and plots) of trial CSVs")
    p.add_argument("trials", nargs="+", metavar="TRIAL.csv|DIR", help="trial CSVs (ecu simulate "
                   "--trial-csv or the ECU trial log), or one campaign directory (ecu campaign)")
    p.add_argument("--plot", metavar="DIR", help="write PNG plots to DIR (campaign: default "
                   "DIR/plots)")
    p.add_argument("--criterion", default="p95", choices=("p95", "rmse", "max"),
                   help="campaign: best gain set = lowest mean lateral 95th percentile (p95, "
                        "default), RMSE or max over seeds and conditions")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ecu.analysis import analyze, format_report, load_trial, plot
    from ecu.outputs import check_output_dir

    if len(args.trials) == 1 and Path(args.trials[0]).is_dir():
        return _campaign(args, Path(args.trials[0]))
    if args.plot:
        check_output_dir(args.plot, "--plot")
    trials = [load_trial(p) for p in args.trials]
    rep = analyze(trials)
    paths, error = [], None
    try:
        paths = plot(trials, rep, args.plot) if args.plot else []
    except OSError as e:   # a full disk, a directory removed meanwhile: the tables still count
        error = f"--plot: cannot write plots to {args.plot!r}: {_why(e)}"
    if args.json:
        d = dataclasses.asdict(rep)
        d["plots"] = [str(p) for p in paths]
        if error:
            d["error"] = error
        print(json.dumps(_clean(d), indent=2))
    else:
        print(format_report(rep))
        for p in paths:
            print(f"plot: {p}")
    return _failed(error)


def _why(e: OSError) -> str:
    return f"{e.strerror} ({e.filename})" if e.strerror and e.filename else (e.strerror or str(e))


def _failed(error: str | None) -> int:
    """Exit status of an analysis whose outputs could (0) or could not (1) all be written."""
    if error is None:
        return 0
    import sys

    print(f"ecu analyze: error: {error}", file=sys.stderr)
    return 1


def _campaign(args: argparse.Namespace, out) -> int:
    from ecu.analysis import format_thesis_comparison
    from ecu.campaign.report import analyze_campaign, format_campaign, thesis_matrix_comparison

    try:
        a = analyze_campaign(out, args.plot or out / "plots", args.criterion)
        thesis = thesis_matrix_comparison(out)      # a thesis matrix: beside Table 3.2
    except OSError as e:
        return _failed(f"{out}: {_why(e)}")
    text = format_campaign(a)
    for rows in thesis:
        text += "\n\n" + format_thesis_comparison(rows)
    try:
        (out / "analysis.txt").write_text(text + "\n", encoding="utf-8")
    except OSError as e:
        print(text)
        return _failed(f"cannot write {str(out / 'analysis.txt')!r}: {_why(e)}")
    if args.json:
        d = dataclasses.asdict(a)
        d["thesis_table_3_2"] = [[dataclasses.asdict(r) for r in rows] for rows in thesis]
        print(json.dumps(_clean(d), indent=2, default=str))
    else:
        print(text)
    return 0


def _clean(v):
    """Replace NaN by None for strict JSON."""
    import math

    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
