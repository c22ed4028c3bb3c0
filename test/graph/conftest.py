"""Shared fixtures of the graph tests (real rclpy, real processes)."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy

from spanmorph_ros.ros import dds


@pytest.fixture()
def ros():
    """An rclpy context for one test."""
    dds.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture()
def spawn(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen]]:
    """``spawn(cmd, name, **popen)``: a process in a group of its own, output to tmp/<name>.log;
    groups still running when the test ends are SIGKILLed."""
    procs: list[subprocess.Popen] = []

    def start(cmd: list[str], name: str, **kwargs) -> subprocess.Popen:
        with open(tmp_path / f"{name}.log", "w") as log:
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                          **kwargs))
        return procs[-1]

    yield start
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
