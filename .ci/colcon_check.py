"""From a sourced colcon install space: find the package the way ``ros2 run`` / ``ros2 launch`` do,
then check that a closed loop started from there holds the span.

Run by ``.ci/colcon.sh`` after ``source install/setup.bash``. Checks, in order:

1. the ament index gives ``install/spanmorph_ros`` as the package prefix, and every node of the graph
   (and ``rig_container``, ``spanmorph``) is an executable ``lib/spanmorph_ros/<exe>`` there, as
   ``ros2 run`` resolves it;
2. ``share/spanmorph_ros`` holds the default rig config and the launch file, ``share/spanmorph_msgs``
   the interfaces (``ros2 interface show`` reads them there), and the code comes from the install space;
3. ``lib/spanmorph_ros/spanmorph bringup --sim --lockstep --record`` runs the closed loop (judged
   on sim time, the header stamps, so a busy machine does not change it), every node process
   runs an install-space executable, and both joints settle on the default 50 % hold within
   :data:`SETTLED_DEG` over the last :data:`SETTLE_WINDOW` s.

Exit 0 when all hold, 1 with the failed check otherwise.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory

PACKAGE = "spanmorph_ros"
RUN_SECONDS = 12.0
"""Length of the closed-loop run [sim s, lockstep]: the joints leave their start stops and settle in
about 3 s."""
SETTLE_WINDOW = 2.0
"""The final window whose joint errors are checked [s]."""
SETTLED_DEG = 2.0
"""Largest mean |target - measured| per joint in that window [deg] (the graph tests hold +-1 % span)."""


def fail(what: str) -> None:
    """Print the failed check and exit 1."""
    print(f"colcon check: FAILED: {what}", flush=True)
    sys.exit(1)


def check_layout(install: Path) -> Path:
    """Checks 1 and 2; returns the package prefix."""
    from spanmorph_ros import config_files, graph

    prefix = Path(get_package_prefix(PACKAGE))
    if prefix != install / PACKAGE:
        fail(f"ament index gives prefix {prefix}, not {install / PACKAGE}")
    exes = sorted({s.module for s in graph.rig_graph()} | {"recorder", "rig_container", "spanmorph"})
    for exe in exes:
        path = prefix / "lib" / PACKAGE / exe
        if not (path.is_file() and os.access(path, os.X_OK)):
            fail(f"no executable {path} (ros2 run {PACKAGE} {exe})")
    share = Path(get_package_share_directory(PACKAGE))
    for rel in ("config/rig_6bar_20_10.yaml", "launch/rig.launch.py", "package.xml"):
        if not (share / rel).is_file():
            fail(f"{share / rel} missing")
    if config_files.default_config() != share / "config" / "rig_6bar_20_10.yaml":
        fail(f"default config is {config_files.default_config()}, not the installed one")
    msgs = Path(get_package_share_directory("spanmorph_msgs")) / "msg" / "ValveCommand.msg"
    if not msgs.is_file():
        fail(f"{msgs} missing")
    import spanmorph_msgs

    for module in (graph, spanmorph_msgs):
        if install not in Path(module.__file__).resolve().parents:
            fail(f"{module.__name__} imported from {module.__file__}, not from {install}")
    print(f"colcon check: ament index: {prefix}; {len(exes)} executables; config, launch, interfaces found",
          flush=True)
    return prefix


def node_commands(parent: int) -> list[list[str]]:
    """The command lines of the processes whose parent is ``parent`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == parent:
                out.append((stat.parent / "cmdline").read_bytes().decode().split("\0")[:-1])
        except (OSError, IndexError, ValueError):
            continue
    return out


def check_closed_loop(prefix: Path) -> None:
    """Check 3."""
    with tempfile.TemporaryDirectory(prefix="colcon_check_") as tmp:
        run_closed_loop(prefix, Path(tmp) / "bag")


def run_closed_loop(prefix: Path, bag: Path) -> None:
    """Run ``spanmorph bringup --sim --record`` from the install space into ``bag``; check it."""
    from spanmorph_ros import graph
    from spanmorph_ros.recording.reader import Bag

    cmd = [str(prefix / "lib" / PACKAGE / "spanmorph"), "bringup", "--sim", "--lockstep", "--record",
           "--bag", str(bag), "--duration", str(RUN_SECONDS)]
    print("colcon check: " + " ".join(cmd), flush=True)
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        proc.wait(timeout=RUN_SECONDS / 2)
    except subprocess.TimeoutExpired:
        nodes = node_commands(proc.pid)
        outside = [c for c in nodes if not any(str(prefix) in arg for arg in c[:2])]
        if len(nodes) < len(graph.rig_graph()) or outside:
            os.killpg(proc.pid, 2)
            fail(f"bringup's nodes are not all install-space executables: {nodes}")
        print(f"colcon check: {len(nodes)} node processes, each {prefix}/lib/{PACKAGE}/<exe>", flush=True)
    try:
        code = proc.wait(timeout=RUN_SECONDS + 60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        fail("bringup did not stop")
    if code != 0:
        fail(f"bringup exited with code {code}")
    target: dict[str, list[tuple[int, float]]] = {}
    state: dict[str, list[tuple[int, float]]] = {}
    with Bag(bag) as b:
        for topic, _log_time, msg in b.decoded(["/joints/target", "/joints/state"]):
            into = target if topic == "/joints/target" else state
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec  # sim time
            for name, pos in zip(msg.name, msg.position, strict=True):
                into.setdefault(name, []).append((stamp, pos))
    t_end = max(t for series in state.values() for t, _ in series)
    window = t_end - round(SETTLE_WINDOW * 1e9)
    for joint in ("shoulder", "elbow"):
        goal = [p for t, p in target.get(joint, []) if t >= window]
        seen = [p for t, p in state.get(joint, []) if t >= window]
        if not goal or not seen:
            fail(f"{joint}: no target or state in the last {SETTLE_WINDOW} s of the bag")
        err = math.degrees(abs(sum(goal) / len(goal) - sum(seen) / len(seen)))
        print(f"colcon check: {joint}: target {math.degrees(goal[-1]):.2f} deg, "
              f"mean error {err:.2f} deg over the last {SETTLE_WINDOW:.0f} s", flush=True)
        if err > SETTLED_DEG:
            fail(f"{joint} did not settle: {err:.2f} deg > {SETTLED_DEG} deg")


def main() -> int:
    """Run the checks against the install space given as the only argument."""
    install = Path(sys.argv[1]).resolve()
    check_closed_loop(check_layout(install))
    print("colcon check: passed", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
