"""``spanmorph sysid sweep``: the frequency-response identification of paper §II.A.2 (Figs 8-10).

``--backend sim`` runs the sweep on the simulated single-joint bench, offline and faster than real
time (u = 5 + 2 sin wt V, 3 bar, 50 Hz; one process per frequency and joint); ``--backend bag``
reads a recorded sweep (``/valve/<joint>/command`` and ``/joints/state``). ``--live`` runs the same
sweep through the live graph, open loop (valve_driver with ``--backend sim`` or ``serial --port
TTY``, potentiometer_publisher and a recorder into ``--out``/bag_<joint>; no PID), then analyses
the bag: on the sim in lockstep (the sweep answers each sample in the PIDs' place, README
"Lockstep"), on the rig in real time. Writes to ``--out``:
``results.json`` (gain and phase per frequency, band models, validation matrix, fit quality),
``bode.png`` (Fig 10 style) and ``validation.png`` (Fig 9 style). Gains are rad/V of the valve
voltage minus its centre; printed angles are deg. Exit 2 on bad input (frequency at or above
Nyquist, too few cycles, a bag without the topics or frequencies), 1 if no band model could be fitted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spanmorph_ros.cli import UsageError, number, params_file, pathname
from spanmorph_ros.core.config import ConfigError, build, iter_specs
from spanmorph_ros.core.sysid import SysidError
from spanmorph_ros.recording.errors import BagError

if TYPE_CHECKING:
    from spanmorph_ros.analysis.sweep import BandResult, JointResult, PointResult, SweepOptions
    from spanmorph_ros.core.plant.rig import PlantParams
    from spanmorph_ros.core.sysid import Dataset

    Acquired = tuple[dict[str, list[Dataset]], dict[str, Any]]
    """A sweep's records per joint and the ``source`` entry of results.json."""

__all__ = ["BAR", "MAX_WORKERS", "OPTIONAL_FLAGS", "format_summary", "register", "run_sweep"]

BAR = 1.0e5
"""Pa per bar."""
MAX_WORKERS = 64
"""Most parallel sweep processes."""
OPTIONAL_FLAGS = (("amplitude", "amplitude"), ("offset", "offset"), ("cycles", "cycles"),
                  ("window", "window"), ("settle", "settle_time"), ("dt", "dt"),
                  ("order", "order"), ("u_centre", "u_centre"), ("seed", "seed"))
"""Sweep flags (argparse dest) -> SweepOptions fields, taken as given (units as the flags')."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``sysid sweep``."""
    parser = subparsers.add_parser("sysid", help="frequency-response system identification",
                                   description=__doc__.splitlines()[0])
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = actions.add_parser("sweep", help="run (sim) or read (bag) a sine sweep and fit band models",
                           description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--joint", default="shoulder",
                   help="joint(s), comma-separated: shoulder, elbow (default: %(default)s)")
    p.add_argument("--backend", choices=("sim", "bag", "serial"), required=True,
                   help="sim: offline plant (or the live sim graph with --live); bag: read --bag; "
                   "serial: the real rig through the live graph (needs --live)")
    p.add_argument("--live", action="store_true",
                   help="run the sweep through the live ROS graph (sim: in lockstep; serial: real time)")
    p.add_argument("--port", help="serial device of the board, for --live --backend serial "
                   "(default: the rig YAML's serial.port)")
    p.add_argument("--bag", type=pathname, help="recorded sweep (bag folder or .mcap), for --backend bag")
    p.add_argument("--supply", type=float, default=3.0, help="supply pressure [bar gauge] (sim; default 3)")
    p.add_argument("--freqs", help="frequencies [rad/s], comma-separated (default: the paper's 11, 0.1-100)")
    p.add_argument("--amplitude", type=float, help="input sine amplitude [V] (default 2: 3-7 V)")
    p.add_argument("--offset", type=float, help="input sine offset [V] (default 5)")
    p.add_argument("--cycles", type=float, help="fewest cycles analysed per frequency (default 3)")
    p.add_argument("--window", type=float, help="shortest analysed window [s] (default 5)")
    p.add_argument("--settle", type=float, help="shortest settling time dropped first [s] (default 5)")
    p.add_argument("--dt", type=float, help="sampling period [s] (default 0.02 = 50 Hz)")
    p.add_argument("--bands", help="model bands LO-HI [rad/s], comma-separated (default: the paper's five)")
    p.add_argument("--order", type=int, choices=(1, 2), help="band model order (default 1, as the paper)")
    p.add_argument("--delay", action="store_true", help="fit a dead time too")
    p.add_argument("--command-topic", default=None, help="valve command topic of a recorded sweep, "
                   "{joint} filled in (bag; default /valve/{joint}/command)")
    p.add_argument("--state-topic", default=None, help="joint state topic of a recorded sweep "
                   "(bag; default /joints/state)")
    p.add_argument("--u-centre", type=float, help="valve centre of a recorded command [V] (bag; default 5)")
    p.add_argument("--config", type=pathname, help="rig params YAML: plant section (sim), dac section and "
                   "node params (--live); default: the rig's")
    p.add_argument("--workers", type=number(1, MAX_WORKERS, kind=int),
                   default=min(os.cpu_count() or 1, MAX_WORKERS),
                   help=f"parallel processes (sim), 1-{MAX_WORKERS}")
    p.add_argument("--seed", type=int, help="sensor-noise seed (sim)")
    p.add_argument("--out", type=pathname, required=True, help="output folder")
    p.set_defaults(func=run_sweep)


