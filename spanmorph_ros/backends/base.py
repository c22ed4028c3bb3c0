"""The valve_driver's backend interface: valves in, ADC samples out, health for diagnostics.

A backend is the rig behind the valve_driver node: the simulated plant (:mod:`.sim`) or the board
on a serial line (``serial``). Backends are plain Python and never import rclpy; the node adapts
them to topics, parameters, timers and diagnostics. Every backend module offers

    create(declare: Declare, sample_rate: int) -> Backend

which declares the backend's own parameters through ``declare`` (the node binds them as ROS
parameters, read-only while it runs) and builds the backend; :data:`BACKENDS` maps the
``backend`` parameter's values to those modules.

Threading: the node calls every method from its executor thread. ``notify`` (given to
:meth:`Backend.start`) may be called from any thread, e.g. a serial reader thread that has
queued samples or lost the connection; the node then calls :meth:`Backend.poll` and
:meth:`Backend.health` soon after. A :class:`HostTimedBackend` calls it only from
:meth:`HostTimedBackend.tick`, in the node's thread.

Timing: a :class:`HostTimedBackend` (the simulation) produces a sample only when the node calls
:meth:`HostTimedBackend.tick`, once per sample period on the node's schedule; any other backend
samples on its own clock (the board streams) and calls ``notify`` when samples are queued.

Commands: a valve command is a voltage and the DAC code joint_pid quantised it to (the two fields
of a ValveCommand). :meth:`Backend.command` checks that they agree (:meth:`~spanmorph_ros.core.dac.Dac.check`,
the backend's DAC being the rig-wide ``dac`` section) and the backend applies exactly that code: the
serial backend sends it to the board, the sim backend hands it to the plant, which does not round it
again. The valve centre is ``dac.valve_centre``, quantised once to its code (the serial backend
sends the board's own centre count once the board has told it).

Safety: the node centres a valve whose commands went stale (a
:class:`~spanmorph_ros.core.freshness.Freshness` on the steady clock) and every valve on shutdown
(:meth:`Backend.centre`, then :meth:`Backend.close`); after each of its freshness checks it renews
the backend's feed lease (:meth:`Backend.keepalive`), so a rig with its own watchdog (the board) is
fed only while the node's check runs. A backend centres the valves itself on its own faults and
reports them through :meth:`Backend.health`. A rig that cannot be reached at all when the node
starts (a serial port that does not exist) makes :meth:`Backend.start` raise
:class:`BackendStartError`: the driver exits 1 with its one-line message; later losses are faults
of the running backend (reported, retried).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

from spanmorph_ros.core.dac import Dac, DacCodeError
from spanmorph_ros.core.plant.valve import InvalidCommand, check_command

__all__ = ["BACKENDS", "Backend", "BackendHealth", "BackendStartError", "Declare", "HostTimedBackend",
           "Level", "AdcSample", "UnknownValveError"]

T = TypeVar("T")

BACKENDS = {"sim": "spanmorph_ros.backends.sim", "serial": "spanmorph_ros.backends.serial"}
"""Values of the valve_driver's ``backend`` parameter -> module providing ``create``."""


class Level(enum.IntEnum):
    """Health levels, numbered as diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class BackendHealth:
    """A backend's state for the node's diagnostics: level, one-line message, key/values."""

    level: Level
    message: str
    values: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class AdcSample:
    """One sample of every ADC channel, in the device's units (counts, microseconds)."""

    seq: int
    """Device sample counter since start (the ROS message carries it modulo 2**32)."""
    time_us: int
    """Device clock at the sample [us], unwrapped (simulation: plant time)."""
    pot_counts: tuple[int, ...]
    """Potentiometer counts, index-aligned with :attr:`Backend.joints`."""
    pressure_counts: tuple[int, ...]
    """Pressure-transducer counts, index-aligned with :attr:`Backend.muscles`."""
    applied_v: tuple[float, ...]
    """Voltage output to each valve during the sample period (the DAC output of its code) [V]."""
    supply_pa: float | None = None
    """Absolute supply pressure the valves fed from during the period [Pa], where the backend knows it
    (the simulated rig; the board has no supply transducer)."""


class UnknownValveError(KeyError):
    """A command names a valve the backend does not drive."""

    def __init__(self, joint: str, joints: Sequence[str]) -> None:
        self.joint = joint
        super().__init__(f"no valve {joint!r}; this backend drives {', '.join(joints)}")

    def __str__(self) -> str:
        return str(self.args[0])


