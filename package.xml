<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spanmorph_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 control software for a span-wise morphing wing rig driven by antagonistic pneumatic artificial muscles.</description>
  <maintainer email="rig@spanmorph.invalid">spanmorph developers</maintainer>
  <license>Apache-2.0</license>

  <!-- 7.1.4: the first Jazzy rclpy with rclpy.experimental.events_executor (spanmorph_ros/ros/runner.py) -->
  <depend version_gte="7.1.4">rclpy</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>rosgraph_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>spanmorph_msgs</depend>

  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the compiled plant (core/plant/compiled.py): calibration and long offline runs -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pip's mcap-ros2-support brings mcap, and mcap brings zstandard and lz4 (no rosdep keys of their own). -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python-control-pip</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
