"""A test process: the emulated machine of one Section 5.1 run with its Y drives behind a TwinCAT PLC.

    python test/system/machine_behind_plc.py DESIGN TRUTH SEED ADS_PORT RESULT_JSON [FIRST_LOST_FRAME:COUNT]

Runs the ROS-free simulation of the run (`simulate_pivot_experiment`, whose calibration is the "direct" result,
written to RESULT_JSON), then serves what the Y drives output, frame by frame, as the PLC symbols of the bridge's
defaults over ADS on 127.0.0.1:ADS_PORT (pyads' test server, test/ads_plc.py), with the frame's end as the PLC
clock (ns since 1970: ``timestamp.epoch:=unix``), in mm; and publishes over DDS what the laser and the trajectory
generator of that run published (yaw, phase events), transient local, as their nodes do, once the calibration has
reported to the sim clock (so that it has matched every input, the bridge's streams included). The PLC answers in
lockstep: each sum read gets the next frame, the last frame stays, so the bridge reads every frame once, however
fast or slow it polls. Runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import json
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from pyads import constants
from pyads.testserver.handler import AmsPacket, AmsResponseData
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Header

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ads_plc import GVL, EmulatedPlc, PlcHandler, declare_gantry  # noqa: E402

from flexgantry_ros.core.interfaces import PHASE_TOPIC, PROGRESS_TOPIC, YAW_TOPIC  # noqa: E402
from flexgantry_ros.core.io.params_files import load_params_files, node_parameters  # noqa: E402
from flexgantry_ros.core.machine.laser import LaserEmulator  # noqa: E402
from flexgantry_ros.core.parameters import from_values  # noqa: E402
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams  # noqa: E402
from flexgantry_ros.core.seeds import source_seeds  # noqa: E402
from flexgantry_ros.core.simulation.pivot_experiment import (  # noqa: E402
    TRAJECTORY_NODE,
    ground_truth,
    laser_parameters,
    setpoint_margin_ns,
    simulate_pivot_experiment,
    y_drive_parameters,
)
from flexgantry_ros.core.timeseries import set_stamp  # noqa: E402
from flexgantry_ros.nodes import qos  # noqa: E402


class LockstepHandler(PlcHandler):
    """Each sum read of the cycle's symbols is answered with the next frame (module docstring); with an
    ``outage`` (first frame, count), the server goes away after serving the frame before it and comes back
    ``OUTAGE_S`` later with ``count`` frames gone by: a PLC that kept running while the link was down."""

    def __init__(self, frames: list[dict[str, float | int]], plc: EmulatedPlc, outage: tuple[int, int] | None) -> None:
        super().__init__()
        self.frames, self.next, self.done = frames, 0, False
        self.plc, self.outage, self.down = plc, outage, False

    def handle_request(self, request: AmsPacket) -> AmsResponseData:
        command = struct.unpack("<H", request.ams_header.command_id)[0]
        group = struct.unpack("<I", request.ams_header.data[:4])[0] if len(request.ams_header.data) >= 4 else None
        with self.lock:
            if command == constants.ADSCOMMAND_READWRITE and group == constants.ADSIGRP_SUMUP_READ and not self.down:
                self.set(self.frames[self.next])
                if self.next == len(self.frames) - 1 and not self.done:
                    self.done = True
                    print(f"all {len(self.frames)} frames served", flush=True)
                self.next = min(self.next + 1, len(self.frames) - 1)
                if self.outage is not None and self.next == self.outage[0]:
                    self.down = True
                    threading.Thread(target=self._outage, daemon=True).start()
            return super().handle_request(request)

    def _outage(self) -> None:
        assert self.outage is not None
        self.plc.stop()
        print(f"ADS server stopped before frame {self.next}", flush=True)
        time.sleep(OUTAGE_S)
        with self.lock:
            self.next += self.outage[1]
            self.down = False
        self.plc.start()
        print(f"ADS server started again at frame {self.next}", flush=True)


#: How long the ADS server of an outage is away, s (wall time).
OUTAGE_S = 1.0


def main(argv: list[str]) -> int:
    design, truth, seed, port, result_json = Path(argv[1]), Path(argv[2]), int(argv[3]), int(argv[4]), Path(argv[5])
    outage = tuple(int(v) for v in argv[6].split(":")) if len(argv) > 6 else None
    direct = simulate_pivot_experiment(design, truth, seed)
    seeds = source_seeds(seed)
    emulated = load_params_files([design, truth])
    trajectory = from_values(TrajectoryGeneratorParams, node_parameters(load_params_files([design]), TRAJECTORY_NODE),
                             TRAJECTORY_NODE)
    generator = TrajectoryGenerator(trajectory, 0)
    margin_ns = setpoint_margin_ns(y_drive_parameters(emulated, seeds))
    events = generator.catch_up(generator.end_ns + margin_ns + generator.grid_ns).events
    readings = LaserEmulator(laser_parameters(emulated, seeds["laser"]), 0, ground_truth(direct.drives)).catch_up(
        generator.end_ns)
    y1, y2 = direct.drives["y1"], direct.drives["y2"]
    assert y1.frame_ends_ns.tolist() == y2.frame_ends_ns.tolist()
    frames: list[dict[str, float | int]] = [
        {f"{GVL}.nTimestamp": int(t), f"{GVL}.fY1Position": float(a) * 1e3, f"{GVL}.fY2Position": float(b) * 1e3}
        for t, a, b in zip(y1.frame_ends_ns.tolist(), y1.measured_position.tolist(), y2.measured_position.tolist(),
                           strict=True)]
    result_json.write_text(json.dumps({
        "pivot_distance_m": direct.fit.pivot_distance, "pivot_distance_stderr_m": direct.fit.pivot_distance_stderr,
        "frames": len(frames), "laser_ns": readings.kept_ns.tolist(), "first_ns": frames[0][f"{GVL}.nTimestamp"],
        "last_ns": frames[-1][f"{GVL}.nTimestamp"]}))

    plc = EmulatedPlc(port)
    plc.handler = LockstepHandler(frames, plc, (outage[0], outage[1]) if outage else None)
    declare_gantry(plc.handler)
    plc.start()

    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("machine_behind_plc")
    yaw_pub = node.create_publisher(Vector3Stamped, YAW_TOPIC, qos.SENSOR_STREAM)
    phase_pub = node.create_publisher(DiagnosticArray, PHASE_TOPIC, qos.EVENTS)
    published: list[bool] = []

    def publish_once(report: Header) -> None:
        """The laser's and the generator's messages, once the calibration has reported: it then has a publisher
        on every input (the bridge's joint states included), so it waits for their data instead of deciding
        without it."""
        if report.frame_id != "/calibration" or published:
            return
        published.append(True)
        for event in events:
            status = DiagnosticStatus(level=DiagnosticStatus.OK, name=TRAJECTORY_NODE, message=event.kind,
                                      hardware_id="flexgantry")
            status.values = [KeyValue(key=k, value=v) for k, v in event.to_fields().items()]
            msg = DiagnosticArray(status=[status])
            set_stamp(msg.header.stamp, event.start_ns)
            phase_pub.publish(msg)
        for stamp, yaw in zip(readings.kept_ns.tolist(), readings.yaw.tolist(), strict=True):
            msg = Vector3Stamped()
            set_stamp(msg.header.stamp, stamp)
            msg.vector.x = msg.vector.y = float("nan")
            msg.vector.z = yaw
            yaw_pub.publish(msg)
        print("phases and yaw published", flush=True)

    node.create_subscription(Header, PROGRESS_TOPIC, publish_once, qos.PROGRESS)
    print(f"serving {len(frames)} frames on 127.0.0.1:{port}; {len(events)} phases, {len(readings.kept_ns)} yaw "
          "readings to publish", flush=True)
    try:
        while not stop:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        plc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
