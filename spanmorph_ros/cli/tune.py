"""``spanmorph tune``: joint_pid gains from a band model of ``spanmorph sysid sweep`` (IMC or SIMC).

Reads the first-order model ``K e^{-theta s}/(tau s + 1)`` (angle [rad] vs valve voltage minus
centre [V]) of ``--band`` from results.json, applies the rule with the closed-loop time constant
``--closed-loop-tau`` and writes the gains as ROS parameters of ``joint_pid_<joint>``
(``ros__parameters: pid: {kp [V/rad], ki [V/(rad s)], kd [V s/rad], tau_d [s], polarity}``) into
``-o`` (other nodes and keys already in that file are kept). Prints the gains and the predicted
closed-loop bandwidth, gain and phase margins. The rig is integrating-ish (valve flow -> angle); the
first-order model the paper fits is what is tuned on, so the predictions hold near the band it was
fitted in. A flagged band model (poor fit) is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import yaml

from spanmorph_ros.cli import UsageError, pathname
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.dac import VALVE_CENTRE

__all__ = ["register", "run", "write_gains"]


def register(subparsers: Any) -> None:
    """Add ``tune``."""
    p = subparsers.add_parser("tune", help="PID gains for joint_pid from an identified model",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=pathname, required=True, help="results.json of `spanmorph sysid sweep`")
    p.add_argument("--band", required=True, help="band model to tune on, e.g. 1-3 [rad/s]")
    p.add_argument("--joint", help="joint, when results.json holds several")
    p.add_argument("--method", choices=("imc", "skogestad"), required=True, help="tuning rule")
    p.add_argument("--closed-loop-tau", type=float, required=True, metavar="T",
                   help="desired closed-loop time constant [s] (IMC lambda, SIMC tau_c)")
    p.add_argument("--form", choices=("pi", "pid"), default="pi", help="IMC controller form (default pi)")
    p.add_argument("--loop-delay", type=float, default=None, metavar="S",
                   help="dead time of the digital loop added to the model's [s] (default 0.015)")
    p.add_argument("--force", action="store_true", help="tune on a band model flagged by the sweep")
    p.add_argument("-o", "--output", type=pathname, required=True, help="ROS params YAML to write or update")
    p.set_defaults(func=run)


def write_gains(path: Path, joint: str, pid: dict[str, Any], comment: str) -> Path:
    """Set ``joint_pid_<joint>: ros__parameters: pid:`` in ``path`` (created, or updated in place)."""
    doc: dict[str, Any] = {}
    if path.is_dir():
        raise UsageError(f"-o {path}: is a directory; give the YAML file to write")
    if path.exists():
        try:
            doc = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise UsageError(f"{path}: not valid YAML, not overwritten: {exc}") from None
        if not isinstance(doc, dict):
            raise UsageError(f"{path}: not a ROS params file (a mapping of node names), not overwritten")
    node = doc.setdefault(f"joint_pid_{joint}", {})
    params = node.setdefault("ros__parameters", {}) if isinstance(node, dict) else None
    if not isinstance(params, dict):
        raise UsageError(f"{path}: joint_pid_{joint} has no ros__parameters mapping, not overwritten")
    existing = params.get("pid")
    params["pid"] = {**(existing if isinstance(existing, dict) else {}), **pid}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {comment}\n" + yaml.safe_dump(doc, sort_keys=False))
    return path


def run(args: argparse.Namespace) -> int:
    """Tune, write, print."""
    from spanmorph_ros.analysis.sweep import load_band_model
    from spanmorph_ros.core.sysid import SysidError
    from spanmorph_ros.core.tuning import TuneOptions, TuningError, predict, tune

    values: dict[str, Any] = {"method": args.method, "closed_loop_tau": args.closed_loop_tau,
                              "form": args.form}
    if args.loop_delay is not None:
        values["loop_delay"] = args.loop_delay
    try:
        options = build(TuneOptions, values)
        joint, model, entry = load_band_model(args.model, args.band, args.joint)
    except (ConfigError, SysidError) as exc:
        raise UsageError(str(exc)) from None
    if not entry["ok"] and not args.force:
        raise UsageError(f"{args.model}: {joint} band {args.band} is flagged: {'; '.join(entry['problems'])} "
                         "(use --force to tune on it anyway)")
    if args.method == "imc" and any(n.startswith("integrator-like") for n in entry.get("notes", ())):
        print(f"warning: {joint} band {args.band} is integrator-like (tau at the search bound): IMC's "
              f"Ti = tau gives almost no integral action; --method skogestad switches to its "
              "integrating-process rule", file=sys.stderr)
    try:
        gains = tune(model, options)
        pid = gains.pid_params()
    except TuningError as exc:
        raise UsageError(str(exc)) from None
    pred = predict(model, gains, options.pade_order)
    values_out = {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd, "tau_d": pid.tau_d, "polarity": pid.polarity}
    comment = (f"spanmorph tune --method {args.method} --closed-loop-tau {args.closed_loop_tau:g}: {joint} "
               f"band {args.band} rad/s, model {model.describe()} (rad/V, s), loop delay "
               f"{options.loop_delay:g} s")
    path = write_gains(args.output, joint, values_out, comment)
    span = min(pid.u_max - VALVE_CENTRE, VALVE_CENTRE - pid.u_min)  # about the default dac.valve_centre
    print(f"{joint}: model {model.describe()} (angle [rad] vs valve voltage - centre [V]), "
          f"band {args.band} rad/s")
    print(f"{args.method}{' ' + args.form if args.method == 'imc' else ''}, closed-loop tau "
          f"{args.closed_loop_tau:g} s, dead time used {gains.theta:g} s (model {model.delay:g} + loop "
          f"{options.loop_delay:g})")
    print(f"gains: kp {pid.kp:.4g} V/rad, ki {pid.ki:.4g} V/(rad s) (Ti {gains.ti:.4g} s), kd {pid.kd:.4g} "
          f"V s/rad, tau_d {pid.tau_d:.3g} s, polarity {pid.polarity}")
    gm = "inf" if math.isinf(pred.gain_margin) else f"{pred.gain_margin:.3g} ({pred.gain_margin_db:.1f} dB)"
    print(f"predicted: bandwidth {pred.bandwidth:.3g} rad/s (-3 dB of T), crossover {pred.crossover:.3g} "
          f"rad/s, gain margin {gm}, phase margin {pred.phase_margin:.1f} deg, Ms {pred.peak_sensitivity:.3f}"
          f"{'' if pred.stable else ', UNSTABLE'}")
    print(f"note: the P term alone saturates the valve (+/-{span:g} V) beyond an error of "
          f"{math.degrees(span / pid.kp):.2f} deg; the plant is integrating-ish and the first-order model "
          f"is only valid near {args.band} rad/s")
    print(path)
    return 0