def _floats(text: str, flag: str) -> list[float]:
    """The comma-separated numbers of ``flag``'s ``text``."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected comma-separated numbers") from None


def _option_values(args: argparse.Namespace) -> dict[str, Any]:
    """The SweepOptions fields the command line gives (supply converted from bar gauge to Pa)."""
    values: dict[str, Any] = {"supply": args.supply * BAR, "delay": args.delay}
    if args.freqs is not None:
        values["freqs"] = _floats(args.freqs, "--freqs")
    if args.bands is not None:
        values["bands"] = [b for b in args.bands.split(",") if b.strip()]
    given = {key: getattr(args, dest) for dest, key in OPTIONAL_FLAGS if getattr(args, dest) is not None}
    values.update(given)
    return values


def _supply_out_of_range(supply_bar: float) -> UsageError:
    """The error for a ``--supply`` [bar gauge] outside SweepOptions' supply range (checked in Pa)."""
    from spanmorph_ros.analysis.sweep import SweepOptions

    spec = next(s for name, _, _, s in iter_specs(SweepOptions) if name == "supply")
    assert spec.lo is not None and spec.hi is not None  # the supply spec is bounded both ways
    return UsageError(f"--supply {supply_bar:g} bar is not in the allowed range "
                      f"[{spec.lo / BAR:g}, {spec.hi / BAR:g}] bar gauge")


def _options(args: argparse.Namespace) -> SweepOptions:
    """The validated SweepOptions of the command line."""
    from spanmorph_ros.analysis.sweep import SweepOptions

    values = _option_values(args)
    try:
        return build(SweepOptions, values)
    except ConfigError as exc:
        if exc.key == "supply":  # given in bar gauge, checked in Pa
            raise _supply_out_of_range(args.supply) from None
        raise UsageError(f"bad sweep option {exc}") from None


def _joints(text: str) -> list[str]:
    """The distinct joint names of ``--joint``."""
    from spanmorph_ros.core.joints import ACTIVE_JOINTS

    joints = [j.strip() for j in text.split(",") if j.strip()]
    if not joints or any(j not in ACTIVE_JOINTS for j in joints) or len(set(joints)) != len(joints):
        raise UsageError(f"--joint {text!r}: expected distinct names from {', '.join(ACTIVE_JOINTS)}")
    return joints


