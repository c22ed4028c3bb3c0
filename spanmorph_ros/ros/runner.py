"""The ``main()`` of every node, in the shape of ros2/examples' minimal publisher.

SIGINT and SIGTERM only set a flag; the executor is spun in short slices and the loop ends when
the flag is set. Nothing is ever raised from a signal handler into rclpy's native code, and the
ROS context is still alive afterwards, so a node's ``shutdown()`` hook can still publish (a joint
PID sends the 5 V centre, a recorder closes its bag) before the context goes down. A context shut
down from outside ends the spin with ``ExternalShutdownException``, which is a clean exit too.

Stopping is bounded: a node still running :data:`SHUTDOWN_GRACE` s after SIGINT/SIGTERM (stuck in a
callback or in teardown, in native code, say a DDS call that does not return) prints every
thread's Python stack to stderr and exits with code 1, inside the 5 s after which a supervisor
SIGKILLs it, and its log says where it hung. ``kill -USR1 PID`` prints the stacks at any time.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from spanmorph_ros.core.config import ConfigError

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"


SPIN_SLICE = 0.05
"""Longest time between two looks at the stop flag [s]: bounds the reaction to SIGINT/SIGTERM."""
SHUTDOWN_GRACE = 3.0
"""Longest time from the stop (signal, or the end of the spin) to the end of the process [s]."""


class _StopFlag:
    """Set by SIGINT/SIGTERM; read by the spin loop."""

    def __init__(self) -> None:
        self.set = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.set = True


class _StopDeadline:
    """Arms faulthandler's timer (stacks to stderr, then exit 1) when the stop begins.

    A signal reaches it through the signal wakeup fd, which CPython's C-level handler writes even
    while the main thread is blocked in native code and cannot run the Python handler.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._armed = False
        self._reader, writer = socket.socketpair()
        writer.setblocking(False)
        self._writer = writer  # kept open for the process' lifetime
        signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
        threading.Thread(target=self._watch, name="stop-deadline", daemon=True).start()

    def _watch(self) -> None:
        self._reader.recv(1)
        self.arm()

    def arm(self) -> None:
        """Start the :data:`SHUTDOWN_GRACE` countdown, once; it stays armed until the process ends."""
        with self._lock:
            if not self._armed:
                self._armed = True
                faulthandler.dump_traceback_later(SHUTDOWN_GRACE, exit=True)


def run(make_node: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, then call its ``shutdown()`` hook.

    A signal that arrives while the node is being built ends the run right after construction.

    The hook runs whether or not the context is still up, so it must not assume it can publish.
    Returns the exit code: 0, or 2 for invalid parameters, from the core's validation or rclpy's
    own type and range checks (printed as one line).

    Discovery defaults to loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
    environment sets another range explicitly.
    """
    os.environ.setdefault(DISCOVERY_ENV, "LOCALHOST")
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: where is it stuck?
    rclpy.init(args=list(sys.argv if args is None else args), signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    deadline = _StopDeadline()
    node: Node | None = None
    executor = SingleThreadedExecutor()
    code = 0
    try:
        node = make_node()
        executor.add_node(node)
        while not stop.set and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_SLICE)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, ParameterException) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        deadline.arm()  # already armed if a signal began the stop
        if node is not None:
            hook = getattr(node, "shutdown", None)
            if callable(hook):
                hook()
            node.destroy_node()
        executor.shutdown()  # before the context goes: a later Executor.__del__ would find it destroyed
        rclpy.try_shutdown()
    return code
