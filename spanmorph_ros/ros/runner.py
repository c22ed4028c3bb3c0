"""The ``main()`` of every node, in the shape of ros2/examples' minimal publisher; :func:`run_nodes`
runs several nodes in one process on one executor, as ``rig_container`` runs the composed graph.

SIGINT and SIGTERM only set a flag; the executor is spun in short slices and the loop ends when
the flag is set. Nothing is ever raised from a signal handler into rclpy's native code, and the
ROS context is still alive afterwards, so a node's ``shutdown()`` hook can still publish (a joint
PID sends the 5 V centre, a recorder closes its bag) before the context goes down. A context shut
down from outside ends the spin with ``ExternalShutdownException``, which is a clean exit too.

Stopping has two parts:

* the node's own teardown, from SIGINT/SIGTERM (or the end of the spin) to the return of
  :func:`run`: the last spin slice, the ``shutdown()`` hook, ``destroy_node``, the executor's and
  rclpy's shutdown and the destruction of the ROS context (the DDS participant goes with it, here,
  not later in the interpreter's garbage collection). It is bounded: a node still in it after
  :data:`SHUTDOWN_GRACE` s (stuck in a callback or in teardown, in native code, say a DDS call that
  does not return) prints every thread's Python stack to stderr and exits with code 1, inside the
  5 s after which a supervisor SIGKILLs it, and its log says where it hung.
* the process' exit once :func:`run` has returned: the deadline is disarmed when the teardown is
  done, so the interpreter's and the DDS library's own exit (module teardown, exit handlers: about
  0.2 s here, 0.1 s of it Fast DDS' participant factory; ``bench/shutdown.py`` measures both parts)
  ends with :func:`run`'s code, 0 after a clean stop, however slow it is. The node does not bound
  it: a hung exit ends at the supervisor's SIGKILL (``spanmorph bringup`` 5 s after its SIGINT;
  ``ros2 launch`` escalates to SIGTERM, then SIGKILL) or, by hand, at a further SIGTERM, whose
  default action (terminate) is restored then. SIGINT stays ignored: a terminal's Ctrl-C under
  ``ros2 launch`` reaches a node twice (to the process group, then from launch).

The executor is rclpy's EventsExecutor (``rclpy.experimental``, C++), unless the node has a guard
condition (valve_driver with the serial backend) or asks for the SingleThreadedExecutor (the
recorder: raw subscriptions whose callbacks take the message info); Jazzy's EventsExecutor supports
neither. Its per-callback cost is what bounds the lockstep graph's speed: with the
SingleThreadedExecutor, which rebuilds its wait set in Python at every wake, the lockstep closed loop
ran at 1.55x real time on 2 cores, with the EventsExecutor at 4.5x to 5.7x on a quiet host
(``bench/lockstep.py``; README, Lockstep).

``kill -USR1 PID`` prints the stacks at any time; a fatal signal (SIGSEGV, SIGABRT) prints them before
the process dies.
"""

from __future__ import annotations

import faulthandler
import signal
import socket
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from types import FrameType

import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import get_default_context

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.graph.parameters import check_overrides
from spanmorph_ros.ros import dds

__all__ = ["SHUTDOWN_GRACE", "SPIN_SLICE", "executor_for", "raising_node", "run", "run_nodes"]

SPIN_SLICE = 0.05
"""Longest time between two looks at the stop flag [s]: bounds the reaction to SIGINT/SIGTERM."""
SHUTDOWN_GRACE = 3.0
"""Longest time from the stop (signal, or the end of the spin) to the end of the node's teardown [s]."""


class _StopFlag:
    """Set by SIGINT/SIGTERM; read by the spin loop."""

    def __init__(self) -> None:
        self.set = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.set = True


class _StopDeadline:
    """faulthandler's timer (stacks to stderr, then exit 1) over the node's teardown.

    Armed when the stop begins, at most once; disarmed for good when the teardown is done. A signal
    reaches it through the signal wakeup fd, which CPython's C-level handler writes even while the
    main thread is blocked in native code and cannot run the Python handler.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state = "idle"  # -> "armed" -> "done"
        self._reader, writer = socket.socketpair()
        writer.setblocking(False)
        self._writer = writer  # kept open for the process' lifetime
        signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
        threading.Thread(target=self._watch, name="stop-deadline", daemon=True).start()

    def _watch(self) -> None:
        self._reader.recv(1)
        self.arm()

    def arm(self) -> None:
        """Start the :data:`SHUTDOWN_GRACE` countdown, unless it was started or disarmed before."""
        with self._lock:
            if self._state == "idle":
                self._state = "armed"
                faulthandler.dump_traceback_later(SHUTDOWN_GRACE, exit=True)

    def disarm(self) -> None:
        """Stop the countdown for good: the teardown is done (a late wakeup cannot re-arm it)."""
        with self._lock:
            self._state = "done"
            faulthandler.cancel_dump_traceback_later()


def run(make_node: Callable[[], Node], args: Sequence[str] | None = None, events: bool = True) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, then call its ``shutdown()`` hook.

    ``events`` False: spin it on the SingleThreadedExecutor (:func:`executor_for`).

    A signal that arrives while the node is being built ends the run right after construction.

    The hook runs whether or not the context is still up, so it must not assume it can publish; if
    it raises, the rest of the teardown still runs, then the exception propagates. Returns the exit
    code: 0, 2 for invalid parameters, from the core's validation or rclpy's own type and range
    checks (printed as one line), 1 if a callback raised (printed with the node's name and the
    traceback). The stop deadline is disarmed on return (see the module docstring).

    Discovery and sockets stay on loopback unless the environment widens the range explicitly
    (:func:`spanmorph_ros.ros.dds.init`).
    """
    return run_nodes([make_node], args, events)


