"""A node with an invalid parameter refuses to start and says which parameter and what is allowed."""

from __future__ import annotations

import signal
import subprocess

import pytest
from ros_harness import Ros, overrides

from flexgantry_ros.nodes.base import StartupError
from flexgantry_ros.nodes.calibration import CalibrationNode
from flexgantry_ros.nodes.drive_emulator import DriveEmulatorNode
from flexgantry_ros.nodes.sim_clock import SimClock
from flexgantry_ros.nodes.trajectory_generator import TrajectoryGeneratorNode
from flexgantry_ros.processes import ament_environment, package_executable

pytestmark = pytest.mark.fault("arguments")

# (node class, executable, parameters, words the message must contain)
INVALID = {
    "drive publish_period below range": (DriveEmulatorNode, "drive_emulator", {"axis": "y1", "publish_period": -1.0},
                                         ["'publish_period'", "[0.001, 1.0] s"]),
    "drive publish_period above range": (DriveEmulatorNode, "drive_emulator", {"axis": "y1", "publish_period": 2.0},
                                         ["'publish_period'", "[0.001, 1.0] s"]),
    "drive unknown axis": (DriveEmulatorNode, "drive_emulator", {"axis": "z9"}, ["'axis'", "'z9'", "y1, y2, x3"]),
    "drive without axis": (DriveEmulatorNode, "drive_emulator", {}, ["'axis'", "y1, y2, x3"]),
    "drive ground_truth_period between frames": (DriveEmulatorNode, "drive_emulator",
                                                 {"axis": "y1", "publish_period": 0.1, "ground_truth_period": 0.15},
                                                 ["'ground_truth_period' = 0.15 s", "whole multiple", "0.1 s"]),
    "trajectory dwell as int": (TrajectoryGeneratorNode, "trajectory_generator", {"dwell": 4},
                                ["'dwell'", "floating-point"]),
    "sim_clock lag below step": (SimClock, "sim_clock", {"clock_step": 0.5, "lag": 0.1},
                                 ["'lag'", "'clock_step'", ">="]),
    "calibration unknown export format": (CalibrationNode, "calibration", {"export_formats": ["sinumerik"]},
                                          ["'export_formats'", "'sinumerik'", "sinumerik-cec"]),
}


def _end(proc: subprocess.Popen) -> None:
    """End a process that is still running: SIGINT, then SIGKILL."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def _ros_arg(value: object) -> str:
    return repr(value) if isinstance(value, str) else str(value)


@pytest.mark.parametrize("case", INVALID.values(), ids=INVALID.keys())
def test_invalid_parameter_refuses_to_start(ros: Ros, case: tuple) -> None:
    node_class, _, params, words = case
    with pytest.raises(StartupError) as info:
        node_class(context=ros.context, parameter_overrides=overrides(**params))
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("case", INVALID.values(), ids=INVALID.keys())
def test_executable_exits_2_with_the_reason(case: tuple) -> None:
    """run_node, the process main: exit code 2, the parameter and what is allowed on stderr, no traceback."""
    _, executable, params, words = case
    env = ament_environment()
    argv = [str(package_executable(executable, env)), "--ros-args"]
    for name, value in params.items():
        argv += ["-p", f"{name}:={_ros_arg(value)}"]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            text=True)
    try:
        _, stderr = proc.communicate(timeout=20)
    finally:
        _end(proc)
    assert proc.returncode == 2, stderr
    assert "Traceback" not in stderr
    assert stderr.startswith("error: parameter"), stderr
    for word in words:
        assert word in stderr
