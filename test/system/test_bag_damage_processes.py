"""Damaged and hostile bags at the installed executables (issue 9's reproductions): a corrupt MCAP index gave an
``OverflowError`` traceback in ``calibrate_bag`` and the player; a bag of type ``this/msg/Zen`` made the player run
``import this``. Now: one ``error:`` line each, the documented exit code, nothing imported."""

from __future__ import annotations

import struct
import subprocess
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from flexgantry_ros.bringup.processes import ament_environment, package_executable
from flexgantry_ros.core import bags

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
