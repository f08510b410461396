"""Helpers of the in-process node tests: one rclpy.Context per test, nodes spun by a SingleThreadedExecutor."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import node_parameters
from flexgantry_ros.core.testbench import SIM_CLOCK, SWEEP_FILE, SuiteNode, Testbench, configuration_files, testbench
from flexgantry_ros.core.timeseries import set_stamp
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode
from flexgantry_ros.nodes.calibration import CalibrationNode
from flexgantry_ros.nodes.drive_emulator import DriveEmulatorNode
from flexgantry_ros.nodes.laser_interferometer import LaserInterferometerNode
from flexgantry_ros.nodes.recorder import RecorderNode
from flexgantry_ros.nodes.sim_clock import SimClock
from flexgantry_ros.nodes.trajectory_generator import TrajectoryGeneratorNode

CONFIG = Path(__file__).resolve().parents[2] / "config"


class Ros:
    """One context, one executor and the nodes of a test; ``close`` destroys them all."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Node] = []
        self._probe: Node | None = None
        self._clock_pub: Any = None

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node: Node) -> None:
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    @property
    def probe(self) -> Node:
        """A plain node of the test itself, for its publishers and subscriptions."""
        if self._probe is None:
            self._probe = self.add(rclpy.create_node("test_probe", context=self.context))
        return self._probe

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0, what: str = "condition") -> None:
        """Spin until ``condition()`` holds; fail the test after ``timeout`` s of wall time."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def set_clock(self, t_ns: int) -> None:
        """Publish ``t_ns`` on /clock, as the sim_clock does."""
        if self._clock_pub is None:
            self._clock_pub = self.probe.create_publisher(ClockMsg, "/clock", qos.CLOCK)
        msg = ClockMsg()
        set_stamp(msg.clock, t_ns)
        self._clock_pub.publish(msg)

    def wait_for_clock_subscribers(self, count: int, timeout: float = 10.0) -> None:
        self.set_clock(0)
        self.spin_until(lambda: self._clock_pub.get_subscription_count() >= count, timeout, "/clock subscribers")

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)



def overrides(**values: Any) -> list[Parameter]:
    """parameter_overrides from keyword arguments (dots in names written as '__')."""
    return [Parameter(name.replace("__", "."), value=value) for name, value in values.items()]


def level_of(status: Any) -> int:
    """DiagnosticStatus.level as an int (rclpy gives it as one byte)."""
    level = status.level
    return int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)


#: The node class of every executable of the testbench.
NODE_CLASSES: dict[str, type[GantryNode]] = {
    "trajectory_generator": TrajectoryGeneratorNode, "laser_interferometer": LaserInterferometerNode,
    "calibration": CalibrationNode, "drive_emulator": DriveEmulatorNode, "sim_clock": SimClock,
    "recorder": RecorderNode,
}


def config_testbench(configuration: str = "1a", *, sweep: bool = False, **options: Any) -> Testbench:
    """The testbench of ``configuration`` with the source tree's params files (`testbench`'s ``options``)."""
    design, truth = configuration_files(CONFIG, configuration)
    return testbench(design, truth, configuration, sweep_file=CONFIG / SWEEP_FILE if sweep else None, **options)


def suite_parameters(node: SuiteNode, **extra: Any) -> list[Parameter]:
    """parameter_overrides of a node of the testbench: the values of its params files in order (as its
    ``--params-file`` arguments give them), the parameters set on top, then ``extra`` (dots written as '__')."""
    values = {**node_parameters(load_params_files(node.params_files), node.fqn), **node.overrides,
              **{name.replace("__", "."): value for name, value in extra.items()}}
    return [Parameter(name, value=value) for name, value in values.items()]


def build(ros: Ros, node: SuiteNode, **extra: Any) -> GantryNode:
    """The node of the testbench in ``ros``'s context, as the runner starts it (plus ``extra`` parameters)."""
    return ros.add(NODE_CLASSES[node.executable](context=ros.context, namespace=node.namespace,
                                                 parameter_overrides=suite_parameters(node, **extra)))


def start_suite(ros: Ros, bench: Testbench, extra: Mapping[str, Mapping[str, Any]] | None = None,
                without: Sequence[str] = (SIM_CLOCK.label,)) -> dict[str, GantryNode]:
    """Every node of ``bench`` but those labelled ``without`` (default: the clock), by label; ``extra`` gives further
    parameters by label."""
    return {node.label: build(ros, node, **(extra or {}).get(node.label, {}))
            for node in bench.nodes if node.label not in without}


def wait_for_graph(ros: Ros, bench: Testbench, without: Sequence[str] = (SIM_CLOCK.label,)) -> None:
    """Spin until every endpoint of the testbench's graph (but those of the nodes ``without``) is discovered."""
    expected = bench.graph(without=without)
    ros.spin_until(lambda: all(ros.probe.count_publishers(t) >= p and ros.probe.count_subscribers(t) >= s
                               for t, (p, s) in expected.items()), what="the suite's graph")
