"""``spanmorph mcu-emulator``: the rig's microcontroller on a pseudo-terminal, the simulated rig behind it.

Prints the pty path as the first line of stdout (and each new path after an unplug), keeps
``--link`` pointing at the current pty, and runs the board and the plant in real time until
Ctrl-C, SIGTERM or a ``quit`` line on stdin. A fault is a SPEC, given with ``--fault`` (repeatable)
or typed as a line on stdin while it runs:

  corrupt=P       flip one bit in a fraction P of the bytes, both directions
  garbage=R       inject R random bytes per second into the board -> host stream
  drop=P          lose a fraction P of the board's frames
  truncate=P      cut a fraction P of the board's frames short
  stall=MS[@T]    no serial I/O for MS ms, T s after the start (on stdin: now)
  unplug=MS[@T]   the pty vanishes for MS ms, then the board boots on a new pty

With ``--events`` every later line of stdout is one JSON event ({"t": s since start, "event": kind,
...}; see spanmorph_ros.mcu.emulator.Event), otherwise events are logged on stderr.
Exit codes: 0 stopped; 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import select
import sys
import time
from typing import TYPE_CHECKING, Any

from spanmorph_ros.cli import UsageError, params_file, pathname
from spanmorph_ros.core.config import ConfigError, build

if TYPE_CHECKING:
    from spanmorph_ros.mcu.emulator import BoardParams, Emulator, FaultParams

__all__ = ["ACTIONS", "LINE_FAULTS", "MAX_AT", "MAX_DURATION_MS", "FaultSpec", "apply_line_fault",
           "board_params", "parse_fault", "register", "run"]

LINE_FAULTS = {"corrupt": "corrupt", "garbage": "garbage_rate", "drop": "drop", "truncate": "truncate"}
"""SPEC names of the line faults -> FaultParams fields."""
ACTIONS = ("stall", "unplug")
"""SPEC names of the timed faults (a duration in ms)."""
MAX_DURATION_MS = 3_600_000
"""Longest stall or unplug [ms]."""
MAX_AT = 86_400.0
"""Latest start of a timed fault after the emulator's start [s]."""


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """One parsed SPEC: a line fault (``value`` its level) or an action (``value`` in ms, ``at`` in s)."""

    name: str
    value: float
    at: float | None = None


def parse_fault(text: str) -> FaultSpec:
    """Parse ``name=value[@seconds]``; raises :class:`UsageError` naming what is allowed."""
    name, sep, rest = text.strip().partition("=")
    value, _, at = rest.partition("@")
    if not sep or name not in (*LINE_FAULTS, *ACTIONS):
        raise UsageError(f"fault {text!r}: expected NAME=VALUE with NAME one of "
                         f"{', '.join((*LINE_FAULTS, *ACTIONS))}")
    if at and name not in ACTIONS:
        raise UsageError(f"fault {text!r}: only {' and '.join(ACTIONS)} take @SECONDS")
    try:
        level = float(value)
    except ValueError:
        raise UsageError(f"fault {text!r}: {value!r} is not a number") from None
    try:
        spec = FaultSpec(name, level, float(at) if at else None)
    except ValueError:
        raise UsageError(f"fault {text!r}: @{at} is not a number of seconds") from None
    if name in ACTIONS and not 0 < spec.value <= MAX_DURATION_MS:
        raise UsageError(f"fault {text!r}: the duration must be in (0, {MAX_DURATION_MS}] ms")
    if spec.at is not None and not 0.0 <= spec.at <= MAX_AT:
        raise UsageError(f"fault {text!r}: @{at} is not in the allowed range [0, {MAX_AT:g}] s")
    return spec


def _fault_argument(text: str) -> FaultSpec:
    try:
        return parse_fault(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _integer(text: str) -> int:
    """An integer in any base Python reads (``0x1F``, ``0o17``, ``42``)."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer (e.g. 42 or 0x2A)") from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``mcu-emulator`` subcommand."""
    p = sub.add_parser("mcu-emulator", help="emulate the rig's microcontroller on a pseudo-terminal",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=pathname, default=None, help="rig params YAML: its plant section "
                   "(default: the 6 bar 20/10 rig)")
    p.add_argument("--link", type=pathname, default=None,
                   help="keep a symlink at this path pointing at the current pty")
    p.add_argument("--baud", type=int, default=None, help="the board's UART rate (default 115200)")
    p.add_argument("--protocol", default=None, metavar="MAJOR.MINOR",
                   help="protocol version the firmware reports (default 1.0)")
    p.add_argument("--firmware-id", type=_integer, default=None, help="HELLO_ACK firmware id")
    p.add_argument("--seed", type=int, default=None, help="seed of the sensor noise and of the faults")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC", type=_fault_argument,
                   help="inject a fault (repeatable; see above)")
    p.add_argument("--events", action="store_true", help="print every event as a JSON line on stdout")
    p.set_defaults(func=run)


