"""Shared fixtures of the graph tests (real rclpy, real processes), and the test process's transport.

The test process talks to the nodes over UDPv4 on loopback only, without Fast DDS shared memory
(:func:`udp_only_here`); the node processes it starts keep both transports of the product profile.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context

from spanmorph_ros.ros import dds

FASTDDS_NS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"


def udp_only_here() -> None:
    """Fix this process's Fast DDS participants to the UDPv4 transport of :data:`dds.LOOPBACK_PROFILE`.

    Why: the Jazzy suite died twice in CI, and twice here beside busy loops (once under gdb), of a SIGSEGV
    in ``SharedMemChannelResource::release`` (Fast DDS 2.14) while ``rcl_node_fini`` deleted this
    process's participant at the end of a test. Its shared-memory listener thread regenerates the
    shared port when a peer dies or hangs (the tests SIGKILL and SIGSTOP nodes), and that races the
    close. Each test deletes a participant here; a node process deletes its one at exit.

    How: Fast DDS reads its XML profiles once per process, at the first participant. A first
    participant made here on a copy of the profile without the SHM transport fixes the transports of
    every later one of this process, while the environment names the product profile again for the
    node processes the tests start. Nothing is done where :func:`dds.configure` would not apply the
    profile (another RMW, the user's own profile, a wider discovery range)."""
    env = dict(os.environ)
    if not dds.configure(env):
        return
    variables = [name for name in dds.PROFILES_ENVS if env.get(name)]  # the running Fast DDS reads these
    tree = ET.parse(dds.LOOPBACK_PROFILE)
    ns = {"d": FASTDDS_NS}
    descriptors = tree.getroot().find(".//d:transport_descriptors", ns)
    user = tree.getroot().find(".//d:userTransports", ns)
    assert descriptors is not None and user is not None, f"{dds.LOOPBACK_PROFILE}: no transports"
    shm = [d for d in descriptors if d.findtext("d:type", namespaces=ns) == "SHM"]
    ids = {d.findtext("d:transport_id", namespaces=ns) for d in shm}
    for descriptor in shm:
        descriptors.remove(descriptor)
    for used in [u for u in user if u.text in ids]:
        user.remove(used)
    path = Path(tempfile.gettempdir()) / f"spanmorph-test-udp-only-{os.getpid()}.xml"
    ET.register_namespace("", FASTDDS_NS)  # Fast DDS reads unprefixed tags only
    tree.write(path, xml_declaration=True, encoding="UTF-8")
    saved = {name: os.environ.get(name) for name in (*dds.PROFILES_ENVS, dds.DISCOVERY_ENV)}
    os.environ.update({name: str(path) for name in variables})
    os.environ[dds.DISCOVERY_ENV] = "SYSTEM_DEFAULT"  # rmw leaves the transports to the profile
    try:
        context = Context()
        rclpy.init(context=context)
        rclpy.create_node("spanmorph_test_udp_only", context=context).destroy_node()
        rclpy.shutdown(context=context)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        path.unlink()


udp_only_here()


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
