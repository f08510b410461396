"""Tests of the ROS-free Section 5.1 experiment: it finds the truth, is reproducible, and reads params as ROS does."""

import dataclasses
import functools
import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.joints import bridge_yaw_stiffness, max_x_rel
from flexgantry_ros.core.machine.laser import BridgeTruth, LaserInterferometer, LaserInterferometerParams, LaserParams
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.protocols.trajectory import StepProfileParams
from flexgantry_ros.core.simulation.pivot_experiment import (
    SimulationResult,
    load_params_files,
    node_parameters,
    simulate_pivot_experiment,
)

CONFIG = Path(__file__).resolve().parents[2] / "config"


@functools.cache
def run(configuration: str, seed: int) -> SimulationResult:
    return simulate_pivot_experiment(CONFIG / f"{configuration}.yaml", CONFIG / f"{configuration}_truth.yaml", seed)


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_recovers_the_true_pivot_distance_within_three_standard_errors(configuration: str) -> None:
    result = run(configuration, 0)
    fit = result.fit
    assert abs(fit.pivot_distance - result.truth_pivot_distance) <= 3.0 * fit.pivot_distance_stderr
    # The paper's protocol: 97 dwells of 17 levels, 35 samples each (4 s at 0.1 s, less 0.5 s of settling).
    assert fit.n_levels == 17
    assert fit.n_samples == 97 * 35
    assert len(set(result.samples.dwell_index.tolist())) == 97
    # And the calibration knew to expect exactly those: the result is complete.
    assert result.completeness.complete and result.completeness.samples_expected == 97 * 35
    assert result.saturated_frames == 0
    # The loops hold the encoder readings at the setpoints: the scale errors show in the true yaw only.
    step = StepProfileParams().x_rel_step
    assert np.max(np.abs(result.samples.x_rel - np.round(result.samples.x_rel / step) * step)) <= 2e-9
    assert result.configuration == configuration


@pytest.mark.parametrize(("configuration", "monolithic"), [("1a", False), ("1a", True), ("2b", False)])
def test_joints_load_the_drives_with_their_spring(configuration: str, monolithic: bool) -> None:
    result = simulate_pivot_experiment(CONFIG / f"{configuration}.yaml", CONFIG / f"{configuration}_truth.yaml", 0,
                                       [CONFIG / "monolithic.yaml"] if monolithic else [])
    x_rel_max = StepProfileParams().x_rel_max
    spring = bridge_yaw_stiffness(configuration, monolithic=monolithic) / result.truth_pivot_distance**2
    for axis, record in result.drives.items():
        # At the widest dwell the joints pull with k x_rel_max (x_rel of the true positions is within
        # micrometres of the setpoints'), and at rest the motor force balances that.
        peak = np.abs(record.joint_force).max()
        assert peak == pytest.approx(spring * x_rel_max, rel=0.02), axis
        at_rest = np.abs(record.joint_force + record.motor_force) < 1e-6 * peak
        assert at_rest.mean() > 0.9, axis
        assert record.trips == (), axis


def test_monolithic_links_cost_many_times_the_force_for_the_same_pivot_distance() -> None:
    packaged = run("1a", 0)
    monolithic = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", 0,
                                           [CONFIG / "monolithic.yaml"])
    ratio = (np.abs(monolithic.drives["y1"].joint_force).max() / np.abs(packaged.drives["y1"].joint_force).max())
    assert 35.0 < ratio < 60.0
    # Position-controlled drives hold the yaw whatever the joints cost in force: the identified d_G is the same.
    assert monolithic.fit.pivot_distance == pytest.approx(packaged.fit.pivot_distance, rel=1e-9)


