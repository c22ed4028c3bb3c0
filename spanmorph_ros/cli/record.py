"""``spanmorph record [TOPIC ...] [-a] [-e REGEX] [-x REGEX] -o bags/NAME``: record to a rosbag2 bag.

Runs the recorder node (:mod:`spanmorph_ros.nodes.recorder`) in this process until Ctrl-C or
SIGTERM, then closes the bag and prints the per-topic counts. Topics that appear later are
picked up. The output folder must not exist. On a write error (a full disk) the bag is closed with
what it holds; ``--on-write-error`` says whether to go on without recording (default) or exit.
Exit codes: 0 done; 1 a write error stopped the recording; 2 bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from spanmorph_ros.cli import UsageError, pathname
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.recording.options import (
    COMPRESSIONS,
    WRITE_ERROR_POLICIES,
    RecordOptions,
    check_topic_name,
)

__all__ = ["options_from", "register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``record`` subcommand to the ``spanmorph`` dispatcher."""
    d = RecordOptions()
    parser = subparsers.add_parser("record", help="record topics to a rosbag2 (MCAP) bag",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("topics", nargs="*", metavar="TOPIC", help="topics to record")
    parser.add_argument("-a", "--all", action="store_true", help="record every (non-hidden) topic")
    parser.add_argument("-e", "--regex", default="", help="also record topics matching REGEX (search)")
    parser.add_argument("-x", "--exclude", default="", metavar="REGEX",
                        help="never record topics matching REGEX")
    parser.add_argument("--include-hidden", action="store_true", help="let -a/-e select hidden topics")
    parser.add_argument("-o", "--output", type=pathname, metavar="DIR",
                        help="bag folder to create (default: bags/rosbag2_<date>-<time>)")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=d.compression,
                        help="chunk compression (default: %(default)s)")
    parser.add_argument("--chunk-size", type=int, default=d.chunk_size, metavar="B",
                        help="close a chunk at this many bytes (default: %(default)s)")
    parser.add_argument("--flush-period", type=float, default=d.flush_period, metavar="S",
                        help="close and flush the open chunk this often (default: %(default)s)")
    parser.add_argument("--max-bag-size", type=int, default=0, metavar="B", help="split files at this size")
    parser.add_argument("--max-bag-duration", type=float, default=0.0, metavar="S",
                        help="split files after this much recorded time")
    parser.add_argument("--qos-depth", type=int, default=d.qos_depth, metavar="N",
                        help="subscription queue depth (default: %(default)s)")
    parser.add_argument("--on-write-error", choices=WRITE_ERROR_POLICIES, default=d.on_write_error,
                        help="after a write error the bag is closed; keep_running: go on without "
                             "recording, exit 1 when stopped; exit: exit 1 at once (default: %(default)s)")
    parser.add_argument("--write-reserve", type=int, default=d.write_reserve, metavar="B",
                        help="disk space held back for closing the bag on a full disk (default: %(default)s)")
    parser.set_defaults(func=run)


def options_from(args: argparse.Namespace) -> RecordOptions:
    """The validated :class:`RecordOptions` of the command line; raises :class:`UsageError`."""
    try:
        for name in args.topics:  # one name each: the option joins them with spaces
            check_topic_name("topics", name)
        options = build(RecordOptions, {
            "output": str(args.output or ""), "topics": " ".join(args.topics), "all_topics": args.all,
            "regex": args.regex, "exclude": args.exclude, "include_hidden": args.include_hidden,
            "compression": args.compression, "chunk_size": args.chunk_size, "flush_period": args.flush_period,
            "max_bag_size": args.max_bag_size, "max_bag_duration": args.max_bag_duration,
            "qos_depth": args.qos_depth, "on_write_error": args.on_write_error,
            "write_reserve": args.write_reserve})
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if options.output and os.path.lexists(options.output):
        raise UsageError(f"{options.output} exists already; bags are never overwritten")
    return options


def run(args: argparse.Namespace) -> int:
    """Record until interrupted."""
    options = options_from(args)
    from spanmorph_ros.nodes.recorder import run_recorder

    return run_recorder(options, args=[sys.argv[0]])
