"""The rig graph for ``ros2 launch spanmorph_ros rig.launch.py``: the same nodes as ``spanmorph bringup``.

A thin adapter over ``spanmorph_ros.graph``: the arguments, the nodes and their parameters all come
from its description (``ros2 launch spanmorph_ros rig.launch.py --show-args`` lists each argument
with its description and choices), so the two front ends start the same nodes with the same
parameters (test/unit/test_launch_file.py compares them). Bringup's ``--sim-time``
is ``sim_time:=true`` here, and so on. Arguments taking several values are one space-separated,
shell-quoted string:

    ros2 launch spanmorph_ros rig.launch.py backend:=serial port:=/dev/ttyACM0 record:=true
    ros2 launch spanmorph_ros rig.launch.py params:='gains.yaml more.yaml' \\
        set:='span_command:profile.kind:=sine joint_pid_shoulder:pid.kp:=12.0'
    ros2 launch spanmorph_ros rig.launch.py lockstep:=true composed:=true   # one process

A node that fails while the graph runs (a bad parameter, a crash) stops every other node and
``ros2 launch`` exits 1, as bringup does; Ctrl-C stops the graph with exit 0, and so does a node
that stopped cleanly on a signal from outside launch (exit 0: it was told to stop).
"""

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from spanmorph_ros.graph.launch_adapter import launch_arguments, launch_nodes


def _nodes(context: LaunchContext) -> list[Node]:
    values = {a["name"]: LaunchConfiguration(a["name"]).perform(context) for a in launch_arguments()}
    return [Node(**kwargs) for kwargs in launch_nodes(values)]


def generate_launch_description() -> LaunchDescription:
    """The graph's launch arguments, then its nodes."""
    return LaunchDescription([*(DeclareLaunchArgument(**kwargs) for kwargs in launch_arguments()),
                              OpaqueFunction(function=_nodes)])
