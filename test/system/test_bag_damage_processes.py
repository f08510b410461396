"""Damaged and hostile bags at the installed executables (issue 9's reproductions): a corrupt MCAP index gave an
``OverflowError`` traceback in ``calibrate_bag`` and the player; a bag of type ``this/msg/Zen`` made the player run
``import this``; a full disk aborted the recorder. Now: one ``error:`` line each, the documented exit code, nothing
imported, and a recorder that stops recording but runs on until it is stopped."""

from __future__ import annotations

import signal
import struct
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from disk_faults import mounted_small_disk
from process_helpers import end_process
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import JointState

from flexgantry_ros.core.interfaces import DIAGNOSTICS_TOPIC
from flexgantry_ros.core.io import bags
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import ament_environment, package_executable

pytestmark = pytest.mark.fault("files")

T0 = 1_765_000_000_000_000_000
ZEN = "Beautiful is better than ugly"  # what `import this` prints


def _run(executable: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(package_executable(executable)), *args], env=ament_environment(),
                          capture_output=True, text=True, timeout=60)


def _bag_with_a_huge_summary_length(path: Path) -> Path:
    """A closed bag whose first summary record claims 2**63 bytes (rosbags: OverflowError on reading its index)."""
    with bags.BagWriter(path) as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for i in range(20):
            writer.write("/joint_states", T0 + i, bags.serialize(bags.joint_state(T0 + i, ["y1"], [0.0])))
    (file,) = path.glob("*.mcap")
    data = bytearray(file.read_bytes())
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 37 + 9)
    data[summary_start + 1:summary_start + 9] = struct.pack("<Q", 2**63)
    file.write_bytes(bytes(data))
    return file


def _one_error_line(done: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert "Traceback" not in done.stdout + done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_a_corrupt_index_is_one_line_in_calibrate_bag_and_the_player(tmp_path: Path) -> None:
    file = _bag_with_a_huge_summary_length(tmp_path / "bag")
    done = _run("calibrate_bag", str(tmp_path / "bag"), "--no-files")
    assert done.returncode == 1
    _one_error_line(done, str(file), "truncated or corrupt", "OverflowError")
    done = _run("player", "--ros-args", "-p", f"bag:={tmp_path / 'bag'}")
    assert done.returncode == 2
    _one_error_line(done, "cannot play parameter 'bag'", str(file), "truncated or corrupt")


def test_the_player_does_not_import_the_module_a_bag_type_names(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("string text", "this/msg/Zen"))
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/zen", "this/msg/Zen", typestore=store)
        writer.write(connection, T0, store.serialize_cdr(store.types["this/msg/Zen"](text="zen"), "this/msg/Zen"))
    done = _run("player", "--ros-args", "-p", f"bag:={tmp_path / 'bag'}")
    assert ZEN not in done.stdout + done.stderr  # `import this` prints the Zen of Python
    assert done.returncode == 2
    _one_error_line(done, "topic /zen: this/msg/Zen is not an installed ROS interface")


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 600 KiB tmpfs (needs root: skipped elsewhere)."""
    with mounted_small_disk(tmp_path / "disk") as disk:
        yield disk


def test_a_full_disk_stops_the_recorder_s_recording_not_the_recorder(small_disk: Path, probe: Any) -> None:
    node, executor = probe
    topic = "/bag_damage_test/joint_states"
    errors: list[DiagnosticStatus] = []
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, lambda m: errors.extend(
        s for s in m.status if s.level == DiagnosticStatus.ERROR), qos.LATCHED)
    publisher = node.create_publisher(JointState, topic, qos.SENSOR_STREAM)
    recorder = subprocess.Popen([str(package_executable("recorder")), "--ros-args", "-p", f"output_dir:={small_disk}",
                                 "-p", "name:=bag", "-p", f"topics:=['{topic}']", "-p", "chunk_size:=4096"],
                                env=ament_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline and recorder.poll() is None, "the recorder did not subscribe"
            executor.spin_once(timeout_sec=0.05)
        names = [f"joint_{i}" for i in range(40)]
        sent = 0
        while not errors:
            assert time.monotonic() < deadline, f"no error on {DIAGNOSTICS_TOPIC} after {sent} messages"
            assert recorder.poll() is None, "the recorder exited at the full disk"
            for _ in range(100):
                publisher.publish(JointState(name=names, position=[float(sent)] * len(names)))
                sent += 1
            executor.spin_once(timeout_sec=0.05)
        # It runs on, taking no more messages: what it is sent now changes nothing.
        until = time.monotonic() + 0.5
        while time.monotonic() < until:
            publisher.publish(JointState(name=names, position=[-1.0] * len(names)))
            executor.spin_once(timeout_sec=0.01)
        assert recorder.poll() is None, "the recorder exited at the full disk"
        recorder.send_signal(signal.SIGINT)
        _, stderr = recorder.communicate(timeout=20)
    finally:
        end_process(recorder)
        node.destroy_publisher(publisher)
    assert recorder.returncode == 1
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "No space left on device" in last and str(small_disk / "bag") in last
    assert errors[0].message == "recording stopped: " + last.removeprefix("error: ")
    positions = [float(m.message.position[0]) for m in bags.read_messages(small_disk / "bag")]
    assert 0 < len(positions) < sent and positions == [float(i) for i in range(len(positions))]