def run_nodes(makers: Sequence[Callable[[], Node]], args: Sequence[str] | None = None,
              events: bool = True) -> int:
    """:func:`run` for several nodes in one process, on one single-threaded executor (composition).

    The nodes are built in order. Invalid parameters in any of them end the run (code 2) with the
    ones already built torn down; any other error of a constructor propagates after that teardown.
    At the stop every node's ``shutdown()`` hook runs, last built first (a PID centres its valve
    before the driver stops), then the nodes are destroyed. A node whose callback raises stops the
    process: its name and the traceback are printed, every node is torn down, the code is 1.
    """
    faulthandler.enable(all_threads=True)  # a crash (SIGSEGV, SIGABRT...) in native code prints the stacks
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: where is it stuck?
    dds.init(args=list(sys.argv if args is None else args), signal_handler_options=SignalHandlerOptions.NO)
    context = get_default_context()
    stop = _StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    deadline = _StopDeadline()
    nodes: list[Node] = []
    executor: Executor | None = None
    code = 0
    try:
        for make in makers:
            nodes.append(make())
            check_overrides(nodes[-1])  # a key in its params files that no node declares is an error
        executor = executor_for(nodes, events)
        for node in nodes:
            executor.add_node(node)
        code = _spin(executor, stop, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, ParameterException) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        deadline.arm()  # already armed if a signal began the stop
        try:
            _teardown(nodes, executor, context)
        finally:
            deadline.disarm()
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return code


def _spin(executor: Executor, stop: _StopFlag, nodes: Sequence[Node]) -> int:
    """Spin until the stop flag is set or the context goes: 0; 1 (printed) if a callback raised."""
    try:
        while not stop.set and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_SLICE)
    except (KeyboardInterrupt, ExternalShutdownException):
        raise
    except Exception as exc:  # a callback raised: name its node; the caller stops them all
        print(f"error: node /{raising_node(exc, nodes)} raised {type(exc).__name__}: {exc}", file=sys.stderr)
        traceback.print_exception(exc, file=sys.stderr)
        return 1
    return 0


def raising_node(exc: BaseException, nodes: Sequence[Node]) -> str:
    """The name of the node of ``nodes`` whose method raised ``exc`` (the innermost on its traceback);
    ``"?"`` if no frame of the traceback belongs to one of them."""
    name = "?"
    tb = exc.__traceback__
    while tb is not None:
        owner = tb.tb_frame.f_locals.get("self")
        name = next((node.get_name() for node in nodes if node is owner), name)
        tb = tb.tb_next
    return name


def executor_for(nodes: Node | Sequence[Node], events: bool = True) -> Executor:
    """The EventsExecutor if ``events`` and no node has a guard condition, else SingleThreadedExecutor."""
    many = [nodes] if isinstance(nodes, Node) else nodes
    plain = events and all(next(node.guards, None) is None for node in many)
    return EventsExecutor() if plain else SingleThreadedExecutor()


def _teardown(nodes: Sequence[Node], executor: Executor | None, context: Context) -> None:
    """Each node's ``shutdown()`` hook (last built first), then the ROS entities, executor and context."""
    try:
        _shutdown_hooks(list(reversed(nodes)))
    finally:
        for node in nodes:
            node.destroy_node()
        if executor is not None:
            executor.shutdown()  # before the context goes: a later Executor.__del__ would find it destroyed
        rclpy.try_shutdown()
        context.destroy()  # rcl/rmw context fini, DDS participant: here, not in the interpreter's GC


def _shutdown_hooks(nodes: Sequence[Node]) -> None:
    """Call each node's ``shutdown()`` hook in order; every hook runs even if an earlier one raised."""
    if not nodes:
        return
    try:
        hook = getattr(nodes[0], "shutdown", None)
        if callable(hook):
            hook()
    finally:
        _shutdown_hooks(nodes[1:])
