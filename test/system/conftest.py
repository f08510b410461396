"""Fixtures shared by the process-level tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor


@pytest.fixture(scope="module")
def probe() -> Iterator[tuple[rclpy.node.Node, SingleThreadedExecutor]]:
    """A node of the test itself in its own context, to look at the ROS graph."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("test_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
