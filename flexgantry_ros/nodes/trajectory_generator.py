"""trajectory_generator: the Section 5.1 step profile as setpoints for the three drives, and its phases.

Publishes, on an absolute grid of ``grid`` seconds of the node clock, one sensor_msgs/JointState on
``/setpoint`` with the joints y1, y2, x3 (position in m, velocity in m/s as feed-forward). Every phase of the
experiment (hold, move, dwell, done) is announced on ``~/phase`` (diagnostic_msgs/DiagnosticArray, key/values of
:class:`flexgantry_ros.core.schedule.PhaseEvent`) when it begins, with its planned end, stamped with its start,
on a transient-local topic: a late subscriber, or a bag reader, can tell every dwell window.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from flexgantry_ros.core.schedule import PhaseEvent, phase_events
from flexgantry_ros.core.timeseries import grid_points_ns, seconds_to_ns
from flexgantry_ros.core.trajectory import StepProfileParams, plan_step_profile
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GANTRY_JOINTS, GantryNode, ParamSpec, run_node, set_stamp

PARAMETERS = (
    ParamSpec("x_lin", 0.0, "mean Y position of the two Y drives during the profile", "m", -1.0, 1.0),
    ParamSpec("x3", 0.0, "X slide position during the profile", "m", -1.0, 1.0),
    ParamSpec("step", 0.05e-3, "increment of x_rel = x1 - x2 between dwells", "m", 1.0e-9, 0.01),
    ParamSpec("x_rel_max", 0.8e-3, "largest x_rel, a whole multiple of step", "m", 1.0e-9, 0.05),
    ParamSpec("dwell", 4.0, "hold at each step, a whole multiple of grid", "s", 1.0e-3, 3600.0),
    ParamSpec("repetitions", 3, "number of up-and-down runs of the profile", "", 1, 1000),
    ParamSpec("start_delay", 1.0, "hold before the first dwell, a whole multiple of grid", "s", 0.0, 3600.0),
    ParamSpec("max_velocity", 5.0e-3, "velocity limit of every drive", "m/s", 1.0e-6, 10.0),
    ParamSpec("max_acceleration", 0.05, "acceleration limit of every drive", "m/s^2", 1.0e-6, 100.0),
    ParamSpec("grid", 0.05, "setpoint period; every phase boundary lies on this grid", "s", 1.0e-3, 1.0),
)


class TrajectoryGeneratorNode(GantryNode):
    """Setpoint and phase publisher of the Section 5.1 experiment (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("trajectory_generator", **kwargs)
        p = self.declare(PARAMETERS)
        profile = self.build(StepProfileParams, **{spec.name: p[spec.name] for spec in PARAMETERS})
        self._plan = plan_step_profile(profile)
        self._grid_ns = seconds_to_ns(p["grid"])
        # The experiment starts on the first grid point of the node clock (0 under the suite's sim clock).
        t0 = -(-self.now_ns() // self._grid_ns) * self._grid_ns
        self._t0_ns = t0
        self._last_ns = t0 - self._grid_ns
        self._events = phase_events(self._plan, t0)
        self._next_event = 0
        self._setpoint_pub = self.create_publisher(JointState, "/setpoint", qos.COMMAND_STREAM)
        self._phase_pub = self.create_publisher(DiagnosticArray, "~/phase", qos.EVENTS)
        self.every(p["grid"], self._catch_up)
        self._catch_up()
        self.get_logger().info(f"{len(self._plan.dwells)} dwells, {self._plan.duration:.1f} s of machine time, "
                               f"starting at {t0 / 1e9:.3f} s")

    def _announce(self, event: PhaseEvent) -> None:
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
                                  message=event.kind, hardware_id="flexgantry")
        status.values = [KeyValue(key=k, value=v) for k, v in event.to_fields().items()]
        msg = DiagnosticArray(status=[status])
        set_stamp(msg.header.stamp, event.start_ns)
        self._phase_pub.publish(msg)
        self.count_published(self._phase_pub.topic_name)

    def _catch_up(self) -> None:
        stamps = grid_points_ns(self._last_ns, self.now_ns(), self._grid_ns)
        if not len(stamps):
            return
        positions, velocities = self._plan.evaluate((stamps - self._t0_ns) / 1e9)
        for k, stamp in enumerate(stamps):
            while self._next_event < len(self._events) and self._events[self._next_event].start_ns <= stamp:
                self._announce(self._events[self._next_event])
                self._next_event += 1
            msg = JointState(name=list(GANTRY_JOINTS), position=positions[:, k].tolist(),
                             velocity=velocities[:, k].tolist())
            set_stamp(msg.header.stamp, int(stamp))
            self._setpoint_pub.publish(msg)
        self.count_published("/setpoint", len(stamps))
        self._last_ns = int(stamps[-1])
        self.report_progress(self._last_ns)


def main(args: list[str] | None = None) -> int:
    return run_node(TrajectoryGeneratorNode, args)
