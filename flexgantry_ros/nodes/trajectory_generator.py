"""trajectory_generator: the experiment's setpoints for the three drives, and its phases.

``profile`` chooses the experiment: ``step``, the Section 5.1 step profile of x_rel at ``x_lin``; ``sweep``, the
Section 5.2 Y sweep (`flexgantry_ros.core.protocols.sweep`: targets over the travel, both directions, an overrun before
each reversal, ``sweep.*`` parameters). Publishes, on an absolute grid of ``grid`` seconds of the node clock, one
sensor_msgs/JointState on ``/setpoint`` with the joints y1, y2, x3 (position in m, velocity in m/s as
feed-forward). Every phase (hold, move, dwell, done) is announced on ``~/phase`` (diagnostic_msgs/DiagnosticArray,
key/values of :class:`flexgantry_ros.core.protocols.schedule.PhaseEvent`, including a sweep dwell's target, direction
and run) when it begins, with its planned end, stamped with its start, on a transient-local topic: a late subscriber,
or a bag reader, can tell every dwell window.

Correction (`flexgantry_ros.core.protocols.generator`): a table from ``correction_file`` (CSV or YAML as the calibration
writes them) corrects the Y setpoints from the start. With ``sweep.passes`` = 2 the sweep runs twice: after the first
pass the generator waits for the table the calibration publishes on ``/calibration/correction_table``
(std_msgs/Float64MultiArray) and runs the second pass with it. A direction-dependent correction (a file or a message
with the columns position, y1_positive, y2_positive, y1_negative, y2_negative) applies the table of the current
direction of motion and changes tables at rest in the overrun of each reversal. A malformed table (unsorted or
non-finite positions, another layout, positions beyond the travel, a file that is not a table) is refused with the
reason: a file's, and the generator runs uncorrected; a published one, and the generator keeps waiting for a valid
table, the drives at rest. So is a table whose relative correction ``|y1 - y2|`` exceeds the joints' skew limit
(`flexgantry_ros.core.machine.joints.max_x_rel` of ``configuration`` with ``joints.allowable_stress``; for a
configuration outside Table 1 the fallback bound of
`flexgantry_ros.core.machine.table_check.check_correction`). A profile whose x_rel exceeds that skew limit is
refused at start.

Stop: a drive of the gantry that trips (an ERROR on ``/diagnostics`` with its trip,
`flexgantry_ros.core.machine.protection`) or a call of ``~/stop`` (std_srvs/Trigger) stops the experiment: a ``stopped``
phase at the instant of the trip (or of the last setpoint published) with the reason, and the setpoints hold from then
on; the calibration then ends with a partial result that says where and why the testbench stopped. The setpoints go
out ahead of the drives (under the sim clock a step at a time), so the events that end a pass (``done``, the second
pass's opening hold, after which the calibration builds its table) wait until both Y drives' encoders
(``/y1/joint_states``, ``/y2/joint_states``: of the drives that have a publisher or have delivered) read at or past
their start: a drive reports a trip before its readings after it, so a trip before the end stops the experiment
before ``done`` is out; one that still comes after ``done`` stops it too (a ``stopped`` phase after it, which the
calibration takes). A trip at or after the end changes nothing.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import (
    CORRECTION_TABLE_TOPIC,
    DIAGNOSTICS_TOPIC,
    ENCODER_TOPICS,
    GANTRY_JOINTS,
    SETPOINT_TOPIC,
    Y_AXES,
)
from flexgantry_ros.core.machine.correction import DirectionalCorrection, correction_from_flat
from flexgantry_ros.core.machine.protection import Trip
from flexgantry_ros.core.parameters import specs
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import InvalidStamp, set_stamp, stamp_lead_problem, stamp_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode, run_node
from flexgantry_ros.nodes.diagnostics import ERROR, level_of, status_values

PARAMETERS = specs(TrajectoryGeneratorParams)


class TrajectoryGeneratorNode(GantryNode):
    """Setpoint and phase publisher of the experiments (see module docstring): a `TrajectoryGenerator` on topics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("trajectory_generator", **kwargs)
        p = self.declare_params(TrajectoryGeneratorParams)
        self._generator: TrajectoryGenerator = self.build(TrajectoryGenerator, params=p, now_ns=self.now_ns())
        if self._generator.bound_note:
            self.get_logger().info(self._generator.bound_note)
        if self._generator.table_problem is not None:
            # The machine stays usable: it runs as it would without a table, and says why.
            self.get_logger().error(f"correction table refused, running uncorrected: {self._generator.table_problem}")
        self._setpoint_pub = self.create_publisher(JointState, SETPOINT_TOPIC, qos.COMMAND_STREAM)
        self._phase_pub = self.create_publisher(DiagnosticArray, "~/phase", qos.EVENTS)
        self.subscribe(Float64MultiArray, CORRECTION_TABLE_TOPIC, self._on_table, qos.LATCHED, self._catch_up,
                       required=False)
        # Before the encoders, each burst taken whole: of messages that wait together, a trip is taken before the
        # readings after it, which may release ``done``.
        self.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, qos.LATCHED, required=False)
        self._drives_ns = dict.fromkeys(Y_AXES, -1)
        self._encoder_subs = {axis: self.subscribe(JointState, ENCODER_TOPICS[axis],
                                                   lambda msg, axis=axis: self._on_encoder(axis, msg),
                                                   qos.SENSOR_STREAM, self._catch_up, required=False)
                              for axis in Y_AXES}
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.every(p.grid, self._catch_up)
        self._catch_up()
        g = self._generator
        dwells = sum(phase.kind == "dwell" for phase in g.setpoints.plan.phases)
        self.get_logger().info(
            f"{p.profile} profile: {p.passes} pass(es) of {dwells} dwells, {(g.end_ns - g.t0_ns) / 1e9:.1f} s of "
            f"machine time, starting at {g.t0_ns / 1e9:.3f} s"
            + (f", corrected by {p.correction_file}" if g.table is not None else ""))

    def _on_table(self, msg: Float64MultiArray) -> None:
        self.count_received(CORRECTION_TABLE_TOPIC)
        try:
            table = correction_from_flat(list(msg.data), list(msg.layout.dim), data_offset=msg.layout.data_offset)
            applied = self._generator.accept_table(table)
        except ConfigurationError as exc:
            self.drop(CORRECTION_TABLE_TOPIC, f"correction table refused: {exc}")
            return
        if applied is None:
            self.get_logger().info("a correction table arrived before a pass that can take it: not used")
        else:
            kind = ("direction-dependent correction" if isinstance(table, DirectionalCorrection)
                    else "correction table")
            self.get_logger().info(f"{kind} of {table.count} positions received: pass {applied} uses it")

    def _stop(self, at_ns: int | None, reason: str) -> tuple[bool, str]:
        """Stop the experiment (`TrajectoryGenerator.stop`); whether it stopped now, and what happened."""
        stop = self._generator.stop(at_ns, reason)
        if stop is None:
            return False, "the experiment had already ended or stopped"
        at = stop.event.start_ns
        self.get_logger().error(f"experiment stopped at {at / 1e9:.3f} s: {reason}")
        if stop.announce_now:
            self._announce(stop.event)
        self._catch_up()
        return True, f"stopped at {at / 1e9:.3f} s: {reason}"

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._stop(None, "stop requested (~/stop)")
        return response

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """A drive of the gantry that trips stops the experiment at the instant it tripped."""
        for status in msg.status:
            values = status_values(status)
            if status.hardware_id in GANTRY_JOINTS and level_of(status) == ERROR and "tripped_at_ns" in values:
                trip = Trip(status.hardware_id, int(values["tripped_at_ns"]), values.get("tripped", ""),
                            values.get("trip_reason", ""))
                self._stop(trip.stamp_ns, trip.stop_reason)

    def _on_encoder(self, axis: str, msg: JointState) -> None:
        """A Y drive's encoder reading: the drive has run up to its stamp (and reported any trip before it)."""
        topic = ENCODER_TOPICS[axis]
        self.count_received(topic)
        try:
            stamp = stamp_to_ns(msg.header.stamp)
        except InvalidStamp as exc:
            self.drop(topic, str(exc))
            return
        if (problem := stamp_lead_problem(stamp, self.received_ns())) is not None:
            self.drop(topic, problem)
            return
        self._drives_ns[axis] = max(self._drives_ns[axis], stamp)

    def _drives_reached(self) -> int | None:
        """Stamp up to which the Y drives have run, ns (`TrajectoryGenerator.catch_up`): of the drives with a
        publisher now or readings before; None without any (a generator alone: ``done`` is not held)."""
        followed = [stamp for axis, stamp in self._drives_ns.items()
                    if stamp >= 0 or self._encoder_subs[axis].get_publisher_count() > 0]
        return min(followed) if followed else None

    def _announce(self, event: PhaseEvent) -> None:
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
                                  message=event.kind, hardware_id="flexgantry")
        status.values = [KeyValue(key=k, value=v) for k, v in event.to_fields().items()]
        msg = DiagnosticArray(status=[status])
        set_stamp(msg.header.stamp, event.start_ns)
        self._phase_pub.publish(msg)
        self.count_published(self._phase_pub.topic_name)

    def _catch_up(self) -> None:
        batch = self._generator.catch_up(self.now_ns(), self._drives_reached())
        if batch.waiting_for_table:
            self.get_logger().info(f"waiting for a correction table on {CORRECTION_TABLE_TOPIC} before the next pass")
        if not len(batch.stamps_ns):
            for event in batch.events:
                self._announce(event)
            return
        stamps = batch.stamps_ns.tolist()
        for item in batch.in_order():
            if isinstance(item, PhaseEvent):
                self._announce(item)
                continue
            msg = JointState(name=list(GANTRY_JOINTS), position=batch.positions[:, item].tolist(),
                             velocity=batch.velocities[:, item].tolist())
            set_stamp(msg.header.stamp, stamps[item])
            self._setpoint_pub.publish(msg)
        self.count_published(SETPOINT_TOPIC, len(stamps))
        self.report_progress(self._generator.last_ns)


def main(args: list[str] | None = None) -> int:
    return run_node(TrajectoryGeneratorNode, args)
