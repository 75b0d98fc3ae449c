"""The only contact between the ECU runtime and its operator UI.

The runtime calls :meth:`UiBridge.between_steps` at the start of every step (its own thread):
it applies the change requests the UI queued (a bounded queue, at most
:data:`MAX_APPLY_PER_STEP` per step), appends the new control step to the plot history and, at
``ui.snapshot_hz``, publishes a snapshot: a JSON-able dict and references to the newest camera
frames and estimates (frames are never copied or encoded here).  The UI side (any thread)
reads the latest snapshot (latest-wins: an unread one is replaced, never queued) and submits
requests whose result it can wait for with a timeout.  Nothing here blocks the runtime: the
lock guards reference swaps only.

Tuning goes through :func:`validate_change`: the partial config is merged into the running
config and checked by the same schema as the TOML file (the same error text), then only
:data:`TUNABLE` fields may differ and the limit fields (:data:`LIMITS`) may only be tightened
from the values loaded at start: nothing the UI sends can make the hitch move faster or further
than the config file allows.
"""

from __future__ import annotations

import concurrent.futures
import copy
import logging
import math
import os
import queue
import shutil
import threading
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecu.config import EcuConfig
from ecu.configlib import to_toml
from ecu.errors import ConfigError

log = logging.getLogger(__name__)

MAX_QUEUED_REQUESTS = 16      # more waiting changes than this -> 503 (the runtime is not stepping)
MAX_APPLY_PER_STEP = 4        # change requests applied between two steps at most
EVENTS_SENT = 40              # newest events in a snapshot

# Fields the operator may change live (dotted paths; "plants" = every field of the section).
TUNABLE_PREFIXES = (
    "hitch.pid.kp", "hitch.pid.ki", "hitch.pid.kd", "hitch.pid.ki_hold", "hitch.pid.n_integral",
    "hitch.pid.m_derivative", "hitch.pid.output_limit", "hitch.pid.integral_limit",
    "hitch.pid.schedule",
    "hitch.j1939_percent_per_unit", "hitch.canopen_percent_per_unit",
    "hitch.pwm.volts_per_unit", "hitch.pwm.centre_voltage", "hitch.pwm.min_voltage",
    "hitch.pwm.max_voltage",
    "plants.method", "plants.hue_min_deg", "plants.hue_max_deg", "plants.sat_lo_pct",
    "plants.sat_hi_pct",
    "plants.val_lo_pct", "plants.val_hi_pct", "plants.opening_kernel_px",
    "plants.psf_sigma_px",
    "rows.left.cm_per_px", "rows.left.mount_offset_cm", "rows.right.cm_per_px",
    "rows.right.mount_offset_cm", "rows.crop", "rows.peak_percentile", "rows.agree_px",
    "rows.min_plant_px", "rows.centroid", "rows.peak_band_px", "rows.band_frac", "rows.smooth_px",
)
# Limit fields: "max" = the UI may lower it, never raise it above the loaded value; "min" = the
# other way round.
LIMITS = {"hitch.pid.output_limit": "max", "hitch.pid.integral_limit": "max",
          "hitch.pwm.max_voltage": "max", "hitch.pwm.min_voltage": "min"}


def _leaves(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted path -> value of every leaf of a nested mapping (a list is a leaf)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_leaves(v, path))
        else:
            out[path] = v
    return out


