"""ament_python package for the span-wise morphing wing rig.

Python dependencies are declared in package.xml (rosdep keys), not in install_requires, so that
`colcon build` on a ROS install never pulls pip packages over apt ones. The venv bootstrap
(Makefile) installs the pinned set from requirements/.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spanmorph_ros"

NODES = [
    "span_command",
    "avian_mapping",
    "inverse_kinematics",
    "joint_pid",
    "potentiometer_publisher",
    "recorder",
    "rig_container",
    "valve_driver",
]
"""Console scripts: each node's executable has the name of its module under spanmorph_ros.nodes."""

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    package_data={f"{PACKAGE}.ros": ["fastdds_loopback.xml"]},  # next to ros/dds.py, which applies it
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/avian_profiles", glob("config/avian_profiles/*.csv")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="spanmorph developers",
    maintainer_email="rig@spanmorph.invalid",
    description="ROS 2 control software for a span-wise morphing wing rig",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{name} = {PACKAGE}.nodes.{name}:main" for name in NODES]
        + [f"spanmorph = {PACKAGE}.cli:main"],
    },
)