def test_monolithic_2b_links_trip_the_skew_protection_as_the_node_suite_does() -> None:
    """Monolithic 2b joints allow 0.34 mm of x1 - x2, the profile goes to 0.8 mm: each Y drive trips on the skew
    in the first dwell beyond the limit and holds, as the drive emulator nodes do."""
    result = simulate_pivot_experiment(CONFIG / "2b.yaml", CONFIG / "2b_truth.yaml", 0, [CONFIG / "monolithic.yaml"])
    limit = max_x_rel("2b", monolithic=True, pivot_distance=result.truth_pivot_distance)
    for axis, record in result.drives.items():
        (trip,) = record.trips
        assert trip.axis == axis and trip.kind == "skew" and limit < abs(trip.value) < limit + 0.05e-3
        held = record.measured_position[record.frame_ends_ns > trip.stamp_ns]
        assert np.ptp(held) < 1e-6, axis


@pytest.mark.fault("protections")
def test_a_trip_stops_the_simulation_which_reports_the_dwells_before_it_as_partial() -> None:
    """Monolithic 1b joints: both Y drives trip on the skew at 33.8 s (issue 25: the simulation ran on and reported
    a complete result from 3395 samples, 89 of its dwells after the trip at a frozen x_rel). Now the generator
    stops there, as in the suite: a partial result of the 8 dwells before the trip that says why."""
    result = simulate_pivot_experiment(CONFIG / "1b.yaml", CONFIG / "1b_truth.yaml", 0, [CONFIG / "monolithic.yaml"])
    assert result.fit.n_samples == 280 and result.fit.n_levels == 8
    assert result.result.status == "partial" and not result.completeness.complete
    assert result.stop is not None and result.stop.stamp_ns == 33_800_000_000 and result.stop.kind == "skew"
    assert "the testbench stopped at 33.800 s: y1 tripped: skew x1 - x2 = 0.399 mm" in result.result.summary
    assert result.events[-1].kind == "stopped" and result.events[-1].start_ns == result.stop.stamp_ns
    assert result.samples.stamps_ns.max() < result.stop.stamp_ns
    for record in result.drives.values():
        # The setpoints hold from the trip on: the joints pull no harder than at the trip.
        before = np.abs(record.joint_force[record.frame_ends_ns <= result.stop.stamp_ns]).max()
        assert np.abs(record.joint_force).max() <= before


def test_the_same_seed_gives_the_same_run_and_another_seed_another() -> None:
    first = run("1a", 0)
    again = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", 0)
    assert again.fit == first.fit
    for field in dataclasses.fields(first.samples):
        assert_array_equal(getattr(again.samples, field.name), getattr(first.samples, field.name))
    other = run("1a", 1)
    assert other.source_seeds != first.source_seeds
    assert other.fit.pivot_distance != first.fit.pivot_distance
    assert not np.array_equal(other.samples.phi, first.samples.phi)


def test_without_a_truth_file_the_laser_sees_its_default_machine() -> None:
    result = simulate_pivot_experiment(CONFIG / "1b.yaml", None, 3)
    assert result.truth_pivot_distance == LaserInterferometerParams().truth.pivot_distance
    assert abs(result.fit.pivot_distance - result.truth_pivot_distance) <= 3.0 * result.fit.pivot_distance_stderr


def test_laser_readings_do_not_depend_on_how_samples_are_batched() -> None:
    rng = np.random.default_rng(5)
    x1 = rng.uniform(-1e-3, 1e-3, 1000)
    x2 = rng.uniform(-1e-3, 1e-3, 1000)
    truth = BridgeTruth(pivot_distance=0.7, yaw_jitter_std=0.5e-6, mounting_offset=1e-5)

    def laser() -> LaserInterferometer:
        return LaserInterferometer(LaserParams(), truth, np.random.default_rng(11))

    at_once = laser().measure(x1, x2)
    batched = laser()
    cuts = [0, 1, 2, 10, 11, 400, 999, 1000]
    pieces = [batched.measure(x1[a:b], x2[a:b]) for a, b in itertools.pairwise(cuts)]
    assert_array_equal(np.concatenate(pieces), at_once)


