"""`ecu simulate`: a closed-loop field trial in simulation (the real ECU runtime in the loop)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ecu.cli import add_config_option, count, number, positive
from ecu.commands._ui import add_ui_options, start_ui, ui_wanted
from ecu.commands.campaign import add_execution_options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="closed-loop field trial in simulation",
                       description="A closed-loop field trial in simulation. The default 20 s "
                                   "trial takes about 10 s on a quiet 2-core machine, several "
                                   "times that under load (rendering and vision; --vision truth "
                                   "is faster); --matrix runs 16 "
                                   "trials per seed. Progress goes to stderr.")
    add_config_option(p)
    p.add_argument("--speed-kmh", type=positive("km/h"), default=None, help="set speed (default 6)")
    p.add_argument("--crop", choices=("soy", "corn"), default=None)
    p.add_argument("--height-cm", type=number(float, 0, unit="cm"), default=None,
                   help="crop height (default 8)")
    p.add_argument("--weeds", choices=("none", "low", "medium", "high"), default=None)
    p.add_argument("--hitch", choices=("pwm", "j1939", "canopen"), default=None)
    p.add_argument("--implement", choices=("stabilizer", "pivot", "sideshift"), default=None)
    p.add_argument("--orientation",
                   choices=("none", "row_cameras", "ground_camera", "bus", "truth"),
                   default=None, help="pivot hitch orientation compensation (orientation.source"
                   "; default: row_cameras with --implement pivot, else the config's); bus: "
                   "the pivot carries a hitch angle sensor broadcasting its angle (HitchAngle, "
                   "dbc/hitch_angle.dbc); truth (sim only): compensate with the true tool-bar "
                   "yaw, the ceiling of the compensation")
    p.add_argument("--row-sensor", choices=("vision", "rods"), default=None,
                   help="what steers the hitch (sim.row_sensor): the ECU's vision (default) or "
                        "guiding rods on the analog controller (pwm; the vision still logs)")
    p.add_argument("--field-difficulty", choices=("gentle", "typical", "hard"), default=None,
                   help="field disturbances preset (sim.disturbance.difficulty, default "
                        "typical): soil force, row wander, plant scatter and bounce x0.5/1/1.8")
    p.add_argument("--duration", type=positive("s"), default=None,
                   help="field time in s (default 20)")
    p.add_argument("--seed", type=count(0), default=None)
    p.add_argument("-i", "--interface", default="virtual", help="python-can interface")
    p.add_argument("-c", "--channel", default=None, help="python-can channel (private default)")
    p.add_argument("--bus-log", metavar="FILE", help="can-utils .log of the ECU's bus traffic")
    p.add_argument("--trial-csv", metavar="FILE",
                   help="per control step trial log (written as the trial runs, flushed "
                        "every second)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:START:END[:TARGET]",
                   type=_fault_arg,
                   help="inject a fault from START to END (simulated s); repeatable. KIND: "
                        "camera_dead, camera_frozen, black_frame, saturated_frame, row_lost, "
                        "bus_off, send_fail, serial_unplug, claim_lost, "
                        "angle_sensor_stopped, angle_sensor_error (--orientation bus: the "
                        "hitch angle sensor sends nothing / sends error); TARGET (cameras): "
                        "left, right, ground, both (default left)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--matrix", action="store_true",
                   help="thesis trial matrix (6-12 km/h x soy <10, 10-15, >15 cm, corn >15 cm)")
    p.add_argument("--out", metavar="DIR", default="sim-matrix",
                   help="--matrix output directory (runs, results table, tables, plots)")
    p.add_argument("--seeds", type=count(1), default=1, metavar="N",
                   help="--matrix: N seeds per cell, from --seed on (default 1)")
    p.add_argument("--external-tractor", action="store_true",
                   help="do not emulate the tractor (one runs on the bus, e.g. `ecu tractor`)")
    p.add_argument("--external-hitch", action="store_true",
                   help="with --hitch j1939 or canopen: start no hitch emulator, command the "
                        "controller on the bus (e.g. `ecu emulate hitch|valve`); the implement "
                        "follows the position it reports")
    p.add_argument("--realtime", action="store_true",
                   help="pace the simulated clock to wall time (for a tractor or other nodes in "
                        "another process, e.g. on vcan0)")
    p.add_argument("--firmware", choices=("emu", "simavr"), default="emu",
                   help="PWM path: Python firmware emulator (emu) or the real ELF in simavr")
    p.add_argument("--vision", choices=("render", "truth"), default="render",
                   help="render: scene renderers + the real vision (default); truth: truth-based "
                        "sensor models, no image processing (bus-level runs on slow machines)")
    add_execution_options(p)
    add_ui_options(p)
    p.set_defaults(func=run)


def _fault_arg(text: str):
    """``KIND:START:END[:TARGET]`` -> :class:`ecu.sim.simulator.Fault` (argparse type)."""
    from ecu.sim.simulator import FAULT_KINDS, Fault

    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise argparse.ArgumentTypeError(f"expected KIND:START:END[:TARGET], got {text!r}")
    kind = parts[0]
    if kind not in FAULT_KINDS:
        raise argparse.ArgumentTypeError(f"KIND: expected one of {', '.join(FAULT_KINDS)}, "
                                         f"got {kind!r}")
    try:
        start, end = float(parts[1]), float(parts[2])
    except ValueError:
        raise argparse.ArgumentTypeError(f"START, END: expected seconds, got {text!r}") from None
    if not 0 <= start < end:
        raise argparse.ArgumentTypeError(f"START, END: expected 0 <= START < END s, got "
                                         f"{start:g}, {end:g}")
    target = parts[3] if len(parts) == 4 else "left"
    if target not in ("left", "right", "ground", "both"):
        raise argparse.ArgumentTypeError(f"TARGET: expected left, right, ground or both, got "
                                         f"{target!r}")
    return Fault(kind, start, end, target)


def _configs(args: argparse.Namespace):
    from ecu.cli import config_from_args

    cfg = config_from_args(args)
    sim = cfg.sim
    field, driver, imp = sim.field, sim.driver, sim.implement
    if args.crop:
        field = field.replace(crop=args.crop)
    if args.height_cm is not None:
        field = field.replace(crop_height_cm=args.height_cm)
    if args.weeds:
        field = field.replace(weeds=args.weeds)
    if args.speed_kmh is not None:
        driver = driver.replace(speed_kmh=args.speed_kmh)
    if args.implement:
        imp = imp.replace(hitch=args.implement)
    changes = {"field": field, "driver": driver, "implement": imp}
    if args.row_sensor:
        changes["row_sensor"] = args.row_sensor
    if args.field_difficulty:
        changes["disturbance"] = sim.disturbance.replace(difficulty=args.field_difficulty)
    changes["duration_s"] = args.duration if args.duration is not None else \
        (sim.duration_s if getattr(args, "config", None) else 20.0)
    if args.seed is not None:
        changes["seed"] = args.seed
    sim = sim.replace(**changes)
    if args.hitch:
        cfg = cfg.replace(hitch=cfg.hitch.replace(output=args.hitch))
    source = _orientation_source(args)
    if source == "truth":
        source = "row_cameras"     # the hook the true yaw replaces (Simulation orientation_truth)
    if source:
        cfg = cfg.replace(orientation=cfg.orientation.replace(source=source))
    return cfg, sim


def _orientation_source(args) -> str | None:
    """``--orientation``, else ``row_cameras`` for a pivot hitch (its tool-bar turns), else
    None (the config's own)."""
    return getattr(args, "orientation", None) or (
        "row_cameras" if args.implement == "pivot" else None)


def _fmt(v, nd=2, unit=""):
    return "-" if v is None else f"{v:.{nd}f}{unit}"


def summary_text(r) -> str:
    from ecu.analysis import warmup_text

    s = r.settings
    lines = [
        f"Simulated trial: {s['crop']} {s['crop_stage']} cm ({s['crop_height_cm']:g} cm), "
        f"weeds {s['weeds']}, {s['speed_kmh']:g} km/h, hitch {s['hitch']} ({s['implement']}), "
        f"{r.duration_s:g} s field time in {r.wall_s:.1f} s wall",
        f"  {warmup_text([r.warmup_s])} ({r.scored_steps} of {r.steps} control steps; "
        f"`ecu analyze` scores its trial CSV the same way)",
        f"  lateral error of the tool-bar: RMSE {_fmt(r.lateral_rmse_cm)} cm, "
        f"95th pct {_fmt(r.lateral_p95_cm)} cm, max {_fmt(r.lateral_max_cm)} cm, "
        f"row seen {r.row_valid_pct:.0f} % of steps",
        f"  as the vision estimated it (|est offset|, the thesis's metric): RMSE "
        f"{_fmt(r.est_rmse_cm)} cm, 95th pct {_fmt(r.est_p95_cm)} cm; field "
        f"{s.get('field_difficulty')}, row sensor {s.get('row_sensor')}",
        f"  optical ground speed vs truth: RMSE {_fmt(r.speed_rmse_mps, 3)} m/s, "
        f"95th pct {_fmt(r.speed_p95_mps, 3)} m/s, valid {r.speed_valid_pct:.0f} %; "
        f"tractor GNSS 95th pct {_fmt(r.gnss_speed_p95_mps, 3)} m/s",
        f"  bus: {r.bus['frames']} frames ({r.bus['frames_per_s']:.0f}/s, "
        f"{r.bus['load_pct_250k']:.1f} % of 250 kbit/s), tx errors {r.bus.get('tx_errors', 0)}",
        "    " + ", ".join(f"{k} {v}" for k, v in r.bus["per_message"].items()),
    ]
    lat = r.runtime["latency_capture_to_command"]
    lines.append(f"  latency frame capture -> hitch command: mean {_fmt(lat['mean_ms'], 1)} ms, "
                 f"95th pct {_fmt(lat['p95_ms'], 1)} ms (simulated clock)")
    bad = [e for e in r.health_events if e["state"] != "ok"]
    older = r.health_events_total - len(r.health_events)
    lines.append(f"  health events: {r.health_events_total} ({len(bad)} not ok"
                 + (f" of the last {len(r.health_events)}; {older} older ones not kept)"
                    if older > 0 else ")"))
    for e in r.health_events[:12]:
        lines.append(f"    {e['t_s']:7.3f} s {e['component']:<14} {e['state']:<9} {e['reason']}")
    if len(r.health_events) > 12:
        lines.append(f"    ... {len(r.health_events) - 12} more")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ecu.errors import InputError
    from ecu.sim.simulator import Simulation

    cfg, sim = _configs(args)
    if args.external_hitch and cfg.hitch.output not in ("j1939", "canopen"):
        raise InputError(f"--external-hitch: expected --hitch j1939 or canopen, got "
                         f"{cfg.hitch.output!r} (the PWM path has no bus device to command)")
    if args.matrix:
        return _matrix(args, cfg)
    for opt in ("external_tractor", "external_hitch"):
        if getattr(args, opt) and args.interface == "virtual":
            # python-can's virtual bus lives inside one process: no other one can join it
            raise InputError(
                f"--{opt.replace('_', '-')}: expected a bus other processes share (e.g. -i "
                f"socketcan -c vcan0), got -i virtual, which lives inside this process, so "
                f"no {opt.split('_')[1]} in another process could ever be on it")
    from ecu.analysis import trial_writer
    from ecu.outputs import check_output_file
    from ecu.progress import SILENT, Progress
    from ecu.signals import StopOnSignal

    for opt, path in (("--trial-csv", args.trial_csv), ("--bus-log", args.bus_log)):
        if path:
            check_output_file(path, opt)
    sink = trial_writer(args.trial_csv) if args.trial_csv else None
    simulation = Simulation(sim, cfg, interface=args.interface, channel=args.channel,
                            bus_log=args.bus_log, external_tractor=args.external_tractor,
                            realtime=args.realtime, firmware=args.firmware, vision=args.vision,
                            external_hitch=args.external_hitch, faults=tuple(args.fault),
                            orientation_truth=getattr(args, "orientation", None) == "truth",
                            trial_sink=sink, keep_trial=False)
    server = None
    if ui_wanted(args, cfg):
        simulation.ui, server = start_ui(args, simulation.ecu_cfg)
    field_s = int(round(sim.duration_s))
    bar = SILENT if args.no_progress else Progress("simulate (field s)", field_s)
    with StopOnSignal() as stop, bar:
        try:
            r = simulation.run(should_stop=stop,
                               progress=lambda f: bar.update(int(f * field_s)))
        finally:
            if server is not None:
                server.stop()
            if sink is not None:
                sink.close()
    if args.json:
        d = r.as_dict()
        if stop.signum is not None:
            d["stopped_by"] = stop.name
        print(json.dumps(d, indent=2))
    else:
        print(summary_text(r))
        if stop.signum is not None:
            print(f"  stopped by {stop.name} at {r.duration_s:.3f} s")
    if sim.implement.hitch == "pivot" and cfg.hitch.pid == type(cfg.hitch.pid)():
        print("ecu simulate: note: the PID gains are the thesis's, tuned on the stabilizer "
              "rig; examples/pivot-hitch.toml is the pivot hitch's profile (README, "
              "\"Pivot hitch\")", file=sys.stderr)
    if args.external_tractor and r.gnss_speed_p95_mps is None:
        print(f"ecu simulate: warning: --external-tractor: no tractor was heard on "
              f"{args.interface} {simulation.channel} (no GNSS speed reached the ECU); start "
              f"one first, e.g. `ecu tractor -i {args.interface} -c {simulation.channel}`",
              file=sys.stderr)
    errors = list(r.runtime.get("write_errors", []))
    if sink is not None and sink.error:
        errors.append(f"{sink.error} ({sink.lost} trial rows not written)")
    for e in errors:
        print(f"ecu simulate: error: write failed: {e}", file=sys.stderr)
    if errors:
        return 1
    return stop.exit_code


def _matrix(args, cfg) -> int:
    """The thesis matrix as a campaign (:mod:`ecu.campaign`, built-in spec ``matrix``)."""
    from ecu.analysis import analyze, format_report, load_trial, plot
    from ecu.campaign import builtin_spec
    from ecu.campaign.engine import Store
    from ecu.commands.campaign import execute
    from ecu.errors import InputError

    for opt in ("speed_kmh", "crop", "height_cm"):
        if getattr(args, opt) is not None:
            raise InputError(f"--matrix: sweeps speed, crop and height itself; got "
                             f"--{opt.replace('_', '-')} {getattr(args, opt)}")
    for opt in ("external_tractor", "external_hitch", "realtime", "bus_log", "trial_csv"):
        if getattr(args, opt):
            raise InputError(f"--matrix: --{opt.replace('_', '-')} is for a single run")
    from ecu.outputs import check_output_dir

    check_output_dir(args.out, "--out")
    spec = builtin_spec("matrix")
    if getattr(args, "config", None):
        spec.base_config = Path(args.config).resolve()
    spec.fixed.update({k: getattr(args, k) for k in ("weeds", "hitch", "implement",
                                                     "row_sensor", "field_difficulty")
                       if getattr(args, k)})
    # the orientation compensation as in a single run (a pivot hitch compensates by default)
    if getattr(args, "orientation", None) == "truth":
        raise InputError("--matrix: --orientation truth is for a single run (the true yaw is "
                         "the simulator's own); use none or row_cameras")
    source = _orientation_source(args)
    if source:
        spec.fixed["orientation.source"] = source
    spec.fixed.update(vision=args.vision, firmware=args.firmware, interface=args.interface,
                      duration=args.duration if args.duration is not None else
                      (cfg.sim.duration_s if getattr(args, "config", None) else 20.0))
    seed0 = args.seed if args.seed is not None else cfg.sim.seed
    spec.seeds = tuple(range(seed0, seed0 + args.seeds))
    rep = execute(args, spec)
    store = Store(args.out)
    trials = []
    for r in spec.runs():
        if store.done(r.run_id):
            t = load_trial(store.run_dir(r.run_id) / "trial.csv")
            lab = r.labels
            t.name = f"{lab['crop']}_{lab['height_cm']:g}cm_{lab['speed_kmh']:g}kmh_s{lab['seed']}"
            trials.append(t)
    if not trials:
        print(rep.text())
        return 1
    from ecu.analysis import format_thesis_comparison
    from ecu.campaign.report import thesis_matrix_comparison

    out = Path(args.out)
    areport = analyze(trials)
    text = format_report(areport)
    for rows in thesis_matrix_comparison(out):      # both metrics beside thesis Table 3.2
        text += "\n\n" + format_thesis_comparison(rows)
    (out / "tables.txt").write_text(text + "\n", encoding="utf-8")
    plots = plot(trials, areport, out)
    if args.json:
        print(json.dumps({"campaign": rep.__dict__, "tables": str(out / "tables.txt"),
                          "plots": [str(p) for p in plots]}, indent=2, default=str))
    else:
        print(text)
        print()
        print(rep.text())
        print(f"wrote tables.txt and {len(plots)} plots to {out}/")
    return 0 if rep.failed == 0 else 1
