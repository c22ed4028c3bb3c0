"""``spanmorph plot PATH -o fig.png``: the paper's Fig 15 (five stage panels) and tracking figures.

Reads /span/command, /wing/target, /joints/target, /rig/pressure/* and /joints/state from the bag,
writes the figure and prints per-joint amplitude ratio, phase lag and RMS error (see
:mod:`spanmorph_ros.analysis.fig15` for the method). Exit codes: 0 done; 2 bad input (missing
path, not a bag, topics missing).
"""

from __future__ import annotations

import argparse
from typing import Any

from spanmorph_ros.analysis import fig15
from spanmorph_ros.cli import UsageError, pathname
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.recording.errors import BagError

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``plot`` subcommand to the ``spanmorph`` dispatcher."""
    d = fig15.Fig15Options()
    parser = subparsers.add_parser("plot", help="the paper's Fig 15 stage plots and tracking figures",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("path", type=pathname, metavar="PATH", help="bag folder or .mcap file")
    parser.add_argument("-o", "--output", type=pathname, required=True, metavar="FILE",
                        help="figure file (.png, .pdf, .svg)")
    parser.add_argument("--start", type=float, default=d.start, metavar="S",
                        help="window start after the first message [s]")
    parser.add_argument("--end", type=float, default=d.end, metavar="S",
                        help="window end after the first message [s]; 0: the end")
    parser.add_argument("--min-fit-r2", type=float, default=d.min_fit_r2, metavar="R2",
                        help="below this, a target is not treated as a sine (default: %(default)s)")
    parser.add_argument("--dpi", type=int, default=d.dpi, help="figure resolution (default: %(default)s)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plot and print the tracking table."""
    try:
        options = build(fig15.Fig15Options, {"start": args.start, "end": args.end,
                                             "min_fit_r2": args.min_fit_r2, "dpi": args.dpi})
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if not args.output.parent.is_dir():
        raise UsageError(f"{args.output}: folder {args.output.parent} does not exist")
    if args.output.is_dir():
        raise UsageError(f"-o {args.output}: is a folder; allowed a figure file (.png, .pdf, .svg)")
    try:
        stages = fig15.load_stages(args.path, options)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    try:
        fig15.plot(stages, args.output, dpi=options.dpi)
    except ValueError as exc:  # matplotlib: unknown file format
        raise UsageError(f"{args.output}: {exc}") from None
    omega = fig15.span_omega(stages)
    print(fig15.format_tracking(fig15.tracking(stages, omega, options.min_fit_r2), omega))
    print(f"wrote {args.output}")
    return 0
