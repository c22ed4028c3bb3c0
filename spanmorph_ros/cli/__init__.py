"""The ``spanmorph`` command line: one subcommand per module in this package.

Each subcommand module defines ``register(subparsers)`` which adds its parser and sets
``func`` (taking the parsed namespace, returning an exit code). Modules are imported
lazily by name so that ``spanmorph map`` never pays for rclpy or matplotlib imports.
Exit codes: 0 success, 1 runtime failure, 2 bad input (argparse convention), 130 interrupted.
Bad input is reported in one line, ``spanmorph COMMAND: error: ...``, naming what is allowed, also
for argparse's own errors (no usage block). SIGINT and SIGTERM both interrupt (KeyboardInterrupt),
also in a process started with SIGINT ignored, as a background job is.
"""

from __future__ import annotations

import argparse
import importlib
import math
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

if TYPE_CHECKING:
    from spanmorph_ros.graph.description import Argument

__all__ = ["SUBCOMMANDS", "SerialShorthand", "UsageError", "add_option", "main", "number", "params_file",
           "pathname"]

SUBCOMMANDS: dict[str, str] = {
    "map": "span -> tip target -> joint angles, with the FK check",
    "experiment": "offline experiments on the simulated rig (Figs 5-7 and general sine)",
    "bringup": "start the rig graph (sim or serial), as separate processes or composed in one",
    "setpoint": "publish a span setpoint, or switch the span profile at run time",
    "record": "record topics to a rosbag2 (MCAP) bag",
    "bag": "inspect, check, replay or recover bags (info, verify, play, recover)",
    "plot": "the paper's Fig 15 stage plots and tracking figures from a bag",
    "mcu-emulator": "emulate the rig's microcontroller on a pseudo-terminal, the simulated rig behind it",
    "sysid": "frequency-response system identification (sweep, Bode, band models)",
    "tune": "PID gains for joint_pid from an identified model (IMC, SIMC)",
    "calibrate": "calibrate the twin from a bag of the rig (calibrate plant)",
}


class UsageError(Exception):
    """Bad user input: printed as one line, exit code 2."""


class _ArgumentError(Exception):
    """An argparse error of the parser ``prog``: printed by :func:`main` in one line, exit code 2."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse whose errors raise :class:`_ArgumentError` (no usage block); subcommand parsers inherit it."""

    def error(self, message: str) -> NoReturn:
        """Raise ``message`` for :func:`main` to print."""
        raise _ArgumentError(self.prog, message)


class SerialShorthand(argparse.Action):
    """``--serial PORT``: shorthand for ``--backend serial --port PORT``."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        namespace.backend, namespace.port = "serial", values


def number(lo: float | None = None, hi: float | None = None, unit: str = "",
           kind: type[float] | type[int] = float) -> Callable[[str], float]:
    """An argparse ``type``: a finite ``kind`` (float or int) in [lo, hi] ``unit``; errors name the range."""
    def bound(value: float | None, missing: str) -> str:
        return missing if value is None else str(value) if kind is int else f"{value:g}"

    allowed = f"[{bound(lo, '-inf')}, {bound(hi, 'inf')}]" + (f" {unit}" if unit else "")

    def convert(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}; allowed {allowed}") from None
        if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text.strip()} is not in the allowed range {allowed}")
        return value

    return convert


def pathname(text: str) -> Path:
    """An argparse ``type``: a non-empty path (``Path('')`` would silently mean the working directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is not allowed; give a file or folder name")
    return Path(text)


def add_option(p: argparse.ArgumentParser | argparse._MutuallyExclusiveGroup, a: Argument) -> None:
    """Graph argument ``a`` as an option (``--name``), typed as :meth:`Argument.parse` types the launch
    string; used by ``spanmorph bringup`` and the ``rig_container`` executable."""
    help_text = f"{a.description} (default: {a.default})" if a.default else a.description
    if a.kind == "flag":
        p.add_argument(a.option, dest=a.name, action="store_true", help=a.description)
    elif a.kind == "list":
        p.add_argument(a.option, dest=a.name, action="append", default=[], metavar=a.metavar,
                       help=f"{a.description} (repeatable)")
    else:
        typed = {"path": pathname, "number": float, "text": str}[a.kind]
        p.add_argument(a.option, dest=a.name, type=typed, choices=a.choices, metavar=a.metavar,
                       default=typed(a.default) if a.default else None, help=help_text)


def params_file(file: Path, flag: str = "--config") -> Path:
    """``file`` if it is a readable UTF-8 YAML file, else a one-line :class:`UsageError` (with the line).

    Only the file itself is checked here; its keys and values are checked where they are read.
    """
    import yaml

    try:
        text = file.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise UsageError(f"{flag} {file}: is a directory; allowed a ROS params YAML file") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{flag} {file}: not a text file (byte {exc.object[exc.start]:#04x} at offset "
                         f"{exc.start} is not UTF-8); allowed a ROS params YAML file") from None
    except OSError as exc:
        raise UsageError(f"{flag} {file}: {exc.strerror.lower() if exc.strerror else exc}") from None
    try:
        yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        raise UsageError(f"{file}{where}: YAML syntax error: {exc.problem or exc.context}") from None
    except yaml.reader.ReaderError as exc:  # a control character: the other loader errors are marked
        raise UsageError(f"{flag} {file}: not a text file (character {exc.character:#04x} at offset "
                         f"{exc.position}); allowed a ROS params YAML file") from None
    return file


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``spanmorph`` console script (``argv`` given: called as a function)."""
    if argv is None:  # the process is ours: Ctrl-C, `kill -INT` and `kill -TERM` all stop it cleanly
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _Parser(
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
    try:
        args = parser.parse_args(argv)
    except _ArgumentError as exc:
        print(f"{exc.prog}: error: {exc}", file=sys.stderr)
        return 2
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
