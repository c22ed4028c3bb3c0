"""The ``spanmorph`` command line: one subcommand per module in this package.

Each subcommand module defines ``register(subparsers)`` which adds its parser and sets
``func`` (taking the parsed namespace, returning an exit code). Modules are imported
lazily by name so that ``spanmorph map`` never pays for rclpy or matplotlib imports.
Exit codes: 0 success, 1 runtime failure, 2 bad input (argparse convention), 130 interrupted.
SIGINT and SIGTERM both interrupt (KeyboardInterrupt), also in a process started with SIGINT ignored,
as a background job is.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Sequence

SUBCOMMANDS: dict[str, str] = {
    "map": "span -> tip target -> joint angles, with the FK check",
    "experiment": "offline experiments on the simulated rig (Figs 5-7 and general sine)",
    "bringup": "start the rig graph (sim or serial) as separate processes",
    "setpoint": "publish a span setpoint, or switch the span profile at run time",
    "record": "record topics to a rosbag2 (MCAP) bag",
    "bag": "inspect, check, replay or recover bags (info, verify, play, recover)",
    "plot": "the paper's Fig 15 stage plots and tracking figures from a bag",
    "mcu-emulator": "emulate the rig's microcontroller on a pseudo-terminal, the simulated rig behind it",
    "sysid": "frequency-response system identification (sweep, Bode, band models)",
    "tune": "PID gains for joint_pid from an identified model (IMC, SIMC)",
}


class UsageError(Exception):
    """Bad user input: printed as one line, exit code 2."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``spanmorph`` console script (``argv`` given: called as a function)."""
    if argv is None:  # the process is ours: Ctrl-C, `kill -INT` and `kill -TERM` all stop it cleanly
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="spanmorph", description="Span-wise morphing wing rig: tools, experiments and bring-up."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    for name, help_text in SUBCOMMANDS.items():
        if name == wanted:
            module = importlib.import_module(f"{__name__}.{name.replace('-', '_')}")
            module.register(sub)
        else:
            sub.add_parser(name, help=help_text)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"spanmorph {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `spanmorph bag info X | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
