"""Test-wide settings: DDS stays on loopback, every test process gets its own ROS domain, and Fast
DDS shared memory that dead processes left behind is removed before and after the session.

The domain (unless ROS_DOMAIN_ID is set) is one of 1-100 that no other test session on this
machine holds: each session holds an exclusive lock on ``<tmp>/spanmorph-ros-domains/<id>.lock``
while it runs. ``1 + pid % 100`` alone let two sessions run side by side share a domain (1 in 100
per pair), and then a node of one feeds the other's subscribers.

A process that dies without destroying its DDS participant (the tests SIGKILL nodes on purpose:
a recorder's crash recovery, the supervisors' kill after the stop timeout) leaves its Fast DDS
shared-memory files in /dev/shm: its segment (``fastrtps_<id>``, 0.5 MiB, with its ``_el`` lock)
and the ports and port semaphores (``fastrtps_port<N>``, ``sem.fastrtps_port<N>_mutex``) that it
created. Fast DDS reuses port names by domain and participant index, so a later process of the
same domain may open a port whose state a dead process left half-written; the suite removes every
such file that no living process maps (``/proc/*/maps``) and that is older than
:data:`SHM_SETTLE` s, and prints how many it found.

Garbage collection: a full collection holds the GIL, and with it every node, driver and emulator
thread the tests run in this process. The objects alive once the tests are collected (modules,
test items: some 2.4e5) are frozen (:func:`gc.freeze`), so that a collection walks only what the
tests made since. Measured over a whole Jazzy run with a collection callback, the longest
collections during tests took 0.60, 0.47 and 0.44 s without the freeze, and 0.18, 0.11 and 0.11 s
with it.
"""

from __future__ import annotations

import fcntl
import gc
import os
import tempfile
import time
from pathlib import Path
from typing import IO

from hypothesis import settings

DOMAINS = range(1, 101)
"""ROS domains the sessions take (test_setpoint_cli adds 100 for an empty graph of its own)."""
_domain_lock: list[IO[str]] = []  # the open lock file of this session's domain, held to the end


def claim_domain() -> int:
    """The first domain of :data:`DOMAINS`, from ``pid % 100`` on, whose lock this session can take."""
    folder = Path(tempfile.gettempdir()) / "spanmorph-ros-domains"
    folder.mkdir(exist_ok=True)
    first = os.getpid() % len(DOMAINS)
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(first + k) % len(DOMAINS)]
        lock = (folder / f"{domain}.lock").open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        _domain_lock.append(lock)
        return domain
    raise RuntimeError(f"every ROS domain of {DOMAINS} is held by another test session")


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(claim_domain())

# Hypothesis' default 200 ms per-example deadline is a timing assertion: on a loaded machine an
# example of test_protocol took longer and failed. Time belongs in bench/, so the suite has none.
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")

SHM = Path("/dev/shm")
SHM_SETTLE = 5.0
"""Files younger than this [s] may belong to a process still starting: left alone."""
_found: dict[str, int] = {}


def _mapped() -> set[str]:
    """Every /dev/shm file some living process maps."""
    out: set[str] = set()
    for maps in Path("/proc").glob("[0-9]*/maps"):
        try:
            text = maps.read_text()
        except OSError:  # gone, or not ours to read
            continue
        out.update(line.split(None, 5)[5].replace(" (deleted)", "") for line in text.splitlines()
                   if "/dev/shm/" in line and len(line.split(None, 5)) == 6)
    return out


def clean_stale_shm() -> int:
    """Remove the Fast DDS shared-memory files of dead processes; how many were removed."""
    if not SHM.is_dir():
        return 0
    live = _mapped()
    now = time.time()
    removed = 0
    for path in [*SHM.glob("fastrtps_*"), *SHM.glob("sem.fastrtps_*")]:
        owner = str(path)[:-3] if path.name.endswith("_el") else str(path)  # a lock goes with its file
        try:
            if owner in live or now - path.stat().st_mtime < SHM_SETTLE:
                continue
            path.unlink()
            removed += 1
        except OSError:  # another process removed it, or it is not ours
            continue
    return removed


def pytest_sessionstart(session) -> None:
    _found["before the session"] = clean_stale_shm()


def pytest_collection_finish(session) -> None:
    gc.collect()
    gc.freeze()


def pytest_sessionfinish(session, exitstatus) -> None:
    _found["left by the session"] = clean_stale_shm()


def pytest_terminal_summary(terminalreporter) -> None:
    found = ", ".join(f"{n} {when}" for when, n in _found.items())
    terminalreporter.write_line(f"stale Fast DDS shared-memory files removed from /dev/shm: {found}")
