"""The drive emulator without ROS: its parameter schema, waiting for setpoints, holding before the first one,
trips, ground-truth decimation, and that how a run is split into calls does not change a digit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from flexgantry_ros.core import testbench as suite_graph
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import GANTRY_JOINTS
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.drive_emulator import DriveEmulator, DriveEmulatorParams, DriveFrames
from flexgantry_ros.core.machine.joints import bridge_yaw_stiffness, max_x_rel
from flexgantry_ros.core.machine.laser import LaserInterferometerParams
from flexgantry_ros.core.machine.protection import ProtectionParams, Trip
from flexgantry_ros.core.parameters import from_values, node_parameters, specs
from flexgantry_ros.core.timeseries import StampedSeries

CONFIG = Path(__file__).resolve().parents[2] / "config"

FRAME_NS = 50_000_000  # the default publish_period, 0.05 s
Y1 = from_values(DriveEmulatorParams, {"axis": "y1", "truth.encoder_accuracy": 0.0})


def setpoints(joints: tuple[str, ...] = ("y1", "y2", "x3")) -> dict[str, StampedSeries]:
    return {joint: StampedSeries(3) for joint in joints}


def hold_at(series: StampedSeries, position: float, first_ns: int, last_ns: int, period_ns: int = FRAME_NS) -> None:
    for stamp in range(first_ns, last_ns + 1, period_ns):
        series.append(stamp, (position, 0.0, 0.0))


def test_the_schema_declares_the_nodes_ros_names_and_refuses_a_ground_truth_period_between_frames() -> None:
    names = {spec.name for spec in specs(DriveEmulatorParams)}
    assert {"axis", "publish_period", "encoder.resolution", "truth.encoder_accuracy", "truth.pivot_distance",
            "joints.file", "joints.monolithic", "joints.allowable_stress", "skew_limit"} <= names
    with pytest.raises(ConfigurationError, match=r"'ground_truth_period' = 0\.15 s must be a whole multiple of "
                                                 r"'publish_period' = 0\.1 s"):
        from_values(DriveEmulatorParams, {"axis": "y1", "publish_period": 0.1, "ground_truth_period": 0.15})
    with pytest.raises(ConfigurationError, match="'ground_truth_period'"):
        from_values(DriveEmulatorParams, {"axis": "y1", "publish_period": 0.1, "ground_truth_period": 0.05})


def test_the_parameters_give_the_mass_share_the_joints_spring_and_the_skew_limit() -> None:
    y1 = from_values(DriveEmulatorParams, {"axis": "y1", "configuration": "1a", "mass": 7.5, "bridge_mass": 17.7,
                                           "slide_mass": 12.3, "truth.pivot_distance": 0.7})
    y2 = dataclasses.replace(y1, axis="y2")
    x3 = dataclasses.replace(y1, axis="x3", mass=12.3)
    # Eq. 6: (1/2 +- x3/d_G) of the slide, + for y1; the two shares carry the whole slide.
    assert y1.moving_mass(0.07) == pytest.approx(7.5 + 17.7 / 2 + 0.6 * 12.3)
    assert y1.moving_mass(0.07) + y2.moving_mass(0.07) == pytest.approx(2 * 7.5 + 17.7 + 12.3)
    assert x3.moving_mass(0.07) == 12.3
    assert y1.coupling_stiffness() == pytest.approx(bridge_yaw_stiffness("1a") / 0.7**2, rel=1e-12)
    assert x3.coupling_stiffness() == 0.0
    assert DriveEmulator(y1, 0, setpoints()).coupling_stiffness == y1.coupling_stiffness()
    assert y1.protection_params().skew_limit == max_x_rel("1a", pivot_distance=0.7)
    assert dataclasses.replace(y1, protection=ProtectionParams(skew_limit=2e-3)).protection_params().skew_limit == 2e-3
    assert Y1.protection_params().skew_limit == 0.0  # no joints: not monitored
    assert y1.setpoint_joints == ("y1", "x3", "y2") and x3.setpoint_joints == ("x3",)
    with pytest.raises(ConfigurationError, match="the joints cannot be modelled"):
        dataclasses.replace(y1, joints_file="/nonexistent/joint.yaml").coupling_stiffness()


def test_a_drive_without_setpoints_and_publisher_holds_its_initial_position() -> None:
    params = dataclasses.replace(Y1, initial_position=0.1)
    drive = DriveEmulator(params, 0, setpoints())
    frames = drive.advance(10 * FRAME_NS, publisher_alive=False)
    assert_array_equal(frames.stamps_ns, np.arange(1, 11) * FRAME_NS)
    assert_array_equal(frames.position, np.full(10, 0.1))
    assert_array_equal(frames.measured_position, np.full(10, 0.1))
    assert frames.progress_ns == drive.progress_ns == 10 * FRAME_NS


def test_a_drive_waits_for_its_setpoints_while_the_publisher_is_there_and_once_it_has_had_one() -> None:
    series = setpoints()
    drive = DriveEmulator(Y1, 0, series)
    assert len(drive.advance(10 * FRAME_NS, publisher_alive=True).stamps_ns) == 0
    assert drive.progress_ns == 0
    hold_at(series["y1"], 20e-6, FRAME_NS, 4 * FRAME_NS)
    # A frame needs a setpoint at or after its last position tick: with samples up to 0.2 s, frames up to 0.2 s.
    frames = drive.advance(10 * FRAME_NS, publisher_alive=True)
    assert_array_equal(frames.stamps_ns, np.arange(1, 5) * FRAME_NS)
    # Delivered once: the drive waits even when the publisher is gone (it never runs on a held setpoint).
    assert len(drive.advance(10 * FRAME_NS, publisher_alive=False).stamps_ns) == 0
    series["y1"].append(5 * FRAME_NS - 250_000, (20e-6, 0.0, 0.0))  # the last tick of the fifth frame
    assert_array_equal(drive.advance(10 * FRAME_NS).stamps_ns, [5 * FRAME_NS])


def test_before_its_first_setpoint_a_drive_that_waited_holds_that_setpoint() -> None:
    series = setpoints()
    drive = DriveEmulator(dataclasses.replace(Y1, initial_position=0.1), 0, series)
    hold_at(series["y1"], 0.1 + 20e-6, 10 * FRAME_NS, 40 * FRAME_NS)
    frames = drive.advance(40 * FRAME_NS, publisher_alive=True)
    assert len(frames.stamps_ns) == 40
    assert abs(frames.measured_position[-1] - (0.1 + 20e-6)) < 1e-9


def run_in_calls(params: DriveEmulatorParams, calls: list[int]) -> list[DriveFrames]:
    series = setpoints()
    stamps = np.arange(-1, 200) * FRAME_NS
    positions = 0.5e-3 * np.sin(stamps / 2e9)
    for stamp, position, velocity in zip(stamps.tolist(), positions, 0.25e-3 * np.cos(stamps / 2e9), strict=True):
        series["y1"].append(stamp, (position, velocity, 0.0))
        series["y2"].append(stamp, (-position, -velocity, 0.0))
        series["x3"].append(stamp, (0.1 * position / 0.5e-3, 0.0, 0.0))
    drive = DriveEmulator(params, 0, series)
    return [drive.advance(until) for until in calls]


def test_how_a_run_is_split_into_calls_changes_no_digit() -> None:
    """The node computes a frame or a few per call, the simulations a whole run in one: the same numbers."""
    params = from_values(DriveEmulatorParams, {"axis": "y1", "configuration": "1a", "mass": 7.5,
                                               "bridge_mass": 17.7, "slide_mass": 12.3, "publish_period": 0.05,
                                               "ground_truth_period": 0.1})
    whole = run_in_calls(params, [150 * FRAME_NS])[0]
    pieces = run_in_calls(params, [k * FRAME_NS for k in (1, 2, 3, 7, 8, 50, 149, 150)])
    for field in dataclasses.fields(DriveFrames):
        if field.name not in ("trips", "progress_ns"):
            assert_array_equal(np.concatenate([getattr(p, field.name) for p in pieces]), getattr(whole, field.name),
                               err_msg=field.name)
    assert whole.progress_ns == pieces[-1].progress_ns == 150 * FRAME_NS


def test_ground_truth_is_every_ground_truth_period_on_the_absolute_grid() -> None:
    params = dataclasses.replace(Y1, ground_truth_period=0.15)
    drive = DriveEmulator(params, 2 * FRAME_NS + 7, setpoints())
    frames = drive.advance(20 * FRAME_NS)
    assert frames.stamps_ns[0] == 3 * FRAME_NS
    assert_array_equal(frames.stamps_ns[frames.ground_truth], np.arange(3, 21, 3) * FRAME_NS)


def test_a_following_error_trips_the_drive_which_holds_where_it_stopped() -> None:
    series = setpoints()
    hold_at(series["y1"], 0.2, FRAME_NS, 41 * FRAME_NS)  # 0.2 m in one step: no drive follows within a frame
    drive = DriveEmulator(Y1, 0, series)
    frames = drive.advance(40 * FRAME_NS)
    (trip,) = frames.trips
    assert trip.kind == "following_error" and trip.axis == "y1" and drive.tripped == trip
    assert drive.hold_position == frames.measured_position[frames.stamps_ns == trip.stamp_ns][0]
    assert 0.0 < drive.hold_position < 0.19
    after = frames.measured_position[frames.stamps_ns >= trip.stamp_ns + 10 * FRAME_NS]
    assert len(after) and np.max(np.abs(after - drive.hold_position)) < 0.5e-3
    assert drive.advance(41 * FRAME_NS).trips == ()  # latched: one trip


def test_the_partners_trip_stops_a_y_drive_at_its_next_frame() -> None:
    series = setpoints()
    hold_at(series["y1"], 0.0, FRAME_NS, 40 * FRAME_NS)
    drive = DriveEmulator(Y1, 0, series)
    assert drive.advance(10 * FRAME_NS).trips == ()
    assert not drive.add_partner_trip(Trip("x3", 9 * FRAME_NS, "following_error", "x3's own"))
    assert not drive.add_partner_trip(Trip("y2", 9 * FRAME_NS, "partner", "y1 tripped: taken over"))
    assert drive.add_partner_trip(Trip("y2", 9 * FRAME_NS, "skew", "skew beyond the limit"))
    assert not drive.add_partner_trip(Trip("y2", 10 * FRAME_NS, "skew", "again"))
    (trip,) = drive.advance(12 * FRAME_NS).trips
    assert trip.kind == "partner" and trip.stamp_ns == 11 * FRAME_NS
    assert trip.reason == "y2 tripped: skew beyond the limit"


def test_a_drive_needs_the_setpoint_series_of_every_joint_it_reads() -> None:
    with pytest.raises(ValueError, match=r"missing: \['y2'\]"):
        DriveEmulator(Y1, 0, setpoints(("y1", "x3")))
    with pytest.raises(ConfigurationError, match="frame_period"):
        servo = dataclasses.replace(Y1.servo, position_period=0.03)
        DriveEmulator(dataclasses.replace(Y1, servo=servo), 0, setpoints())


@pytest.mark.fault("results")
@pytest.mark.parametrize("run_seed", [0, 5])
def test_a_node_given_no_seed_draws_the_noise_the_runner_gives_it_for_its_testbench_seed(run_seed: int) -> None:
    """Issue 25: by hand, without the per-node seeds the runner passes, the nodes drew other noise (seed 0 each)."""
    bench = suite_graph.testbench(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", "1a", run_seed)
    for label, schema in [*((axis, DriveEmulatorParams) for axis in GANTRY_JOINTS),
                          ("laser_interferometer", LaserInterferometerParams)]:
        node = bench.node(label)
        values = node_parameters(load_params_files(node.params_files), node.fqn)
        by_hand = from_values(schema, {**values, **({"testbench_seed": run_seed} if run_seed else {})}, node.fqn)
        seed = by_hand.encoder_seed if isinstance(by_hand, DriveEmulatorParams) else by_hand.noise_seed
        assert seed == node.overrides["seed"], label
