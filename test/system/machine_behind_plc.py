"""A test process: the emulated machine of one Section 5.1 run with its Y drives behind a TwinCAT PLC.

    python test/system/machine_behind_plc.py DESIGN TRUTH SEED ADS_PORT RESULT_JSON [--outage FIRST_LOST:COUNT]
        [--at-once] [--hold]

Runs the ROS-free simulation of the run (`simulate_pivot_experiment`, whose calibration is the "direct" result,
written to RESULT_JSON with the same data calibrated with the dwells detected in the positions), then serves what
the Y drives output, frame by frame, as the PLC symbols of the bridge's defaults over ADS on 127.0.0.1:ADS_PORT
(pyads' test server, test/ads_plc.py), with the frame's end as the PLC clock (ns since 1970:
``timestamp.epoch:=unix``), in mm; and publishes over DDS what the laser and the trajectory generator of that run
published (yaw, phase events), transient local, as their nodes do, once the calibration has reported to the sim
clock (so that it has matched every input, the bridge's streams included), or with ``--at-once`` at once (a
calibration on wall time reports to no clock; the topics being transient local, it gets them when it joins, and
with the dwells from the positions it decides nothing before the encoder data are in). The PLC answers in
lockstep: each sum read gets the next frame, the last frame stays, so the bridge reads every frame once, however
fast or slow it polls; with ``--hold`` it serves the first frame until SIGUSR1 starts the run. Runs until SIGINT
or SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from pyads import constants
from pyads.testserver.handler import AmsPacket, AmsResponseData
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Header

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from ads_plc import GVL, EmulatedPlc, PlcHandler, declare_gantry, free_port  # noqa: E402
from process_helpers import end_process  # noqa: E402

from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams  # noqa: E402
from flexgantry_ros.core.interfaces import PHASE_TOPIC, PROGRESS_TOPIC, YAW_TOPIC  # noqa: E402
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.laser import LaserEmulator  # noqa: E402
from flexgantry_ros.core.parameters import (
    from_values,  # noqa: E402
    node_parameters,
)
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams  # noqa: E402
from flexgantry_ros.core.seeds import source_seeds  # noqa: E402
from flexgantry_ros.core.simulation.pivot_experiment import (  # noqa: E402
    TRAJECTORY_NODE,
    calibrate,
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
    ``OUTAGE_S`` later with ``count`` frames gone by: a PLC that kept running while the link was down. While
    ``held``, the first frame is served again and again: a PLC that waits at the start of the experiment."""

    def __init__(self, frames: list[dict[str, float | int]], plc: EmulatedPlc, outage: tuple[int, int] | None,
                 held: bool = False) -> None:
        super().__init__()
        self.frames, self.next, self.done = frames, 0, False
        self.plc, self.outage, self.down, self.held = plc, outage, False, held

    def handle_request(self, request: AmsPacket) -> AmsResponseData:
        command = struct.unpack("<H", request.ams_header.command_id)[0]
        group = struct.unpack("<I", request.ams_header.data[:4])[0] if len(request.ams_header.data) >= 4 else None
        with self.lock:
            if command == constants.ADSCOMMAND_READWRITE and group == constants.ADSIGRP_SUMUP_READ and not self.down:
                self.set(self.frames[self.next])
                if self.next == len(self.frames) - 1 and not self.done:
                    self.done = True
                    print(f"all {len(self.frames)} frames served", flush=True)
                self.next = 0 if self.held else min(self.next + 1, len(self.frames) - 1)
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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("design", type=Path)
    parser.add_argument("truth", type=Path)
    parser.add_argument("seed", type=int)
    parser.add_argument("port", type=int)
    parser.add_argument("result_json", type=Path)
    parser.add_argument("--outage", type=lambda text: tuple(int(v) for v in text.split(":")))
    parser.add_argument("--at-once", action="store_true")
    parser.add_argument("--hold", action="store_true")
    args = parser.parse_args(argv[1:])
    design, truth, seed, port, result_json, outage = (args.design, args.truth, args.seed, args.port,
                                                      args.result_json, args.outage)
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
    # The same data with the dwells detected in the positions, as a calibration without phase events sees them.
    params = from_values(CalibrationParams, node_parameters(load_params_files([design]), CALIBRATION_NODE))
    run, progress = calibrate(dataclasses.replace(params, dwell_source="positions"), direct.events, direct.drives,
                              readings.kept_ns, readings.yaw)
    positions = (progress.result if progress.result is not None else run.finish()).document
    result_json.write_text(json.dumps({
        "pivot_distance_m": direct.fit.pivot_distance, "pivot_distance_stderr_m": direct.fit.pivot_distance_stderr,
        "positions": {key: positions[key] for key in ("status", "pivot_distance_m", "n_samples", "dwells_detected")},
        "frames": len(frames), "laser_ns": readings.kept_ns.tolist(), "first_ns": frames[0][f"{GVL}.nTimestamp"],
        "last_ns": frames[-1][f"{GVL}.nTimestamp"]}))

    plc = EmulatedPlc(port)
    plc.handler = handler = LockstepHandler(frames, plc, (outage[0], outage[1]) if outage else None, args.hold)
    declare_gantry(plc.handler)
    plc.start()

    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))

    def release(signum: int, frame: object) -> None:
        with handler.lock:
            handler.held = False
        print("released: the run starts", flush=True)

    signal.signal(signal.SIGUSR1, release)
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
    if args.at_once:
        publish_once(Header(frame_id="/calibration"))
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


