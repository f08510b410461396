"""Every node's executable: ``--help`` prints its usage and parameters; a bad params file or joint file is one
line and exit 2 (no rcl stack, no traceback). Run as ``ros2 run`` starts them, from the installed package."""

from __future__ import annotations

import os
import select
import signal
import subprocess
from pathlib import Path

import pytest
from readme_tables import node_modules

from flexgantry_ros.processes import ament_environment, package_executable

NODES = sorted(m.__name__.rsplit(".", 1)[-1] for m in node_modules())


def _run(argv: list[str], timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    env = ament_environment()
    proc = subprocess.Popen([str(package_executable(argv[0], env)), *argv[1:]], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        pytest.fail(f"{argv} did not exit within {timeout} s:\n{err}")
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


def test_node_modules_found() -> None:
    assert {"calibration", "drive_emulator", "laser_interferometer", "player", "recorder", "sim_clock",
            "trajectory_generator"} <= set(NODES)


@pytest.mark.parametrize("node", NODES)
def test_help_prints_the_parameters_and_exits_0(node: str) -> None:
    """One usage on stdout, nothing on stderr, exit 0, without starting the node: also with arguments it would
    refuse to start with (several nodes refuse their defaults, e.g. drive_emulator without an axis)."""
    module = next(m for m in node_modules() if m.__name__.endswith("." + node))
    for argv in ([node, "--help"], [node, "-h", "--ros-args", "--params-file", "/nonexistent.yaml"]):
        done = _run(argv)
        assert done.returncode == 0, done.stderr
        assert done.stdout.startswith(f"usage: {node} ") and done.stdout.count("usage:") == 1, done.stdout
        for spec in module.PARAMETERS:
            assert f"\n  {spec.name} = " in done.stdout
        assert done.stderr == ""


@pytest.mark.fault("files")
@pytest.mark.parametrize("node", NODES)
def test_missing_params_file_is_one_line(node: str, tmp_path: Path) -> None:
    missing = tmp_path / "missing.yaml"
    done = _run([node, "--ros-args", "--params-file", str(missing)])
    assert done.returncode == 2, done.stderr
    assert done.stderr == f"error: --params-file {missing}: no such file\n"


# (file bytes or None for a directory, words of the message)
BAD_FILES = {
    "directory": (None, ["is a directory"]),
    "binary": (b"\x00\x01\x02\xff\xfe", ["not a UTF-8 text file"]),
    "latin-1": ("/**:\n  ros__parameters:\n    frame_id: \u00e9\n".encode("latin-1"), ["not a UTF-8 text file"]),
    "malformed YAML": (b"/**:\n  ros__parameters:\n    a: [1\n", ["not valid YAML", "line"]),
    "wrong layout": (b"laser_interferometer:\n  seed: 3\n", ["ros__parameters"]),
}

# Issue 25: aliases expanded until memory ran out, deep nesting was a RecursionError (a traceback).
UNBOUNDED_FILES = {
    "aliases": (b"/**:\n  ros__parameters:\n    a: &x {b: 1}\n    c: *x\n", ["anchors and aliases", "line 3"]),
    "deep nesting": (b"/**:\n  ros__parameters:\n    a: " + b"[" * 3000 + b"]" * 3000 + b"\n",
                     ["nested deeper than 32", "line 3"]),
}


@pytest.mark.fault("files")
@pytest.mark.parametrize("case", BAD_FILES.values(), ids=BAD_FILES.keys())
def test_bad_params_file_is_one_line(case: tuple[bytes | None, list[str]], tmp_path: Path) -> None:
    _is_one_line(case, tmp_path)


@pytest.mark.fault("unbounded")
@pytest.mark.parametrize("case", UNBOUNDED_FILES.values(), ids=UNBOUNDED_FILES.keys())
def test_params_file_with_aliases_or_deep_nesting_is_one_line(case: tuple[bytes, list[str]], tmp_path: Path) -> None:
    _is_one_line(case, tmp_path)


def _is_one_line(case: tuple[bytes | None, list[str]], tmp_path: Path) -> None:
    text, words = case
    path = tmp_path / "params.yaml"
    if text is None:
        path.mkdir()
    else:
        path.write_bytes(text)
    done = _run(["laser_interferometer", "--ros-args", "--params-file", str(path)])
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --params-file {path}: "), done.stderr
    for word in words:
        assert word in lines[0]


@pytest.mark.fault("arguments")
def test_ros_argument_rcl_refuses_is_one_error_line() -> None:
    done = _run(["sim_clock", "--ros-args", "-p", "rate"])
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert [line for line in done.stderr.splitlines() if line.startswith("error: invalid ROS arguments")]


@pytest.mark.fault("files")
@pytest.mark.parametrize("text", [b"links: [\n", b"\xff\xfe\x00"], ids=["malformed YAML", "binary"])
def test_malformed_joint_file_is_one_line(text: bytes, tmp_path: Path) -> None:
    path = tmp_path / "joint.yaml"
    path.write_bytes(text)
    done = _run(["drive_emulator", "--ros-args", "-p", "axis:=y1", "-p", f"joints.file:={path}"])
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: the joints cannot be modelled: {path}: "), done.stderr
    assert len(done.stderr.splitlines()) == 1, done.stderr


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("label", ["123", "true", "~", "a: b", "it's"])
def test_quoted_label_is_a_string(label: str) -> None:
    """The runner quotes labels (`flexgantry_ros.bringup.experiment.ros_string`): rcl then reads a string."""
    from flexgantry_ros.bringup.experiment import ros_string

    done = _run(["drive_emulator", "--ros-args", "-p", "axis:=y1", "-p", f"configuration:={ros_string(label)}"])
    # A string label is taken as a configuration name (and is unknown): not refused for its type.
    assert done.returncode == 2, done.stderr
    assert f"unknown joint configuration {label!r}" in done.stderr, done.stderr


@pytest.mark.fault("unbounded")
def test_a_fifo_as_correction_file_holds_neither_the_generator_nor_its_signals(tmp_path: Path) -> None:
    """Issue 25: the generator waited in open() for a writer of the FIFO, and SIGINT and SIGTERM waited with it.
    Now it refuses the table at once, runs uncorrected and stops on SIGTERM."""
    fifo = tmp_path / "table.csv"
    os.mkfifo(fifo)
    env = ament_environment()
    proc = subprocess.Popen([str(package_executable("trajectory_generator", env)), "--ros-args", "-p",
                             f"correction_file:={fifo}"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        assert proc.stderr is not None
        # The node's first line: the refusal (nothing comes from a node blocked in open()).
        ready, _, _ = select.select([proc.stderr], [], [], 15.0)
        line = proc.stderr.readline() if ready else ""
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # let the reader out of its open()
        proc.kill()
        proc.communicate()
        pytest.fail("the trajectory generator did not stop on SIGTERM while its correction_file is a FIFO")
    assert proc.returncode == 0, line + err
    assert (f"correction table refused, running uncorrected: parameter 'correction_file': {fifo}: is a FIFO, not a "
            "regular file; expected a correction table") in line, line + err
