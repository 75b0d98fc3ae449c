"""`ecu analyze DIR` of a campaign: pivots over seeds, plots, the best gain set per hitch.

Reads ``DIR/results.csv`` and ``DIR/campaign.json`` (written by :mod:`ecu.campaign.engine`).

* **Pivot**: the runs grouped by the spec's axes (every axis but the seed), each metric as mean
  and sample standard deviation over the seeds; with a speed axis also one table of the lateral
  95th percentile by condition x speed.
* **Plots**: 95th percentile vs set speed per crop (error bars: one standard deviation over the
  seeds) when the speed varies (in a gain sweep: per hitch, its best and the default gain set);
  a heat map of the mean 95th percentile over two PID gains per
  hitch when the gains vary.
* **Best gains** (when the gains vary): per hitch, the gain set (kp, ki, kd) with the lowest
  criterion, :data:`CRITERIA`: by default the mean of the per-run lateral 95th percentile over
  every seed and condition of that set; a set with any failed run is not eligible.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ecu.errors import InputError

METRICS = ("lateral_p95_cm", "lateral_rmse_cm", "lateral_max_cm", "speed_rmse_mps",
           "est_p95_cm", "est_rmse_cm")
GAINS = ("kp", "ki", "kd")
CRITERIA = {
    "p95": ("lateral_p95_cm", "mean over seeds and conditions of the run's 95th percentile of "
                              "|lateral error| (cm)"),
    "rmse": ("lateral_rmse_cm", "mean over seeds and conditions of the run's lateral RMSE (cm)"),
    "max": ("lateral_max_cm", "mean over seeds and conditions of the run's max |lateral error| "
                              "(cm)"),
}
_INT_COLUMNS = ("seed", "steps", "health_events", "health_not_ok")


@dataclass
class Group:
    """Runs sharing every axis value but the seed."""

    key: dict[str, Any]
    n: int
    failed: int
    mean: dict[str, float]
    std: dict[str, float]


@dataclass
class CampaignAnalysis:
    """Everything `ecu analyze DIR` prints (JSON-able through :func:`dataclasses.asdict`)."""

    name: str
    runs: int
    failed: int
    by: list[str]
    groups: list[Group] = field(default_factory=list)
    criterion: str = ""
    best: dict[str, dict] = field(default_factory=dict)
    ranking: dict[str, list[dict]] = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)


def load_results(out: str | Path) -> tuple[list[dict], dict]:
    """The rows of ``out/results.csv`` (numbers parsed) and ``out/campaign.json``."""
    d = Path(out)
    p, m = d / "results.csv", d / "campaign.json"
    if not p.is_file() or not m.is_file():
        raise InputError(f"{d}: not a campaign directory (expected results.csv and "
                         f"campaign.json from `ecu campaign`)")
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            rows = [{k: _parse(k, v) for k, v in r.items()} for r in csv.DictReader(fh)]
        return rows, json.loads(m.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, csv.Error, json.JSONDecodeError) as e:
        raise InputError(f"{d}: results.csv / campaign.json unreadable ({e})") from None


def _parse(col: str, v: str) -> Any:
    if v == "":
        return None
    try:
        x = float(v)
    except ValueError:
        return v
    return int(x) if col in _INT_COLUMNS else x


def group_by(rows: Sequence[dict], by: Sequence[str]) -> list[Group]:
    """Group ``rows`` by the columns ``by``; mean and sample std (ddof 1, 0 for one run) of
    :data:`METRICS` over the ok runs of each group."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(c) for c in by), []).append(r)
    out = []
    for key, rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        mean, std = {}, {}
        for m in METRICS:
            x = np.array([r[m] for r in ok if r.get(m) is not None], float)
            mean[m] = float(x.mean()) if x.size else math.nan
            std[m] = float(x.std(ddof=1)) if x.size > 1 else (0.0 if x.size else math.nan)
        out.append(Group(dict(zip(by, key, strict=True)), len(ok), len(rs) - len(ok), mean, std))
    return out


