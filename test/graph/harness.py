"""Helpers shared by the graph tests: bounded waits, the test's node (:class:`Probe`), process stops.

:class:`Probe` is the test's side of a ROS graph: one node on its own SingleThreadedExecutor, with
the in-process nodes under test if any, recording what it subscribes to with receive times
(``time.monotonic()`` [s]) and every /diagnostics status (:class:`Status`). Every wait is bounded
and fails the test with what it waited for. :class:`HeldUp` measures how long processes waited,
runnable, for a CPU (and how long this process spent collecting garbage), so that a fail-safe
deadline is judged net of a loaded machine's hold-up.
Benches the tests share a procedure with are loaded by :func:`bench_module`.
"""

from __future__ import annotations

import gc
import importlib.util
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from spanmorph_ros.ros.convert import stamp_ns

BENCH = Path(__file__).resolve().parents[2] / "bench"


def spin_until(spin_once: Callable[[], None], done: Callable[[], bool], timeout: float,
               feed: Callable[[], None] | None = None, period: float = 0.01, what: str = "condition") -> None:
    """Call ``spin_once`` until ``done()``, and ``feed()`` every ``period`` s meanwhile.

    Fails the test if ``done()`` is not reached within ``timeout`` s, naming ``what`` it waited for.
    """
    deadline = time.monotonic() + timeout
    next_feed = 0.0
    while not done():
        now = time.monotonic()
        assert now < deadline, f"{what} not reached in time ({timeout:g} s)"
        if feed is not None and now >= next_feed:
            feed()
            next_feed = now + period
        spin_once()


def wait_matched(publishers: Iterable[Any], count: int = 1, timeout: float = 15.0,
                 spin_once: Callable[[], None] = lambda: time.sleep(0.01), what: str = "subscribers") -> None:
    """Wait until every one of ``publishers`` has ``count`` or more matched subscriptions."""
    pubs = list(publishers)
    spin_until(spin_once, lambda: all(p.get_subscription_count() >= count for p in pubs), timeout,
               what=f"{what} ({count} on each of {', '.join(p.topic_name for p in pubs)})")


@dataclass(frozen=True)
class Status:
    """One /diagnostics status as the probe received it."""

    rx: float  # receive time [s, time.monotonic()]
    stamp: int  # the DiagnosticArray's header stamp [ns]
    name: str
    level: int
    message: str
    values: dict[str, str]


