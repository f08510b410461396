"""``launch/testbench.launch.py`` as installed starts the testbench the runner starts (issue 10).

ROS 2's ``launch`` and ``launch_ros`` are not on PyPI for Jazzy (only a ROS 2 install has them), so the installed
launch file's ``generate_launch_description()`` runs here against minimal stand-ins of the Jazzy API it uses
(test/system/launch_stand_ins.py), which record the actions and their arguments. The nodes the launch file asks for
are compared with the command lines the runner starts for the same configuration, and then started as
``launch_ros`` starts them (``--params-file`` per file, the parameters as one more params file under the node's
name) and run to the end: the result is the core simulation's.
"""

from __future__ import annotations

import dataclasses
import time
import types
from pathlib import Path
from typing import Any

import launch_stand_ins
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from launch_stand_ins import Node, command_line, from_launch, load_launch_file
from rclpy.executors import SingleThreadedExecutor

from flexgantry_ros.bringup.experiment import command_lines, suite_of
from flexgantry_ros.bringup.testbench_launch import ARGUMENTS
from flexgantry_ros.cli.experiment import parse_args
from flexgantry_ros.core.interfaces import RESULT_TOPIC
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.testbench import SIM_CLOCK
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import (
    ProcessGroup,
    ament_environment,
    package_share,
    suite_environment,
)


