"""The Section 5.2 experiment as the suite runs it (ROS-free): measure, correct with the identified p1, re-measure."""

import functools
from pathlib import Path

import numpy as np
import pytest
import yaml

from flexgantry_ros.core.errors import CalibrationError
from flexgantry_ros.core.machine.correction import DirectionalCorrection
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.simulation.sweep_experiment import SweepSimulationResult, simulate_sweep_experiment

CONFIG = Path(__file__).resolve().parents[2] / "config"


@functools.cache
def identified_p1(configuration: str) -> float:
    """p1 of the Section 5.1 simulation, seed 0, rad/m (as the suite passes it to the Section 5.2 calibration)."""
    return simulate_pivot_experiment(CONFIG / f"{configuration}.yaml", CONFIG / f"{configuration}_truth.yaml", 0).fit.p1


@functools.cache
def run(configuration: str, directional: bool = False) -> SweepSimulationResult:
    design, truth = CONFIG / f"{configuration}.yaml", CONFIG / f"{configuration}_truth.yaml"
    return simulate_sweep_experiment(design, CONFIG / "sweep.yaml", truth, identified_p1(configuration), seed=0,
                                     directional=directional)


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_the_correction_cuts_the_range_of_the_yaw_to_a_fifth_and_leaves_the_reversal(configuration: str) -> None:
    result = run(configuration)
    before, after = (p.statistics for p in result.passes)
    # The paper's protocol: 33 targets, both directions, three runs, 35 samples a dwell, in each pass.
    assert before.positions.size == 33 and np.all(before.runs_up == 3) and np.all(after.runs_down == 3)
    assert result.passes[0].n_samples == 33 * 2 * 3 * 35
    assert before.range_mean > 10e-6  # tens of urad before: the rails and the scales
    assert after.range_mean <= before.range_mean / 5.0
    # What remains is the direction-dependent part, which the bidirectional table cannot remove.
    assert after.axis_reversal > 3.0 * after.range_mean
    assert after.axis_reversal == pytest.approx(before.axis_reversal, rel=0.2)
    assert after.accuracy < before.accuracy


def test_the_reversal_left_is_larger_in_the_bistable_configurations() -> None:
    reversal = {c: run(c).passes[1].statistics.axis_reversal for c in CONFIGURATIONS}
    assert min(reversal["2a"], reversal["2b"]) > 2.0 * max(reversal["1a"], reversal["1b"])


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_the_calibration_recovers_the_true_curve_within_its_repeatability(configuration: str) -> None:
    result = run(configuration)
    measured = result.passes[0].statistics
    error = (measured.mean - measured.mean.mean()) - (result.true_curve - result.true_curve.mean())
    assert np.max(np.abs(error)) <= measured.axis_repeatability
    # The noise averages down: over 3 runs of 35 samples the curve is known far better than one reading.
    assert np.max(np.abs(error)) < 0.5e-6


