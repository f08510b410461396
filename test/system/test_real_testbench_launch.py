"""``launch/real_testbench.launch.py`` as installed: the real testbench's bring-up (issue 11).

The installed launch file runs against the stand-ins of the launch API (test/system/launch_stand_ins.py): the nodes
it asks for (the bridge with the user's params file, the calibration on wall time with the dwells from the
positions, the recorder for a laser export) and one clear line for each bad argument. Then the nodes it asks for
are started as launch_ros starts them against the test PLC (test/system/machine_behind_plc.py: a short Section 5.1
run of configuration 1a, its Y drives' encoder frames as PLC symbols over real ADS on 127.0.0.1, the laser's yaw
on ``/laser_interferometer/yaw`` as a laser driver publishes it), with a copy of the installed
``config/twincat_bridge.yaml`` as the user's params file. The PLC waits at its first sample until the calibration
logs that it receives every input (as an operator starts the experiment once the bring-up is up); then the
calibration, ended by ``~/fit`` as on the machine, identifies from the bridge's streams the d_G of the same run
calibrated directly with dwells from the positions, to the last digit; and one ``~/write_correction`` call writes a
table file into the PLC, read back equal.
"""

from __future__ import annotations

import time
import types
from pathlib import Path
from typing import Any

import launch_stand_ins
import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import Vector3Stamped
from launch_stand_ins import Node, command_line, from_launch, load_launch_file
from machine_behind_plc import running_machine
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from suite_processes import short_design

from flexgantry_ros.bringup.real_testbench_launch import ARGUMENTS
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, YAW_TOPIC
from flexgantry_ros.core.machine.correction import CorrectionTable, write_correction_csv
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import ProcessGroup, ament_environment, package_share

SEED = 5


@pytest.fixture
def launch_file(monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    """The installed launch file, imported with the stand-ins of launch and launch_ros."""
    return load_launch_file(monkeypatch, "real_testbench.launch.py")


def launched(launch_file: types.ModuleType, **arguments: str) -> list[Node]:
    """The Node actions of ``ros2 launch flexgantry_ros real_testbench.launch.py name:=value ...``."""
    return launch_stand_ins.launched(launch_file, [a.name for a in ARGUMENTS], **arguments)


def bridge_params(path: Path, **changes: Any) -> Path:
    """A copy of the installed config/twincat_bridge.yaml, as the user makes one, with ``changes`` by name."""
    document = yaml.safe_load((package_share() / "config" / "twincat_bridge.yaml").read_text(encoding="utf-8"))
    section = document["/twincat_bridge"]["ros__parameters"]
    for name, value in changes.items():
        *groups, last = name.split(".")
        target = section
        for group in groups:
            target = target[group]
        target[last] = value
    path.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    return path


def _table(folder: Path) -> Path:
    """A correction table file as the calibration writes one: 13 points over +-0.3 m, µm corrections."""
    positions = np.linspace(-0.3, 0.3, 13)
    y1 = 1e-6 * np.sin(positions * 7.0)
    return write_correction_csv(folder, "table", CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4))