def _check_backend_flags(args: argparse.Namespace) -> None:
    """Refuse a --live, --port or topic flag the chosen backend does not use."""
    if args.backend == "serial" and not args.live:
        raise UsageError("--backend serial runs through the live graph: add --live")
    if args.live and args.backend == "bag":
        raise UsageError("--live runs a sweep (--backend sim or serial); --backend bag reads one")
    if args.port is not None and not (args.live and args.backend == "serial"):
        raise UsageError("--port is for --live --backend serial")
    if (args.command_topic or args.state_topic) and args.backend != "bag":
        raise UsageError("--command-topic and --state-topic are for --backend bag")


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse an --out that is not a folder, and a --bag without --backend bag (or the reverse)."""
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a directory")
    if args.backend != "bag" and args.bag is not None:
        raise UsageError("--bag is for --backend bag")
    if args.backend == "bag" and args.bag is None:
        raise UsageError("--backend bag needs --bag PATH")


def run_sweep(args: argparse.Namespace) -> int:
    """Run or read the sweep, analyse it, write results.json + figures, print the summary."""
    from spanmorph_ros.analysis import sweep

    joints = _joints(args.joint)
    options = _options(args)
    _check_backend_flags(args)
    _check_paths(args)
    wall = time.perf_counter()
    try:
        records, source = _acquire(args, joints, options)
        acquired = time.perf_counter() - wall
        results = {j: sweep.analyse(j, recs, options) for j, recs in records.items()}
    except (SysidError, BagError, ConfigError) as exc:
        raise UsageError(str(exc)) from None
    args.out.mkdir(parents=True, exist_ok=True)
    source.update(acquisition_wall_s=round(acquired, 3),
                  analysis_wall_s=round(time.perf_counter() - wall - acquired, 3))
    paths = _write(args.out, results, options, source)
    return _report(results, paths, wall, acquired)


def _acquire(args: argparse.Namespace, joints: list[str], options: SweepOptions) -> Acquired:
    """The sweep of the chosen backend: run live, simulated offline or read from --bag."""
    if args.live:
        return _live(args, joints, options)
    if args.backend == "sim":
        return _simulate(args, joints, options)
    return _read_bag(args, joints, options)


def _simulate(args: argparse.Namespace, joints: list[str], options: SweepOptions) -> Acquired:
    """Run the sweep on the offline simulated bench, ``--workers`` processes."""
    from spanmorph_ros.analysis import sweep
    from spanmorph_ros.analysis.experiments import Progress
    from spanmorph_ros.config_files import default_config

    config = args.config or default_config()
    params = _checked_plant(config, joints, args.supply)
    sweep.plan(options)  # Nyquist and cycle checks before any work
    records = sweep.run_sim_sweep(params, joints, options, workers=args.workers,
                                  progress=Progress(f"sweep {','.join(joints)}", after=0.5))
    centres = {j: getattr(params, j).valve.u_centre for j in joints}
    return records, {"backend": "sim", "config": str(config), "supply_bar": args.supply,
                     "valve_centre_V": centres}


def _read_bag(args: argparse.Namespace, joints: list[str], options: SweepOptions) -> Acquired:
    """Read a recorded sweep from ``--bag`` (topics as ``--command-topic``/``--state-topic`` give)."""
    from spanmorph_ros.analysis import sweep

    topics = sweep.SweepTopics(**{k: v for k, v in (("command", args.command_topic),
                                                    ("state", args.state_topic)) if v})
    records = sweep.read_bag_sweep(args.bag, joints, options, topics)
    return records, {"backend": "bag", "bag": str(args.bag), "valve_centre_V": options.u_centre,
                     "command_topic": topics.command, "state_topic": topics.state}


def _write(out: Path, results: dict[str, JointResult], options: SweepOptions,
           source: dict[str, Any]) -> list[Path]:
    """Write results.json, bode.png and validation.png into ``out``; their paths."""
    from spanmorph_ros.analysis import sweep

    return [sweep.write_results(out / "results.json", sweep.to_json(results, options, source)),
            sweep.plot_bode(results, out / "bode.png"),
            sweep.plot_validation(results, out / "validation.png", options)]


def _report(results: dict[str, JointResult], paths: list[Path], wall: float, acquired: float) -> int:
    """Print the summaries, the written paths and the wall time (``wall``: perf_counter at the start,
    ``acquired``: acquisition time [s]); exit code 0, or 1 if no band model was fitted."""
    for r in results.values():
        print(format_summary(r))
    for path in paths:
        print(path)
    print(f"wall time {time.perf_counter() - wall:.1f} s (acquisition {acquired:.1f} s)")
    fitted = any(b.fit is not None for r in results.values() for b in r.bands)
    if not fitted:
        print("sysid: no band model could be fitted (see the problems above)", file=sys.stderr)
    return 0 if fitted else 1


def _checked_plant(config: Path, joints: list[str], supply_bar: float) -> PlantParams:
    """The plant of ``config``; refuses a supply [bar gauge] above a swept joint's muscle limit."""
    from spanmorph_ros.core.plant.rig import load_plant_params

    params = load_plant_params(params_file(config))
    for j in joints:
        limit = params.pam.get(getattr(params, j).pam_type).p_max
        if supply_bar * BAR > limit:
            raise UsageError(f"--supply {supply_bar:g} bar exceeds the {j} muscles' limit "
                             f"{limit / BAR:g} bar; allowed (0, {limit / BAR:g}] bar")
    return params


