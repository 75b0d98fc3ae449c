"""Trial metrics and plots: lateral error (RMSE, 95th percentile) and ground-speed error.

A trial CSV (written by ``ecu simulate --trial-csv`` or by the ECU's trial log) has one line per
control step with the columns :data:`TRIAL_COLUMNS`; metadata columns (crop, crop stage, set
speed, hitch) repeat on every line so that files can be concatenated and grouped.  Tables follow
the thesis's Tables 3.1 / 3.2 (lateral error by crop stage and speed) and 4.1 (speed error per
1 m/s bin).  The reference speed is the GNSS speed smoothed with a Savitzky-Golay filter, as the
thesis smoothed its RTK-GNSS reference (the true speed when no GNSS column is present).
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from ecu.errors import InputError

if TYPE_CHECKING:
    from ecu.outputs import StreamingCsv

log = logging.getLogger(__name__)

TRIAL_COLUMNS = (
    "t_s",                # control step time, s
    "true_error_cm",      # tool-bar lateral error from the row (truth), cm
    "est_offset_cm",      # row offset estimated by the vision (empty when no row)
    "est_valid",          # 1 when the estimate was valid
    "command",            # hitch command sent (volts for pwm, % for j1939/canopen)
    "command_unit",       # "V" or "%"
    "true_speed_mps",     # true ground speed, m/s
    "optical_speed_mps",  # optical ground speed (empty when not valid)
    "gnss_speed_mps",     # tractor GNSS speed over ground as seen on the bus (empty when stale)
    "crop",               # soy | corn
    "crop_stage",         # <10 | 10-15 | >15 (cm)
    "set_speed_kmh",      # the trial's set speed, km/h
    "hitch",              # pwm | j1939 | canopen
    "kp",                 # proportional gain in use at this step (after the gain schedule)
    "canopy_height_cm",   # crop-canopy height estimated from speed (empty when not estimated)
    "change",             # operator change applied before this step and who made it (or empty)
    "true_yaw_deg",       # pivot hitch: the tool-bar's true yaw from the rows, deg
    "est_yaw_deg",        # the ECU's orientation estimate (empty when not valid or off), deg
    "yaw_correction_cm",  # the compensation added to the row offsets (mean of the cameras), cm
)

SAVGOL_WINDOW = 25   # samples (about 1.6 s at 16 Hz)
SAVGOL_ORDER = 2
WARMUP_S = 2.0
"""The start of every trial left out of its scores (s after its first control step): the
address claim, the first row estimates and the speed tracker's first frames.  ``ecu simulate``'s
summary and ``ecu analyze`` both score through :func:`scored`, so one trial gives one set of
numbers."""
WARMUP_FRACTION = 0.3
"""A trial shorter than ``WARMUP_S / WARMUP_FRACTION`` (6.7 s) skips this fraction of its length
instead, so a short run keeps most of its steps."""


@dataclass
class Trial:
    """One trial loaded from CSV: arrays (NaN where a value is missing) and its labels."""

    name: str
    t_s: np.ndarray
    true_error_cm: np.ndarray
    est_offset_cm: np.ndarray
    command: np.ndarray
    true_speed_mps: np.ndarray
    optical_speed_mps: np.ndarray
    gnss_speed_mps: np.ndarray
    crop: str = ""
    crop_stage: str = ""
    set_speed_kmh: float = math.nan
    hitch: str = ""
    command_unit: str = ""
    true_yaw_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    est_yaw_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    yaw_correction_cm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    est_valid: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _num(s: str) -> float:
    s = (s or "").strip()
    if not s:
        return math.nan
    return float(s)


def load_trial(path: str | Path) -> Trial:
    """Read a trial CSV; raise :class:`InputError` naming the file, line and column on bad data."""
    p = Path(path)
    try:
        fh = p.open(newline="", encoding="utf-8")
    except OSError as e:
        raise InputError(f"{p}: cannot read trial: {e}") from None
    try:
        with fh:
            cols, labels = _read_trial_rows(p, fh)
    except (UnicodeDecodeError, csv.Error) as e:   # a binary file: bad UTF-8, NUL bytes
        raise InputError(f"{p}: not a text file, expected a trial CSV ({e})") from None
    if not cols["t_s"]:
        raise InputError(f"{p}: trial has no rows")
    arr = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
    return Trial(name=p.stem, crop=labels.get("crop", ""), crop_stage=labels.get("crop_stage", ""),
                 set_speed_kmh=_num(labels.get("set_speed_kmh", "")), hitch=labels.get("hitch", ""),
                 command_unit=labels.get("command_unit", ""), **arr)


def _read_trial_rows(p: Path, fh) -> tuple[dict[str, list[float]], dict[str, str]]:
    reader = csv.DictReader(fh)
    need = ("t_s", "true_error_cm")
    if reader.fieldnames is None or any(c not in reader.fieldnames for c in need):
        first = ",".join(reader.fieldnames or [])
        first = first if len(first) <= 40 else first[:40] + "..."
        raise InputError(f"{p}: not a trial CSV: expected a header with {', '.join(need)} "
                         f"(ecu simulate --trial-csv), got {first!r}")
    cols: dict[str, list[float]] = {c: [] for c in ("t_s", "true_error_cm", "est_offset_cm",
                                                    "command", "true_speed_mps",
                                                    "optical_speed_mps", "gnss_speed_mps",
                                                    "true_yaw_deg", "est_yaw_deg",
                                                    "yaw_correction_cm", "est_valid")}
    labels: dict[str, str] = {}
    for lineno, row in enumerate(reader, start=2):
        for c, out in cols.items():
            try:
                out.append(_num(row.get(c, "")))
            except ValueError:
                raise InputError(f"{p}:{lineno}: {c}: expected a number, got "
                                 f"{row.get(c)!r}") from None
        for c in ("crop", "crop_stage", "set_speed_kmh", "hitch", "command_unit"):
            if c not in labels and row.get(c):
                labels[c] = row[c]
    return cols, labels


def write_trial(path: str | Path, rows: Iterable[dict]) -> int:
    """Write rows (mappings with :data:`TRIAL_COLUMNS` keys) as a trial CSV; return the count."""
    n = 0
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=TRIAL_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in TRIAL_COLUMNS})
            n += 1
    return n


def trial_writer(path: str | Path) -> "StreamingCsv":
    """A trial CSV written row by row as the trial runs (line-complete, flushed at least every
    second, bounded memory; see :class:`ecu.outputs.StreamingCsv`)."""
    from ecu.outputs import StreamingCsv

    return StreamingCsv(path, TRIAL_COLUMNS, _fmt)


def _fmt(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.5g}"
    return str(v)


def rmse(x: np.ndarray) -> float:
    """Root mean square of the finite values of ``x`` (NaN when none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def p95_abs(x: np.ndarray) -> float:
    """95th percentile of ``|x|`` over finite values (linear interpolation; NaN when none)."""
    x = np.abs(np.asarray(x, dtype=float))
    x = x[np.isfinite(x)]
    return float(np.percentile(x, 95.0)) if x.size else math.nan


def warmup_s(t_s: np.ndarray) -> float:
    """The warm-up of a trial with control-step times ``t_s`` (s): :data:`WARMUP_S`, or
    :data:`WARMUP_FRACTION` of a shorter trial's length."""
    if len(t_s) < 2:
        return 0.0
    return min(WARMUP_S, WARMUP_FRACTION * float(t_s[-1] - t_s[0]))


def scored(t_s: np.ndarray) -> np.ndarray:
    """The steps of a trial that are scored (bool mask): those after its warm-up."""
    t_s = np.asarray(t_s, dtype=float)
    if not t_s.size:
        return np.zeros(0, dtype=bool)
    return t_s - t_s[0] >= warmup_s(t_s) - 1e-9


def scores(t_s: np.ndarray, true_error_cm: np.ndarray, est_valid: np.ndarray,
           optical_speed_mps: np.ndarray, true_speed_mps: np.ndarray,
           est_offset_cm: np.ndarray | None = None) -> dict:
    """The headline scores of one trial over its :func:`scored` steps, the one definition
    behind ``ecu simulate``'s summary and ``ecu analyze``: lateral error RMSE / 95th percentile
    / max (cm), the share of steps with a valid row estimate and with a valid optical speed (%),
    the optical speed's RMSE / 95th percentile against the true speed (m/s; NaN without a
    true speed), the warm-up (s) and the number of scored steps; with ``est_offset_cm`` also
    the RMSE / 95th percentile of the offset the vision estimated (valid steps; the thesis's
    metric: what its own vision system saw), NaN without."""
    keep = scored(t_s)
    off = np.full(int(keep.sum()), math.nan) if est_offset_cm is None else \
        np.asarray(est_offset_cm, float)[keep]
    e, ok = np.asarray(true_error_cm, float)[keep], np.asarray(est_valid, float)[keep]
    opt, tru = np.asarray(optical_speed_mps, float)[keep], np.asarray(true_speed_mps, float)[keep]
    fin = np.abs(e[np.isfinite(e)])
    return {"warmup_s": warmup_s(np.asarray(t_s, float)), "scored_steps": int(keep.sum()),
            "lateral_rmse_cm": rmse(e), "lateral_p95_cm": p95_abs(e),
            "lateral_max_cm": float(fin.max()) if fin.size else math.nan,
            "row_valid_pct": 100.0 * float(np.mean(ok > 0)) if ok.size else 0.0,
            "speed_rmse_mps": rmse(opt - tru), "speed_p95_mps": p95_abs(opt - tru),
            "speed_valid_pct": 100.0 * float(np.mean(np.isfinite(opt))) if opt.size else 0.0,
            "est_rmse_cm": rmse(off), "est_p95_cm": p95_abs(off)}


def _est_valid(trial: Trial) -> np.ndarray:
    """1 where the row estimate was valid: the ``est_valid`` column, else a finite offset."""
    v = trial.est_valid
    if v.size == trial.t_s.size and np.isfinite(v).all():
        return v
    return np.isfinite(trial.est_offset_cm).astype(float)


def reference_speed(trial: Trial) -> np.ndarray:
    """Reference speed (m/s): Savitzky-Golay smoothed GNSS speed, or the true speed.

    Missing GNSS samples are filled by linear interpolation before smoothing; with fewer than
    ``SAVGOL_WINDOW`` valid GNSS samples the true speed is used.
    """
    from scipy.signal import savgol_filter

    g = trial.gnss_speed_mps
    ok = np.isfinite(g)
    if ok.sum() >= SAVGOL_WINDOW:
        filled = np.interp(trial.t_s, trial.t_s[ok], g[ok])
        return savgol_filter(filled, SAVGOL_WINDOW, SAVGOL_ORDER, mode="interp")
    return trial.true_speed_mps.copy()


@dataclass
class TrialStats:
    """Lateral and speed metrics of one trial (cm, m/s), after its warm-up."""

    name: str
    crop: str
    crop_stage: str
    set_speed_kmh: float
    hitch: str
    n: int
    duration_s: float
    rmse_cm: float
    p95_cm: float
    max_cm: float
    row_valid_pct: float
    speed_rmse_mps: float                 # optical vs the Savitzky-Golay GNSS reference
    speed_p95_mps: float
    speed_vs_true_rmse_mps: float         # optical vs the true speed (simulated trials)
    speed_vs_true_p95_mps: float
    speed_valid_pct: float
    warmup_s: float                       # the start left out of every score (s)
    scored_steps: int
    yaw_max_deg: float = math.nan         # largest |true yaw| (pivot hitch)
    yaw_err_p95_deg: float = math.nan     # 95th pct |estimated - true yaw| where estimated
    yaw_valid_pct: float = math.nan       # steps with a valid orientation estimate
    yaw_correction_p95_cm: float = math.nan


def _yaw_stats(trial: Trial) -> dict:
    """The orientation metrics of a trial with yaw columns (pivot hitch), else {}; over the
    steps after the warm-up, like the lateral error (:func:`scored`)."""
    ty, ey = trial.true_yaw_deg, trial.est_yaw_deg
    if ty.size != trial.t_s.size or not np.isfinite(ty).any() or not np.any(ty != 0):
        return {}
    keep = scored(trial.t_s)
    ty, ey = ty[keep], ey[keep]
    ok = np.isfinite(ey) & np.isfinite(ty)
    return {"yaw_max_deg": float(np.nanmax(np.abs(ty))),
            "yaw_err_p95_deg": p95_abs(ey[ok] - ty[ok]) if ok.any() else math.nan,
            "yaw_valid_pct": 100.0 * float(ok.mean()),
            "yaw_correction_p95_cm": p95_abs(trial.yaw_correction_cm[keep])}


def trial_stats(trial: Trial) -> TrialStats:
    """Every metric of one trial, over the steps after its warm-up (:func:`scores`)."""
    keep = scored(trial.t_s)
    sc = scores(trial.t_s, trial.true_error_cm, _est_valid(trial), trial.optical_speed_mps,
                trial.true_speed_mps)
    serr = (trial.optical_speed_mps - reference_speed(trial))[keep]
    n = len(trial.t_s)
    return TrialStats(
        name=trial.name, crop=trial.crop, crop_stage=trial.crop_stage,
        set_speed_kmh=trial.set_speed_kmh, hitch=trial.hitch, n=n,
        duration_s=float(trial.t_s[-1] - trial.t_s[0]) if n > 1 else 0.0,
        rmse_cm=sc["lateral_rmse_cm"], p95_cm=sc["lateral_p95_cm"], max_cm=sc["lateral_max_cm"],
        row_valid_pct=sc["row_valid_pct"],
        speed_rmse_mps=rmse(serr), speed_p95_mps=p95_abs(serr),
        speed_vs_true_rmse_mps=sc["speed_rmse_mps"], speed_vs_true_p95_mps=sc["speed_p95_mps"],
        speed_valid_pct=sc["speed_valid_pct"], warmup_s=sc["warmup_s"],
        scored_steps=sc["scored_steps"], **_yaw_stats(trial))


@dataclass
class GroupStats:
    """Lateral error of all trials of one crop, stage and set speed together."""

    crop: str
    crop_stage: str
    set_speed_kmh: float
    trials: int
    n: int
    rmse_cm: float
    p95_cm: float


def group_stats(trials: Sequence[Trial]) -> list[GroupStats]:
    """Pool the lateral errors after each trial's warm-up by (crop, crop stage, set speed),
    like thesis Tables 3.1/3.2."""
    groups: dict[tuple, list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.crop, t.crop_stage, t.set_speed_kmh), []).append(t)
    out = []
    for (crop, stage, speed), ts in sorted(groups.items(), key=lambda kv: (
            kv[0][0], _stage_order(kv[0][1]), kv[0][2] if math.isfinite(kv[0][2]) else 0.0)):
        e = np.concatenate([t.true_error_cm[scored(t.t_s)] for t in ts])
        out.append(GroupStats(crop, stage, speed, len(ts), int(np.isfinite(e).sum()),
                              rmse(e), p95_abs(e)))
    return out