def test_the_launch_file_starts_the_bridge_with_the_users_file_and_the_calibration_on_wall_time(
        launch_file: types.ModuleType, tmp_path: Path) -> None:
    bridge = str(bridge_params(tmp_path / "my_twincat_bridge.yaml"))
    config = package_share() / "config"
    nodes = [from_launch(n) for n in launched(launch_file, bridge_params=bridge)]
    assert nodes == [
        {"executable": "twincat_bridge", "namespace": "", "files": [bridge], "parameters": {"use_sim_time": False}},
        {"executable": "calibration", "namespace": "", "files": [str(config / "1a.yaml")], "parameters": {
            "use_sim_time": False, "output_dir": "flexgantry_output/results", "dwells.source": "positions",
            "dwells.profile": "step", "dwells.expected": 95}}]  # the dwells of the design file's step profile
    # A sweep after a Section 5.1 result, dwells from phase events, recorded, a table file for the bridge.
    result, table = tmp_path / "pivot_distance_2b.yaml", _table(tmp_path)
    result.write_text("p1_rad_per_m: 1.8\nstatus: complete\n")
    bridge_node, calibration, recorder = [from_launch(n) for n in launched(
        launch_file, bridge_params=bridge, design="2b.yaml", profile="sweep", dwells="phases",
        pivot_result=str(result), record="true", table_file=str(table), output_dir=str(tmp_path / "out"))]
    assert bridge_node["parameters"] == {"use_sim_time": False, "table_file": str(table)}
    assert calibration["files"] == [str(config / "2b.yaml")] and calibration["parameters"] == {
        "use_sim_time": False, "output_dir": str(tmp_path / "out" / "results"), "dwells.source": "phases",
        "dwells.profile": "sweep", "pivot_result_file": str(result)}
    # A partial Section 5.1 result only when asked for by name: the calibration is told so.
    partial = tmp_path / "pivot_distance_partial.yaml"
    partial.write_text("p1_rad_per_m: 1.8\nstatus: partial\nmissing: [dwell 7 short]\n")
    _, allowed, _ = [from_launch(n) for n in launched(
        launch_file, bridge_params=bridge, profile="sweep", pivot_result=str(partial), record="true",
        allow_partial_pivot_result="true")]
    assert allowed["parameters"]["pivot_result_file"] == str(partial)
    assert allowed["parameters"]["allow_partial_pivot_result"] is True
    assert recorder == {"executable": "recorder", "namespace": "", "files": [], "parameters": {
        "use_sim_time": False, "output_dir": str(tmp_path / "out" / "bags")}}
    # The laser's export: the bridge's streams recorded for import_laser, no calibration online.
    assert [n["executable"] for n in map(from_launch, launched(launch_file, bridge_params=bridge, laser="export",
                                                               profile="sweep"))] == ["twincat_bridge", "recorder"]


def test_the_launch_arguments_are_checked_with_one_line_each(launch_file: types.ModuleType, tmp_path: Path) -> None:
    bridge = str(bridge_params(tmp_path / "bridge.yaml"))
    (tmp_path / "latin1.yaml").write_bytes("/twincat_bridge:\n  ros__parameters:\n    ip: 'Gerät'\n".encode("latin-1"))
    (tmp_path / "broken.yaml").write_text("/twincat_bridge: [ros__parameters\n", encoding="utf-8")
    (tmp_path / "other.yaml").write_text("/calibration:\n  ros__parameters:\n    settling_time: 0.5\n")
    (tmp_path / "short_dwells.yaml").write_text("/calibration:\n  ros__parameters:\n    dwells:\n      min_time: 0.4\n")
    (tmp_path / "bad_table.csv").write_text("position,y1_correction,y2_correction\n0.0,nan,0.0\n")
    (tmp_path / "partial.yaml").write_text("p1_rad_per_m: 1.8\nstatus: partial\nmissing: [dwell 7 short]\n")
    for arguments, words in (
            ({}, "bridge_params is required: twincat_bridge's params file (copy "),
            ({"bridge_params": str(tmp_path / "missing.yaml")}, "missing.yaml': no such file"),
            ({"bridge_params": str(tmp_path)}, "no such file"),
            ({"bridge_params": str(tmp_path / "latin1.yaml")}, "cannot be read as a params file: 'utf-8' codec"),
            ({"bridge_params": str(tmp_path / "broken.yaml")}, "cannot be read as a params file: while parsing"),
            ({"bridge_params": str(tmp_path / "other.yaml")}, "sets no parameter of /twincat_bridge"),
            ({"bridge_params": str(bridge_params(tmp_path / "port.yaml", port=0))},
             "parameter 'port' of /twincat_bridge = 0 is invalid"),
            ({"bridge_params": bridge, "profile": "ramp"}, "profile:='ramp': expected one of step, sweep"),
            ({"bridge_params": bridge, "dwells": "guess"}, "dwells:='guess': expected one of phases, positions"),
            ({"bridge_params": bridge, "laser": "usb"}, "laser:='usb': expected one of topic, export"),
            ({"bridge_params": bridge, "record": "yes"}, "record:='yes': expected one of false, true"),
            ({"bridge_params": bridge, "design": "3c.yaml"}, "launch argument design: no such params file"),
            ({"bridge_params": bridge, "design": str(tmp_path / "short_dwells.yaml")},
             "'dwells.min_time' = 0.4 s is invalid: expected more than settling_time"),
            ({"bridge_params": bridge, "profile": "sweep"}, "give p1:=<rad/m> or pivot_result:="),
            ({"bridge_params": bridge, "profile": "sweep", "p1": "-1"}, "p1:='-1': expected a slope > 0 rad/m"),
            ({"bridge_params": bridge, "p1": "steep"}, "p1:='steep': expected a number"),
            ({"bridge_params": bridge, "p1": "1.4", "pivot_result": bridge}, "give one of them, not both"),
            ({"bridge_params": bridge, "pivot_result": str(tmp_path / "none.yaml")}, "none.yaml': no such file"),
            ({"bridge_params": bridge, "pivot_result": str(tmp_path / "partial.yaml")},
             "the Section 5.1 result is partial (dwell 7 short): expected a complete one"),
            ({"bridge_params": bridge, "pivot_result": str(tmp_path / "partial.yaml"),
              "allow_partial_pivot_result": "maybe"},
             "allow_partial_pivot_result:='maybe': expected one of false, true"),
            ({"bridge_params": bridge, "table_file": str(tmp_path / "bad_table.csv")}, "table_file:="),
            ({"bridge_params": bridge, "output_dir": " "}, "output_dir:='': expected the folder")):
        with pytest.raises(ValueError) as info:
            launched(launch_file, **arguments)
        assert words in str(info.value) and "\n" not in str(info.value), (arguments, str(info.value))


