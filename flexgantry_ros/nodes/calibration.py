"""calibration: the pivot distance d_G (paper Section 5.1) and the angular correction table (Section 5.2).

Inputs (read by stamp): the laser's yaw readings, the Y drives' encoder JointStates and the trajectory
generator's phase events. A laser sample is used when it lies in a dwell window, at least ``settling_time``
after the dwell began; x_rel = x1 − x2 comes from the measured encoder positions at the sample's stamp. When the
trajectory generator announces the end of the experiment, or on the ``~/fit`` service, the node fits
φ = p1·x_rel + p0 and publishes d̄_G = 1/p1 (std_msgs/Float64, m) and the full result
(diagnostic_msgs/DiagnosticArray, key/values with units) on reliable transient-local topics, and writes the
result to a new YAML file in ``output_dir``. The calibration sees only design values and measurements.

When the phase events announce a Y sweep (Section 5.2, `flexgantry_ros.core.calibration.angular`), the same samples
are grouped by target, direction and run. Once the first pass is decided, the mean bidirectional yaw (its mean
removed), converted with p1 (the ``p1`` parameter, else the Section 5.1 result in ``pivot_result_file``, else
this node's own last Section 5.1 fit), gives the correction table: written as CSV and YAML to ``output_dir`` and
published on ``~/correction_table`` (std_msgs/Float64MultiArray, rows position, y1 and y2 correction in m,
transient local), where the trajectory generator takes it for the second pass. With ``correction_mode:
directional`` (beyond the paper) the correction has a table per approach direction from the mean unidirectional
yaw: one message with the columns position, y1_positive, y2_positive, y1_negative, y2_negative, one CSV and one YAML
file with both, and the exports with each table's direction. At the end the ISO 230-2
statistics of every pass go to ``~/result`` and a YAML file.

With ``dwells.source: positions`` (data of another controller, no trajectory generator) the node does not subscribe
to the phase events: the run detects the dwells in the encoder positions, a dwell once its end is seen; the
experiment has no end the node could see, so ``~/fit`` ends it: the result is final (d̄_G published when
complete; the standstill going on, which the data end in, is no dwell; partial when the data show the experiment
was not over), and the next samples wait for ``~/reset``; after a sweep whose table was decided, the experiment
after ``~/reset`` is its next pass, measured with the table, and no table is built from it.

All of this is decided by `flexgantry_ros.core.calibration.run.CalibrationRun`, the object the bag calibration and
the ROS-free simulations feed too; the node converts the messages, tells the run which inputs have a publisher,
and publishes what it decides. Its parameters are `flexgantry_ros.core.calibration.params.CalibrationParams`.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot import SampleRejected
from flexgantry_ros.core.calibration.run import CalibrationResult, CalibrationRun, Progress, TableDecision
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, PHASE_TOPIC, YAW_TOPIC
from flexgantry_ros.core.parameters import specs
from flexgantry_ros.core.timeseries import InvalidStamp, set_stamp, stamp_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode, run_node
from flexgantry_ros.nodes.qos import UNKNOWN_NODE_NAME

PARAMETERS = specs(CalibrationParams)

_LEVELS = {"complete": DiagnosticStatus.OK, "partial": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}


class CalibrationNode(GantryNode):
    """The calibration (see module docstring): a `CalibrationRun` fed from the subscriptions."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("calibration", **kwargs)
        params = self.declare_params(CalibrationParams)
        self._receiving: set[str] = set()
        self._run = CalibrationRun(params, write_files=True, dropped=lambda: self.dropped,
                                   publishers=self._input_publishers)
        self._encoder_subs = [
            self.subscribe(JointState, topic, lambda msg, axis=axis, topic=topic: self._on_encoder(axis, topic, msg),
                           qos.SENSOR_STREAM, self._process)
            for axis, topic in ENCODER_TOPICS.items()]
        self._yaw_sub = self.subscribe(Vector3Stamped, YAW_TOPIC, self._on_yaw, qos.SENSOR_STREAM, self._process)
        self._phase_sub = (self.subscribe(DiagnosticArray, PHASE_TOPIC, self._on_phase, qos.EVENTS, self._process)
                           if self._run.reads_phases else None)
        self._d_pub = self.create_publisher(Float64, "~/pivot_distance", qos.LATCHED)
        self._result_pub = self.create_publisher(DiagnosticArray, "~/result", qos.LATCHED)
        self._table_pub = self.create_publisher(Float64MultiArray, "~/correction_table", qos.LATCHED)
        self.create_service(Trigger, "~/fit", self._on_fit)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.every(1.0, self._process)
        self.create_timer(1.0, self._run.note_publishers, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._process()

    # -- inputs ---------------------------------------------------------------------------------------------
    def _note_received(self, topic: str) -> None:
        """Count a message; the first of each input is logged, so that whoever brings the calibration up (on the
        real testbench: beside the bridge and the laser's driver) sees every input arrive."""
        self.count_received(topic)
        if topic not in self._receiving:
            self._receiving.add(topic)
            self.get_logger().info(f"receiving {topic}")

    def _on_encoder(self, axis: str, topic: str, msg: JointState) -> None:
        self._note_received(topic)
        try:
            self._run.add_joint_state(axis, stamp_to_ns(msg.header.stamp), msg.name, msg.position, msg.velocity,
                                      msg.effort, received_ns=self.received_ns())
        except (SampleRejected, InvalidStamp) as exc:
            self.drop(topic, str(exc))

    def _on_yaw(self, msg: Vector3Stamped) -> None:
        self._note_received(YAW_TOPIC)
        try:
            self._run.add_yaw(stamp_to_ns(msg.header.stamp), msg.vector.z, received_ns=self.received_ns())
        except (SampleRejected, InvalidStamp) as exc:
            self.drop(YAW_TOPIC, str(exc))

    def _on_phase(self, msg: DiagnosticArray) -> None:
        self._note_received(PHASE_TOPIC)
        for status in msg.status:
            try:
                news = self._run.add_phase_fields({kv.key: kv.value for kv in status.values},
                                                  received_ns=self.received_ns())
            except SampleRejected as exc:
                self.drop(PHASE_TOPIC, str(exc))
                continue
            if news.restarted:
                self.get_logger().info("a new experiment started: earlier samples discarded")
            if news.p1_problem is not None:
                self.get_logger().error(news.p1_problem)

    def _input_publishers(self) -> dict[str, list[str]]:
        """The nodes publishing on each input topic now."""
        # A writer whose node names are not discovered yet (a process coming back) cannot be told apart.
        return {sub.topic_name: [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                                 for info in self.get_publishers_info_by_topic(sub.topic_name)
                                 if info.node_name != UNKNOWN_NODE_NAME]
                for sub in (*self._encoder_subs, self._yaw_sub, self._phase_sub) if sub is not None}

    # -- outputs ----------------------------------------------------------------------------------------------
    def _process(self) -> None:
        progress: Progress = self._run.process(
            phases=self._phase_sub is not None and self._phase_sub.get_publisher_count() > 0,
            encoders=any(sub.get_publisher_count() > 0 for sub in self._encoder_subs),
            yaw=self._yaw_sub.get_publisher_count() > 0)
        if progress.encoder_gap_warning is not None:
            self.get_logger().warning(progress.encoder_gap_warning, throttle_duration_sec=5.0)
        if progress.table is not None:
            self._publish_table(progress.table)
        if progress.result is not None:
            self._publish_result(progress.result)
        now = self.now_ns()
        self.report_progress(now if progress.blocked_ns is None else min(now, progress.blocked_ns - 1))

    def _publish_table(self, decision: TableDecision) -> None:
        if decision.table is None:
            self.get_logger().error(decision.message)
            return
        if decision.files_error is not None:
            self.get_logger().error(f"correction table files not written: {decision.files_error}")
        flat = decision.table.to_flat()
        msg = Float64MultiArray(data=list(flat.data))
        msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in flat.dims]
        msg.layout.data_offset = flat.data_offset
        self._table_pub.publish(msg)
        self.count_published(self._table_pub.topic_name)
        self.get_logger().info(decision.message)

    def _publish_result(self, result: CalibrationResult) -> None:
        """Publish a filed result: d_G when complete, then ~/result (level OK complete, WARN partial, ERROR error)."""
        if result.pivot_distance is not None:
            self._d_pub.publish(Float64(data=result.pivot_distance))
            self.count_published(self._d_pub.topic_name)
        status = DiagnosticStatus(name=self.get_fully_qualified_name(), hardware_id="flexgantry",
                                  level=_LEVELS[result.status], message=result.summary)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in result.document.items()]
        array = DiagnosticArray(status=[status])
        set_stamp(array.header.stamp, self.now_ns())
        self._result_pub.publish(array)
        self.count_published(self._result_pub.topic_name)
        logger = self.get_logger()
        for severity, line in result.log:
            # One call site per severity: rclpy's logger refuses another severity from the same line.
            if severity == "error":
                logger.error(line)
            elif severity == "warning":
                logger.warning(line)
            else:
                logger.info(line)

    def _on_fit(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        progress = self._run.result_now()
        if progress.table is not None:  # a sweep's first pass this decided: its table before the result
            self._publish_table(progress.table)
        if progress.result is None:
            raise RuntimeError("CalibrationRun.result_now gave no result")
        self._publish_result(progress.result)
        response.message, response.success = progress.result.reply, progress.result.status == "complete"
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.message = self._run.reset()
        response.success = True
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(CalibrationNode, args)
