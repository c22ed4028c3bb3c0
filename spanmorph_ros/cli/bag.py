"""``spanmorph bag info|verify|play|recover PATH``: inspect, check, replay or recover a bag.

PATH is a rosbag2 folder (metadata.yaml + .mcap files) or a single .mcap file. ``recover`` also
takes a folder without metadata.yaml (a killed recording) and writes ``PATH.recovered`` (or
``-o``); the input is never modified. ``play`` refuses control topics while a rig driver runs
(``--allow-commands`` overrides) and publishes /diagnostics as /replay/diagnostics
(:mod:`spanmorph_ros.recording.guard`). Exit codes: 0 done; 1 ``verify`` found problems, or
``recover`` could not write its output (a full disk); 2 bad input (empty or missing path, not a
bag, damaged file, unknown topic, an option out of range, a refused replay).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spanmorph_ros.cli import UsageError, pathname
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.recording.errors import BagError, BagWriteError
from spanmorph_ros.recording.options import PlayOptions
from spanmorph_ros.recording.reader import RATE_RULE, Bag, format_info, info
from spanmorph_ros.recording.recover import recover
from spanmorph_ros.recording.verify import verify

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add the ``bag`` subcommand and its actions to the ``spanmorph`` dispatcher."""
    parser = subparsers.add_parser("bag", help="inspect, check, replay or recover bags",
                                   description=__doc__.splitlines()[0])
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = actions.add_parser("info", help="files, size, distro, duration, messages, per-topic counts/rates",
                           description="Files, size, ROS distribution, duration, start and end (UTC), "
                                       "messages, and per topic its type, message count and rate. "
                                       f"{RATE_RULE}.")
    p.add_argument("path", type=pathname, metavar="PATH")
    p.set_defaults(func=_info)

    p = actions.add_parser("verify", help="check CRCs, summary, indexes, metadata.yaml counts and loss")
    p.add_argument("path", type=pathname, metavar="PATH")
    p.set_defaults(func=_verify)

    p = actions.add_parser("recover", help="rewrite the intact chunks of a killed recording into a new bag")
    p.add_argument("path", type=pathname, metavar="PATH")
    p.add_argument("-o", "--output", type=pathname, metavar="OUT",
                   help="output bag folder (default: PATH.recovered)")
    p.set_defaults(func=_recover)

    p = actions.add_parser("play", help="publish the recorded messages with the recorded timing")
    p.add_argument("path", type=pathname, metavar="PATH")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor (default: %(default)s)")
    p.add_argument("-l", "--loop", action="store_true", help="start again after the last message")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="play only these topics")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW", help="publish OLD under NEW")
    p.add_argument("--clock", type=float, nargs="?", const=100.0, default=0.0, metavar="HZ",
                   help="publish /clock (bag time) at HZ wall-clock rate (default when given: 100)")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S seconds before playing")
    p.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds until every played topic has a subscriber")
    p.add_argument("--qos-depth", type=int, default=100, metavar="N", help="publisher queue depth")
    p.add_argument("--allow-commands", action="store_true",
                   help="publish control topics (/span/*, /wing/target, /joints/*, /rig/raw, /valve/*) "
                        "even while a rig driver (valve_driver) is running")
    p.set_defaults(func=_play)


def _info(args: argparse.Namespace) -> int:
    try:
        print(format_info(info(args.path)))
    except BagError as exc:
        raise UsageError(str(exc)) from None
    return 0


def _verify(args: argparse.Namespace) -> int:
    try:
        report = verify(args.path)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    for problem in report.problems:
        print(problem)
    judged = sorted(t for t, s in report.sequences.items() if s.judged)
    unjudged = sorted(set(report.topic_counts()) - set(judged))
    missing = sum(report.sequences[t].missing for t in judged)
    print(f"loss check: {missing} missing on {len(judged)} topics"
          + (f" (not judged: {', '.join(unjudged)})" if unjudged else ""))
    chunks = sum(s.chunks for s in report.files)
    total = sum(s.message_count for s in report.files)
    verdict = "OK" if report.ok else f"{len(report.problems)} problems"
    print(f"{args.path}: {verdict} ({total} messages in {chunks} chunks, {len(report.files)} files)")
    return 0 if report.ok else 1


def _recover(args: argparse.Namespace) -> int:
    try:
        report = recover(args.path, args.output)
    except BagWriteError as exc:
        print(f"spanmorph bag: error: {exc}", file=sys.stderr)
        return 1
    except BagError as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(report.lines()))
    return 0


def _play(args: argparse.Namespace) -> int:
    try:
        options = build(PlayOptions, {
            "rate": args.rate, "loop": args.loop, "topics": args.topics, "start_offset": args.start_offset,
            "remap": args.remap, "clock_hz": args.clock, "delay": args.delay,
            "wait_subscribers": args.wait_subscribers, "qos_depth": args.qos_depth,
            "allow_commands": args.allow_commands})
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    try:
        bag = Bag(args.path)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    with bag:
        return _play_bag(bag, options)


def _play_bag(bag: Bag, options: PlayOptions) -> int:
    """Play with a node of its own; rclpy is imported only here."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from spanmorph_ros.recording.player import Player
    from spanmorph_ros.recording.terminal import Keys
    from spanmorph_ros.ros import dds

    dds.init(args=[sys.argv[0]], signal_handler_options=SignalHandlerOptions.NO)  # loopback, as every node
    node = Node("spanmorph_player")
    try:
        player = Player(node, bag, options)
        with Keys() as keys:
            stats = player.play(keys)
        loops = f" in {stats.loops} loops" if stats.loops > 1 else ""
        clock = f" and {stats.clock_ticks} clock ticks" if stats.clock_ticks else ""
        print(f"published {stats.total} messages on {len(stats.published)} topics{loops}{clock}",
              file=sys.stderr)
        return 0
    except BagError as exc:
        raise UsageError(str(exc)) from None
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