@pytest.fixture
def launch_file(monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    """The installed launch file, imported with the stand-ins of launch and launch_ros."""
    return load_launch_file(monkeypatch, "testbench.launch.py")


def launched(launch_file: types.ModuleType, **arguments: str) -> list[Node]:
    """The Node actions of ``ros2 launch flexgantry_ros testbench.launch.py name:=value ...``."""
    return launch_stand_ins.launched(launch_file, [a.name for a in ARGUMENTS], **arguments)


def _from_runner(argv: list[str]) -> dict[str, Any]:
    """The same of a runner's command line: ``<exe> --ros-args [-r __ns:=NS] [--params-file F]... [-p N:=V]...``."""
    out: dict[str, Any] = {"executable": Path(argv[0]).name, "namespace": "", "files": [], "parameters": {}}
    assert argv[1] == "--ros-args"
    for flag, value in zip(argv[2::2], argv[3::2], strict=True):
        if flag == "-r":
            assert value.startswith("__ns:=")
            out["namespace"] = value.removeprefix("__ns:=")
        elif flag == "--params-file":
            out["files"].append(value)
        else:
            assert flag == "-p"
            name, text = value.split(":=", 1)
            out["parameters"][name] = yaml.safe_load(text)  # as rcl reads a -p value
    return out


CASES = {
    "1b Section 5.1": ({"configuration": "1b"}, ["--config", "1b", "--section", "5.1"]),
    "2a Section 5.1 seed 7, monolithic, slow": (
        {"configuration": "2a", "seed": "7", "machine": "monolithic.yaml", "rate": "2.0", "clock_step": "0.1",
         "lag": "0.5", "output_dir": "elsewhere"},
        ["--config", "2a", "--section", "5.1", "--seed", "7", "--machine", "{config}/monolithic.yaml", "--rate", "2",
         "--clock-step", "0.1", "--lag", "0.5", "--output-dir", "elsewhere"]),
    "2b Section 5.2": ({"configuration": "2b", "experiment": "sweep", "p1": "1.807"},
                       ["--config", "2b", "--section", "5.2", "--p1", "1.807", "--correction", "bidirectional"]),
    "1a Section 5.2, a table per direction": (
        {"experiment": "sweep", "p1": "1.397", "correction_mode": "directional"},
        ["--section", "5.2", "--p1", "1.397", "--correction", "directional"]),
    # The clock's step and lag by the rate when not given (ClockOptions.paced), as the runner resolves them.
    "1a Section 5.1 at real time": ({"rate": "1.0"}, ["--section", "5.1", "--rate", "1"]),
    "1a Section 5.1 at real time, a lag": ({"rate": "1.0", "lag": "4.0"},
                                           ["--section", "5.1", "--rate", "1", "--lag", "4"]),
}


@pytest.mark.parametrize("case", CASES)
def test_the_launch_file_starts_the_nodes_the_runner_starts(launch_file: types.ModuleType, case: str) -> None:
    arguments, runner_argv = CASES[case]
    opts, sections, sweep_file, p1, _, corrections = parse_args([a.format(config=package_share() / "config")
                                                                 for a in runner_argv])
    if sections == ["5.2"]:  # as main() runs the sweep
        (mode,) = corrections
        opts = dataclasses.replace(opts, sweep_file=sweep_file, p1=p1, correction_mode=mode)
    runner = {label: _from_runner(argv) for label, argv in command_lines(suite_of(opts), suite_environment(7)).items()}
    nodes = [from_launch(n) for n in launched(launch_file, **arguments)]
    assert [(n["executable"], n["namespace"]) for n in nodes] == [(r["executable"], r["namespace"])
                                                                  for r in runner.values()]
    for node, (label, started) in zip(nodes, runner.items(), strict=True):
        if label == SIM_CLOCK.label:
            # The two differences: the runner starts the clock through ~/start once it has seen every stream
            # matched, a launched clock by itself once every node has reported; and the runner stops it after the
            # experiment (its run ends with the result), a launched testbench runs on.
            assert started["parameters"].pop("autostart") is False and node["parameters"].pop("autostart") is True
            assert started["parameters"].pop("end_time") == suite_of(opts).end_time() > 0
            assert "end_time" not in node["parameters"]
        assert node == started, label


def test_the_launch_arguments_are_checked_with_one_line_each(launch_file: types.ModuleType) -> None:
    for arguments, words in (({"seed": "-1"}, "seed:='-1': expected an integer >= 0"),
                             ({"configuration": "3c"}, "configuration:='3c': expected one of 1a, 1b, 2a, 2b"),
                             ({"clock_step": "1.0", "lag": "0.5"}, "'lag' = 0.5 s must be >= 'clock_step' = 1.0 s"),
                             ({"machine": "nonexistent.yaml"}, "no such params file"),
                             ({"rate": "fast"}, "rate:='fast': expected a number")):
        with pytest.raises(ValueError) as info:
            launched(launch_file, **arguments)
        assert words in str(info.value) and "\n" not in str(info.value)


def test_the_launched_testbench_gives_the_core_simulations_result(
        launch_file: types.ModuleType, probe: tuple[rclpy.node.Node, SingleThreadedExecutor], tmp_path: Path) -> None:
    """What ``ros2 launch`` would start, started: each node as launch_ros runs it, the clock on its own."""
    nodes = launched(launch_file, configuration="1a", seed="5", output_dir=str(tmp_path / "out"))
    node, executor = probe
    results: list[DiagnosticArray] = []
    subscription = node.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
    env = ament_environment()
    try:
        with ProcessGroup(env, tmp_path / "logs") as group:
            for action in nodes:
                group.start(launch_stand_ins.label(action), command_line(action, env, tmp_path))
            deadline = time.monotonic() + 180.0
            while not results:
                assert not group.failed(), {label: group.log(label)[-2000:] for label in group.failed()}
                assert time.monotonic() < deadline, "no result within 180 s"
                executor.spin_once(timeout_sec=0.1)
    finally:
        node.destroy_subscription(subscription)
    values = {kv.key: kv.value for kv in results[0].status[0].values}
    assert values["status"] == "complete", results[0].status[0].message
    result = yaml.safe_load(Path(values["result_file"]).read_text(encoding="utf-8"))
    config = package_share() / "config"
    core = simulate_pivot_experiment(config / "1a.yaml", config / "1a_truth.yaml", seed=5).fit.to_dict()
    assert result["n_samples"] == core["n_samples"] == 97 * 35
    for key in ("pivot_distance_m", "p1_rad_per_m", "p0_rad", "residual_mean_abs_rad", "pivot_distance_stderr_m"):
        assert result[key] == core[key], key
