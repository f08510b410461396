"""Fixtures of the in-process node tests."""

from collections.abc import Iterator

import pytest
from ads_plc import EmulatedPlc, PlcTask, running_plc
from ros_harness import Ros


@pytest.fixture
def ros() -> Iterator[Ros]:
    """A fresh rclpy.Context with its executor; every node added to it is destroyed and the context shut down."""
    harness = Ros()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def plc() -> Iterator[EmulatedPlc]:
    """An emulated PLC on 127.0.0.1 (pyads' test server) whose task runs its cycles, as TwinCAT runs a PLC's."""
    with running_plc() as plc:
        task = PlcTask(plc.handler)
        task.start()
        try:
            yield plc
        finally:
            task.stop()
