"""Test-wide settings: DDS stays on loopback, every test process gets its own ROS domain, and Fast
DDS shared memory that dead processes left behind is removed before and after the session.

A process that dies without destroying its DDS participant (the tests SIGKILL nodes on purpose:
a recorder's crash recovery, the supervisors' kill after the stop timeout) leaves its Fast DDS
shared-memory files in /dev/shm: its segment (``fastrtps_<id>``, 0.5 MiB, with its ``_el`` lock)
and the ports and port semaphores (``fastrtps_port<N>``, ``sem.fastrtps_port<N>_mutex``) that it
created. Fast DDS reuses port names by domain and participant index, so a later process of the
same domain may open a port whose state a dead process left half-written; the suite removes every
such file that no living process maps (``/proc/*/maps``) and that is older than
:data:`SHM_SETTLE` s, and prints how many it found.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from hypothesis import settings

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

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


def pytest_sessionfinish(session, exitstatus) -> None:
    _found["left by the session"] = clean_stale_shm()


def pytest_terminal_summary(terminalreporter) -> None:
    found = ", ".join(f"{n} {when}" for when, n in _found.items())
    terminalreporter.write_line(f"stale Fast DDS shared-memory files removed from /dev/shm: {found}")