def _merge(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``patch`` merged in (nested tables merged, other values replaced)."""
    out = copy.deepcopy(base)
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _get(d: dict[str, Any], path: str) -> Any:
    for part in path.split("."):
        d = d[part]
    return d


def tunable(path: str) -> bool:
    """True when the dotted config path may be changed from the UI."""
    return any(path == p or path.startswith(p + ".") or path.startswith(p + "[")
               for p in TUNABLE_PREFIXES)


def tunable_values(cfg: EcuConfig) -> dict[str, Any]:
    """The tunable fields of ``cfg`` as a flat dotted-path mapping (JSON-able)."""
    flat = _leaves(cfg.to_dict())
    return {k: v for k, v in flat.items() if tunable(k)}


def validate_change(loaded: EcuConfig, current: EcuConfig,
                    partial: Any) -> tuple[EcuConfig, list[str]]:
    """Check an operator's partial config (``{"hitch": {"pid": {"kp": 1.2}}}``).

    Returns the new config and the changes as ``"path old -> new"``; raises one
    :class:`~ecu.errors.ConfigError` with every problem: the schema's own messages (bounds,
    unknown keys, cross-field checks), fields that are not tunable, and limits loosened beyond
    ``loaded``.
    """
    if not isinstance(partial, dict) or not partial:
        raise ConfigError(f"config change: expected a non-empty JSON object of config tables, "
                          f"got {partial!r}"[:300])
    cur = current.to_dict()
    merged = _merge(cur, partial)
    new = EcuConfig.from_dict(merged)          # the schema: raises with its own messages
    problems = []
    for path in _leaves(partial):
        if not tunable(path):
            problems.append(f"{path}: not tunable from the UI (restart with an edited config)")
    base = loaded.to_dict()
    flat_new = _leaves(new.to_dict())
    for path, kind in LIMITS.items():
        lim, v = _get(base, path), flat_new[path]
        if kind == "max" and v > lim:
            problems.append(f"{path}: expected at most the configured {lim:g} (the UI may only "
                            f"tighten a limit), got {v!r}")
        if kind == "min" and v < lim:
            problems.append(f"{path}: expected at least the configured {lim:g} (the UI may only "
                            f"tighten a limit), got {v!r}")
    if problems:
        raise ConfigError(problems)
    flat_cur = _leaves(cur)
    changed = [f"{p} {flat_cur.get(p)!r} -> {v!r}" for p, v in flat_new.items()
               if flat_cur.get(p) != v]
    return new, changed


def tunable_diff(target: EcuConfig, source: EcuConfig) -> dict[str, Any]:
    """The partial config that turns the tunable fields of ``source`` into ``target``'s (undo:
    ``tunable_diff(loaded, current)``; save: ``tunable_diff(current, loaded)``)."""
    src = tunable_values(source)
    out: dict[str, Any] = {}
    for path, v in tunable_values(target).items():
        if src.get(path) != v:
            node = out
            parts = path.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = v
    return out


def save_config(path: Path, loaded: EcuConfig, current: EcuConfig) -> Path:
    """Write the operator's changes (``current`` vs ``loaded``, tunable fields only) into the
    TOML file ``path``: the file's other keys are kept, the previous file is kept as
    ``path + ".prev"`` and the new one replaces it atomically.  Returns the backup path."""
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    merged = _merge(raw, tunable_diff(current, loaded))
    EcuConfig.from_dict(merged)                 # never write a file that would not load
    backup = path.with_name(path.name + ".prev")
    shutil.copy2(path, backup)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(to_toml(merged))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return backup


@dataclass
class Request:
    """A change the UI asks for; ``result`` is set by the runtime thread."""

    kind: str                 # "config" | "guidance" | "undo"
    body: Any
    who: str
    result: concurrent.futures.Future = field(default_factory=concurrent.futures.Future)


@dataclass(frozen=True)
class FrameView:
    """What the encoder needs for one camera view: the newest frame (not a copy: frames are
    never written after capture) and what the runtime made of it."""

    image: Any                # uint8 (H, W, 3), bands as plants.channels
    t_s: float
    seq: int
    estimate: Any = None      # ecu.vision.rows.RowEstimate for a row camera
    speed: Any = None         # ecu.vision.tracking.SpeedSample for the ground camera


@dataclass(frozen=True)
class Snapshot:
    """One published view of the ECU: ``state`` is JSON-able, ``frames`` for the encoder."""

    seq: int
    state: dict[str, Any]
    frames: dict[str, FrameView]
    cfg: EcuConfig


def _num(v: Any) -> float | None:
    """A finite float or None (JSON has no NaN)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _health(h: Any) -> dict[str, str]:
    return {"state": h.state.name.lower(), "reason": h.reason}


