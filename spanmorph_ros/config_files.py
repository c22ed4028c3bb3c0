"""Where the package's config files are: the installed share directory, else the repository's.

Needs no ROS at import (``ament_index_python`` is optional): the nodes, the CLI and the graph
description all find the default rig YAML and the CSV profiles here.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = "spanmorph_ros"
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
"""The repository's (or source tree's) config folder."""
DEFAULT_CONFIG = "rig_6bar_20_10.yaml"
"""File name of the default rig YAML (the 6 bar validation rig)."""

__all__ = ["CONFIG_DIR", "DEFAULT_CONFIG", "PACKAGE", "config_dir", "default_config"]


def config_dir() -> Path:
    """The package config folder: ``share/spanmorph_ros/config`` on a ROS install, else :data:`CONFIG_DIR`.

    The installed one counts only if it holds the default rig YAML; an ament index that cannot be
    read (no ``AMENT_PREFIX_PATH`` in a venv: ``OSError``/``LookupError``) means the repository's.
    """
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory(PACKAGE)) / "config"
        if (share / DEFAULT_CONFIG).is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return CONFIG_DIR


def default_config() -> Path:
    """The default rig YAML, in :func:`config_dir`."""
    return config_dir() / DEFAULT_CONFIG
