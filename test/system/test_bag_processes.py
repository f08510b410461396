"""Bags with the suite as processes: the main job records a run; the offline command and a replay into the
calibration executable give the online result; a recorder stopped by a signal leaves a complete bag, one killed
leaves a bag readable up to its last flushed chunk."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from process_helpers import end_process
from sensor_msgs.msg import JointState
from suite_processes import short_design

from flexgantry_ros.bringup.experiment import RunOptions, RunResult, run
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, PHASE_TOPIC, RESULT_TOPIC, YAW_TOPIC
from flexgantry_ros.core.io import bags
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import set_stamp
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import ProcessGroup, ament_environment, package_executable

CONFIG = Path(__file__).resolve().parents[2] / "config"
TOPIC = "/bag_test/joint_states"


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, Path]:
    tmp = tmp_path_factory.mktemp("recorded_run")
    design = short_design(tmp / "short.yaml")
    outcome = run(RunOptions(design=design, truth=CONFIG / "1a_truth.yaml", configuration="1a", seed=3,
                             output_dir=tmp / "out", timeout=60.0, progress=False, record=tmp / "bag"))
    return outcome, design


def _online(outcome: RunResult) -> dict[str, str]:
    return {k: v for k, v in outcome.result.items() if not k.startswith("_") and k != "result_file"}


def test_the_main_job_records_every_topic_of_the_suite(recorded_run: tuple[RunResult, Path]) -> None:
    outcome, _ = recorded_run
    assert outcome.bag is not None and outcome.exit_codes["recorder"] == 0
    topics = {t.topic: t for t in bags.bag_topics(outcome.bag)}
    assert {"/setpoint", "/clock", "/sim_progress", PHASE_TOPIC, YAW_TOPIC, RESULT_TOPIC, *ENCODER_TOPICS.values(),
            "/y1/ground_truth", "/y2/ground_truth", "/x3/joint_states"} <= set(topics)
    # Every phase event the trajectory generator announced, and every laser sample the calibration used.
    first = next(iter(bags.read_messages(outcome.bag, [PHASE_TOPIC]))).message.status[0]
    assert topics[PHASE_TOPIC].message_count == PhaseEvent.from_fields({kv.key: kv.value for kv in first.values}).count
    assert topics[YAW_TOPIC].message_count >= 108  # 10.8 s at 0.1 s


def test_offline_calibration_of_the_recorded_run_equals_the_online_one(recorded_run: tuple[RunResult, Path],
                                                                       tmp_path: Path) -> None:
    outcome, design = recorded_run
    done = subprocess.run([str(package_executable("calibrate_bag")), str(outcome.bag), "--params", str(design),
                           "--configuration", "1a", "--output-dir", str(tmp_path)],
                          env=ament_environment(), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (file,) = tmp_path.glob("pivot_distance_1a_*.yaml")
    offline = yaml.safe_load(file.read_text())
    assert {k: str(v) for k, v in offline.items()} == _online(outcome)
    assert (f"equal to the online result recorded in the bag: all {len(offline)} values identical"
            in done.stdout)


def test_the_recorded_run_without_its_phase_events_is_calibrated_from_the_positions(
        recorded_run: tuple[RunResult, Path], tmp_path: Path) -> None:
    outcome, design = recorded_run
    detecting = tmp_path / "detecting.yaml"  # the short profile's dwells last 1 s: detected from 0.8 s on
    document = yaml.safe_load(design.read_text())
    document["/calibration"]["ros__parameters"]["dwells"] = {"min_time": 0.8}
    detecting.write_text(yaml.safe_dump(document, sort_keys=False))
    done = subprocess.run([str(package_executable("calibrate_bag")), str(outcome.bag), "--params", str(detecting),
                           "--configuration", "1a", "--output-dir", str(tmp_path), "--dwells", "positions",
                           "--calibration", "pivot_distance"],
                          env=ament_environment(), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (file,) = tmp_path.glob("pivot_distance_1a_*.yaml")
    offline, online = yaml.safe_load(file.read_text()), _online(outcome)
    # The dwells the generator announced but the first and the last (doc/user_guide.md "On the real machine").
    assert offline["status"] == "complete" and offline["dwell_source"] == "positions"
    assert offline["dwells_detected"] == offline["n_dwells"] == int(online["n_dwells"]) - 2
    assert int(online["n_samples"]) - offline["n_samples"] == 2 * 5  # two dwells of 0.5 s windows
    difference = abs(offline["pivot_distance_m"] - float(online["pivot_distance_m"]))
    assert difference < float(online["pivot_distance_stderr_m"])
    assert "the online result used the phase events" in done.stdout


def test_the_player_drives_the_calibration_executable_to_the_online_result(
        recorded_run: tuple[RunResult, Path], probe: Any, tmp_path: Path) -> None:
    outcome, design = recorded_run
    node, executor = probe
    results: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
    inputs = [PHASE_TOPIC, YAW_TOPIC, *ENCODER_TOPICS.values()]
    env = ament_environment()
    with ProcessGroup(env, tmp_path / "logs") as group:
        group.start("calibration", [str(package_executable("calibration")), "--ros-args", "--params-file",
                                    str(design), "-p", "use_sim_time:=true", "-p", f"output_dir:={tmp_path}"])
        group.start("player", [str(package_executable("player")), "--ros-args", "-p", f"bag:={outcome.bag}",
                               "-p", "rate:=20.0", "-p", "topics:=[" + ",".join(inputs) + "]",
                               "-p", "wait_for_subscribers:=[" + ",".join([*inputs, "/clock"]) + "]"])
        deadline = time.monotonic() + 60.0
        while not results and time.monotonic() < deadline and not group.failed().get("calibration"):
            executor.spin_once(timeout_sec=0.1)
        assert results, f"no result; player log:\n{group.log('player')}\ncalibration log:\n{group.log('calibration')}"
    replayed = {kv.key: kv.value for kv in results[0].status[0].values if kv.key != "result_file"}
    assert replayed == _online(outcome)


#: The test node's current writer on TOPIC (one per recording).
_WRITER: dict[str, Any] = {}


def _publish(node: Any, executor: Any, n: int, start: int = 0) -> None:
    pub = _WRITER.get("pub") or _WRITER.setdefault("pub", node.create_publisher(JointState, TOPIC, qos.SENSOR_STREAM))
    for i in range(start, start + n):
        msg = JointState(name=["y1"], position=[float(i)], velocity=[0.0], effort=[0.0])
        set_stamp(msg.header.stamp, i + 1)
        pub.publish(msg)
    executor.spin_once(timeout_sec=0.01)


def _start_recorder(tmp_path: Path, node: Any, executor: Any) -> subprocess.Popen[bytes]:
    # A new writer for each recording: the stream is transient local, so a recorder would also get what the
    # previous test's writer still holds.
    if "pub" in _WRITER:
        node.destroy_publisher(_WRITER.pop("pub"))
    recorder = subprocess.Popen([str(package_executable("recorder")), "--ros-args", "-p", f"output_dir:={tmp_path}",
                                 "-p", "name:=bag", "-p", f"topics:=['{TOPIC}']", "-p", "chunk_size:=4096"],
                                env=ament_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _publish(node, executor, 0)
    deadline = time.monotonic() + 20.0
    while _WRITER["pub"].get_subscription_count() < 1:
        assert time.monotonic() < deadline and recorder.poll() is None, "the recorder did not subscribe"
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    return recorder


def _positions(bag: Path, salvage: bool = False) -> list[float]:
    return [float(m.message.position[0]) for m in bags.read_messages(bag, salvage=salvage)]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_recorder_stopped_by_a_signal_closes_a_complete_bag(sig: int, probe: Any, tmp_path: Path) -> None:
    node, executor = probe
    recorder = _start_recorder(tmp_path, node, executor)
    try:
        _publish(node, executor, 3000)
        time.sleep(1.0)
        os.kill(recorder.pid, sig)
        assert recorder.wait(20) == 0
    finally:
        end_process(recorder)
    assert _positions(tmp_path / "bag") == [float(i) for i in range(3000)]


def test_a_killed_recorder_leaves_a_bag_readable_up_to_its_last_flushed_chunk(probe: Any, tmp_path: Path) -> None:
    node, executor = probe
    recorder = _start_recorder(tmp_path, node, executor)
    try:
        _publish(node, executor, 3000)
        time.sleep(1.0)
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(10)
    finally:
        end_process(recorder)
    with pytest.raises(bags.BagError, match="salvage=True"):
        list(bags.read_messages(tmp_path / "bag"))
    got = _positions(tmp_path / "bag", salvage=True)
    # A prefix of what was published, in order, short of the 3000 by less than one 4096-byte chunk of messages.
    assert got == [float(i) for i in range(len(got))]
    record = 31 + len(bags.serialize(bags.joint_state(1, ["y1"], [0.0], [0.0], [0.0])))
    assert 3000 - 4096 // record <= len(got) <= 3000
