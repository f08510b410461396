"""calibration: identifies the effective pivot distance d_G from the dwell samples (paper Section 5.1).

Inputs (read by stamp): the laser's yaw readings, the Y drives' encoder JointStates and the trajectory
generator's phase events. A laser sample is used when it lies in a dwell window, at least ``settling_time``
after the dwell began; x_rel = x1 − x2 comes from the measured encoder positions at the sample's stamp. When the
trajectory generator announces the end of the experiment, or on the ``~/fit`` service, the node fits
φ = p1·x_rel + p0 and publishes d̄_G = 1/p1 (std_msgs/Float64, m) and the full result
(diagnostic_msgs/DiagnosticArray, key/values with units) on reliable transient-local topics, and writes the
result to a new YAML file in ``output_dir``. The calibration sees only design values and measurements.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from flexgantry_ros.core.calibration import fit_pivot_distance
from flexgantry_ros.core.errors import CalibrationError
from flexgantry_ros.core.results import write_new_yaml
from flexgantry_ros.core.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import StampedSeries, seconds_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode, JointStateInput, ParamSpec, run_node, set_stamp, stamp_to_ns

PARAMETERS = (
    ParamSpec("configuration", "", "label of the machine configuration (e.g. 1a), used in the result"),
    ParamSpec("design.pivot_distance", 0.7096, "DESIGN: pivot distance d_G (Table 1)", "m", 0.01, 10.0),
    ParamSpec("design.pivot_offset", 0.0, "DESIGN: pivot offset l_G (Table 1)", "m", -10.0, 10.0),
    ParamSpec("settling_time", 0.5, "samples earlier than this after the start of a dwell are excluded", "s",
              0.0, 1000.0),
    ParamSpec("confidence", 0.95, "confidence level of the interval for d_G", "1", 0.5, 0.9999),
    ParamSpec("min_distinct_levels", 3, "fewest distinct x_rel levels a fit needs", "", 2, 100000),
    ParamSpec("distinct_tolerance", 1.0e-6, "x_rel values closer than this count as one level", "m", 1.0e-12,
              1.0e-3),
    ParamSpec("max_encoder_gap", 0.1, "encoder samples bracketing a laser sample may be at most this far apart; "
              "a laser sample without such samples is not used (and counted)", "s", 1.0e-6, 10.0),
    ParamSpec("output_dir", "~/.ros/flexgantry_ros/results", "directory of the result files (never overwritten)"),
)

PHASE_TOPIC = "/trajectory_generator/phase"
YAW_TOPIC = "/laser_interferometer/yaw"


class CalibrationNode(GantryNode):
    """Pivot-distance calibration (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("calibration", **kwargs)
        self._p = self.declare(PARAMETERS)
        self._settle_ns = seconds_to_ns(self._p["settling_time"])
        self._max_gap_ns = seconds_to_ns(self._p["max_encoder_gap"])
        self._encoders = [JointStateInput(self, f"/{axis}/joint_states", [axis], self._process)
                          for axis in ("y1", "y2")]
        self._yaw = StampedSeries(1)
        self._yaw_sub = self.subscribe(Vector3Stamped, YAW_TOPIC, self._on_yaw, qos.SENSOR_STREAM, self._process)
        self._phase_sub = self.subscribe(DiagnosticArray, PHASE_TOPIC, self._on_phase, qos.EVENTS, self._process)
        self._d_pub = self.create_publisher(Float64, "~/pivot_distance", qos.LATCHED)
        self._result_pub = self.create_publisher(DiagnosticArray, "~/result", qos.LATCHED)
        self.create_service(Trigger, "~/fit", self._on_fit)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.every(1.0, self._process)
        self._reset()
        self._process()

    def _reset(self) -> None:
        self._phases: list[PhaseEvent] = []
        self._starts: list[int] = []
        self._done: PhaseEvent | None = None
        self._processed_ns = -1
        self._samples: list[tuple[int, float, float, int]] = []
        self._missing_encoder = 0
        self._finished = False

    # -- inputs ---------------------------------------------------------------------------------------------
    def _on_yaw(self, msg: Vector3Stamped) -> None:
        self.count_received(YAW_TOPIC)
        if not math.isfinite(msg.vector.z):
            self.drop(YAW_TOPIC, f"non-finite yaw {msg.vector.z}")
            return
        if not self._yaw.append(stamp_to_ns(msg.header.stamp), (msg.vector.z,)):
            self.drop(YAW_TOPIC, f"stamp not newer than {self._yaw.horizon_ns} ns")

    def _on_phase(self, msg: DiagnosticArray) -> None:
        self.count_received(PHASE_TOPIC)
        for status in msg.status:
            try:
                event = PhaseEvent.from_fields({kv.key: kv.value for kv in status.values})
            except ValueError as exc:
                self.drop(PHASE_TOPIC, str(exc))
                continue
            if event.kind == "hold" and event.index == 0 and self._phases:
                self.get_logger().info("a new experiment started: earlier samples discarded")
                self._reset()
            if self._starts and event.start_ns < self._starts[-1]:
                self.drop(PHASE_TOPIC, f"phase {event.index} starts before the previous one")
                continue
            if event.kind == "done":
                self._done = event
            self._phases.append(event)
            self._starts.append(event.start_ns)

    # -- processing -------------------------------------------------------------------------------------------
    def _phase_at(self, stamp_ns: int) -> PhaseEvent | None:
        i = bisect.bisect_right(self._starts, stamp_ns) - 1
        return self._phases[i] if i >= 0 else None

    def _waiting_for_phase(self, stamp_ns: int) -> bool:
        if not self._phase_sub.get_publisher_count():
            return False
        last = self._phases[-1] if self._phases else None
        return last is None or (last.kind != "done" and stamp_ns >= last.end_ns)

    def _process(self) -> None:
        if self._finished:
            self.report_progress(self.now_ns())
            return
        blocked_at: int | None = None
        while (sample := self._yaw.next_after(self._processed_ns)) is not None:
            stamp, (yaw,) = sample
            if self._waiting_for_phase(stamp):
                blocked_at = stamp
                break
            phase = self._phase_at(stamp)
            if phase is not None and phase.admits(stamp, self._settle_ns):
                if all(e.covers(stamp) for e in self._encoders):
                    at = np.array([stamp])
                    x1 = self._encoders[0].positions_at(at, self._max_gap_ns)["y1"][0]
                    x2 = self._encoders[1].positions_at(at, self._max_gap_ns)["y2"][0]
                    if np.isfinite(x1) and np.isfinite(x2):
                        self._samples.append((stamp, float(x1 - x2), float(yaw), phase.dwell_index))
                    else:
                        self._missing_encoder += 1
                        self.get_logger().warning(
                            f"no encoder samples within {self._p['max_encoder_gap']} s around the laser sample at "
                            f"{stamp / 1e9:.3f} s: sample not used ({self._missing_encoder} so far)",
                            throttle_duration_sec=5.0)
                elif any(e.alive for e in self._encoders):
                    blocked_at = stamp
                    break
                else:
                    self._missing_encoder += 1
                    self.get_logger().warning(
                        f"laser sample at {stamp / 1e9:.3f} s in a dwell, but no encoder stream is published: sample "
                        f"not used ({self._missing_encoder} so far)", throttle_duration_sec=5.0)
            self._processed_ns = stamp
            for e in self._encoders:
                e.discard_before(stamp)
            self._yaw.discard_before(stamp)
        laser_gone = not self._yaw_sub.get_publisher_count()
        if self._done is not None and (self._processed_ns >= self._done.start_ns or laser_gone):
            self._finish()
        now = self.now_ns()
        self.report_progress(now if blocked_at is None else min(now, blocked_at - 1))

    # -- results ----------------------------------------------------------------------------------------------
    def _fit(self) -> tuple[dict[str, Any], str | None]:
        x_rel = np.array([s[1] for s in self._samples])
        phi = np.array([s[2] for s in self._samples])
        document: dict[str, Any] = {
            "configuration": self._p["configuration"],
            "design_pivot_distance_m": self._p["design.pivot_distance"],
            "design_pivot_offset_m": self._p["design.pivot_offset"],
            "settling_time_s": self._p["settling_time"],
            "n_dwells": len({s[3] for s in self._samples}),
            "samples_without_encoder_data": self._missing_encoder,
            "dropped_messages": self.dropped,
        }
        try:
            fit = fit_pivot_distance(x_rel, phi, self._p["design.pivot_distance"],
                                     confidence=self._p["confidence"], min_distinct=self._p["min_distinct_levels"],
                                     distinct_tolerance=self._p["distinct_tolerance"])
        except CalibrationError as exc:
            document["error"] = str(exc)
            return document, str(exc)
        document.update(fit.to_dict())
        return document, None

    def _publish_result(self, document: dict[str, Any], error: str | None) -> str:
        # The file first: whoever reacts to the published result (and stops the suite) finds it complete.
        path = write_new_yaml(self._p["output_dir"], f"pivot_distance_{self._p['configuration'] or 'run'}", document)
        document = {**document, "result_file": str(path)}
        if error is None:
            self._d_pub.publish(Float64(data=float(document["pivot_distance_m"])))
            self.count_published(self._d_pub.topic_name)
        status = DiagnosticStatus(name=self.get_fully_qualified_name(), hardware_id="flexgantry")
        status.level = DiagnosticStatus.ERROR if error else DiagnosticStatus.OK
        status.message = error or "pivot distance identified"
        status.values = [KeyValue(key=k, value=str(v)) for k, v in document.items()]
        array = DiagnosticArray(status=[status])
        set_stamp(array.header.stamp, self.now_ns())
        self._result_pub.publish(array)
        self.count_published(self._result_pub.topic_name)
        if error:
            self.get_logger().error(f"calibration failed: {error} (written to {path})")
            return f"calibration failed: {error}"
        d = document["pivot_distance_m"]
        self.get_logger().info(f"identified d_G = {d * 1e3:.3f} mm from {document['n_samples']} samples "
                               f"(written to {path})")
        return f"d_G = {d!r} m; result in {path}"

    def _finish(self) -> None:
        self._finished = True
        self._publish_result(*self._fit())

    def _on_fit(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        document, error = self._fit()
        response.message = self._publish_result(document, error)
        response.success = error is None
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._reset()
        response.success = True
        response.message = "samples discarded"
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(CalibrationNode, args)