def axis_columns(meta: dict, rows: Sequence[dict]) -> list[str]:
    """The columns that identify a condition: the spec's axes (a joint axis by its label, not
    its parts), without the seed, that the table has."""
    cols: list[str] = []
    have = set(rows[0]) if rows else set()
    cols.extend(meta.get("axes", {}))
    for r in meta.get("runs", []):
        for k in r.get("labels", {}):
            if k not in cols and k != "seed" and _joint_part(meta, k) is None:
                cols.append(k)
    return [c for c in cols if c in have and c != "seed"]


def _joint_part(meta: dict, key: str) -> str | None:
    for name, values in meta.get("axes", {}).items():
        if values and isinstance(values[0], dict) and any(key in v for v in values):
            return name
    return None


def varying(rows: Sequence[dict], cols: Sequence[str]) -> list[str]:
    """The columns of ``cols`` with more than one value in ``rows``."""
    return [c for c in cols if len({r.get(c) for r in rows}) > 1]


def rank_gains(rows: Sequence[dict], criterion: str = "p95") -> dict[str, list[dict]]:
    """Per hitch, the gain sets ordered by ``criterion`` (best first); sets with a failed run
    come last, marked not eligible."""
    metric = _criterion(criterion)[0]
    out: dict[str, list[dict]] = {}
    for hitch in sorted({r["hitch"] for r in rows}):
        rs = [r for r in rows if r["hitch"] == hitch]
        ranked = []
        for g in group_by(rs, GAINS):
            ranked.append({**g.key, "score": g.mean[metric], "std": g.std[metric], "runs": g.n,
                           "failed": g.failed, "eligible": g.failed == 0 and g.n > 0 and
                           math.isfinite(g.mean[metric]),
                           "p95_cm": g.mean["lateral_p95_cm"],
                           "rmse_cm": g.mean["lateral_rmse_cm"],
                           "max_cm": g.mean["lateral_max_cm"]})
        ranked.sort(key=lambda x: (not x["eligible"], x["score"] if math.isfinite(x["score"])
                                   else math.inf))
        out[hitch] = ranked
    return out


def _criterion(name: str) -> tuple[str, str]:
    if name not in CRITERIA:
        raise InputError(f"--criterion: expected one of {', '.join(CRITERIA)}, got {name!r}")
    return CRITERIA[name]


def analyze_campaign(out: str | Path, plot_dir: str | Path | None = None,
                     criterion: str = "p95") -> CampaignAnalysis:
    """Pivots, plots (to ``plot_dir`` when given) and the best gains of a campaign."""
    _criterion(criterion)
    rows, meta = load_results(out)
    by = axis_columns(meta, rows)
    a = CampaignAnalysis(meta.get("name", ""), len(rows),
                         sum(1 for r in rows if r.get("status") != "ok"), by)
    a.groups = group_by(rows, by)
    if varying(rows, GAINS):
        a.criterion = f"{criterion}: {CRITERIA[criterion][1]}; a gain set with a failed run " \
                      f"is not eligible"
        a.ranking = rank_gains(rows, criterion)
        a.best = {h: r[0] for h, r in a.ranking.items() if r and r[0]["eligible"]}
    if plot_dir is not None:
        a.plots = [str(p) for p in plot_campaign(rows, by, Path(plot_dir), criterion, a.best)]
    return a


