"""twincat_bridge: the real testbench's drive states from a TwinCAT 3 PLC over ADS, and the correction table into it.

Start it on the real testbench in place of the three drive emulators (doc/user_guide.md "On the real testbench")::

    ros2 run flexgantry_ros twincat_bridge --ros-args -p ams_net_id:=5.80.201.232.1.1 -p ip:=192.168.0.10

Every ``cycle_time`` (wall time) it reads the three axes' actual positions, velocities and efforts and the PLC's
timestamp in one ADS sum read and publishes, when the timestamp is new, ``/y1/joint_states``, ``/y2/joint_states``
and ``/x3/joint_states`` (sensor_msgs/JointState as the drive emulator's: one name, position m, velocity m/s,
effort N; velocity or effort empty when its symbol is not given), all three with the stamp of that PLC instant.
``~/write_correction`` (std_srvs/Trigger) writes the correction table (the last one on
``/calibration/correction_table``, or ``table_file``) into the PLC for Tc2_MC2 ``MC_TableBasedPositionCompensation``
and reads it back, all or nothing: a table no machine may get is refused, and a write that fails halfway is undone
(the response says whether the PLC holds what it held before, or an unknown state). The link's state, its gaps,
the PLC timestamps it refused (a glitch: no sample from that read, the next good one published) and its errors are
on ``/diagnostics`` (``hardware_id`` ``twincat``). A malformed parameter (an ``ams_net_id`` that is not six
dot-separated integers 0-255) stops it at start-up with one line.

What a cycle does is `flexgantry_ros.core.io.ads_bridge.AdsBridge` over
`flexgantry_ros.core.io.pyads_client.PyadsClient`; this node converts and publishes.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import CORRECTION_TABLE_TOPIC, GANTRY_JOINTS, JOINT_STATE_TOPICS
from flexgantry_ros.core.io.ads_bridge import (
    AdsBridge,
    AdsLinkError,
    PlcConfigurationError,
    Sample,
    TwinCatBridgeParams,
    WriteFailed,
    WriteRefused,
)
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.io.pyads_client import PyadsClient
from flexgantry_ros.core.machine.correction import Correction, correction_from_flat, read_correction_file
from flexgantry_ros.core.parameters import specs
from flexgantry_ros.core.real_testbench import BRIDGE_TEMPLATE, bridge_sections_problem
from flexgantry_ros.core.timeseries import set_stamp
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode, run_node
from flexgantry_ros.nodes.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from flexgantry_ros.processes import package_share

PARAMETERS = specs(TwinCatBridgeParams)

_LEVELS = {"ok": OK, "warn": WARN, "error": ERROR}

#: Interval of the status updates on /diagnostics while nothing happens (wall time, s).
REPORT_PERIOD_S = 1.0


class TwinCatBridgeNode(GantryNode):
    """The PLC's drive states on the suite's topics, the table into the PLC (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("twincat_bridge", **kwargs)
        p = self.declare_params(TwinCatBridgeParams)
        if self._sim_time:
            self.refuse("use_sim_time must be false: the bridge's stamps are the PLC's clock, not a sim clock")
        self._bridge = AdsBridge(p, PyadsClient(p.ams_net_id, p.ip, p.port, p.timeout))
        self._table_file = p.table_file
        self._table: Correction | None = None
        self._msgs = {axis: JointState(name=[axis]) for axis in GANTRY_JOINTS}
        self._joint_pubs = {axis: self.create_publisher(JointState, JOINT_STATE_TOPICS[axis], qos.SENSOR_STREAM)
                            for axis in GANTRY_JOINTS}
        self._diagnostics = DiagnosticsReporter(self, "twincat")
        self.subscribe(Float64MultiArray, CORRECTION_TABLE_TOPIC, self._on_table, qos.LATCHED, required=False)
        self.create_service(Trigger, "~/write_correction", self._on_write_correction)
        self.create_timer(p.cycle_time, self._cycle, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._reported_s = 0.0
        self._report()

    def _report(self) -> None:
        level, message, values = self._bridge.status()
        self._diagnostics.report(_LEVELS[level], message, values)
        self._reported_s = time.monotonic()

    def _cycle(self) -> None:
        if self.error is not None:
            return
        now_s = time.monotonic()
        result = self._bridge.poll(now_s, self.now_ns())
        log = self.get_logger()
        for event in result.events:
            # One call site per severity: rclpy refuses a call site whose severity changes.
            if event.level == "error":
                log.error(event.message)
            elif event.level == "warning":
                log.warning(event.message)
            else:
                log.info(event.message)
        if result.sample is not None:
            self._publish(result.sample)
        # At once when something happened; else the counts once a second (they change every cycle).
        if result.events or now_s - self._reported_s >= REPORT_PERIOD_S:
            self._report()
        if self._bridge.failed is not None:
            self.error = f"PLC {self._bridge.where}: {self._bridge.failed}"
            self.context.try_shutdown()

    def _publish(self, sample: Sample) -> None:
        for axis in GANTRY_JOINTS:
            msg = self._msgs[axis]
            set_stamp(msg.header.stamp, sample.stamp_ns)
            msg.position = [sample.position[axis]]
            velocity, effort = sample.velocity[axis], sample.effort[axis]
            msg.velocity = [] if velocity is None else [velocity]
            msg.effort = [] if effort is None else [effort]
            self._joint_pubs[axis].publish(msg)
            self.count_published(JOINT_STATE_TOPICS[axis])

    def _on_table(self, msg: Float64MultiArray) -> None:
        self.count_received(CORRECTION_TABLE_TOPIC)
        try:
            self._table = correction_from_flat(list(msg.data), list(msg.layout.dim),
                                               data_offset=msg.layout.data_offset)
        except ConfigurationError as exc:
            self.drop(CORRECTION_TABLE_TOPIC, f"correction table refused: {exc}")

    def _on_write_correction(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = False
        if self._table_file:
            try:
                table, source = read_correction_file(self._table_file), self._table_file
            except (ConfigurationError, OSError) as exc:
                response.message = f"table_file: {exc}"
                self.get_logger().error(f"~/write_correction: {response.message}")
                return response
        elif self._table is not None:
            table, source = self._table, CORRECTION_TABLE_TOPIC
        else:
            response.message = (f"no table: none received on {CORRECTION_TABLE_TOPIC} and no table_file given")
            return response
        try:
            report = self._bridge.write_correction(table)
        except (WriteRefused, WriteFailed, PlcConfigurationError) as exc:
            response.message = f"{source}: {exc}"
        except AdsLinkError as exc:
            response.message = f"{source}: not written, the PLC stopped answering before the first write: {exc}"
        else:
            response.success = True
            response.message = (
                f"wrote the table of {source} for y1 and y2 and read it back equal: {report.count} points from "
                f"{report.start:g} {report.unit} every {report.step:g} {report.unit}; largest difference from the "
                f"measured table {report.max_difference:.3g} m")
        if response.success:
            self.get_logger().info(f"~/write_correction: {response.message}")
        else:
            self.get_logger().error(f"~/write_correction: {response.message}")
        return response

    def destroy_node(self) -> None:
        self._bridge.client.close()
        super().destroy_node()


def _files_problem(files: list[str]) -> str | None:
    """A bridge given params files none of which is its own (a design file's ``/**`` section alone) would try a PLC
    at its default address: refused, as the launch file refuses it."""
    if not files:
        return None
    problem = bridge_sections_problem(load_params_files(files), str(package_share() / "config" / BRIDGE_TEMPLATE))
    return None if problem is None else f"--params-file {' '.join(files)}: {problem}"


def main(args: list[str] | None = None) -> int:
    return run_node(TwinCatBridgeNode, args, _files_problem)