def _stage_order(stage: str) -> tuple[float, str]:
    """Sort key of a crop stage label by its height (cm), not as text: "<10" (0 cm), "5-10",
    "10-15", ">15" (15 cm); a label without a number last."""
    import re

    m = re.match(r"\s*([<>]?)\s*(\d+(?:\.\d+)?)", stage or "")
    if m is None:
        return (math.inf, stage)
    return (0.0 if m.group(1) == "<" else float(m.group(2)), stage)


@dataclass
class SpeedBin:
    """Speed error (optical minus reference) in one 1 m/s bin of the reference speed."""

    lo_mps: float
    hi_mps: float
    n: int
    rmse_mps: float
    p95_mps: float
    bias_mps: float


def speed_bins(trials: Sequence[Trial], width_mps: float = 1.0) -> list[SpeedBin]:
    """Pool optical-speed errors of all trials (after each one's warm-up) into bins of the
    reference speed."""
    refs, errs = [], []
    for t in trials:
        ref = reference_speed(t)
        err = t.optical_speed_mps - ref
        ok = np.isfinite(ref) & np.isfinite(err) & scored(t.t_s)
        refs.append(ref[ok])
        errs.append(err[ok])
    if not refs:
        return []
    ref = np.concatenate(refs)
    err = np.concatenate(errs)
    if not ref.size:
        return []
    out = []
    k0 = int(math.floor(ref.min() / width_mps))
    k1 = int(math.floor(ref.max() / width_mps))
    for k in range(k0, k1 + 1):
        sel = (ref >= k * width_mps) & (ref < (k + 1) * width_mps)
        if sel.any():
            e = err[sel]
            out.append(SpeedBin(k * width_mps, (k + 1) * width_mps, int(sel.sum()), rmse(e),
                                p95_abs(e), float(np.mean(e))))
    return out