# -- the test's side -------------------------------------------------------------------------------------------------
@dataclass
class MachineProcess:
    """This script started as a process by a test (`running_machine`): its PLC's port, its log and its result."""

    proc: subprocess.Popen[bytes]
    port: int
    log: Path
    result_json: Path

    def release(self) -> None:
        """Start the run of a machine started with ``hold``."""
        self.proc.send_signal(signal.SIGUSR1)
        self.wait_for("released", 30.0)

    def wait_for(self, text: str, bound: float, *others: subprocess.Popen[bytes]) -> None:
        """Wait up to ``bound`` s until the log holds ``text``; fail at once if it or one of ``others`` ends."""
        deadline = time.monotonic() + bound
        while text not in self.log.read_text(errors="replace"):
            for proc in (self.proc, *others):
                assert proc.poll() is None, f"{proc.args[:2]} ended: " + self.log.read_text(errors="replace")
            assert time.monotonic() < deadline, f"no {text!r} within {bound} s: " + self.log.read_text(
                errors="replace")
            time.sleep(0.2)

    def direct(self) -> dict[str, Any]:
        """What the machine wrote to RESULT_JSON (the direct calibrations, the frames and readings served)."""
        return dict(json.loads(self.result_json.read_text()))


@contextmanager
def running_machine(folder: Path, design: Path, truth: Path, seed: int, *, outage: tuple[int, int] | None = None,
                    at_once: bool = False, hold: bool = False,
                    env: Mapping[str, str] | None = None) -> Iterator[MachineProcess]:
    """This script as a process (the options as in the module docstring), serving its frames on a free port of
    127.0.0.1 once the context is entered (log ``folder/machine.log``, result ``folder/direct.json``); ended with
    SIGINT (SIGKILL if it must) at exit."""
    port, log_path = free_port(), folder / "machine.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, __file__, str(design), str(truth), str(seed), str(port), str(folder / "direct.json"),
             *(["--outage", f"{outage[0]}:{outage[1]}"] if outage else []), *(["--at-once"] if at_once else []),
             *(["--hold"] if hold else [])],
            env=dict(env) if env is not None else None, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    machine = MachineProcess(proc, port, log_path, folder / "direct.json")
    try:
        machine.wait_for("serving", 120.0)
        yield machine
    finally:
        end_process(proc)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