def _f(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def _g(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def format_campaign(a: CampaignAnalysis) -> str:
    """Plain-text tables."""
    lines = [f"Campaign {a.name}: {a.runs} runs, {a.failed} failed or not run",
             "", "Per condition, mean +- std over seeds (lateral cm, speed m/s; estP95: "
             "|estimated offset|)"]
    head = " ".join(f"{c[:14]:>14}" for c in a.by)
    lines.append(f"{head} {'runs':>4} {'fail':>4} {'P95':>12} {'RMSE':>12} {'max':>6} "
                 f"{'spdRMSE':>7} {'estP95':>6}")
    for g in sorted(a.groups, key=lambda g: tuple(_sortable(g.key[c]) for c in a.by)):
        m, s = g.mean, g.std
        vals = " ".join(f"{_g(g.key[c])[:14]:>14}" for c in a.by)
        lines.append(f"{vals} {g.n:>4} {g.failed:>4} "
                     f"{_f(m['lateral_p95_cm']):>5} +-{_f(s['lateral_p95_cm']):>4} "
                     f"{_f(m['lateral_rmse_cm']):>5} +-{_f(s['lateral_rmse_cm']):>4} "
                     f"{_f(m['lateral_max_cm']):>6} {_f(m['speed_rmse_mps'], 3):>7} "
                     f"{_f(m['est_p95_cm']):>6}")
    if "speed_kmh" in a.by and len(a.by) > 1:
        lines += ["", "Lateral 95th percentile (cm, mean +- std over seeds) by set speed"]
        rest = [c for c in a.by if c != "speed_kmh"]
        speeds = sorted({g.key["speed_kmh"] for g in a.groups}, key=_sortable)
        lines.append(f"{' / '.join(rest)[:30]:<30} " +
                     " ".join(f"{_g(v) + ' km/h':>13}" for v in speeds))
        cells: dict[tuple, dict] = {}
        for g in a.groups:
            cells.setdefault(tuple(g.key[c] for c in rest), {})[g.key["speed_kmh"]] = g
        for k in sorted(cells, key=lambda k: tuple(_sortable(x) for x in k)):
            row = cells[k]
            txt = [f"{_f(row[v].mean['lateral_p95_cm']):>6} +-{_f(row[v].std['lateral_p95_cm']):>4}"
                   if v in row else f"{'-':>13}" for v in speeds]
            lines.append(f"{' / '.join(_g(x) for x in k)[:30]:<30} " + " ".join(txt))
    if a.ranking:
        lines += ["", f"Best gain set per hitch ({a.criterion})"]
        for h, ranked in a.ranking.items():
            lines.append(f"  {h}: " + (_gains(a.best[h]) + f": {_f(a.best[h]['score'])} +- "
                                       f"{_f(a.best[h]['std'])}" if h in a.best
                                       else "no eligible gain set"))
            for r in ranked[:5]:
                flag = "" if r["eligible"] else f"  (not eligible: {r['failed']} failed)"
                lines.append(f"      {_gains(r)}: P95 {_f(r['p95_cm'])}  RMSE {_f(r['rmse_cm'])}"
                             f"  max {_f(r['max_cm'])}  runs {r['runs']}{flag}")
    for p in a.plots:
        lines.append(f"plot: {p}")
    return "\n".join(lines)


def _gains(r: dict) -> str:
    return " ".join(f"{k} {_g(r[k])}" for k in GAINS)


def _sortable(v: Any) -> tuple:
    return (0, v, "") if isinstance(v, (int, float)) else (1, 0, str(v))


def plot_campaign(rows: Sequence[dict], by: Sequence[str], out: Path,
                  criterion: str = "p95", best: dict[str, dict] | None = None) -> list[Path]:
    """PNG plots (see the module docstring); returns their paths.  ``best``: the best gain
    set per hitch (a gain sweep's speed plot shows it next to the default gains)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    from ecu.analysis import save_png

    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    ok = [r for r in rows if r.get("status") == "ok"]
    if "speed_kmh" in varying(ok, ["speed_kmh"]):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        curves: list[tuple[str, list[dict], str, int]] = []   # label, rows, style, colour
        if varying(ok, GAINS):
            # a gain sweep: per hitch its best gain set (solid) and the default gains (dashed)
            from ecu.control.config import PidConfig

            pid = PidConfig()
            default = {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd}
            for k, (hitch, b) in enumerate(sorted((best or {}).items())):
                for gains, style, what in ((b, "-", "best"), (default, "--", "default")):
                    sel = [r for r in ok if r["hitch"] == hitch and
                           all(r[g] == gains[g] for g in GAINS)]
                    if sel:
                        curves.append((f"{hitch} {what} ({_gains(gains)})", sel, style, k))
        else:
            series = [c for c in by if c not in ("speed_kmh", *GAINS) and not c.endswith(GAINS)]
            series = series or ["crop", "crop_stage"]
            for k, (g_key, rs) in enumerate(sorted(_split(ok, series).items(),
                                                   key=lambda kv: str(kv[0]))):
                curves.append((" ".join(_g(x) for x in g_key), rs, "-", k))
        for label, rs, style, colour in curves:
            gs = sorted(group_by(rs, ["speed_kmh"]), key=lambda g: g.key["speed_kmh"])
            ax.errorbar([g.key["speed_kmh"] for g in gs],
                        [g.mean["lateral_p95_cm"] for g in gs],
                        yerr=[g.std["lateral_p95_cm"] for g in gs], marker="o", capsize=3,
                        linestyle=style, color=f"C{colour % 10}", label=label)
        ax.set_xlabel("set speed (km/h)")
        ax.set_ylabel("95th percentile |lateral error| (cm)")
        ax.set_title("lateral p95 vs speed (mean +- std over seeds)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(out / "p95_vs_speed.png")
        save_png(fig, paths[-1])
    gains = varying(ok, GAINS)
    if len(gains) >= 2:
        metric = CRITERIA[criterion][0]
        gx, gy = gains[0], gains[1]
        third = gains[2] if len(gains) > 2 else None
        for hitch in sorted({r["hitch"] for r in ok}):
            rs = [r for r in ok if r["hitch"] == hitch]
            panels = sorted({r[third] for r in rs}) if third else [None]
            fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8),
                                     squeeze=False)
            xs, ys = sorted({r[gx] for r in rs}), sorted({r[gy] for r in rs})
            allz = []
            for pv in panels:
                sel = [r for r in rs if third is None or r[third] == pv]
                z = np.full((len(ys), len(xs)), np.nan)
                for g in group_by(sel, [gx, gy]):
                    z[ys.index(g.key[gy]), xs.index(g.key[gx])] = g.mean[metric]
                allz.append(z)
            vmin = np.nanmin([np.nanmin(z) for z in allz])
            vmax = np.nanmax([np.nanmax(z) for z in allz])
            for ax, pv, z in zip(axes[0], panels, allz, strict=True):
                # log colours: an unstable corner (tens of cm) would wash out the good region
                norm = LogNorm(vmin, vmax) if vmin > 0 else Normalize(vmin, vmax)
                im = ax.imshow(z, origin="lower", cmap="viridis_r", norm=norm, aspect="auto")
                ax.set_xticks(range(len(xs)), [_g(x) for x in xs])
                ax.set_yticks(range(len(ys)), [_g(y) for y in ys])
                ax.set_xlabel(gx)
                ax.set_ylabel(gy)
                for (i, j), v in np.ndenumerate(z):
                    if math.isfinite(v):
                        ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=7,
                                color="white" if norm(v) > 0.5 else "black")
                ax.set_title(f"{hitch}" + (f", {third} {_g(pv)}" if third else ""))
            fig.colorbar(im, ax=axes[0].tolist(), label=f"mean {metric}")
            paths.append(out / f"gain_heatmap_{hitch}.png")
            save_png(fig, paths[-1], tight_layout=False, bbox_inches="tight")
    return paths


def _split(rows: Sequence[dict], cols: Sequence[str]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault(tuple(r.get(c) for c in cols), []).append(r)
    return out


def thesis_matrix_comparison(out: str | Path) -> list:
    """For a thesis-matrix campaign (``ecu simulate --matrix``): every row sensor's runs pooled
    per crop stage beside thesis Table 3.2 (:func:`ecu.analysis.thesis_comparison`); [] for
    another campaign or one with no finished run."""
    from ecu.analysis import load_trial, thesis_comparison
    from ecu.campaign.spec import builtin_spec

    d = Path(out)
    meta = json.loads((d / "campaign.json").read_text(encoding="utf-8"))
    if meta.get("name") != builtin_spec("matrix").name:
        return []
    by_sensor: dict[str, list] = {}
    for r in meta.get("runs", []):
        rd = d / "runs" / r["run_id"]
        if not (rd / "summary.json").is_file():
            continue
        cfg = json.loads((rd / "config.json").read_text(encoding="utf-8"))
        sensor = cfg["ecu"]["sim"].get("row_sensor", "vision")
        by_sensor.setdefault(sensor, []).append(load_trial(rd / "trial.csv"))
    return [thesis_comparison(ts, s) for s, ts in sorted(by_sensor.items(), reverse=True)]
