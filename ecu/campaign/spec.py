"""Campaign specs: which simulations a campaign runs, each resolved to one full config.

A spec is a TOML file::

    [campaign]
    name = "pid-sweep"          # a label for the tables
    config = "base.toml"        # optional ECU config every run starts from (relative to the spec)
    seeds = [1, 2, 3]           # or a count: seeds = 3 means 1, 2, 3
    timeout_s = 600             # wall-clock limit of one run (not part of the run's identity)

    [fixed]                     # values every run gets
    duration = 20               # any `ecu simulate` option (see SIM_OPTIONS / RUN_OPTIONS) ...
    "hitch.pid.kd" = 0.5        # ... or any config key, dotted from the top of the ECU config

    [axes]                      # the campaign is the product of the axes (x seeds)
    speed_kmh = [6, 8, 10]
    "hitch.pid.kp" = [0.5, 1, 2]
    [[axes.stage]]              # a joint axis: each entry sets several values together
    crop = "soy"
    height_cm = 8
    [[axes.stage]]
    crop = "corn"
    height_cm = 20

    [[runs]]                    # an explicit list of points instead of (or times) the axes
    hitch = "j1939"

Nested tables are dotted keys (``[axes.hitch.pid] kp = [..]`` is ``"hitch.pid.kp"``); since the
``hitch`` option and the ``hitch`` section share a name, sweep the output as ``hitch.output``
when the same table also sets ``hitch.pid.*`` keys.  Every run is resolved up front to its full
config (the ECU config with the simulator section, plus the run options), checked by the config
loader (a bad value names its field and range before anything runs), and identified by a hash
of that config: the same spec gives the same run ids, and a run already done is skipped.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecu.errors import ConfigError, InputError

#: `ecu simulate` options (argparse names) that set a config key.
SIM_OPTIONS: dict[str, str] = {
    "speed_kmh": "sim.driver.speed_kmh",
    "crop": "sim.field.crop",
    "height_cm": "sim.field.crop_height_cm",
    "weeds": "sim.field.weeds",
    "hitch": "hitch.output",
    "implement": "sim.implement.hitch",
    "duration": "sim.duration_s",
    "seed": "sim.seed",
    "row_sensor": "sim.row_sensor",
    "field_difficulty": "sim.disturbance.difficulty",
}
#: `ecu simulate` options that choose how a run is simulated (not config keys), with their
#: allowed values (None: any string).
RUN_OPTIONS: dict[str, tuple[str, ...] | None] = {
    "vision": ("render", "truth"),
    "firmware": ("emu", "simavr"),
    "interface": None,
}
RUN_DEFAULTS: dict[str, str] = {"vision": "render", "firmware": "emu", "interface": "virtual"}
#: `ecu simulate` options that make no sense in a campaign (one process per bus, wall pacing).
NOT_AXES = ("channel", "bus_log", "trial_csv", "json", "matrix", "out", "external_tractor",
            "external_hitch", "realtime")
SPEC_TABLES = ("campaign", "fixed", "axes", "runs")
CAMPAIGN_KEYS = ("name", "config", "seeds", "timeout_s")
BUILTIN_DIR = Path(__file__).with_name("specs")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: its id, full resolved config and the labels it has in the table.

    ``config`` is ``{"ecu": <EcuConfig as a mapping>, "run": {"vision", "firmware",
    "interface"}}``: everything :func:`ecu.campaign.run.run` needs, nothing else.
    """

    run_id: str
    config: dict
    labels: dict


