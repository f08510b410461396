"""Issue 10, a Jazzy user's finding: the runner refused to run while the ros2 daemon was up on its domain, and would
have refused with a ``ros2 topic echo`` open. Tools that only look (subscribers) are welcome; a node that publishes
on the testbench's topics is a second testbench, and the run refuses to start (or stops, test_faults_integrity)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_system_default
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, Header
from suite_processes import short_design

from flexgantry_ros.bringup.experiment import RunOptions, run, suite_of
from flexgantry_ros.core import interfaces
from flexgantry_ros.nodes import qos

CONFIG = Path(__file__).resolve().parents[2] / "config"

#: The message type of every topic of the testbench, as ``ros2 topic echo`` finds it.
TYPES: dict[str, Any] = {
    interfaces.SETPOINT_TOPIC: JointState, interfaces.PHASE_TOPIC: DiagnosticArray,
    interfaces.YAW_TOPIC: Vector3Stamped, interfaces.PIVOT_DISTANCE_TOPIC: Float64,
    interfaces.RESULT_TOPIC: DiagnosticArray, interfaces.CORRECTION_TABLE_TOPIC: Float64MultiArray,
    interfaces.DIAGNOSTICS_TOPIC: DiagnosticArray, interfaces.PROGRESS_TOPIC: Header, interfaces.CLOCK_TOPIC: Clock,
    **{t: JointState for t in (*interfaces.JOINT_STATE_TOPICS.values(), *interfaces.GROUND_TRUTH_TOPICS.values())},
}


def _options(tmp: Path, rate: float = 0.0) -> RunOptions:
    tmp.mkdir(parents=True, exist_ok=True)
    return RunOptions(design=short_design(tmp / "short.yaml"), truth=CONFIG / "1a_truth.yaml", configuration="short",
                      seed=5, output_dir=tmp / "out", timeout=120.0, progress=False, rate=rate)


def _run_while_spinning(opts: RunOptions, executor: SingleThreadedExecutor) -> Any:
    """``run(opts)`` in a thread while this one spins ``executor``; the outcome, or the exception raised."""
    outcome: list[Any] = []
    thread = threading.Thread(target=lambda: outcome.append(_outcome(opts)), daemon=True)
    thread.start()
    while thread.is_alive():
        executor.spin_once(timeout_sec=0.05)
    return outcome[0]


def _outcome(opts: RunOptions) -> Any:
    try:
        return run(opts)
    except RuntimeError as exc:
        return exc


def test_the_ros2_daemon_and_topic_echo_on_the_domain_do_not_stop_a_run(
        probe: tuple[rclpy.node.Node, SingleThreadedExecutor], tmp_path: Path) -> None:
    node, executor = probe
    opts = _options(tmp_path)
    # A node named as Jazzy's daemon is, subscribed (as ros2 topic echo with its default QoS) to every topic.
    looker = rclpy.create_node("_ros2cli_daemon_0_test", context=node.context)
    received: dict[str, int] = {}

    def count(topic: str) -> Any:
        return lambda msg: received.update({topic: received.get(topic, 0) + 1})

    for topic in suite_of(opts).topics():
        looker.create_subscription(TYPES[topic], topic, count(topic), qos_profile_system_default)
    executor.add_node(looker)
    try:
        outcome = _run_while_spinning(opts, executor)
    finally:
        executor.remove_node(looker)
        looker.destroy_node()
    assert not isinstance(outcome, Exception), outcome
    assert outcome.result["status"] == "complete"
    # It did look: it received the suite's messages (which streams it caught depends on when discovery matched it
    # with each writer; on a loaded machine the laser's whole output went by before, once in a full run).
    assert sum(n for topic, n in received.items() if topic != "/clock") > 0, received


@pytest.mark.fault("foreign")
def test_a_publisher_on_the_testbench_s_topics_before_the_run_makes_it_refuse_naming_it(
        probe: tuple[rclpy.node.Node, SingleThreadedExecutor], tmp_path: Path) -> None:
    node, executor = probe
    # At real time: the run lasts long enough for the runner's look once a second, however late discovery is.
    opts = _options(tmp_path, rate=1.0)
    intruder = node.create_publisher(Vector3Stamped, interfaces.YAW_TOPIC, qos.SENSOR_STREAM)
    try:
        outcome = _run_while_spinning(opts, executor)
    finally:
        node.destroy_publisher(intruder)
    assert isinstance(outcome, RuntimeError)
    # Refused at the start, or, when discovery brings the intruder to the runner's new participant only after its
    # first look, stopped at its next look (once a second): either way named, and no result.
    assert (f"is in use: /test_probe on {interfaces.YAW_TOPIC}" in str(outcome)
            or f"publishes on the suite's topics: /test_probe on {interfaces.YAW_TOPIC}" in str(outcome)), outcome
    assert not list((opts.output_dir / "results").glob("*.yaml"))
