"""``spanmorph experiment``: the paper's single-joint experiments on the simulated rig.

``single-joint`` reproduces Figs 5-7 (u = 5 + 5 sin(0.1 t) V at 1..6 bar); ``sine-voltage`` is the
general form (any offset, amplitude, frequency, supply). Each writes ``runs.csv`` and PNG figures
to ``--out`` (the pressure plot shows the 5 bar run, paper Fig 7, or the nearest supply) and prints
per supply the repeating swing (the last input period: the first includes the stroke from the
starting limit). Only the chosen joint is simulated, so its muscles alone limit the supply.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from spanmorph_ros.analysis.closed_loop import load_chain, loop_tracking, run_loop, write_loop_csv
from spanmorph_ros.analysis.experiments import (
    BAR,
    Progress,
    SineSpec,
    plot_runs,
    repeating_swing,
    run_many,
    write_csv,
)
from spanmorph_ros.analysis.fig15 import format_tracking
from spanmorph_ros.cli import UsageError, number, params_file, pathname
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.kinematics import IK_MODES
from spanmorph_ros.core.mapping import SpanDomainError
from spanmorph_ros.core.plant.rig import load_plant_params

__all__ = ["MAX_PRESSURES", "MAX_SAMPLES", "MIN_SAMPLES_PER_CYCLE", "register", "run", "run_closed_loop"]

MAX_SAMPLES = 1_000_000
"""Most samples in one run (cycles * 2 pi / omega / dt): about 100 MB of trajectory, 3 min of simulation."""
MAX_PRESSURES = 20
"""Most supply pressures in one experiment (one run each)."""
MIN_SAMPLES_PER_CYCLE = 10
"""Fewest samples per input cycle (2 pi / (omega dt)): below, the sine is not resolved."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``experiment single-joint``, ``sine-voltage`` and ``closed-loop``."""
    p = sub.add_parser("experiment", help="offline experiments on the simulated rig", description=__doc__)
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    for name, offset, amplitude, help_text in (
        ("single-joint", 5.0, 5.0, "Figs 5-7: one joint, a slow 0-10 V sine, several supply pressures"),
        ("sine-voltage", 5.0, 2.0, "one joint, any sine voltage, one or more supply pressures"),
    ):
        k = kinds.add_parser(name, help=help_text)
        k.add_argument("--joint", choices=ACTIVE_JOINTS, default="shoulder")
        k.add_argument("--pressures", "--supply", dest="pressures", default="1,2,3,4,5,6" if
                       name == "single-joint" else "3", help="supply pressures [bar gauge], comma-separated")
        k.add_argument("--omega", type=number(1e-3, 100.0, "rad/s"), default=0.1,
                       help="input frequency [rad/s], 0.001-100")
        k.add_argument("--offset", type=number(0.0, 10.0, "V"), default=offset, help="sine offset [V], 0-10")
        k.add_argument("--amplitude", type=number(0.0, 5.0, "V"), default=amplitude,
                       help="sine amplitude [V], 0-5 (offset +/- amplitude within 0-10 V)")
        k.add_argument("--cycles", type=number(0.01, 1000.0, "cycles"), default=3.0,
                       help="number of input cycles, 0.01-1000")
        k.add_argument("--dt", type=number(1e-4, 0.1, "s"), default=0.01, help="control/sample period [s], "
                       "1e-4-0.1")
        k.add_argument("--seed", type=number(0, 2**31 - 1, kind=int), default=0, help="sensor-noise seed")
        k.add_argument("--workers", type=number(1, 64, kind=int), default=2, help="parallel processes, 1-64")
        k.add_argument("--config", type=pathname, default=None, help="rig params YAML (plant section)")
        k.add_argument("--out", type=pathname, required=True, help="output folder")
        k.set_defaults(func=run)
    k = kinds.add_parser("closed-loop", help="Fig 15: the whole chain, default controller, a span sine")
    k.add_argument("--offset", type=number(0.0, 100.0, "%"), default=50.0, help="span sine offset [%%]")
    k.add_argument("--amplitude", type=number(0.0, 50.0, "%"), default=25.0, help="span sine amplitude [%%]")
    k.add_argument("--omega", type=number(1e-3, 10.0, "rad/s"), default=0.2, help="span frequency [rad/s]")
    k.add_argument("--cycles", type=number(2.0, 100.0, "cycles"), default=3.0,
                   help="span cycles, 2-100; tracking is measured after the first")
    k.add_argument("--ik-mode", choices=IK_MODES, default=None, help="override geometry.ik_mode")
    k.add_argument("--seed", type=number(0, 2**31 - 1, kind=int), default=0,
                   help="plant seed (supply ripple)")
    k.add_argument("--config", type=pathname, default=None, help="rig params YAML")
    k.add_argument("--out", type=pathname, required=True, help="output folder (loop.csv)")
    k.set_defaults(func=run_closed_loop)