def _live(args: argparse.Namespace, joints: list[str], options: SweepOptions) -> Acquired:
    """Run the sweep through the live graph, one bag per joint under ``--out``."""
    from spanmorph_ros.analysis import sweep
    from spanmorph_ros.analysis.experiments import Progress
    from spanmorph_ros.analysis.live_sweep import run_live_sweep
    from spanmorph_ros.config_files import default_config

    config = params_file((args.config or default_config()).resolve())
    if args.backend == "sim":
        _checked_plant(config, joints, args.supply)
    sweep.plan(options)  # Nyquist and cycle checks before starting any node
    args.out.mkdir(parents=True, exist_ok=True)
    runs = run_live_sweep(joints, options, args.out, config, backend=args.backend, port=args.port,
                          progress=Progress(f"live sweep {','.join(joints)}", after=0.5))
    records: dict[str, list[Dataset]] = {}
    for run in runs:
        records.update(sweep.read_bag_sweep(run.bag, [run.joint], options))
    source: dict[str, Any] = {
        "backend": f"live {args.backend}", "config": str(config), "valve_centre_V": options.u_centre,
        "bags": {r.joint: str(r.bag) for r in runs},
        "published": {r.joint: {"samples": r.samples, "late": r.late} for r in runs}}
    if args.backend == "sim":
        source["supply_bar"] = args.supply
    else:
        source["port"] = args.port
    for r in runs:
        if r.late:
            print(f"sysid: {r.late} of {r.samples} {r.joint} commands were published more than dt/2 late",
                  file=sys.stderr)
    return records, source


def format_summary(r: JointResult) -> str:
    """The per-frequency table, the band models and the amplitude-error matrix of one joint."""
    lines = [f"{r.joint}: frequency response (angle vs valve voltage; gain deg/V, phase deg)",
             f"{'w [rad/s]':>9} {'gain':>7} {'phase':>7} {'amp [deg]':>9} {'mid [deg]':>9} {'R^2':>6}  flags"]
    lines += [_point_line(p) for p in r.points]
    lines.append("band models (rad/V, s); R^2 per record of the band")
    lines += [_band_line(b) for b in r.bands]
    lines += _validation_lines(r)
    return "\n".join(lines)


def _point_line(p: PointResult) -> str:
    """One frequency's row: w [rad/s], gain [deg/V], phase [deg], angle amplitude and midpoint [deg],
    R^2, flags."""
    return (f"{p.nominal:>9g} {math.degrees(p.point.gain):>7.3f} "
            f"{math.degrees(p.point.phase):>7.1f} {math.degrees(p.point.y_amplitude):>9.2f} "
            f"{math.degrees(p.point.midpoint):>9.2f} {p.point.r2:>6.3f}  {'; '.join(p.problems)}")


def _band_line(b: BandResult) -> str:
    """One band's model (rad/V, s) with the R^2 of each of its records, its flags and notes."""
    if b.fit is None:
        return f"  {b.band.name:>6}: none: {'; '.join(b.problems)}"
    r2 = ", ".join(f"{w:g}: {v:.3f}" for w, v in zip(b.freqs, b.fit.r2, strict=True))
    flag = (f"  FLAGGED: {'; '.join(b.problems)}" if b.problems else "") + \
        (f"  ({'; '.join(b.notes)})" if b.notes else "")
    return f"  {b.band.name:>6}: {b.fit.model.describe():<32} R^2 {r2}{flag}"


def _validation_lines(r: JointResult) -> list[str]:
    """The amplitude-error matrix [%]: a row per fitted band model, a column per frequency [rad/s]."""
    names = [b.band.name for b in r.bands if b.fit is not None]
    if not names:
        return []
    freqs = [p.nominal for p in r.points]
    return ["validation: amplitude error [%] of each band model (rows) at each frequency",
            " " * 8 + "".join(f"{w:>7g}" for w in freqs),
            *(f"{n:>8}" + "".join(f"{r.validation[(n, w)].amplitude_error:>7.0f}" for w in freqs)
              for n in names)]