def board_params(args: argparse.Namespace) -> BoardParams:
    """The :class:`~spanmorph_ros.mcu.emulator.BoardParams` of the command line."""
    from spanmorph_ros.mcu.emulator import BoardParams

    values: dict[str, Any] = {}
    if args.protocol is not None:
        major, dot, minor = args.protocol.partition(".")
        if not (dot and major.isdigit() and minor.isdigit()):
            raise UsageError(f"--protocol {args.protocol!r}: expected MAJOR.MINOR, e.g. 1.0")
        values.update(major=int(major), minor=int(minor))
    for key, value in (("baudrate", args.baud), ("firmware_id", args.firmware_id), ("seed", args.seed)):
        if value is not None:
            values[key] = value
    try:
        return build(BoardParams, values)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def apply_line_fault(faults: FaultParams, spec: FaultSpec) -> FaultParams:
    """``faults`` (FaultParams) with the line fault ``spec`` set, validated."""
    from spanmorph_ros.mcu.emulator import FaultParams

    values = dataclasses.asdict(faults) | {LINE_FAULTS[spec.name]: spec.value}
    try:
        return build(FaultParams, values)
    except ConfigError as exc:
        raise UsageError(f"fault {spec.name}: {exc.problem}") from None


def run(args: argparse.Namespace) -> int:
    """Run the emulator until interrupted."""
    from spanmorph_ros.config_files import default_config
    from spanmorph_ros.core.plant.rig import Rig
    from spanmorph_ros.mcu.emulator import Emulator, Event, FaultParams

    params = board_params(args)
    config = params_file(args.config) if args.config else default_config()
    try:
        rig = Rig.from_yaml(config, seed=params.seed)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    faults = FaultParams()
    actions = []
    for spec in args.fault:
        if spec.name in ACTIONS:
            actions.append(spec)
        else:
            faults = apply_line_fault(faults, spec)
    t0 = time.monotonic()
    first = [True]

    def report(event: Event) -> None:
        if event.kind == "port" and (first[0] or not args.events):
            first[0] = False
            print(event.data["path"], flush=True)  # line 1 of stdout: the pty (and, plain, each new one)
        elif args.events:
            print(json.dumps({"t": round(event.t - t0, 6), "event": event.kind, **event.data}), flush=True)
        elif event.kind != "rx":
            print(f"[mcu-emulator] {event.t - t0:9.3f} s {event.kind} {event.data}", file=sys.stderr,
                  flush=True)

    emulator = Emulator(rig, params, faults, args.link, report)
    try:
        emulator.start()
    except OSError as exc:  # e.g. --link in a folder that does not exist
        emulator.stop()
        raise UsageError(f"cannot set up the pty (or --link): {exc}") from None
    try:
        _serve(emulator, sorted(actions, key=lambda a: a.at or 0.0), t0)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
    return 0


def _serve(emulator: Emulator, actions: list[FaultSpec], t0: float) -> None:
    """Run the timed faults (``actions`` by ``at``, ``t0`` monotonic start [s]) and the stdin commands
    until ``quit`` (the emulator runs in its thread)."""
    stdin: int | None = sys.stdin.fileno()
    pending = b""
    while True:
        timeout = _run_due(emulator, actions, t0)
        if stdin is None:
            time.sleep(timeout)
            continue
        ready, _, _ = select.select([stdin], [], [], timeout)
        if not ready:
            continue
        data = os.read(stdin, 4096)
        if not data:
            stdin = None  # no more commands (e.g. stdin is /dev/null); keep running
        *lines, pending = (pending + data).split(b"\n")
        if not _run_commands(emulator, lines):
            return


def _run_due(emulator: Emulator, actions: list[FaultSpec], t0: float) -> float:
    """Apply and pop the timed faults due by now (``t0``: monotonic start [s]); seconds until the next
    (1 s if none is left)."""
    now = time.monotonic()
    while actions and t0 + (actions[0].at or 0.0) <= now:
        _act(emulator, actions.pop(0))
    return max(0.0, t0 + (actions[0].at or 0.0) - now) if actions else 1.0


def _run_commands(emulator: Emulator, lines: list[bytes]) -> bool:
    """Apply each stdin line as a fault SPEC (a bad one is printed and skipped); False at ``quit``."""
    for line in (raw.decode(errors="replace").strip() for raw in lines):
        if line == "quit":
            return False
        if line:
            try:
                _act(emulator, parse_fault(line))
            except UsageError as exc:
                print(f"[mcu-emulator] {exc}", file=sys.stderr, flush=True)
    return True


def _act(emulator: Emulator, spec: FaultSpec) -> None:
    """Apply ``spec`` now: a stall or unplug of ``value`` ms, or a line fault."""
    if spec.name == "stall":
        emulator.stall(spec.value / 1000)
    elif spec.name == "unplug":
        emulator.unplug(spec.value / 1000)
    else:
        emulator.set_faults(apply_line_fault(emulator.line.faults, spec))