@dataclass
class CampaignSpec:
    """A parsed spec (see the module docstring)."""

    name: str = "campaign"
    base_config: Path | None = None
    seeds: tuple[int, ...] = ()
    timeout_s: float | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    axes: dict[str, list] = field(default_factory=dict)
    runs_list: list[dict[str, Any]] = field(default_factory=list)
    source: str = ""

    def axis_columns(self) -> list[str]:
        """The table columns of the swept values (joint axes: the axis label and its keys)."""
        cols: list[str] = []
        for name, values in self.axes.items():
            if values and isinstance(values[0], dict):
                cols.append(name)
                for v in values:
                    cols.extend(k for k in v if k != "label" and k not in cols)
            elif name not in cols:
                cols.append(name)
        for r in self.runs_list:
            cols.extend(k for k in r if k not in cols)
        return cols

    def runs(self) -> list[RunSpec]:
        """Every run (points x seeds), resolved and checked; raise one ConfigError naming every
        bad run and field."""
        from ecu.config import EcuConfig

        base = (EcuConfig.from_toml(self.base_config) if self.base_config else EcuConfig())
        base_dict = base.to_dict()
        seeds = self.seeds or (base.sim.seed,)
        names = list(self.axes)
        points = []
        for row in self.runs_list or [{}]:
            for combo in itertools.product(*(self.axes[n] for n in names)):
                values: dict[str, Any] = dict(self.fixed)
                labels: dict[str, Any] = {}
                values.update(row)
                labels.update(row)
                for n, v in zip(names, combo, strict=True):
                    if isinstance(v, dict):
                        sets = {k: x for k, x in v.items() if k != "label"}
                        values.update(sets)
                        labels.update(sets)
                        labels[n] = v.get("label", " ".join(f"{k}={x}" for k, x in sets.items()))
                    else:
                        values[n] = v
                        labels[n] = v
                points.append((values, labels))
        out: list[RunSpec] = []
        seen: set[str] = set()
        problems: list[str] = []
        for values, labels in points:
            for seed in seeds:
                vals = {**values, "seed": seed}
                try:
                    config = resolve(base_dict, vals)
                except ConfigError as e:
                    where = ", ".join(f"{k}={v}" for k, v in {**labels, "seed": seed}.items())
                    problems.extend(f"run [{where}]: {p}" for p in e.problems)
                    continue
                rid = run_id(config)
                if rid not in seen:
                    seen.add(rid)
                    out.append(RunSpec(rid, config, {**labels, "seed": seed}))
        if problems:
            raise ConfigError(problems)
        return out


