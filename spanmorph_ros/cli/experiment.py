"""``spanmorph experiment``: the paper's single-joint experiments on the simulated rig.

``single-joint`` reproduces Figs 5-7 (u = 5 + 5 sin(0.1 t) V at 1..6 bar); ``sine-voltage`` is the
general form (any offset, amplitude, frequency, supply). Each writes ``runs.csv`` and PNG figures
to ``--out`` (the pressure plot shows the 5 bar run, paper Fig 7, or the nearest supply) and prints
per supply the repeating swing (the last input period: the first includes the stroke from the
starting limit). Only the chosen joint is simulated, so its muscles alone limit the supply.

``avian-rate`` drives span extensions and retractions at ``--rates`` (%/s) between ``--from`` and
``--to``, or the span tables of ``--profile`` (config/avian_profiles), through the whole chain
(offline, or with ``--live`` through the lockstep ROS graph) and prints per transition the
measured mean and peak rate, lag, overshoot and amplitude loss, and the highest ramp rate the rig
follows (:mod:`spanmorph_ros.analysis.avian_rate`); writes ``rates.csv`` and ``avian_rate.png``.
The paper gives no numbers for the birds' rates.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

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

__all__ = ["MAX_PRESSURES", "MAX_SAMPLES", "MIN_SAMPLES_PER_CYCLE", "register", "run", "run_avian_rate",
           "run_closed_loop"]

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
    _register_avian_rate(kinds)


def _register_avian_rate(kinds: argparse._SubParsersAction) -> None:
    from spanmorph_ros.analysis.avian_rate import FollowCriteria, RampSpec
    from spanmorph_ros.core.config import iter_specs

    k = kinds.add_parser("avian-rate", help="which span extension and retraction rates the rig follows")
    k.add_argument("--rates", default="5,10,20,40", help="ramp rates [%%/s], comma-separated")
    specs = {name: (default, spec) for name, _h, default, spec in iter_specs(RampSpec)}
    for flag, name in (("--from", "lo"), ("--to", "hi"), ("--settle", "settle"), ("--hold", "hold")):
        default, spec = specs[name]
        k.add_argument(flag, dest=name, type=number(spec.lo, spec.hi, spec.unit), default=default,
                       help=f"{spec.doc} (default {default:g} {spec.unit})".replace("%", "%%"))
    k.add_argument("--profile", action="append", default=[], metavar="CSV",
                   help="also run this span table (time_s, span_pct; a name in config/avian_profiles or a "
                   "path); repeatable")
    for name, _h, default, spec in iter_specs(FollowCriteria):
        text = f"{spec.doc} (default {default:g} {spec.unit}) [A]".replace("%", "%%")
        k.add_argument(f"--{name.replace('_', '-')}", dest=name, type=number(spec.lo, spec.hi, spec.unit),
                       default=default, help=text)
    k.add_argument("--refine", type=number(0, 20, kind=int), default=3,
                   help="bisections of the rate limit between the rates tried (default 3)")
    k.add_argument("--live", action="store_true",
                   help="through the ROS graph (bringup --lockstep), not offline")
    k.add_argument("--config", type=pathname, default=None, help="rig params YAML")
    k.add_argument("--out", type=pathname, required=True, help="output folder")
    k.set_defaults(func=run_avian_rate)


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


def _rates(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--rates {text!r}: expected comma-separated numbers in %/s") from None
    if not values or any(not (0.01 <= v <= 10000.0) for v in values):
        raise UsageError(f"--rates {text!r}: each must be in [0.01, 10000] %/s")
    return values


def _avian_inputs(args: argparse.Namespace) -> tuple[Path, Any, Any, Any, dict[str, Any]]:
    """The config, the chain, the ramp, the criteria and the profile tables of the command line."""
    from spanmorph_ros.analysis import avian_rate as ar
    from spanmorph_ros.config_files import config_dir
    from spanmorph_ros.core.profiles import ProfileError, read_table, resolve_csv

    config = params_file(args.config) if args.config else default_config()
    base = ar.RampSpec(lo=args.lo, hi=args.hi, settle=args.settle, hold=args.hold)
    if abs(base.hi - base.lo) < ar.MIN_STEP:
        raise UsageError(f"--from {base.lo:g} --to {base.hi:g}: at least {ar.MIN_STEP:g} % of span apart")
    try:
        chain = load_chain(config)
        domain = chain.mapping
        for x in (base.lo, base.hi):
            if not domain.domain_lo <= x <= domain.domain_hi:
                raise UsageError(f"span {x:g} % is outside the operating domain; allowed "
                                 f"[{domain.domain_lo:g}, {domain.domain_hi:g}] % of max span")
        tables = {name: read_table(resolve_csv(name, (config_dir() / "avian_profiles", config_dir())))
                  for name in args.profile}
    except (ConfigError, ProfileError) as exc:
        raise UsageError(str(exc)) from None
    return config, chain, base, ar.FollowCriteria(args.max_shortfall, args.max_loss, args.rate_window), tables


def _profile_rows(table: Any, settle: float, hold: float) -> list[tuple[float, float]]:
    """A profile table as a demand: its first span held ``settle`` s before, its last ``hold`` s after."""
    rows = [(0.0, table.spans[0]), *((t - table.times[0] + settle, x)
                                     for t, x in zip(table.times, table.spans, strict=True))]
    return [*rows, (rows[-1][0] + hold, rows[-1][1])]


def _print_rates(runs: list[Any], limit: float | None, criteria: Any, base: Any) -> None:
    print(f"{'run':<34} {'direction':<10} {'demand':>7} {'mean':>7} {'peak':>7} {'lag':>6} {'overshoot':>9} "
          f"{'loss':>6}  followed")
    print(f"{'':<34} {'':<10} {'[%/s]':>7} {'[%/s]':>7} {'[%/s]':>7} {'[s]':>6} {'[%]':>9} {'[%]':>6}")
    for run in runs:
        for tr in run.transitions:
            print(f"{run.name:<34} {tr.direction:<10} {tr.demanded_mean:>7.2f} {tr.mean_rate:>7.2f} "
                  f"{tr.peak_rate:>7.2f} {tr.lag:>6.3f} {tr.overshoot:>9.2f} {tr.amplitude_loss:>6.2f}  "
                  f"{'yes' if tr.followed else 'no'}")
    criterion = (f"mean rate at least {100 * (1 - criteria.max_shortfall):g} % of the demand and amplitude "
                 f"loss at most {criteria.max_loss:g} %, both directions, {base.lo:g}-{base.hi:g} %")
    if limit is None:
        print(f"rate limit: none of the rates tried is followed ({criterion})")
    else:
        print(f"rate limit: {limit:.3g} %/s, the highest ramp rate followed ({criterion})")


def run_avian_rate(args: argparse.Namespace) -> int:
    """Ramp runs (and profile runs), the table, rates.csv, avian_rate.png, the rate limit."""
    from dataclasses import replace

    from spanmorph_ros.analysis import avian_rate as ar

    rates = _rates(args.rates)
    config, chain, base, criteria, tables = _avian_inputs(args)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot create the folder: {exc.strerror}") from None

    def run_table(name: str, rows: list[tuple[float, float]]) -> Any:
        if args.live:
            run = ar.run_live(name, rows, args.out, config, criteria)
        else:
            times, spans = [t for t, _ in rows], [x for _, x in rows]
            run = ar.run_rate(chain, name, lambda t: float(np.interp(t, times, spans)), times[-1], criteria)
        print(f"  {run.name}: {'followed' if run.followed else 'not followed'}", flush=True)
        return run

    try:
        runs, limit = ar.rate_limit(lambda rate: run_table(f"ramp {rate:.4g} %/s",
                                                           ar.ramp_table(replace(base, rate=rate))),
                                    rates, args.refine)
        runs += [run_table(Path(name).stem, _profile_rows(table, base.settle, base.hold))
                 for name, table in tables.items()]
    except SpanDomainError as exc:
        raise UsageError(str(exc)) from None
    except ar.LiveRateError as exc:
        print(f"spanmorph experiment avian-rate: {exc}", file=sys.stderr)
        return 1
    ar.write_csv(runs, args.out / "rates.csv")
    png = ar.plot(runs, args.out, limit)
    _print_rates(runs, limit, criteria, base)
    print(args.out / "rates.csv")
    print(png)
    return 0