class Probe:
    """The test's node and executor (with ``nodes``, in-process nodes under test, on the same one)."""

    def __init__(self, name: str, *nodes: Node, diagnostics: bool = True,
                 spin_timeout: float = 0.005) -> None:
        self.node = Node(name)
        self.spin_timeout = spin_timeout  # [s] one spin waits at most this long for work
        self.executor = SingleThreadedExecutor()
        for n in (self.node, *nodes):
            self.executor.add_node(n)
        self.nodes = nodes
        self.statuses: list[Status] = []
        self.publishers: list[Any] = []
        self.diagnostics: Any = None
        """The /diagnostics subscription (None without ``diagnostics``), for :meth:`wait_matched`."""
        if diagnostics:
            self.watch_diagnostics()

    def watch_diagnostics(self, depth: int = 100) -> Any:
        """Record /diagnostics into :attr:`statuses` (done at once unless ``diagnostics=False``); the
        subscription. The executor takes ready subscriptions in creation order: a subclass that
        needs, say, a command recorded before the status reporting it creates that one first."""
        self.diagnostics = self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                                         self._on_diagnostics, depth)
        return self.diagnostics

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        rx, stamp = time.monotonic(), stamp_ns(msg.header.stamp)
        self.statuses += [Status(rx, stamp, s.name, s.level[0], s.message,
                                 {kv.key: kv.value for kv in s.values}) for s in msg.status]

    def subscribe(self, kind: type, topic: str, callback: Callable[[Any], None], depth: int = 100) -> Any:
        """A subscription of the probe's node."""
        return self.node.create_subscription(kind, topic, callback, depth)

    def record(self, kind: type, topic: str, depth: int = 100) -> list[tuple[float, Any]]:
        """Every ``topic`` message, as (receive time [s], message)."""
        got: list[tuple[float, Any]] = []
        self.subscribe(kind, topic, lambda m: got.append((time.monotonic(), m)), depth)
        return got

    def publisher(self, kind: type, topic: str, depth: int = 10) -> Any:
        """A publisher of the probe's node; :meth:`wait_matched` waits for its subscribers."""
        pub = self.node.create_publisher(kind, topic, depth)
        self.publishers.append(pub)
        return pub

    def spin_once(self) -> None:
        """One executor spin (idle at most ``spin_timeout``)."""
        self.executor.spin_once(timeout_sec=self.spin_timeout)

    def spin_until(self, done: Callable[[], bool], timeout: float = 20.0,
                   feed: Callable[[], None] | None = None, period: float = 0.01,
                   what: str = "condition") -> None:
        """Spin until ``done()``, calling ``feed()`` every ``period`` s; fails after ``timeout`` s."""
        spin_until(self.spin_once, done, timeout, feed, period, what)

    def poll(self, done: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``done()`` or ``timeout`` s have passed; whether ``done()``."""
        end = time.monotonic() + timeout
        while not done() and time.monotonic() < end:
            self.spin_once()
        return done()

    def spin_for(self, seconds: float, feed: Callable[[], None] | None = None, period: float = 0.01) -> None:
        """Spin for ``seconds``, calling ``feed()`` every ``period`` s."""
        end = time.monotonic() + seconds
        spin_until(self.spin_once, lambda: time.monotonic() >= end, seconds + 1.0, feed, period)

    def wait_matched(self, publishers: Iterable[Any] | None = None, count: int = 1, timeout: float = 20.0,
                     subscriptions: Iterable[Any] = (), what: str = "subscribers") -> None:
        """Spin until each of ``publishers`` (default: the probe's) has ``count`` matched subscriptions
        and each of ``subscriptions`` a matched publisher."""
        pubs = list(self.publishers if publishers is None else publishers)
        subs = list(subscriptions)
        spin_until(self.spin_once, lambda: all(p.get_subscription_count() >= count for p in pubs)
                   and all(s.get_publisher_count() >= 1 for s in subs), timeout,
                   what=f"{what} ({count} on each of {', '.join(p.topic_name for p in pubs)}, "
                        f"a publisher on each of {', '.join(s.topic_name for s in subs)})")

    def reported(self, name: str, since: float = -math.inf, level: int | None = None,
                 where: Callable[[Status], bool] | None = None, prefix: bool = False) -> list[Status]:
        """The statuses named ``name`` (with ``prefix``: starting with it) received after ``since``
        [s, monotonic], of ``level`` if given, for which ``where`` holds if given; oldest first."""
        return [s for s in self.statuses
                if (s.name.startswith(name) if prefix else s.name == name) and s.rx > since
                and (level is None or s.level == level) and (where is None or where(s))]

    def latest(self, name: str) -> Status | None:
        """The newest status named ``name``, None before the first (O(1) for a recent one: for polls)."""
        return next((s for s in reversed(self.statuses) if s.name == name), None)

    def wait_reported(self, name: str, since: float = -math.inf, level: int | None = None,
                      where: Callable[[Status], bool] | None = None, prefix: bool = False,
                      timeout: float = 20.0) -> Status:
        """As :meth:`reported`, spinning until there is one: the first."""
        self.spin_until(lambda: bool(self.reported(name, since, level, where, prefix)), timeout,
                        what=f"a status {name!r}{' (prefix)' if prefix else ''}, level {level}, "
                             f"after {since:g}")
        return self.reported(name, since, level, where, prefix)[0]

    def close(self) -> None:
        """Stop the executor and destroy the probe's node (the nodes under test are the caller's).

        Every node leaves the executor before it is shut down and the node destroyed: a node destroyed
        while an executor still holds it can crash rcl (ros2/rclpy#260 and #663 are that class of
        bug). The segfaults seen in this ``destroy_node`` were another bug, in Fast DDS' shared
        memory: see ``udp_only_here`` in conftest.py."""
        for node in (self.node, *self.nodes):
            self.executor.remove_node(node)
        self.executor.shutdown()
        self.node.destroy_node()


def run_delay(pid: int | None = None) -> float:
    """Time [s] a thread has waited, runnable, for a CPU: the calling thread's, or that of the main
    thread of process ``pid`` (Linux schedstat, its second field). 0.0 where the kernel does not say."""
    path = Path("/proc/thread-self/schedstat" if pid is None else f"/proc/{pid}/schedstat")
    try:
        return int(path.read_text().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return 0.0


_collecting = [0.0, 0.0]  # [CPU time of the collections so far, thread_time at the running one's start] [s]


def _time_collection(phase: str, info: dict[str, int]) -> None:
    """A :data:`gc.callbacks` entry: adds the CPU time of each collection to ``_collecting[0]``."""
    if phase == "start":
        _collecting[1] = time.thread_time()
    else:
        _collecting[0] += time.thread_time() - _collecting[1]


gc.callbacks.append(_time_collection)


def gc_time() -> float:
    """CPU time [s] this process has spent collecting garbage since the harness was imported.

    A collection holds the GIL, so it stops the executor of the in-process nodes as a wait for a
    CPU would (up to 0.18 s in a run of the suite, see conftest.py). Counted as CPU time: the part
    of a collection spent waiting for a CPU is in :func:`run_delay` already."""
    return _collecting[0]


class HeldUp:
    """The time [s] the machine held up the nodes under test since it was made (or since a
    :meth:`now` reading): waits for a CPU, and this process's garbage collections.

    The run-queue wait of this thread (the executor of the in-process nodes), the CPU time of this
    process's garbage collections (:func:`gc_time`), and the run-queue wait of the main thread of
    each of ``pids`` (the executors of node processes); a process that has ended keeps the wait last
    read. A deadline is judged as its bound plus this: about 0 on a quiet machine; beside busy loops,
    the time a node could not run at all (measured beside two busy loops: 0.66 s of every second for
    a thread that wants a whole CPU)."""

    def __init__(self, *pids: int) -> None:
        self.pids = pids
        self._last = [0.0] * (2 + len(pids))
        self._start = self.now()

    def now(self) -> list[float]:
        """The hold-ups [s] so far: this thread's run-queue wait, this process's collections, and the
        run-queue wait of each process watched."""
        read = [run_delay(), gc_time(), *(run_delay(pid) for pid in self.pids)]
        self._last = [max(r, last) for r, last in zip(read, self._last, strict=True)]
        return self._last

    def since(self, start: list[float]) -> float:
        """The wait [s] added since the reading ``start``."""
        return sum(b - a for a, b in zip(start, self.now(), strict=True))

    def __call__(self) -> float:
        """The wait [s] added since this was made."""
        return self.since(self._start)


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, grace: float = 15.0, group: bool = False
         ) -> int | None:
    """Send ``sig`` (to its process group with ``group``) and wait ``grace`` s, then SIGKILL; its exit
    code, None if it had to be killed. Nothing is sent to a process that has ended."""
    if proc.poll() is not None:
        return proc.returncode
    os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
    try:
        return proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL) if group else proc.kill()
        proc.wait()
        return None


def bench_module(name: str) -> ModuleType:
    """The bench script bench/<name>.py as the module ``bench_<name>`` (bench/ stays off sys.path: its
    serial.py would shadow pyserial)."""
    key = f"bench_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, BENCH / f"{name}.py")
        assert spec is not None and spec.loader is not None, f"no bench/{name}.py"
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module  # before it runs: its dataclasses look their module up
        spec.loader.exec_module(module)
    return sys.modules[key]