def _call(probe: tuple[rclpy.node.Node, SingleThreadedExecutor], service: str, bound: float) -> Trigger.Response:
    """``ros2 service call <service> std_srvs/srv/Trigger``, waiting at most ``bound`` s."""
    node, executor = probe
    client = node.create_client(Trigger, service)
    try:
        deadline = time.monotonic() + bound
        while not client.service_is_ready():
            assert time.monotonic() < deadline, f"no {service} within {bound} s"
            executor.spin_once(timeout_sec=0.1)
        future = client.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=max(0.0, deadline - time.monotonic()))
        assert future.done(), f"{service} did not answer within {bound} s"
        response: Trigger.Response = future.result()
        return response
    finally:
        node.destroy_client(client)


@pytest.mark.timeout(240)
def test_the_launched_bridge_and_calibration_identify_d_g_from_the_plcs_streams_and_write_the_table(
        launch_file: types.ModuleType, probe: tuple[rclpy.node.Node, SingleThreadedExecutor], tmp_path: Path) -> None:
    env = ament_environment()
    design = short_design(tmp_path / "short.yaml")
    truth = package_share(env) / "config" / "1a_truth.yaml"
    node, executor = probe
    counts = {topic: 0 for topic in (*ENCODER_TOPICS.values(), YAW_TOPIC)}

    def count(topic: str) -> Any:
        return lambda msg: counts.__setitem__(topic, counts[topic] + 1)

    subscriptions = [node.create_subscription(JointState, topic, count(topic), qos.SENSOR_STREAM)
                     for topic in ENCODER_TOPICS.values()]
    subscriptions.append(node.create_subscription(Vector3Stamped, YAW_TOPIC, count(YAW_TOPIC), qos.SENSOR_STREAM))
    try:
        with running_machine(tmp_path, design, truth, SEED, at_once=True, hold=True, env=env) as machine:
            direct = machine.direct()
            # The user's copy of the example file: the PLC's address, and its clock counting the run's time from
            # 1970 (the test PLC's frames start at 0 ns).
            users_file = bridge_params(tmp_path / "my_twincat_bridge.yaml", ip=f"127.0.0.1:{machine.port}",
                                       **{"timestamp.epoch": "unix"})
            nodes = launched(launch_file, bridge_params=str(users_file), design=str(design),
                             output_dir=str(tmp_path / "out"), table_file=str(_table(tmp_path)))
            with ProcessGroup(env, tmp_path / "logs") as group:
                for action in nodes:
                    group.start(launch_stand_ins.label(action), command_line(action, env, tmp_path))
                # As on the machine, the experiment starts once the calibration receives every input (the PLC
                # waiting at its first sample, the yaw published): from then on it gets each frame as it comes.
                deadline = time.monotonic() + 120.0
                while not all(f"receiving {topic}" in group.log("calibration") for topic in counts):
                    assert not group.failed(), {label: group.log(label)[-2000:] for label in group.failed()}
                    assert time.monotonic() < deadline, group.log("calibration")[-2000:]
                    time.sleep(0.2)
                machine.release()
                # Every frame and reading seen by the test: the calibration, subscribed to the same writers, has them
                # too (what decides its last dwell came a second of machine time before the last frame).
                expected = {**{topic: direct["frames"] for topic in ENCODER_TOPICS.values()},
                            YAW_TOPIC: len(direct["laser_ns"])}
                while counts != expected:
                    assert not group.failed(), {label: group.log(label)[-2000:] for label in group.failed()}
                    assert time.monotonic() < deadline, (counts, expected)
                    executor.spin_once(timeout_sec=0.1)
                fit = _call(probe, "/calibration/fit", 30.0)
                written = _call(probe, "/twincat_bridge/write_correction", 30.0)
                assert not group.failed(), {label: group.log(label)[-2000:] for label in group.failed()}
    finally:
        for subscription in subscriptions:
            node.destroy_subscription(subscription)
    assert fit.success, fit.message
    (result_file,) = (tmp_path / "out" / "results").glob("pivot_distance_*.yaml")
    result = yaml.safe_load(result_file.read_text(encoding="utf-8"))
    print(f"d_G from the launched bring-up {result['pivot_distance_m']!r} m ({result['status']}, "
          f"{result['n_samples']} samples in {result['dwells_detected']} dwells), direct with dwells from the "
          f"positions {direct['positions']['pivot_distance_m']!r} m, with phase events "
          f"{direct['pivot_distance_m']!r} m")
    assert result["status"] == "complete" and result["dwell_source"] == "positions", result
    for key in ("pivot_distance_m", "n_samples", "dwells_detected"):
        assert result[key] == direct["positions"][key], key
    assert written.success and "read it back equal: 13 points" in written.message, written.message


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("ams_net_id", ["5.80.201.232.1", "5.80.201.232.1.256", "plc.local"])
def test_a_malformed_ams_net_id_in_the_bridge_params_is_refused_in_one_line(
        launch_file: types.ModuleType, tmp_path: Path, ams_net_id: str) -> None:
    path = bridge_params(tmp_path / "bridge.yaml", ams_net_id=ams_net_id)
    with pytest.raises(ValueError) as info:
        launched(launch_file, bridge_params=str(path))
    assert str(info.value) == (f"launch argument bridge_params:={str(path)!r}: parameter 'ams_net_id' = "
                               f"{ams_net_id!r} is invalid: expected six dot-separated integers 0-255, like "
                               "5.80.201.232.1.1")


@pytest.mark.fault("files")
@pytest.mark.parametrize("kind", ["design", "wildcard"])
def test_a_bridge_params_file_without_a_section_of_the_bridge_is_refused_naming_the_template(
        launch_file: types.ModuleType, tmp_path: Path, kind: str) -> None:
    """Before, a design file's ``/**`` section counted as the bridge's, which tried a PLC at its default address."""
    if kind == "design":
        path = package_share() / "config" / "1a.yaml"
    else:
        path = tmp_path / "everyone.yaml"
        path.write_text("/**:\n  ros__parameters:\n    ams_net_id: '5.80.201.232.1.1'\n    ip: '192.168.0.10'\n")
    with pytest.raises(ValueError) as info:
        launched(launch_file, bridge_params=str(path))
    message = str(info.value)
    assert message.startswith(f"launch argument bridge_params:={str(path)!r}: sets no parameter of /twincat_bridge "
                              "in a section of its own") and "\n" not in message, message
    assert str(package_share() / "config" / "twincat_bridge.yaml") in message
    assert ("a design file?" in message) == (kind == "design"), message
