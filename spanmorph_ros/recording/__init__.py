"""Recording, replay, inspection and recovery of rosbag2 bags (MCAP storage).

Pure-Python modules (no rclpy): :mod:`.errors`, :mod:`.distro`, :mod:`.typestore`, :mod:`.options`,
:mod:`.qos`, :mod:`.writer`, :mod:`.reader`, :mod:`.scan`, :mod:`.verify`, :mod:`.recover`,
:mod:`.schedule`, :mod:`.terminal`, :mod:`.guard` (what a replay may publish into a live graph).
ROS-facing modules: :mod:`.ros` (QoS and message-class adapters) and :mod:`.player`; the recorder
node itself is :mod:`spanmorph_ros.nodes.recorder`. See docs/recording.md.
"""
