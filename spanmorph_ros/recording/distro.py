"""The ROS 2 distribution this process runs on (``jazzy``, ``kilted`` ...), without importing rclpy.

A ROS install (setup.bash, a colcon workspace on top of it) sets ``ROS_DISTRO``; that wins. The
PyPI wheels set nothing, so then the installed distributions tell: the meta-package
``ros-<distro>-rclpy`` names it (``ros-jazzy-rclpy``), else the major version of ``ros-rclpy``
(7.x is Jazzy, 9.x Kilted). Bags record the answer as ``ros_distro`` and the rosbags typestore
follows it.
"""

from __future__ import annotations

import functools
import os
import re
from importlib.metadata import PackageNotFoundError, distributions, version

__all__ = ["RCLPY_MAJOR", "ros_distro"]

RCLPY_MAJOR = {7: "jazzy", 9: "kilted"}
"""Major version of the ``ros-rclpy`` wheel -> distribution."""

_META = re.compile(r"ros-([a-z]+)-rclpy")


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


@functools.cache
def ros_distro() -> str:
    """``ROS_DISTRO`` if set, else the distribution of the installed rclpy wheels; "" if neither says.

    Cached: looking through the installed distributions takes about 50 ms.
    """
    env = os.environ.get("ROS_DISTRO", "").strip()
    if env:
        return env
    metas = {m[1] for d in distributions() if (m := _META.fullmatch(_canonical(d.metadata["Name"] or "")))}
    if len(metas) == 1:
        return metas.pop()
    try:
        major = int(version("ros-rclpy").split(".")[0])
    except (PackageNotFoundError, ValueError):
        return ""
    return RCLPY_MAJOR.get(major, "")
