"""Fixtures of the in-process node tests."""

from collections.abc import Iterator

import pytest
from ros_harness import Ros


@pytest.fixture
def ros() -> Iterator[Ros]:
    """A fresh rclpy.Context with its executor; every node added to it is destroyed and the context shut down."""
    harness = Ros()
    try:
        yield harness
    finally:
        harness.close()
