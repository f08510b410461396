"""The runner's own node (``experiment_runner``): it watches a run of the suite started as separate processes.

`flexgantry_ros.bringup.experiment.run` starts the suite's processes and uses `RunWatcher` to claim a free ROS
domain (no foreign publishers on the suite's topics), wait until the graph is discovered, start the clock, follow
the phase events and the nodes' progress, and take the calibration's result.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import InvalidStamp, stamp_from_parts
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import PROFILES_ENV


class RunWatcher:
    """The runner's in-process rclpy node ``experiment_runner``: follows the phase events and waits for the result.

    Subscribes to /trajectory_generator/phase, /calibration/result, /sim_progress and /clock; calls
    /sim_clock/start. Built in its own context on the run's ROS domain (``env["ROS_DOMAIN_ID"]``).
    """

    def __init__(self, env: dict[str, str]) -> None:
        # Fast DDS reads these when rclpy.init creates the participant.
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", PROFILES_ENV):
            if key in env:
                os.environ[key] = env[key]
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("experiment_runner", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.phase: Any = None
        self.result: dict[str, Any] | None = None
        self.progress: dict[str, int] = {}
        """Newest progress report (ns) of every node, by name."""
        self.last_progress = time.monotonic()
        """When any node last reported progress (monotonic s)."""
        self.node.create_subscription(DiagnosticArray, "/trajectory_generator/phase", self._on_phase, qos.EVENTS)
        self.node.create_subscription(DiagnosticArray, "/calibration/result", self._on_result, qos.LATCHED)
        self.node.create_subscription(Header, "/sim_progress", self._on_progress, qos.PROGRESS)
        self.first_step_at: float | None = None
        """When the first /clock after the start time came (monotonic s), None before."""
        self.node.create_subscription(ClockMsg, "/clock", self._on_clock, qos.CLOCK)

    def publishers_of(self, topics: Sequence[str]) -> dict[str, list[str]]:
        """Nodes that publish on each of ``topics`` (fully qualified names; topics without any left out)."""
        out = {}
        for topic in topics:
            # A writer seen before its participant's node names (discovery of a process that comes back) has no
            # name yet: it cannot be told apart, and is taken for what the names show once they come.
            names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                            for i in self.node.get_publishers_info_by_topic(topic)
                            if i.node_name != qos.UNKNOWN_NODE_NAME})
            if names:
                out[topic] = names
        return out

    def foreign_publishers(self, settle: float, topics: Sequence[str],
                           allowed: Sequence[str] = ()) -> dict[str, list[str]]:
        """Nodes other than ``allowed`` that publish on ``topics`` (after ``settle`` s of discovery).

        Only publishers count: a Jazzy user's ros2 daemon and ``ros2 topic echo`` only look.
        """
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline:
            self.spin_once(0.05)
        found = self.publishers_of(topics)
        return {t: [n for n in names if n not in allowed] for t, names in found.items()
                if any(n not in allowed for n in names)}

    def _on_clock(self, msg: Any) -> None:
        if self.first_step_at is None and (msg.clock.sec or msg.clock.nanosec):
            self.first_step_at = time.monotonic()

    def _on_progress(self, msg: Any) -> None:
        try:
            stamp = stamp_from_parts(msg.stamp.sec, msg.stamp.nanosec)
        except InvalidStamp:
            return
        if stamp > self.progress.get(msg.frame_id, -1):
            self.progress[msg.frame_id] = stamp
            self.last_progress = time.monotonic()

    def slowest(self) -> str:
        """The nodes whose progress is the lowest, and where it is."""
        if not self.progress:
            return "no node has reported progress"
        low = min(self.progress.values())
        return f"{', '.join(sorted(n for n, t in self.progress.items() if t == low))} at {low / 1e9:.3f} s"

    def graph_missing(self, expected: dict[str, tuple[int, int]]) -> list[str]:
        """Topics whose publishers or subscribers are not all discovered yet."""
        missing = []
        for topic, (pubs, subs) in expected.items():
            have = (self.node.count_publishers(topic), self.node.count_subscribers(topic))
            if have[0] < pubs or have[1] < subs:
                missing.append(f"{topic} ({have[0]}/{pubs} publishers, {have[1]}/{subs} subscribers)")
        return missing

    def start_clock(self, timeout: float) -> None:
        """Call the sim_clock's ~/start service."""
        client = self.node.create_client(Trigger, "/sim_clock/start")
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError("the sim_clock's start service did not appear")
        future = client.call_async(Trigger.Request())
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or not future.result().success:
            raise RuntimeError("the sim_clock did not start")

    def _on_phase(self, msg: Any) -> None:
        for status in msg.status:
            self.phase = PhaseEvent.from_fields({kv.key: kv.value for kv in status.values})

    def _on_result(self, msg: Any) -> None:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        values["_level"] = int.from_bytes(msg.status[0].level, "little") if isinstance(msg.status[0].level, bytes) \
            else int(msg.status[0].level)
        values["_message"] = msg.status[0].message
        self.result = values

    def wait_for_last_phase(self, timeout: float) -> None:
        """Take phase events until the schedule's last one is in, or ``timeout`` s of wall time have passed."""
        deadline = time.monotonic() + timeout
        while (self.phase is None or self.phase.index + 1 < self.phase.count) and time.monotonic() < deadline:
            self.spin_once(0.05)

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        if not self.context.ok():
            return
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
