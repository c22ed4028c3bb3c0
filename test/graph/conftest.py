"""Shared fixtures of the graph tests (real rclpy, real processes)."""

from __future__ import annotations

import pytest
import rclpy

from spanmorph_ros.ros import dds


@pytest.fixture()
def ros():
    """An rclpy context for one test."""
    dds.init()
    yield
    rclpy.try_shutdown()