class UiBridge:
    """Latest-wins snapshots out of the runtime, validated change requests into it.

    :param cfg: the config loaded at start (the undo target and the reference for limits).
    :param history_s: plot history kept (s of control steps).
    :param snapshot_hz: snapshots published per second of the runtime's clock.
    """

    def __init__(self, cfg: EcuConfig, *, history_s: float = 60.0,
                 snapshot_hz: float = 10.0) -> None:
        self.loaded = cfg
        self.period_s = 1.0 / snapshot_hz
        self._lock = threading.Lock()
        self._snapshot: Snapshot | None = None
        self._seq = 0
        n = int(history_s * cfg.hitch.pid.rate_hz * 1.25) + 16
        self._history: deque[list[Any]] = deque(maxlen=n)
        self._hist_seq = 0
        self._requests: queue.Queue[Request] = queue.Queue(MAX_QUEUED_REQUESTS)
        self._next_publish: float | None = None
        self._seen_steps = -1
        self._gbsd: deque[tuple[float, int]] = deque(maxlen=64)
        self.published = 0
        self.dropped_requests = 0
        self.changes: list[dict[str, Any]] = []
        self._loaded_values = tunable_values(cfg)
        self._limits = {p: {"kind": k, "value": _get(cfg.to_dict(), p)} for p, k in LIMITS.items()}
        self._cfg_cache: tuple[Any, dict[str, Any]] = (None, {})

    # ------------------------------------------------------------------ runtime side
    def between_steps(self, rt: Any, now: float) -> None:
        """Called by the runtime before each step (its thread): apply queued requests, record
        the newest control step, publish a snapshot when one is due.  Never blocks."""
        done = []
        for _ in range(MAX_APPLY_PER_STEP):
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                break
            done.append((req, self._apply(rt, req, now)))
        if rt.steps != self._seen_steps and rt.last_record is not None:
            self._seen_steps = rt.steps
            self._record(rt)
        if done or self._next_publish is None or now >= self._next_publish:
            self._next_publish = now + self.period_s
            self._publish(rt, now)
        for req, res in done:      # after the publish: a client that is told sees it applied
            if isinstance(res, BaseException):
                req.result.set_exception(res)
            else:
                req.result.set_result(res)

    def _apply(self, rt: Any, req: Request, now: float) -> dict[str, Any] | BaseException:
        """Apply one request; its result or the error (set on its future by the caller)."""
        try:
            if req.kind == "guidance":
                rt.set_guidance(bool(req.body), req.who)
                res: dict[str, Any] = {"engaged": bool(req.body)}
            else:
                body = tunable_diff(self.loaded, rt.cfg) if req.kind == "undo" else req.body
                if not body:
                    res = {"changed": []}
                else:
                    new, changed = validate_change(self.loaded, rt.cfg, body)
                    if changed:
                        rt.apply_config(new, req.who, changed)
                        self.changes.append({"t_s": now, "who": req.who, "changed": changed})
                    res = {"changed": changed}
            res["t_s"] = now
            return res
        except ConfigError as e:
            return e
        except Exception as e:  # never let a request break the step
            log.exception("UI request %s failed", req.kind)
            return e

    def _record(self, rt: Any) -> None:
        r = rt.last_record
        est = rt.last_estimate
        left = getattr(getattr(est, "left", None), "offset_cm", None)
        right = getattr(getattr(est, "right", None), "offset_cm", None)
        row = [r.t_s, r.est_offset_cm, left, right, r.u, r.command, r.optical_speed_mps,
               r.gnss_speed_mps, r.wheel_speed_mps,
               None if r.latency_s is None else r.latency_s * 1000.0, int(r.hitch_neutral),
               getattr(r, "canopy_height_cm", None)]
        with self._lock:
            self._hist_seq += 1
            self._history.append([self._hist_seq] + [_num(v) for v in row])

    def _publish(self, rt: Any, now: float) -> None:
        frames: dict[str, FrameView] = {}
        est = rt.last_estimate
        for key, fr in dict(rt.last_frames).items():
            extra: dict[str, Any] = {}
            if key == "left_camera":
                extra["estimate"] = getattr(est, "left", None)
            elif key == "right_camera":
                extra["estimate"] = getattr(est, "right", None)
            else:
                extra["speed"] = rt._speed
            frames[key] = FrameView(fr.image, fr.t_s, fr.seq, **extra)
        state = self._state(rt, now)
        with self._lock:
            self._seq += 1
            state["seq"] = self._seq
            self._snapshot = Snapshot(self._seq, state, frames, rt.cfg)
        self.published += 1

    def _state(self, rt: Any, now: float) -> dict[str, Any]:
        est = rt.last_estimate
        rec = rt.last_record
        row: dict[str, Any] = {"valid": bool(getattr(est, "valid", False)),
                               "offset_cm": _num(getattr(est, "offset_cm", None)),
                               "confidence": _num(getattr(est, "confidence", None)),
                               "fusion": getattr(getattr(est, "case", None), "value", "none"),
                               "reason": str(getattr(est, "reason", "") or "")}
        for side in ("left", "right"):
            e = getattr(est, side, None)
            row[side] = None if e is None else {
                "valid": bool(e.valid), "offset_cm": _num(e.offset_cm),
                "confidence": _num(e.confidence), "plant_px": int(e.plant_px),
                "reason": str(getattr(e, "reason", "") or "")}
        sp = rt._speed
        speed = {"optical_mps": rt.optical_speed(),
                 "heading_deg": _num(getattr(sp, "heading_deg", None)),
                 "inliers": int(getattr(sp, "inliers", 0) or 0),
                 "gnss_mps": None if rec is None else _num(rec.gnss_speed_mps),
                 "wheel_mps": None if rec is None else _num(rec.wheel_speed_mps),
                 "canopy_height_cm": None if rec is None
                 else _num(getattr(rec, "canopy_height_cm", None))}
        lat = rt.latency.values
        recent = list(lat)[-200:]
        recent.sort()
        latency = {"last_ms": None if rec is None or rec.latency_s is None
                   else rec.latency_s * 1000.0,
                   "p50_ms": recent[len(recent) // 2] * 1000.0 if recent else None,
                   "p99_ms": recent[min(len(recent) - 1, int(0.99 * len(recent)))] * 1000.0
                   if recent else None}
        events = [{"t_s": round(ev.t_s, 3), "component": ev.component, "state": ev.state,
                   "reason": ev.reason} for ev in rt.events[-EVENTS_SENT:]]
        return {"t_s": now, "wall_time": time.time(), "steps": rt.steps, "errors": rt.errors,
                "guidance": {"engaged": not rt.operator_hold, "hold": rt.operator_hold},
                "health": {k: _health(h) for k, h in rt.health().items()},
                "events": events, "row": row, "speed": speed, "latency": latency,
                "pid": self._pid(rt), "hitch": self._hitch(rt, rec), "bus": self._bus(rt, now),
                "config": self._tunable(rt.cfg), "loaded": self._loaded_values,
                "limits": self._limits}

    def _tunable(self, cfg: EcuConfig) -> dict[str, Any]:
        if self._cfg_cache[0] is not cfg:
            self._cfg_cache = (cfg, tunable_values(cfg))
        return self._cfg_cache[1]

    @staticmethod
    def _pid(rt: Any) -> dict[str, Any]:
        last = rt.pid.last
        if last is None:
            return {"u": None, "frozen": rt.pid.frozen}
        return {"u": _num(last.u), "p": _num(last.p), "i": _num(last.i), "d": _num(last.d),
                "saturated": bool(last.saturated), "frozen": bool(rt.pid.frozen),
                "kp": last.gains.kp, "ki": last.gains.ki, "kd": last.gains.kd}

    @staticmethod
    def _hitch(rt: Any, rec: Any) -> dict[str, Any]:
        h = rt.hitch
        out: dict[str, Any] = {"output": rt.cfg.hitch.output, "fitted": h is not None,
                               "neutral": bool(rt._hitch_neutral),
                               "neutral_reason": rt._hitch_neutral_reason,
                               "command": None if rec is None else _num(rec.command),
                               "unit": "V" if rt.cfg.hitch.output == "pwm" else "%",
                               "watchdog_s": rt.cfg.hitch.command_timeout_s}
        if h is None:
            return out
        c = getattr(h, "counters", None)
        if c is not None:
            out["counters"] = {"commands": c.commands, "neutrals": c.neutrals,
                               "watchdog_trips": c.watchdog_trips, **dict(c.extra)}
        link = getattr(h, "link", None)
        if link is not None:          # the PWM board behind the serial link
            pong, st = link.last_pong, link.last_status
            out["firmware"] = {
                "link": link.state.value, "last_error": link.last_error,
                "version": getattr(pong, "version", None),
                "uptime_ms": getattr(pong, "uptime_ms", None),
                "duty": getattr(st, "duty", None), "timeouts": getattr(st, "timeouts", None),
                "bad_lines": getattr(st, "bad_lines", None),
                "counters": link.counters.as_dict()}
        return out

    def _bus(self, rt: Any, now: float) -> dict[str, Any]:
        node = rt.node
        if node is None:
            return {"fitted": False}
        sent = rt.speed_sender.sent if rt.speed_sender is not None else 0
        self._gbsd.append((now, sent))
        t0, n0 = self._gbsd[0]
        rate = (sent - n0) / (now - t0) if now - t0 > 0.5 else None
        name = node.name
        fields = {k: int(getattr(name, k)) for k in (
            "identity_number", "manufacturer_code", "ecu_instance", "function_instance",
            "function", "device_class", "device_class_instance", "industry_group")}
        fields["self_configurable"] = bool(name.self_configurable)
        seen = any(rx is not None and rx.reading(now).valid for rx in (rt.wheel, rt.gnss))
        net = rt.health().get("network")
        r = rt.runner
        return {"fitted": True, "address": node.address, "claimed": bool(node.claimed),
                "claim_state": node.state.value, "name": fields, "gbsd_sent": sent,
                "gbsd_rate_hz": rate, "tractor_seen": bool(seen),
                "claim_lost": bool(net is not None and "lost" in net.reason),
                "rx": r.rx, "tx": r.tx, "tx_errors": r.tx_errors, "rx_errors": r.rx_errors}

    # ------------------------------------------------------------------ UI side
    def latest(self) -> Snapshot | None:
        """The newest snapshot (None before the first step)."""
        with self._lock:
            return self._snapshot

    def history(self, after_seq: int = 0) -> list[list[Any]]:
        """Plot rows newer than ``after_seq``: ``[seq, t_s, est_offset_cm, left_cm, right_cm,
        u, command, optical_mps, gnss_mps, wheel_mps, latency_ms, neutral, canopy_cm]``."""
        with self._lock:
            if after_seq <= 0:
                return list(self._history)
            return [r for r in self._history if r[0] > after_seq]

    def submit(self, kind: str, body: Any, who: str) -> concurrent.futures.Future:
        """Queue a change for the runtime; the future holds its result or the ConfigError.
        Raises :class:`queue.Full` when the runtime has not taken the earlier ones."""
        req = Request(kind, body, who)
        try:
            self._requests.put_nowait(req)
        except queue.Full:
            self.dropped_requests += 1
            raise
        return req.result