def test_params_files_merge_wildcards_namespaces_and_nested_dicts(tmp_path: Path) -> None:
    first = tmp_path / "first.yaml"
    first.write_text(
        "/**:\n  ros__parameters:\n    configuration: '1a'\n    shared: 1.0\n"
        "/calibration:\n  ros__parameters:\n    design:\n      pivot_distance: 0.7\n      pivot_offset: 0.0\n"
        "    shared: 2.0\n"
        "y1:\n  drive_emulator:\n    ros__parameters:\n      encoder:\n        resolution: 1e-9\n"
        "/*/drive_emulator:\n  ros__parameters:\n    mass: 7.5\n"
    )
    second = tmp_path / "second.yaml"
    second.write_text(
        "/calibration:\n  ros__parameters:\n    design:\n      pivot_distance: 0.71\n"
        "/y1/drive_emulator:\n  ros__parameters:\n    truth:\n      encoder_accuracy: 5.0e-06\n"
    )
    sections = load_params_files([first, second])
    assert list(sections) == ["/**", "/calibration", "/y1/drive_emulator", "/*/drive_emulator"]
    assert sections["/calibration"] == {"design.pivot_distance": 0.71, "design.pivot_offset": 0.0, "shared": 2.0}

    calibration = node_parameters(sections, "/calibration")
    assert calibration == {
        "configuration": "1a",
        "shared": 2.0,
        "design.pivot_distance": 0.71,
        "design.pivot_offset": 0.0,
    }
    y1 = node_parameters(sections, "/y1/drive_emulator")
    # YAML 1.1 would read 1e-9 as a string; rcl reads it as a double.
    assert y1 == {
        "configuration": "1a",
        "shared": 1.0,
        "encoder.resolution": 1e-9,
        "truth.encoder_accuracy": 5e-6,
        "mass": 7.5,
    }
    assert isinstance(y1["encoder.resolution"], float)
    assert node_parameters(sections, "/laser_interferometer") == {"configuration": "1a", "shared": 1.0}
    assert "mass" not in node_parameters(sections, "/a/b/drive_emulator")


def test_a_parameter_of_the_wrong_type_is_refused_as_rclpy_refuses_it(tmp_path: Path) -> None:
    design = tmp_path / "design.yaml"
    design.write_text((CONFIG / "1a.yaml").read_text().replace("dwell: 4.0", "dwell: 4"))
    with pytest.raises(ConfigurationError, match="'dwell'.*float"):
        simulate_pivot_experiment(design, CONFIG / "1a_truth.yaml", 0)


def test_the_core_experiment_imports_without_rclpy() -> None:
    code = "import sys; sys.modules['rclpy'] = None; import flexgantry_ros.core.simulation.pivot_experiment"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2])


def test_params_files_resolve_as_rclpy_resolves_them(tmp_path: Path) -> None:
    rclpy = pytest.importorskip("rclpy")
    from rclpy.node import Node

    first = tmp_path / "first.yaml"
    first.write_text(
        "/**:\n  ros__parameters:\n    shared: 1.0\n    only_wildcard: 5\n"
        "/calibration:\n  ros__parameters:\n    shared: 2.0\n    design:\n      pivot_distance: 0.7\n"
        "y1:\n  drive_emulator:\n    ros__parameters:\n      encoder:\n        resolution: 1e-9\n"
    )
    second = tmp_path / "second.yaml"
    # A later file's /** does not beat an earlier file's section for the node itself.
    second.write_text(
        "/**:\n  ros__parameters:\n    shared: 3.0\n"
        "/calibration:\n  ros__parameters:\n    design:\n      pivot_distance: 0.71\n"
    )
    files = [first, second]
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", *[a for f in files for a in ("--params-file", str(f))]], context=context)
    try:
        for name, namespace in (("calibration", "/"), ("drive_emulator", "/y1"), ("laser_interferometer", "/")):
            node = Node(
                name, namespace=namespace, context=context, automatically_declare_parameters_from_overrides=True
            )
            try:
                declared = {n: p.value for n, p in node.get_parameters_by_prefix("").items()}
                ours = node_parameters(load_params_files(files), node.get_fully_qualified_name())
                assert ours == {n: v for n, v in declared.items() if n in ours}
                assert set(declared) - set(ours) <= {"use_sim_time", "start_type_description_service"}
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