class BackendStartError(RuntimeError):
    """The rig cannot be reached when the backend starts (e.g. its serial port cannot be opened)."""


class Declare(Protocol):
    """Declares the parameters of config dataclass ``cls`` under ``prefix``; returns their values."""

    def __call__(self, cls: type[T], prefix: str) -> T:
        """See :class:`Declare`."""
        ...


class Backend(ABC):
    """The rig as the valve_driver sees it: one valve per joint, a stream of :class:`AdcSample`.

    Args:
        joints: valve (= joint) names, in sample order.
        muscles: pressure channel names ``<joint>_<A|B>``, in sample order.
        dac: the valves' DAC (the rig-wide ``dac`` section); its ``valve_centre`` is the centre.
        initial_v: the command each valve holds before the first one [V] (applied as its code).
    """

    def __init__(self, joints: Sequence[str], muscles: Sequence[str], dac: Dac,
                 initial_v: Sequence[float]) -> None:
        self.joints = tuple(joints)
        self.muscles = tuple(muscles)
        self.dac = dac
        self._index = {name: i for i, name in enumerate(self.joints)}
        self._held = [float(v) for v in initial_v]
        self._codes = [dac.code(v) for v in self._held]
        self.fault: str | None = None
        """A latched fault (see :meth:`_latch`), or None."""

    @property
    def held(self) -> tuple[float, ...]:
        """The command each valve holds now [V] (a ValveCommand's volts), in joint order."""
        return tuple(self._held)

    @property
    def held_codes(self) -> tuple[int, ...]:
        """The DAC code each valve holds now, in joint order."""
        return tuple(self._codes)

    @abstractmethod
    def start(self, notify: Callable[[], None]) -> None:
        """Begin operating; ``notify()`` (any thread) signals queued samples or a health change.

        Raises:
            BackendStartError: the rig cannot be reached at all (the message names it).
        """

    def command(self, joint: str, volts: float, code: int) -> None:
        """Hold DAC ``code`` on the valve of ``joint`` until the next command; ``volts`` [V] is its voltage.

        While a fault is latched (:attr:`fault`), valid commands are ignored: the valves stay centred.

        Raises:
            UnknownValveError: no such valve.
            InvalidCommand: ``volts`` is NaN, infinite or outside 0-10 V, ``code`` is outside the
                DAC's range, or the two disagree by more than half a DAC step; the valve keeps its
                last good command.
        """
        i = self._valve(joint)
        value = check_command(volts, joint)
        try:
            self.dac.check(value, code)
        except DacCodeError as exc:
            raise InvalidCommand(joint, value, str(exc)) from None
        if self.fault is None:
            self._held[i] = value
            self._codes[i] = code
            self._apply(i)

    def centre(self, joint: str | None = None) -> None:
        """Send the valve of ``joint`` (None: every valve) to its centre: ``dac.valve_centre``'s code."""
        volts, code = self.dac.params.valve_centre, self.dac.centre[1]
        for i in range(len(self.joints)) if joint is None else (self._valve(joint),):
            self._held[i] = volts
            self._codes[i] = code
            self._apply(i)

    def _latch(self, fault: str) -> None:
        """Latch ``fault``: centre every valve and ignore commands until the backend is rebuilt."""
        self.fault = fault
        self.centre()

    def _valve(self, joint: str) -> int:
        try:
            return self._index[joint]
        except KeyError:
            raise UnknownValveError(joint, self.joints) from None

    def _apply(self, index: int) -> None:  # noqa: B027 - optional hook
        """Hook: the held command of valve ``index`` changed (e.g. send it to the board)."""

    def keepalive(self, seconds: float) -> None:  # noqa: B027 - optional hook
        """Feed the rig's own watchdog for ``seconds`` [s] (a rig without one: nothing).

        The node calls it after each freshness check, which leaves every valve fresh or centred.
        """

    @abstractmethod
    def poll(self) -> list[AdcSample]:
        """The samples produced since the last call, oldest first."""

    @abstractmethod
    def health(self) -> BackendHealth:
        """The backend's current state (connection, faults, timing) for diagnostics."""

    @abstractmethod
    def close(self) -> None:
        """Release the rig (call :meth:`centre` first); no other call may follow."""


class HostTimedBackend(Backend):
    """A backend that samples only when asked: the node calls :meth:`tick` once per sample period."""

    period_ns: int
    """The sample period [ns], the simulated time one :meth:`tick` advances."""

    @abstractmethod
    def tick(self) -> None:
        """Advance one sample period with the held commands; its sample becomes available to poll()."""