@dataclass
class Report:
    """Everything `ecu analyze` prints."""

    trials: list[TrialStats] = field(default_factory=list)
    groups: list[GroupStats] = field(default_factory=list)
    speed: list[SpeedBin] = field(default_factory=list)


def analyze(trials: Sequence[Trial]) -> Report:
    """Per-trial, grouped and speed-bin statistics."""
    return Report([trial_stats(t) for t in trials], group_stats(trials), speed_bins(trials))


def _f(v: float, nd: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def warmup_text(warmups: Iterable[float]) -> str:
    """"scored after a 2.0 s warm-up" (the same words in ``ecu simulate`` and ``ecu analyze``)."""
    w = sorted({round(x, 1) for x in warmups})
    if not w:
        return f"scored after a {WARMUP_S:.1f} s warm-up"
    if len(w) == 1:
        return f"scored after a {w[0]:.1f} s warm-up"
    return f"scored after a {w[0]:.1f}-{w[-1]:.1f} s warm-up"


def format_report(rep: Report) -> str:
    """Plain-text tables."""
    lines = [f"Lateral error per trial (cm), {warmup_text(s.warmup_s for s in rep.trials)}",
             f"{'trial':<28} {'crop':<5} {'stage':<6} {'km/h':>5} {'hitch':<8} "
             f"{'RMSE':>6} {'P95':>6} {'max':>6} {'row%':>5} {'spdP95':>7} {'vsTrue':>7}"]
    for s in rep.trials:
        lines.append(f"{s.name[:28]:<28} {s.crop:<5} {s.crop_stage:<6} {_f(s.set_speed_kmh, 0):>5} "
                     f"{s.hitch:<8} {_f(s.rmse_cm):>6} {_f(s.p95_cm):>6} {_f(s.max_cm):>6} "
                     f"{_f(s.row_valid_pct, 0):>5} {_f(s.speed_p95_mps, 3):>7} "
                     f"{_f(s.speed_vs_true_p95_mps, 3):>7}")
    lines.append("(spdP95: optical speed vs the Savitzky-Golay GNSS reference, m/s; vsTrue: vs "
                 "the true speed of a simulated trial)")
    lines += ["", "Lateral error by crop stage and speed (cm; thesis Tables 3.1/3.2)",
              f"{'crop':<5} {'stage':<6} {'km/h':>5} {'trials':>6} {'RMSE':>6} {'P95':>6}"]
    for g in rep.groups:
        lines.append(f"{g.crop:<5} {g.crop_stage:<6} {_f(g.set_speed_kmh, 0):>5} {g.trials:>6} "
                     f"{_f(g.rmse_cm):>6} {_f(g.p95_cm):>6}")
    lines += ["", "Ground speed error by 1 m/s bin (optical - Savitzky-Golay GNSS reference)",
              f"{'bin m/s':<9} {'n':>6} {'RMSE':>7} {'P95':>7} {'bias':>7}"]
    for b in rep.speed:
        lines.append(f"{b.lo_mps:.0f}-{b.hi_mps:.0f}{'':<5} {b.n:>6} {_f(b.rmse_mps, 3):>7} "
                     f"{_f(b.p95_mps, 3):>7} {_f(b.bias_mps, 3):>7}")
    yaw = [s for s in rep.trials if math.isfinite(s.yaw_max_deg)]
    if yaw:
        lines += ["", "Pivot hitch orientation (deg) and its compensation of the row offset (cm)",
                  f"{'trial':<28} {'|yaw|max':>8} {'errP95':>7} {'valid%':>6} {'corrP95':>7}"]
        for s in yaw:
            lines.append(f"{s.name[:28]:<28} {_f(s.yaw_max_deg):>8} {_f(s.yaw_err_p95_deg):>7} "
                         f"{_f(s.yaw_valid_pct, 0):>6} {_f(s.yaw_correction_p95_cm):>7}")
    return "\n".join(lines)


def save_png(fig, path: Path, tight_layout: bool = True, **savefig: object) -> None:
    """Write ``fig`` as a PNG to ``path`` whole or not at all (a full disk leaves no half
    file); the figure is closed either way. Raises ``OSError``."""
    import matplotlib.pyplot as plt

    from ecu.outputs import atomic_output

    try:
        if tight_layout:
            fig.tight_layout()
        with atomic_output(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=100, **savefig)
    finally:
        plt.close(fig)


def plot(trials: Sequence[Trial], rep: Report, out_dir: str | Path) -> list[Path]:
    """Write PNGs: lateral error over time, error histogram, 95th percentile by speed.
    Raises ``OSError`` when a file cannot be written (none is left half written)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []

    fig, ax = plt.subplots(figsize=(9, 4))
    for t in trials:
        ax.plot(t.t_s, t.true_error_cm, lw=0.8, label=t.name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("lateral error of the tool-bar (cm)")
    ax.grid(alpha=0.3)
    if len(trials) <= 8:
        ax.legend(fontsize=7)
    paths.append(out / "lateral_error.png")
    save_png(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(6, 4))
    e = np.concatenate([t.true_error_cm for t in trials])
    e = e[np.isfinite(e)]
    ax.hist(e, bins=60, color="tab:green")
    ax.set_xlabel("lateral error (cm)")
    ax.set_ylabel("control steps")
    paths.append(out / "error_histogram.png")
    save_png(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(6, 4))
    series: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for g in rep.groups:
        series.setdefault((g.crop, g.crop_stage), []).append((g.set_speed_kmh, g.p95_cm))
    for (crop, stage), pts in series.items():
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=f"{crop} {stage} cm")
    ax.set_xlabel("set speed (km/h)")
    ax.set_ylabel("95th percentile |lateral error| (cm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    paths.append(out / "p95_by_speed.png")
    save_png(fig, paths[-1])

    yawed = [t for t in trials if _yaw_stats(t)]
    if yawed:
        fig, ax = plt.subplots(figsize=(9, 4))
        for t in yawed[:8]:
            line, = ax.plot(t.t_s, t.true_yaw_deg, lw=0.8, label=f"{t.name} true")
            ax.plot(t.t_s, t.est_yaw_deg, lw=0.8, ls="--", color=line.get_color(),
                    label=f"{t.name} estimated")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("tool-bar yaw (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        paths.append(out / "orientation.png")
        save_png(fig, paths[-1])
    log.info("wrote %s", ", ".join(str(p) for p in paths))
    return paths


# ------------------------------------------------------------------ thesis Table 3.2
#: Thesis Table 3.2: lateral error per crop stage, pooled over 6-12 km/h, as the thesis's own
#: vision system estimated it (cm): (crop, stage) -> {row sensor: (RMSE, p95)}
THESIS_TABLE_3_2: dict[tuple[str, str], dict[str, tuple[float, float]]] = {
    ("soy", "<10"): {"vision": (1.36, 2.43), "rods": (3.61, 6.80)},
    ("soy", "10-15"): {"vision": (1.87, 3.37), "rods": (3.98, 7.40)},
    ("soy", ">15"): {"vision": (2.22, 3.63), "rods": (1.70, 3.30)},
    ("corn", ">15"): {"vision": (2.15, 3.60), "rods": (2.22, 4.13)},
}
@dataclass
class StageComparison:
    """One crop stage of a matrix beside thesis Table 3.2 (cm): the estimated lateral error
    (|est_offset_cm|, the thesis's metric) and the true one, pooled over speeds and seeds."""

    crop: str
    crop_stage: str
    row_sensor: str
    trials: int
    est_rmse_cm: float
    est_p95_cm: float
    true_rmse_cm: float
    true_p95_cm: float
    thesis_rmse_cm: float
    thesis_p95_cm: float


def thesis_comparison(trials: Sequence[Trial], row_sensor: str = "vision") -> list[StageComparison]:
    """Pool the trials per (crop, stage), each after its warm-up (:func:`scored`, the summary's
    definition), and set each beside Table 3.2's
    values for ``row_sensor`` (vision or rods; NaN for a stage the thesis did not run)."""
    groups: dict[tuple[str, str], list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.crop, t.crop_stage), []).append(t)
    out = []
    for (crop, stage), ts in sorted(groups.items(), key=lambda kv: (
            kv[0][0] != "soy", _stage_order(kv[0][1]))):
        keep = [scored(t.t_s) for t in ts]
        est = np.concatenate([t.est_offset_cm[k] for t, k in zip(ts, keep)])
        tru = np.concatenate([t.true_error_cm[k] for t, k in zip(ts, keep)])
        ref = THESIS_TABLE_3_2.get((crop, stage), {}).get(row_sensor, (math.nan, math.nan))
        out.append(StageComparison(crop, stage, row_sensor, len(ts), rmse(est), p95_abs(est),
                                   rmse(tru), p95_abs(tru), ref[0], ref[1]))
    return out


def _pct(sim: float, ref: float) -> str:
    if not (math.isfinite(sim) and math.isfinite(ref)) or ref == 0:
        return "-"
    return f"{100.0 * (sim / ref - 1.0):+.0f}%"


def format_thesis_comparison(rows: Sequence[StageComparison]) -> str:
    """The comparison as a plain-text table."""
    sensor = rows[0].row_sensor if rows else "vision"
    lines = [f"Lateral error by crop stage beside thesis Table 3.2 ({sensor}; cm, after "
             f"{WARMUP_S:g} s, pooled over speeds and seeds)",
             "  est = |row offset the vision estimated| (the thesis's metric); true = the "
             "tool-bar's true error",
             f"{'crop':<5} {'stage':<6} {'runs':>4} {'estRMSE':>8} {'thesis':>7} {'diff':>5} "
             f"{'estP95':>7} {'thesis':>7} {'diff':>5} {'trueRMSE':>8} {'trueP95':>7}"]
    for r in rows:
        lines.append(
            f"{r.crop:<5} {r.crop_stage:<6} {r.trials:>4} {_f(r.est_rmse_cm):>8} "
            f"{_f(r.thesis_rmse_cm):>7} {_pct(r.est_rmse_cm, r.thesis_rmse_cm):>5} "
            f"{_f(r.est_p95_cm):>7} {_f(r.thesis_p95_cm):>7} "
            f"{_pct(r.est_p95_cm, r.thesis_p95_cm):>5} {_f(r.true_rmse_cm):>8} "
            f"{_f(r.true_p95_cm):>7}")
    return "\n".join(lines)