def run_id(config: dict) -> str:
    """The id of a run: the first 16 hex digits of the SHA-256 of its canonical JSON config."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def resolve(base: dict, values: dict[str, Any]) -> dict:
    """The full config of one run: ``base`` (an ECU config mapping) with ``values`` (simulate
    options and dotted config keys) applied, checked by :class:`~ecu.config.EcuConfig`."""
    from ecu.config import EcuConfig

    d = copy.deepcopy(base)
    run = dict(RUN_DEFAULTS)
    problems: list[str] = []
    for key, v in values.items():
        if key in RUN_OPTIONS:
            allowed = RUN_OPTIONS[key]
            if not isinstance(v, str) or (allowed is not None and v not in allowed):
                want = ", ".join(allowed) if allowed else "a string"
                problems.append(f"{key}: expected {want}, got {v!r}")
            else:
                run[key] = v
            continue
        path = SIM_OPTIONS.get(key, key)
        if "." not in path:
            problems.append(f"{key}: not an `ecu simulate` option or a dotted config key "
                            f"(options: {', '.join([*SIM_OPTIONS, *RUN_OPTIONS])}; "
                            f"config keys look like hitch.pid.kp)")
            continue
        _set(d, path, v, problems)
    try:
        cfg = EcuConfig.from_dict(d)
    except ConfigError as e:
        problems.extend(e.problems)
    if problems:
        raise ConfigError(problems)
    return {"ecu": cfg.to_dict(), "run": run}


def _set(d: dict, path: str, value: Any, problems: list[str]) -> None:
    parts = path.split(".")
    node = d
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p) if isinstance(node, dict) else None
        if not isinstance(nxt, dict):
            where = ".".join(parts[:i + 1])
            allowed = ", ".join(k for k, x in node.items() if isinstance(x, dict)) \
                if isinstance(node, dict) else ""
            problems.append(f"{path}: {where} is not a config section"
                            + (f" (sections here: {allowed})" if allowed else ""))
            return
        node = nxt
    node[parts[-1]] = value


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables -> dotted keys (lists and scalars kept)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _check_key(key: str, where: str, problems: list[str]) -> None:
    if key in NOT_AXES:
        problems.append(f"{where}.{key}: not a campaign value (a run's bus, logs and pacing are "
                        f"the campaign's own); allowed options: "
                        f"{', '.join([*SIM_OPTIONS, *RUN_OPTIONS])} or a dotted config key")


def load_spec(path: str | Path) -> CampaignSpec:
    """Parse and check a spec file; every problem is reported at once in one ConfigError."""
    from ecu.configlib import read_toml_file

    p = Path(path)
    data = read_toml_file(p, "a campaign spec (TOML)")
    return parse_spec(data, base_dir=p.parent, source=str(p))


def parse_spec(data: dict, base_dir: Path = Path("."), source: str = "") -> CampaignSpec:
    """Build a :class:`CampaignSpec` from a parsed TOML mapping."""
    problems: list[str] = []
    for k in data:
        if k not in SPEC_TABLES:
            problems.append(f"{k}: unknown table (allowed: {', '.join(SPEC_TABLES)})")
    camp = data.get("campaign", {})
    spec = CampaignSpec(source=source)
    if not isinstance(camp, dict):
        problems.append(f"campaign: expected a table, got {camp!r}")
        camp = {}
    for k in camp:
        if k not in CAMPAIGN_KEYS:
            problems.append(f"campaign.{k}: unknown key (allowed: {', '.join(CAMPAIGN_KEYS)})")
    spec.name = str(camp.get("name", Path(source).stem if source else "campaign"))
    if "config" in camp:
        spec.base_config = (base_dir / str(camp["config"])).resolve()
    seeds = camp.get("seeds", [])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if not 1 <= seeds <= 100_000:
            problems.append(f"campaign.seeds: expected a count 1..100000 or a list, got {seeds}")
        else:
            spec.seeds = tuple(range(1, seeds + 1))
    elif isinstance(seeds, list) and all(isinstance(s, int) and not isinstance(s, bool)
                                         and 0 <= s <= 2**31 - 1 for s in seeds):
        spec.seeds = tuple(dict.fromkeys(seeds))
    else:
        problems.append(f"campaign.seeds: expected a count or a list of integers "
                        f"0..2147483647, got {seeds!r}")
    if "timeout_s" in camp:
        t = camp["timeout_s"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 1 <= t <= 86400:
            problems.append(f"campaign.timeout_s: expected 1..86400 s, got {t!r}")
        else:
            spec.timeout_s = float(t)
    fixed = data.get("fixed", {})
    if not isinstance(fixed, dict):
        problems.append(f"fixed: expected a table, got {fixed!r}")
        fixed = {}
    spec.fixed = _flatten(fixed)
    for k in spec.fixed:
        _check_key(k, "fixed", problems)
        if k == "seed":
            problems.append("fixed.seed: give the seeds as campaign.seeds")
    spec.axes = _parse_axes(data.get("axes", {}), problems)
    runs = data.get("runs", [])
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        problems.append("runs: expected an array of tables ([[runs]])")
        runs = []
    spec.runs_list = [_flatten(r) for r in runs]
    for i, r in enumerate(spec.runs_list):
        for k in r:
            _check_key(k, f"runs[{i}]", problems)
    if problems:
        raise ConfigError(problems)
    return spec


def _parse_axes(axes: Any, problems: list[str]) -> dict[str, list]:
    if not isinstance(axes, dict):
        problems.append(f"axes: expected a table, got {axes!r}")
        return {}
    out: dict[str, list] = {}
    for key, values in axes.items():
        if isinstance(values, list) and values and all(isinstance(v, dict) for v in values):
            out[key] = [_flatten(v) for v in values]          # a joint axis
            for v in out[key]:
                for k in v:
                    if k != "label":
                        _check_key(k, f"axes.{key}", problems)
        elif isinstance(values, dict):
            for k, v in _parse_axes(values, problems).items():
                out[f"{key}.{k}"] = v
        elif isinstance(values, list) and values and \
                not any(isinstance(v, (dict, list)) for v in values):
            _check_key(key, "axes", problems)
            if key == "seed":
                problems.append("axes.seed: give the seeds as campaign.seeds")
            out[key] = list(values)
        else:
            problems.append(f"axes.{key}: expected a non-empty list of values or of tables, "
                            f"got {values!r}")
    return out


def builtin_spec(name: str) -> CampaignSpec:
    """A spec shipped with the package (``matrix``: the thesis trial matrix)."""
    p = BUILTIN_DIR / f"{name}.toml"
    if not p.is_file():
        have = ", ".join(sorted(x.stem for x in BUILTIN_DIR.glob("*.toml")))
        raise InputError(f"built-in campaign: expected one of {have}, got {name!r}")
    return load_spec(p)


def spec_summary(spec: CampaignSpec) -> dict:
    """A JSON-able description of the spec (written next to the results)."""
    return {"name": spec.name, "source": spec.source,
            "base_config": str(spec.base_config) if spec.base_config else None,
            "seeds": list(spec.seeds), "timeout_s": spec.timeout_s, "fixed": spec.fixed,
            "axes": spec.axes, "runs": spec.runs_list, "axis_columns": spec.axis_columns()}