def _pressures(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--pressures {text!r}: expected comma-separated numbers in bar") from None
    if not values or any(not (0.0 < v < math.inf) for v in values):
        raise UsageError(f"--pressures {text!r}: each must be a positive number of bar")
    if len(values) > MAX_PRESSURES:
        raise UsageError(f"--pressures: {len(values)} pressures; allowed at most {MAX_PRESSURES}")
    return values


def _check_length(omega: float, cycles: float, dt: float) -> None:
    """Refuse runs of more than :data:`MAX_SAMPLES` samples or too few per cycle (omega rad/s, dt s)."""
    per_cycle = 2.0 * math.pi / omega / dt
    if per_cycle < MIN_SAMPLES_PER_CYCLE:
        limit = 2.0 * math.pi / dt / MIN_SAMPLES_PER_CYCLE
        raise UsageError(f"--omega {omega:g} rad/s with --dt {dt:g} s gives {per_cycle:.3g} samples per "
                         f"cycle; allowed at least {MIN_SAMPLES_PER_CYCLE} (omega <= {limit:.4g} rad/s)")
    if cycles * per_cycle > MAX_SAMPLES:
        raise UsageError(f"--cycles {cycles:g} at --omega {omega:g} rad/s and --dt {dt:g} s is "
                         f"{cycles * per_cycle:.3g} samples per run; allowed at most {MAX_SAMPLES:.0e} "
                         f"(cycles <= {MAX_SAMPLES / per_cycle:.4g})")


def run(args: argparse.Namespace) -> int:
    """Run the experiment, write CSV + PNGs, print where they went."""
    pressures = _pressures(args.pressures)
    _check_length(args.omega, args.cycles, args.dt)
    if not (0.0 <= args.offset - args.amplitude and args.offset + args.amplitude <= 10.0):
        raise UsageError(f"u = {args.offset:g} +/- {args.amplitude:g} V leaves the valve's 0-10 V range")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    config = params_file(args.config) if args.config else default_config()
    try:
        params = load_plant_params(config)
        limit = params.pam.get(getattr(params, args.joint).pam_type).p_max
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if max(pressures) * BAR > limit:
        raise UsageError(f"supply {max(pressures):g} bar exceeds the {args.joint} muscles' limit "
                         f"{limit / BAR:g} bar; allowed (0, {limit / BAR:g}] bar")
    specs = [SineSpec(args.joint, p * BAR, args.offset, args.amplitude, args.omega, args.cycles, args.dt,
                      args.seed) for p in pressures]
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot create the folder: {exc.strerror}") from None
    runs = run_many(params, specs, workers=args.workers, progress=Progress(f"{args.kind} {args.joint}"))
    write_csv(runs, args.out / "runs.csv")
    for written in [args.out / "runs.csv", *plot_runs(runs, args.out)]:
        print(written)
    for r in runs:
        swing = repeating_swing(r)
        first = math.degrees(float(np.ptp(r.theta)))
        told = (f"repeating swing {math.degrees(swing):.1f} deg" if swing is not None else
                f"first stroke {first:.1f} deg (no repeating swing under 2 cycles)")
        print(f"{r.supply / BAR:g} bar: joint {told}, peak pressures "
              f"A {r.p_a.max() / BAR:.2f} bar, B {r.p_b.max() / BAR:.2f} bar")
    return 0


def run_closed_loop(args: argparse.Namespace) -> int:
    """Close the loop offline on a span sine, write loop.csv, print the tracking table (Fig 15)."""
    config = params_file(args.config) if args.config else default_config()
    try:
        chain = load_chain(config, args.ik_mode)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    period = 2.0 * math.pi / args.omega
    span = lambda t: args.offset + args.amplitude * math.sin(args.omega * t)
    try:
        loop = run_loop(chain, span, args.cycles * period, seed=args.seed)
    except SpanDomainError as exc:
        raise UsageError(f"span {args.offset:g} +/- {args.amplitude:g} %: {exc}") from None
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot create the folder: {exc.strerror}") from None
    write_loop_csv(loop, args.out / "loop.csv")
    print(args.out / "loop.csv")
    print(format_tracking(loop_tracking(loop, args.omega, start=period), args.omega))
    return 0
