"""`spanmorph bringup --sim --record`: every node up, each the executable `ros2 run` would start, Ctrl-C
stops all of them within 5 s, no orphans; a node that exits stops the graph with exit 1."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix

from spanmorph_ros.graph import NodeSpec, rig_graph
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.recording.verify import verify


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _cmdline(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")[:-1]


def _read_until(proc: subprocess.Popen, pattern: str, timeout: float, lines: list[str]) -> bool:
    """Collect ``proc``'s output lines (in a thread) until one matches ``pattern``."""
    found = threading.Event()

    def pump() -> None:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if re.search(pattern, line):
                found.set()

    threading.Thread(target=pump, daemon=True).start()
    return found.wait(timeout)


def test_bringup_records_and_stops_every_child_on_ctrl_c(tmp_path):
    bag = tmp_path / "bag"
    # Started with SIGINT ignored, as a background job is: bringup must still stop on it.
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--record",
                             "--bag", str(bag)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    lines: list[str] = []
    pids: list[int] = []
    try:
        assert _read_until(proc, r"all nodes up", 40.0, lines), "\n".join(lines)
        up = {m.group(1): int(m.group(2)) for line in lines
              if (m := re.search(r"up: /(\w+) \(pid (\d+)\)", line))}
        pids = list(up.values())
        assert len(pids) == 8  # 7 rig nodes + recorder
        lib = Path(get_package_prefix("spanmorph_ros")) / "lib" / "spanmorph_ros"
        for spec in [*rig_graph(), NodeSpec("recorder", "recorder")]:  # each runs what `ros2 run` would
            assert str(lib / spec.module) in _cmdline(up[spec.name])[:2], (spec.name, _cmdline(up[spec.name]))
        assert any("ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in line for line in lines)
        wanted = ("/rig/raw", "/joints/state", "/valve/shoulder/command", "/wing/measured", "/span/command")
        deadline = time.monotonic() + 20.0  # the recorder subscribes as it discovers each topic
        while time.monotonic() < deadline and not all(any(f"recording {t} " in line for line in lines)
                                                       for t in wanted):
            time.sleep(0.05)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:  # let the graph run and the recorder write a few chunks
            time.sleep(0.1)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            pytest.fail("bringup still running 10 s after SIGINT:\n" + "\n".join(lines[-12:]))
        assert time.monotonic() - t0 <= 5.0, "\n".join(lines[-12:])
        assert code == 0
        assert not [p for p in pids if _alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in filter(_alive, pids):  # each node leads its own process group; leave none behind
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
    report = verify(bag)
    assert not report.problems, report.problems
    with Bag(bag) as recorded:
        topics = recorded.topics
    counts = {name: info.count for name, info in topics.items()}
    for topic in wanted:
        assert counts.get(topic, 0) > 50, (topic, sorted(counts.items()))
    assert topics["/span/command"].msgtype == "spanmorph_msgs/msg/SpanCommand"


def test_a_node_that_fails_to_start_fails_the_bringup_and_stops_the_rest():
    # Each value is in its range (bringup checks that before starting anything); together they break
    # the PID's own cross-field check, which only the node makes.
    out = subprocess.run([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim",
                          "--set", "joint_pid_shoulder:pid.u_min:=8", "--duration", "60"],
                         capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=30)
    assert out.returncode == 1, out.stdout + out.stderr
    assert re.search(r"pid\.u_min: must be below u_max", out.stderr), out.stderr  # the node's one-line reason
    # It may exit before or after the others are seen up: either way it is named once, with its code.
    named = r"(?:failed: /joint_pid_shoulder exited|exited: /joint_pid_shoulder) with code 2"
    exits = re.findall(named, out.stdout)
    assert len(exits) == 1, out.stdout
    assert "stopping the graph" in out.stdout + out.stderr


@pytest.mark.parametrize(("text", "line"), [
    ("/**:\n  ros__parameters:\n    geometry: {a1: 0.24\n  x: [\n",
     "{path}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ("joint_pid_shoulder:\n  ros__parameters:\n    pid: {kpp: 12.0}\n",
     "{path}: joint_pid_shoulder: pid.kpp: not a parameter of node joint_pid_shoulder; closest: pid.kp"),
], ids=["yaml-syntax", "key-typo"])
def test_a_bad_params_file_is_one_line_from_bringup_and_no_node_starts(tmp_path, text, line):
    """Once seven node tracebacks (a YAML error) or a rig silently on defaults (a typo)."""
    path = tmp_path / "gains.yaml"
    path.write_text(text)
    out = subprocess.run([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--params",
                          str(path)], capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=30)
    assert (out.returncode, out.stdout) == (2, "")
    assert out.stderr == "spanmorph bringup: error: " + line.replace("{path}", str(path)) + "\n"