def test_the_table_reduces_the_true_yaw_too() -> None:
    result = run("1a")
    before = np.ptp(result.true_curve)
    after = np.ptp(result.true_corrected)
    assert after < before / 5.0


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_direction_dependent_tables_remove_the_reversal_the_bidirectional_table_leaves(configuration: str) -> None:
    """Issue 12: B after <= B before / 3, and A after <= half the A the bidirectional table leaves.

    1a and 1b (compliant: the reversal builds up over 20 um after a reversal) and 2a and 2b (bistable: the bridge
    snaps after 50 um of motion in the new direction) meet both targets alike, seed 0 (B 2.83 -> 0.32, 3.37 -> 0.43,
    8.88 -> 0.43, 11.98 -> 0.54 urad; A 3.69 -> 1.12, 4.51 -> 1.48, 10.00 -> 1.47, 13.37 -> 1.83 urad against the
    bidirectional table's). For 2a and 2b this holds because ISO 230-2 measures only at the targets, each reached
    after the 5 mm overrun or a 20 mm leg in the approach direction, far beyond the 50 um snap: the bridge is always
    settled in the state of that direction and the table of that direction matches it. What it does not remove, and
    no position-indexed table can: within the first 50 um after a reversal (20 um in 1a/1b) the bridge still stands
    in the old state while the new direction's table applies, an error of up to the whole local reversal there (the
    bidirectional table leaves half of it everywhere). A move that reverses and stops within that distance is not
    covered; the sweep never does that.
    """
    before, bidirectional = (p.statistics for p in run(configuration).passes)
    first, after = (p.statistics for p in run(configuration, directional=True).passes)
    # The first pass is the same run: the same statistics, and the mean of both tables is the bidirectional one.
    assert repr(first) == repr(before)
    correction = run(configuration, directional=True).table
    assert isinstance(correction, DirectionalCorrection)
    np.testing.assert_allclose(0.5 * (correction.positive.y1 + correction.negative.y1), run(configuration).table.y1,
                               rtol=0, atol=1e-18)
    assert after.axis_reversal <= before.axis_reversal / 3.0
    assert after.accuracy <= bidirectional.accuracy / 2.0
    # The range of the mean curve is what the bidirectional table already gives; the reversal no longer dominates.
    assert after.range_mean == pytest.approx(bidirectional.range_mean, rel=0.05)
    assert after.axis_repeatability < bidirectional.axis_repeatability


def test_the_report_compares_before_bidirectional_and_direction_dependent() -> None:
    from flexgantry_ros.cli.angular_report import directional_table

    bidirectional, directional = run("1a"), run("1a", directional=True)
    text = directional_table({"1a": (bidirectional, directional)})
    row = next(line for line in text.splitlines() if line.startswith("| 1a |"))
    before, after = (p.statistics for p in bidirectional.passes)
    both = directional.passes[1].statistics
    assert f"{before.axis_reversal * 1e6:.2f} / {after.axis_reversal * 1e6:.2f} / {both.axis_reversal * 1e6:.2f}" in row
    assert f"{before.accuracy * 1e6:.2f} / {after.accuracy * 1e6:.2f} / {both.accuracy * 1e6:.2f}" in row


SHORT_SWEEP = {
    "/trajectory_generator": {"ros__parameters": {
        "profile": "sweep", "dwell": 1.0, "repetitions": 2, "start_delay": 1.0, "max_velocity": 0.05,
        "max_acceleration": 0.2, "sweep": {"start": -0.2, "interval": 0.1, "count": 5, "overrun": 0.005,
                                           "overrun_dwell": 0.5, "passes": 2}}},
    "/y1/drive_emulator": {"ros__parameters": {"initial_position": -0.205}},
    "/y2/drive_emulator": {"ros__parameters": {"initial_position": -0.205}},
}


@pytest.mark.fault("protections")
def test_a_trip_in_the_first_pass_ends_the_sweep_without_a_table(tmp_path: Path) -> None:
    """y1's following-error limit below what the first move needs: it trips at 1.1 s and the sweep stops there, as
    in the suite; the simulation used to run on, the drives frozen, and compute a table and a corrected pass."""
    sweep, limit = tmp_path / "sweep.yaml", tmp_path / "limit.yaml"
    sweep.write_text(yaml.safe_dump(SHORT_SWEEP))
    limit.write_text(yaml.safe_dump({"/y1/drive_emulator": {"ros__parameters": {"following_error_limit": 2.0e-7}}}))
    with pytest.raises(CalibrationError) as stopped:
        simulate_sweep_experiment(CONFIG / "2b.yaml", sweep, CONFIG / "2b_truth.yaml", 1.807, seed=3,
                                  emulator_files=[limit])
    # The error says the sweep was stopped, when and why (it used to say only that the pass had no dwells).
    assert str(stopped.value).startswith("pass 0 has no sweep dwells; the testbench stopped at 1.100 s: y1 tripped: ")
    assert "following error" in str(stopped.value)
