"""DDS on loopback: the sockets of running nodes (the profile of spanmorph_ros.ros.dds), and SROS2.

Each node is a real process started the way bringup starts it (Supervisor, node runner); its UDP
sockets are read from /proc/<pid>/net/udp(6) by the socket inodes of /proc/<pid>/fd.
"""

from __future__ import annotations

import ipaddress
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from harness import Probe
from spanmorph_msgs.msg import WingTarget

from spanmorph_ros.config_files import default_config
from spanmorph_ros.graph import NodeSpec, Supervisor
from spanmorph_ros.ros.topics import WING_TARGET


def udp_sockets(pid: int) -> list[tuple[str, int]]:
    """(local address, port) of every UDP socket process ``pid`` holds (IPv4 and IPv6)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    found = []
    for table, family in (("udp", socket.AF_INET), ("udp6", socket.AF_INET6)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] not in inodes:
                continue
            address, port = fields[1].split(":")
            raw = bytes.fromhex(address)
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))  # host-order words
            found.append((socket.inet_ntop(family, raw), int(port, 16)))
    return found


def shm_ports(pid: int) -> set[int]:
    """Fast DDS shared-memory ports process ``pid`` has mapped (its own and those it writes to)."""
    maps = Path(f"/proc/{pid}/maps").read_text()
    return {int(p) for p in re.findall(r"/dev/shm/fast(?:rtps|dds)_port(\d+)", maps)}  # Fast DDS 2.x, 3.x


@pytest.fixture()
def pipeline():
    """span_command -> avian_mapping, as two node processes, default (LOCALHOST) discovery."""
    supervisor = Supervisor({**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    try:
        for name in ("span_command", "avian_mapping"):
            supervisor.start(NodeSpec(name, name), default_config())
        yield {c.spec.name: c.proc.pid for c in supervisor.children}
    finally:
        assert set(supervisor.stop_all(timeout=10.0).values()) == {0}


def test_nodes_bind_udp_only_on_loopback_and_talk_over_shared_memory(ros, pipeline):
    probe = Probe("socket_probe", diagnostics=False, spin_timeout=0.05)
    targets: list[WingTarget] = []
    probe.subscribe(WingTarget, WING_TARGET, targets.append, 10)
    # /wing/target exists only once /span/command went from one node process to the other
    probe.spin_until(lambda: len(targets) >= 3, 30.0, what="3 /wing/target messages")
    assert targets[-1].span_pct == pytest.approx(50.0)
    sockets = {name: udp_sockets(pid) for name, pid in pipeline.items()}
    for name, bound in sockets.items():
        assert bound, f"{name} holds no UDP socket"
        outside = [s for s in bound if not ipaddress.ip_address(s[0]).is_loopback]
        assert not outside, f"{name} binds UDP sockets off loopback: {outside} (all: {bound})"
    # span_command writes /span/command into avian_mapping's shared-memory port, named by its UDP port
    avian_ports = {port for _address, port in sockets["avian_mapping"]}
    assert shm_ports(pipeline["span_command"]) & avian_ports, "span_command does not use shared memory"
    # the test process itself talks UDP only (conftest.udp_only_here), over loopback too
    assert shm_ports(os.getpid()) == set()
    mine = udp_sockets(os.getpid())
    assert mine and all(ipaddress.ip_address(address).is_loopback for address, _ in mine), mine
    probe.close()


def test_requesting_dds_security_stops_the_node_instead_of_running_unsecured(tmp_path):
    """The wheels' Fast DDS has no security plugins: a secured node must fail, never run in the clear."""
    enclave = tmp_path / "keystore" / "enclaves" / "spanmorph"
    enclave.mkdir(parents=True)
    for name in ("identity_ca.cert.pem", "cert.pem", "key.pem", "permissions_ca.cert.pem", "governance.p7s",
                 "permissions.p7s"):
        (enclave / name).write_text("")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_SECURITY_ENABLE": "true",
           "ROS_SECURITY_STRATEGY": "Enforce", "ROS_SECURITY_KEYSTORE": str(tmp_path / "keystore"),
           "ROS_SECURITY_ENCLAVE_OVERRIDE": "/spanmorph"}
    done = subprocess.run([sys.executable, "-m", "spanmorph_ros.nodes.span_command"], env=env,
                          capture_output=True, text=True, timeout=30, start_new_session=True)
    assert done.returncode != 0
    assert "This Fast DDS version doesn't have the security libraries" in done.stderr
