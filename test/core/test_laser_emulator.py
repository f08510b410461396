"""The laser_interferometer's behaviour without ROS (`LaserEmulator`): readings by stamp on the sample grid once both
Y drives' ground truth brackets them, the wait for a drive, beam interruptions, and its parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.guideway import GuidewayParams
from flexgantry_ros.core.machine.laser import (
    BeamInterruptions,
    BridgeTruth,
    LaserEmulator,
    LaserInterferometerParams,
    LaserParams,
    laser_from_parameters,
)
from flexgantry_ros.core.parameters import defaults, from_values, specs

MS = 1_000_000
PARAMS = LaserInterferometerParams(truth=BridgeTruth(yaw_jitter_std=0.3e-6, mounting_offset=2e-5),
                                   guideway=GuidewayParams(straightness_yaw=5e-6), seed=4)


def truth(stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of y1 and y2 (m) at ``stamps_ns``: a slow sweep with a growing x_rel."""
    t = stamps_ns / 1e9
    return 0.01 * t + 1e-5 * t, 0.01 * t - 1e-5 * t


def feed(laser: LaserEmulator, axis: str, stamps_ns: np.ndarray) -> None:
    x = truth(stamps_ns)[0 if axis == "y1" else 1]
    for stamp, position in zip(stamps_ns.tolist(), x.tolist(), strict=True):
        laser.add_truth(axis, stamp, position)


def test_readings_wait_until_both_truths_bracket_them_and_do_not_depend_on_the_batching() -> None:
    truth_ns = np.arange(0, 2001 * MS, 50 * MS, dtype=np.int64)
    laser = LaserEmulator(PARAMS, 0)
    feed(laser, "y1", truth_ns)
    feed(laser, "y2", truth_ns[truth_ns <= 550 * MS])
    first = laser.catch_up(10**10)
    # y2 reaches 0.55 s: the readings at 0.1 .. 0.5 s, then none until more of y2 arrives.
    assert_array_equal(first.stamps_ns, np.arange(1, 6) * 100 * MS)
    assert laser.last_ns == 550 * MS and not first.no_truth
    assert not len(laser.catch_up(10**10).stamps_ns)
    feed(laser, "y2", truth_ns[truth_ns > 550 * MS])
    second = laser.catch_up(1950 * MS)  # the clock bounds them too
    assert_array_equal(second.stamps_ns, np.arange(6, 20) * 100 * MS)

    # The instrument on the same stamps and true positions, in one batch: the same readings.
    stamps = np.concatenate([first.stamps_ns, second.stamps_ns])
    kept, yaw = laser_from_parameters(PARAMS).readings(stamps, *truth(stamps))
    assert_array_equal(np.concatenate([first.kept_ns, second.kept_ns]), kept)
    assert_array_equal(np.concatenate([first.yaw, second.yaw]), yaw)
    np.testing.assert_allclose(np.concatenate([first.true_positions, second.true_positions], axis=1),
                               np.stack(truth(stamps)), rtol=0, atol=1e-15)


def test_the_first_reading_is_the_first_grid_point_after_the_start() -> None:
    laser = LaserEmulator(PARAMS, 1234 * MS)
    truth_ns = np.arange(1000 * MS, 2001 * MS, 100 * MS, dtype=np.int64)
    feed(laser, "y1", truth_ns)
    feed(laser, "y2", truth_ns)
    assert laser.catch_up(2000 * MS).stamps_ns[0] == 1300 * MS


def test_a_connected_drive_is_waited_for_and_one_gone_before_delivering_is_not() -> None:
    laser = LaserEmulator(PARAMS, 0)
    feed(laser, "y1", np.arange(0, 1001 * MS, 100 * MS, dtype=np.int64))
    # y2 is connected but has sent nothing: wait, at the start.
    waiting = laser.catch_up(10**9, {"y1": True, "y2": True})
    assert not len(waiting.stamps_ns) and not waiting.no_truth and laser.last_ns == 0
    # y2 has no publisher and never delivered: its samples are due and skipped, without readings.
    skipped = laser.catch_up(10**9, {"y1": True, "y2": False})
    assert skipped.no_truth and not len(skipped.kept_ns) and laser.last_ns == 10**9
    # Once a drive delivered, it is waited for even while it has no publisher (a frozen process).
    feed(laser, "y2", np.arange(0, 1201 * MS, 100 * MS, dtype=np.int64))
    feed(laser, "y1", np.arange(1100 * MS, 2001 * MS, 100 * MS, dtype=np.int64))
    assert_array_equal(laser.catch_up(3 * 10**9, {"y1": True, "y2": False}).stamps_ns, [1100 * MS, 1200 * MS])


def test_no_readings_in_a_beam_interruption_and_the_rest_as_without_it() -> None:
    interrupted = dataclasses.replace(PARAMS, beam=BeamInterruptions("0.35-0.75"))
    truth_ns = np.arange(0, 1001 * MS, 100 * MS, dtype=np.int64)
    outputs = []
    for params in (PARAMS, interrupted):
        laser = LaserEmulator(params, 0)
        feed(laser, "y1", truth_ns)
        feed(laser, "y2", truth_ns[truth_ns <= 500 * MS])
        during = laser.catch_up(10**9)
        assert during.beam_interrupted is (params is interrupted)
        feed(laser, "y2", truth_ns[truth_ns > 500 * MS])
        after = laser.catch_up(10**9)
        assert not after.beam_interrupted
        outputs.append((laser, np.concatenate([during.kept_ns, after.kept_ns]),
                        np.concatenate([during.yaw, after.yaw])))
    (plain, plain_ns, plain_yaw), (cut, cut_ns, cut_yaw) = outputs
    assert_array_equal(cut_ns, np.array([1, 2, 3, 8, 9, 10]) * 100 * MS)
    assert cut.interrupted_readings == 4 and plain.interrupted_readings == 0
    assert_array_equal(cut_yaw, plain_yaw[np.isin(plain_ns, cut_ns)])


def test_the_parameters_are_the_nodes_with_the_core_objects_defaults() -> None:
    names = [spec.name for spec in specs(LaserInterferometerParams)]
    assert names[:5] == ["sample_period", "noise_std", "resolution", "frame_id", "seed"]
    assert {"truth.pivot_distance", "truth.guideway.switch_distance", "truth.beam.interruptions",
            "truth.beam.seed"} <= set(names)
    values = defaults(LaserInterferometerParams)
    p = LaserInterferometerParams()
    assert p.instrument == LaserParams()
    assert p.truth == BridgeTruth(values["truth.pivot_distance"])
    assert p.guideway == GuidewayParams(0.0, 0.0, 0.0)
    assert p.beam == BeamInterruptions()


@pytest.mark.parametrize(("values", "says"), [
    ({"truth.beam.interruptions": "12-"}, "truth.beam.interruptions"),
    ({"truth.beam.interruptions": "5-3"}, "truth.beam.interruptions"),
    ({"noise_std": 1}, "'noise_std'.*float"),
    ({"truth.guideway.harmonics": 17}, "'truth.guideway.harmonics'.*range"),
])
def test_invalid_parameters_are_refused_with_their_name(values: dict[str, object], says: str) -> None:
    with pytest.raises(ConfigurationError, match=says):
        from_values(LaserInterferometerParams, values, "/laser_interferometer")
