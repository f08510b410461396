"""Emulator -> ADS -> bridge -> calibration, as separate processes: the bridge's d_G is the direct calibration's.

One process is the emulated machine of a short Section 5.1 run with its Y drives behind a PLC (test/system/
machine_behind_plc.py: the drives' outputs as PLC symbols in mm with the PLC clock, over real ADS on 127.0.0.1,
and the laser's yaw and the phases over DDS); ``twincat_bridge`` and ``calibration`` run as ``ros2 run`` starts
them, the bridge on wall time, the calibration on a sim clock (the run's machine time, which the PLC clock
counts). The d_G the calibration identifies from the bridge's streams lies within one standard error of
the same run calibrated directly (the ROS-free simulation's own calibration): the bridge delivers every frame once,
at its PLC stamp, converted from mm back to m. With the ADS server away for a second mid-run while the PLC goes
on (10 frames lost), the bridge reconnects, reports the gap, publishes every other frame once, and the calibration
sees the gap: the laser samples in it have no encoder data, their dwells are left out, the result is partial.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest
import yaml
from ads_plc import running_plc
from machine_behind_plc import running_machine
from process_helpers import end_process
from suite_processes import short_design

from flexgantry_ros.nodes import twincat_bridge
from flexgantry_ros.processes import ament_environment, package_executable, package_share

SEED = 5


#: Frames lost while the ADS server is away in the outage case (first lost frame, count): 1 s of a dwell.
OUTAGE = (50, 10)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("outage", [None, pytest.param(OUTAGE, marks=pytest.mark.fault("results"))],
                         ids=["steady", "outage"])
def test_the_calibration_on_the_bridge_finds_the_direct_runs_pivot_distance(
        tmp_path: Path, outage: tuple[int, int] | None) -> None:
    env = ament_environment()
    design = short_design(tmp_path / "short.yaml")
    truth = package_share(env) / "config" / "1a_truth.yaml"
    results = tmp_path / "results"
    names = ("bridge", "calibration", "sim_clock")
    logs = {name: open(tmp_path / f"{name}.log", "wb") for name in names}  # noqa: SIM115
    procs: list[subprocess.Popen[bytes]] = []
    with running_machine(tmp_path, design, truth, SEED, outage=outage, env=env) as machine:
        try:
            procs.append(subprocess.Popen(
                [str(package_executable("twincat_bridge", env)), "--ros-args", "-p", f"ip:=127.0.0.1:{machine.port}",
                 "-p", "timestamp.epoch:=unix", "-p", "cycle_time:=0.005", "-p", "y1.velocity:=''", "-p",
                 "y1.effort:=''", "-p", "y2.velocity:=''", "-p", "y2.effort:=''", "-p", "x3.velocity:=''", "-p",
                 "x3.effort:=''"],
                env=env, stdout=logs["bridge"], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
            # The PLC clock is the run's machine time (ns from 0, epoch unix), so the calibration runs on a sim clock
            # that waits for it: it reports (and the clock starts) only once every input of it has a publisher.
            machine.wait_for("frames served", 60.0, *procs)
            procs.append(subprocess.Popen(
                [str(package_executable("calibration", env)), "--ros-args", "--params-file", str(design),
                 "-p", f"output_dir:={results}", "-p", "use_sim_time:=true"], env=env, stdout=logs["calibration"],
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
            procs.append(subprocess.Popen(
                [str(package_executable("sim_clock", env)), "--ros-args", "-p", "participants:=['/calibration']"],
                env=env, stdout=logs["sim_clock"], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
            deadline = time.monotonic() + 150.0
            while not list(results.glob("pivot_distance_*.yaml")):
                for proc, name in zip(procs, names, strict=True):
                    assert proc.poll() is None, f"{name} ended: " + (tmp_path / f"{name}.log").read_text(
                        errors="replace")
                assert machine.proc.poll() is None, machine.log.read_text(errors="replace")
                assert time.monotonic() < deadline, "no result: " + (tmp_path / "calibration.log").read_text(
                    errors="replace")[-3000:]
                time.sleep(0.5)
            direct = machine.direct()
        finally:
            for proc in reversed(procs):
                end_process(proc)
            for log in logs.values():
                log.close()
    (result_file,) = results.glob("pivot_distance_*.yaml")
    result = yaml.safe_load(result_file.read_text())
    difference = abs(result["pivot_distance_m"] - direct["pivot_distance_m"])
    print(f"d_G over ADS {result['pivot_distance_m']!r} m ({result['status']}), direct "
          f"{direct['pivot_distance_m']!r} m, "
          f"difference {difference:.3g} m, standard error {direct['pivot_distance_stderr_m']:.3g} m")
    if outage is None:
        assert difference <= direct["pivot_distance_stderr_m"]
    else:
        # Fewer dwells: the fit on a subset of the samples differs from the full one with a standard deviation of
        # sqrt(se_subset^2 - se_full^2); the run is deterministic (the frames lost are fixed, not timed).
        spread = (result["pivot_distance_stderr_m"] ** 2 - direct["pivot_distance_stderr_m"] ** 2) ** 0.5
        assert difference <= 2.0 * spread
    assert f"all {direct['frames']} frames served" in (tmp_path / "machine.log").read_text(errors="replace")
    bridge_log = (tmp_path / "bridge.log").read_text(errors="replace")
    lost = outage[1] if outage else 0
    assert f"published {{'/y1/joint_states': {direct['frames'] - lost}," in bridge_log, bridge_log  # each frame once
    if outage is None:
        assert result["status"] == "complete" and difference == 0.0, result
        return
    # The outage: reconnected, the gap reported, and the calibration sees it as laser samples without encoder data.
    assert "lost the PLC" in bridge_log and "gap in the samples (link lost)" in bridge_log, bridge_log
    assert result["samples_without_encoder_data"] > 0 and result["status"] == "partial", result
    assert result["dwells_excluded"] and result["samples_used"] < result["samples_expected"], result


@pytest.mark.fault("arguments")
def test_the_executable_with_an_unknown_symbol_exits_1_with_one_error_line(tmp_path: Path) -> None:
    env = ament_environment()
    with running_plc() as plc:
        done = subprocess.run([str(package_executable("twincat_bridge", env)), "--ros-args", "-p", f"ip:={plc.ip}",
                               "-p", "y1.position:=GVL_Flexgantry.fY1Pos"], env=env, capture_output=True, text=True,
                              timeout=60)
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert done.returncode == 1, done.stderr
    assert len(errors) == 1 and "parameter 'y1.position'" in errors[0] and "symbol not found" in errors[0], done.stderr


@pytest.mark.fault("arguments")
def test_the_executable_with_a_malformed_ams_net_id_refuses_to_start_in_one_line() -> None:
    """Before, pyads' ValueError ("no valid netid") as a traceback at the first cycle, exit 1."""
    done = subprocess.run([str(package_executable("twincat_bridge", ament_environment())), "--ros-args", "-p",
                           "ams_net_id:=5.80.201.232.1", "-p", "ip:=127.0.0.1:1"], env=ament_environment(),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().splitlines() == ["error: parameter 'ams_net_id' = '5.80.201.232.1' is invalid: expected "
                                                "six dot-separated integers 0-255, like 5.80.201.232.1.1"], done.stderr


@pytest.mark.fault("files")
def test_the_executable_with_a_design_file_as_its_params_refuses_to_start_naming_the_template() -> None:
    """``ros2 run flexgantry_ros twincat_bridge --ros-args --params-file 1a.yaml``: the design file's ``/**`` section
    is no section of the bridge's, which would try a PLC at its default address (as the launch file refuses it)."""
    env = ament_environment()
    config = package_share() / "config"
    done = subprocess.run([str(package_executable("twincat_bridge", env)), "--ros-args", "--params-file",
                           str(config / "1a.yaml")], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --params-file {config / '1a.yaml'}: sets no parameter of "
                                                   "/twincat_bridge in a section of its own (a design file?"), lines
    assert str(config / "twincat_bridge.yaml") in lines[0], lines
    # The bridge's own file beside the design file passes the check (the bridge then starts and tries its PLC).
    assert twincat_bridge._files_problem([str(config / "1a.yaml"), str(config / "twincat_bridge.yaml")]) is None
