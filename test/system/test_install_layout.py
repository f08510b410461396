"""The installed package as ``ros2 run`` finds it through the ament index, and its executables start and stop."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from process_helpers import end_process

from flexgantry_ros.core.machine.correction import build_correction_table, write_correction_csv
from flexgantry_ros.processes import ament_environment, package_executable

PACKAGE = "flexgantry_ros"
NODES = ("drive_emulator", "laser_interferometer", "trajectory_generator", "calibration", "sim_clock")
CONFIGURATIONS = ("1a", "1b", "2a", "2b")
PREFIX = Path(sys.prefix)  # the venv, an ament prefix
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def ament_prefix(monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(PREFIX))
    return PREFIX


def test_ament_index_resolves_the_package(ament_prefix: Path) -> None:
    assert Path(get_package_prefix(PACKAGE)) == ament_prefix
    share = Path(get_package_share_directory(PACKAGE))
    assert share == ament_prefix / "share" / PACKAGE
    assert (ament_prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    assert (share / "package.xml").is_file()
    assert (share / "LICENSE").read_bytes() == (Path(__file__).resolve().parents[2] / "LICENSE").read_bytes()
    for config in CONFIGURATIONS:
        assert (share / "config" / f"{config}.yaml").is_file()
        assert (share / "config" / f"{config}_truth.yaml").is_file()
    # Where ros2 launch flexgantry_ros <name>.launch.py finds them: the emulated and the real testbench's.
    launch_files = sorted(p.relative_to(REPO) for p in (REPO / "launch").glob("*.launch.py"))
    assert [p.name for p in launch_files] == ["real_testbench.launch.py", "testbench.launch.py"]
    for launch_file in launch_files:
        assert (share / launch_file).read_text() == (REPO / launch_file).read_text()


@pytest.mark.parametrize("name", (*NODES, "experiment", "export_table"))
def test_executable_is_installed_where_ros2_run_looks(ament_prefix: Path, name: str) -> None:
    path = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / name
    assert path.is_file() and os.access(path, os.X_OK)
    assert package_executable(name) == path


def test_experiment_executable_runs() -> None:
    env = ament_environment()
    proc = subprocess.run([str(package_executable("experiment", env)), "--help"], env=env, capture_output=True,
                          text=True, timeout=30, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    assert "--seed" in proc.stdout and "--config" in proc.stdout



def test_export_table_executable_exports_a_table_and_refuses_a_label_of_several_lines(tmp_path: Path) -> None:
    """The command the docs name (``ros2 run flexgantry_ros export_table``), as installed."""
    targets = np.linspace(-0.32, 0.32, 33)
    source = write_correction_csv(tmp_path, "correction_table_1a",
                                  build_correction_table(targets, 4e-6 * np.sin(9.0 * targets), 1.397))
    env = ament_environment()
    command = [str(package_executable("export_table", env)), str(source), "--format", "sinumerik-cec", "--out",
               str(tmp_path / "out")]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    (written,) = (tmp_path / "out").iterdir()
    assert done.stdout.startswith(f"{written}\n") and "; configuration: 1a" in written.read_text()
    refused = subprocess.run([*command, "--configuration", "1a\nM30"], env=env, capture_output=True, text=True,
                             timeout=60, stdin=subprocess.DEVNULL)
    assert refused.returncode == 2 and refused.stderr.startswith("error: export sinumerik-cec: configuration label")
    assert refused.stderr.count("\n") == 1 and [p.name for p in (tmp_path / "out").iterdir()] == [written.name]


STARTS = {
    "sim_clock": (["-p", "clock_step:=0.1"], "/", "sim_clock"),
    "drive_emulator": (["-r", "__ns:=/y1", "-p", "axis:=y1"], "/y1", "drive_emulator"),
    "laser_interferometer": ([], "/", "laser_interferometer"),
    "trajectory_generator": ([], "/", "trajectory_generator"),
    "calibration": (["-p", "output_dir:={tmp}"], "/", "calibration"),
}


@pytest.mark.parametrize("name", STARTS)
def test_node_executable_starts_and_stops_on_sigint(probe: tuple, tmp_path: Path, name: str) -> None:
    node, executor = probe
    args, namespace, node_name = STARTS[name]
    env = ament_environment()
    argv = [str(package_executable(name, env)), "--ros-args", *(a.format(tmp=tmp_path) for a in args)]
    log = tmp_path / "out.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 15.0
        while (node_name, namespace) not in node.get_node_names_and_namespaces():
            assert proc.poll() is None, f"{name} exited with {proc.returncode}:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"{name} did not appear in the graph:\n{log.read_text()}"
            executor.spin_once(timeout_sec=0.05)
        proc.send_signal(signal.SIGINT)
        proc.wait(10.0)
    finally:
        end_process(proc)
    output = log.read_text()
    assert proc.returncode == 0, output
    assert "Traceback" not in output
