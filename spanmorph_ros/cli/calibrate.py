"""``spanmorph calibrate plant | pots``: the twin from a bag; the potentiometers from the end stops.

``calibrate plant``: fit the simulated rig's physical parameters to a bag of the rig.

The bag's valve commands (``/valve/<joint>/command``) are replayed open loop through the compiled
plant, from the twin's rest state, and ``--params`` are fitted (bounded least squares) to the
recorded angles (``/joints/state``) and, where the bag has them, muscle pressures
(``/rig/pressure/<muscle>``). The supply is ``/rig/supply`` where recorded (the simulated rig
publishes it), else the config's, with its droop fitted beside the parameters. Works on open-loop
sweep bags (``spanmorph sysid sweep --live``) and on closed-loop bags (``bringup --sim`` or the
rig). Writes ``-o``: the ``--config`` rig YAML with the fitted values, which ``spanmorph bringup
--config`` takes; a JSON report (before/after RMS error per channel, each parameter with its 95 %
confidence interval, the correlations that make parameters unidentifiable) and a PNG overlay of
measured and simulated angles and pressures beside it. Ctrl-C stops the fit with the best values so
far (written, marked interrupted).

Parameters (``--params``, comma-separated, per fitted joint; default all): radius (lever / crank
radius), stretch_stiffness (the muscle type's antagonist stretch stiffness), line_cda (both line
restrictions, one factor), exhaust_cda (the valve's exhaust restriction), L0 (the muscle type's
rest length), mounted_lengths (both mounted lengths shifted together: the pre-tension is a mounted
length minus L0).

``calibrate pots --sim | --serial PORT``: the first thing to do on a rig. Starts valve_driver and
potentiometer_publisher (as bringup does, with its ``--config``, ``--params`` and ``--set``),
drives each joint's valve slowly to ``dac.u_lo`` and then ``dac.u_hi``, open loop, holds each until
the counts settle, and derives each joint's offset, gain and sign from the counts at rest and the
rig YAML's ``end_stops`` (potentiometer_publisher; where a joint has none, Table 1's joint limits
are assumed, and said). A reading at an ADC rail, noise at rest, too few counts between the stops,
travel that is not monotonic and counts reversed against ``calibration.<joint>.sign`` are errors
naming the joint (exit 1; nothing written); ``--noise-max``, ``--min-span`` and
``--travel-tolerance`` set the first three bounds [counts]. The valves are centred when it ends, fails or is
interrupted. Writes ``-o``: a params file of potentiometer_publisher's ``calibration`` that
``spanmorph bringup --params`` takes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import yaml

from spanmorph_ros.cli import SerialShorthand, UsageError, add_option, number, params_file, pathname

__all__ = ["register", "run_plant", "run_pots", "write_config"]


def register(subparsers: Any) -> None:
    """Add ``calibrate plant``."""
    from spanmorph_ros.analysis.plant_calibration import PARAMETERS
    from spanmorph_ros.core.joints import ACTIVE_JOINTS

    p = subparsers.add_parser("calibrate", help="calibrate the twin from a bag of the rig",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    plant = sub.add_parser("plant", help="fit the plant's physical parameters to a bag",
                           description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    plant.add_argument("--bag", type=pathname, required=True, help="bag directory or .mcap file")
    plant.add_argument("--joint", choices=ACTIVE_JOINTS, help="fit one joint (default: both)")
    plant.add_argument("--params", default=",".join(PARAMETERS),
                       help=f"parameters to fit, comma-separated (default {','.join(PARAMETERS)})")
    plant.add_argument("--config", type=pathname, help="rig YAML to start from (default: the package's "
                       "rig_6bar_20_10.yaml)")
    plant.add_argument("--settle", type=float, default=2.0, metavar="S",
                       help="leading seconds left out of the fit (default 2)")
    plant.add_argument("--max-evals", type=int, default=400, metavar="N",
                       help="the optimiser's evaluation limit, the Jacobian's simulations not counted "
                       "(default 400)")
    plant.add_argument("-o", "--output", type=pathname, required=True, help="calibrated rig YAML to write")
    plant.set_defaults(func=run_plant)
    _register_pots(sub)


def _register_pots(sub: Any) -> None:
    from spanmorph_ros.core.config import iter_specs
    from spanmorph_ros.core.end_stops import StopChecks
    from spanmorph_ros.core.joints import ACTIVE_JOINTS
    from spanmorph_ros.graph.description import arguments

    pots = sub.add_parser("pots", help="calibrate the joint potentiometers at the end stops (live graph)",
                          description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    backend = pots.add_mutually_exclusive_group(required=True)
    backend.add_argument("--sim", dest="backend", action="store_const", const="sim",
                         help="the simulated rig")
    backend.add_argument("--serial", action=SerialShorthand, metavar="PORT",
                         help="the board on serial port PORT")
    for a in arguments():
        if a.name in ("config", "params", "set"):
            add_option(pots, a)
    pots.add_argument("--joint", choices=ACTIVE_JOINTS, help="calibrate one joint (default: both)")
    for name, _hint, default, spec in iter_specs(StopChecks):
        pots.add_argument(f"--{name.replace('_', '-')}", dest=name, default=default, metavar="N",
                          type=number(spec.lo, spec.hi, spec.unit),
                          help=f"{spec.doc} (default {default:g} {spec.unit}) [A]")
    pots.add_argument("--log-dir", type=pathname, default=None, metavar="DIR",
                      help="write each node's output to DIR/<node>.log")
    pots.add_argument("-o", "--output", type=pathname, required=True,
                      help="params file to write (potentiometer_publisher's calibration)")
    pots.set_defaults(func=run_pots, port=None)


def write_config(source: Path, output: Path, values: dict[str, Any], comment: str) -> None:
    """Write ``source`` (a rig YAML) to ``output`` with ``plant`` keys set to ``values`` (dotted)."""
    doc = yaml.safe_load(source.read_text(encoding="utf-8")) or {}
    if not isinstance(doc, dict):
        raise UsageError(f"{source}: not a ROS params file (a mapping of node names)")
    node = doc.setdefault("/**", {})
    params = node.setdefault("ros__parameters", {}) if isinstance(node, dict) else None
    if not isinstance(params, dict):
        raise UsageError(f"{source}: '/**' has no ros__parameters mapping")
    for key, value in values.items():
        where = params.setdefault("plant", {})
        *parents, leaf = key.split(".")
        for part in parents:
            where = where.setdefault(part, {})
        where[leaf] = list(value) if isinstance(value, tuple) else value
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(f"# {comment}\n" + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def _plot(path: Path, recording: Any, result: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from spanmorph_ros.core.joints import muscle_names

    joints = recording.joints
    rows = 2 if recording.has_pressure else 1
    fig, axes = plt.subplots(rows, len(joints), figsize=(6.5 * len(joints), 3.2 * rows), squeeze=False,
                             sharex=True)
    for i, j in enumerate(joints):
        ax = axes[0][i]
        ax.plot(recording.t, np.degrees(recording.theta[:, i]), "k", lw=1.0, label="bag")
        ax.plot(recording.t, np.degrees(result.simulated_before[0][:, i]), color="0.6", lw=0.8, ls="--",
                label=f"start ({result.rms_before[j]:.2f} deg RMS)")
        ax.plot(recording.t, np.degrees(result.simulated_after[0][:, i]), "C3", lw=0.8,
                label=f"calibrated ({result.rms_after[j]:.2f} deg RMS)")
        ax.set_ylabel(f"{j} angle [deg]")
        ax.legend(fontsize=7, loc="upper right")
        if rows == 2:
            ax = axes[1][i]
            for k, m in enumerate(muscle_names(joints)):
                if not m.startswith(j):
                    continue
                colour = "C0" if m.endswith("A") else "C2"
                ax.plot(recording.t, recording.pressure[:, k] / 1e5, color=colour, lw=1.0, label=f"{m} bag")
                ax.plot(recording.t, result.simulated_after[1][:, k] / 1e5, color=colour, lw=0.8, ls="--",
                        label=f"{m} calibrated ({result.rms_after[m]:.3f} bar RMS)")
            ax.set_ylabel("pressure [bar gauge]")
            ax.legend(fontsize=7, loc="upper right")
        axes[-1][i].set_xlabel("time [s]")
    fig.suptitle(f"spanmorph calibrate plant: {Path(recording.source).name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_plant(args: argparse.Namespace) -> int:
    """Read, fit, write, print."""
    from spanmorph_ros.analysis import plant_calibration as pc
    from spanmorph_ros.config_files import default_config
    from spanmorph_ros.core.config import ConfigError, to_flat
    from spanmorph_ros.core.plant.rig import load_plant_params
    from spanmorph_ros.recording.errors import BagError

    config = params_file(args.config) if args.config else default_config()
    if args.output.is_dir():
        raise UsageError(f"-o {args.output}: is a directory; give the YAML file to write")
    try:
        params = load_plant_params(config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    names = [n for n in args.params.split(",") if n]
    joints = pc.joints_of(args.joint)
    try:
        recording = pc.read_plant_bag(args.bag, joints, p_atm=params.sensors.pressure.p_atm)
        options = pc.FitOptions(settle=args.settle, max_evaluations=args.max_evals)
        pc.parameters(names, joints, params)  # unknown names: before the long part

        tty = sys.stderr.isatty()

        def progress(evaluations: int, cost: float) -> None:
            line = f"  simulation {evaluations:4d}: cost {cost:12.6g}"
            if tty:
                print("\r" + line, end="", file=sys.stderr, flush=True)
            elif evaluations % 25 == 0:
                print(line, file=sys.stderr, flush=True)

        supply = "recorded /rig/supply" if recording.supply is not None else "nominal, droop fitted"
        print(f"{recording.source}: {recording.t[-1]:.1f} s at {recording.dt * 1e3:g} ms, joints "
              f"{', '.join(joints)}, pressures {'yes' if recording.has_pressure else 'not in the bag'}, "
              f"supply {supply}; fitting {', '.join(names)}", file=sys.stderr)
        result = pc.fit_plant(recording, params, names, options, progress)
    except (BagError, pc.FitError) as exc:
        raise UsageError(str(exc)) from None
    if tty:
        print(file=sys.stderr)
    flat = to_flat(result.params)
    values = {key.rpartition(".")[0] if key.rpartition(".")[2].isdigit() else key: None
              for p in result.parameters for key in p.keys}
    values = {key: flat[key] for key in values}
    status = "interrupted, best so far" if result.interrupted else f"{result.evaluations} simulations"
    write_config(config, args.output, values, f"spanmorph calibrate plant --bag {args.bag} from {config} "
                 f"({status}); fitted: {', '.join(p.name for p in result.parameters)}")
    report_path = args.output.with_suffix(".json")
    report = {"bag": str(args.bag), "config": str(config), "output": str(args.output), **result.report()}
    report_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    plot_path = args.output.with_suffix(".png")
    _plot(plot_path, recording, result)
    print(f"{'parameter':<32} {'start':>12} {'fitted':>12} {'+/- 95 %':>12}")
    for p, s, f, c in zip(result.parameters, result.start, result.fitted, result.ci95, strict=True):
        ci = "n/a" if math.isnan(c) else f"{c:.4g}"
        print(f"{p.name:<32} {s:>12.5g} {f:>12.5g} {ci:>12}  {pc.unit_of(p)}")
    print("RMS error, before -> after: " + ", ".join(
        f"{ch} {result.rms_before[ch]:.3f} -> {result.rms_after[ch]:.3f} {'deg' if ch in joints else 'bar'}"
        for ch in result.rms_after))
    for a, b, r in result.unidentifiable():
        print(f"not identifiable apart from this bag: {a} and {b} (correlation {r:+.3f})")
    print(f"{status}, {result.wall:.1f} s")
    print(f"{args.output}\n{report_path}\n{plot_path}")
    return 130 if result.interrupted else 0


def run_pots(args: argparse.Namespace) -> int:
    """Build the two-node graph, drive, derive, print, write."""
    from spanmorph_ros.analysis import pot_calibration as pc
    from spanmorph_ros.core.config import ConfigError, iter_specs
    from spanmorph_ros.core.end_stops import PotCheckError, StopChecks
    from spanmorph_ros.core.joints import ACTIVE_JOINTS
    from spanmorph_ros.graph import GraphError, build_graph

    if args.output.is_dir():
        raise UsageError(f"-o {args.output}: is a directory; give the params file to write")
    values = {"backend": args.backend, "port": args.port, "params": args.params, "set": args.set,
              "only": list(pc.NODES)}
    if args.config is not None:
        values["config"] = args.config
    try:
        graph = build_graph(values)
    except GraphError as exc:
        raise UsageError(str(exc)) from None
    joints = [args.joint] if args.joint else list(ACTIVE_JOINTS)
    try:
        checks = StopChecks(**{name: getattr(args, name) for name, *_ in iter_specs(StopChecks)})
        results = pc.calibrate_pots(graph, joints, args.log_dir, checks=checks,
                                    say=lambda line: print(line, flush=True))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except (pc.PotCalibrationError, PotCheckError) as exc:
        print(f"spanmorph calibrate pots: error: {exc}; valves centred, nothing written", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("spanmorph calibrate pots: interrupted; valves centred, nothing written", file=sys.stderr)
        return 130
    print(f"{'joint':<9} {'stops [deg]':>15} {'counts at stops':>17} {'offset':>9} {'counts/rad':>11} "
          f"{'sign':>4}  {'read before [deg]':>17}")
    for r in results:
        lo, hi = (math.degrees(a) for a in r.stops)
        before = "/".join(f"{math.degrees(a):.2f}" for a in r.read_before)
        after, old = r.after, r.before
        print(f"{r.joint:<9} {lo:>7.2f}-{hi:<7.2f} {r.lower.mean:>8.1f}/{r.upper.mean:<8.1f} "
              f"{after.offset_counts:>9.2f} {after.counts_per_rad:>11.3f} {after.sign:>+4d}  {before:>17}")
        print(f"  {r.joint} before: offset {old.offset_counts:g}, {old.counts_per_rad:.3f} counts/rad, "
              f"sign {old.sign:+d}{'; stops assumed (Table 1)' if r.stops_assumed else ''}")
    calibration = {r.joint: {"offset_counts": round(r.after.offset_counts, 3),
                             "counts_per_rad": round(r.after.counts_per_rad, 4), "sign": r.after.sign}
                   for r in results}
    doc = {"potentiometer_publisher": {"ros__parameters": {"calibration": calibration}}}
    source = f"--serial {args.port}" if args.backend == "serial" else "--sim"
    stops = "; ".join(f"{r.joint} stops {'assumed (Table 1)' if r.stops_assumed else 'from end_stops'}"
                      for r in results)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(f"# spanmorph calibrate pots {source}: {stops}. For spanmorph bringup --params.\n"
                           + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    print(args.output)
    return 0
