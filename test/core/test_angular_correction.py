"""Section 5.2 end to end without ROS: sweep, ISO 230-2 statistics, correction table, corrected sweep.

The drives are perfect here (true positions = setpoints); the laser is the core's instrument model with noise and
structural jitter; the machine yaws by ``(x1 - x2) / d_G`` plus the guideway model. The paper's findings must hold
for every configuration: the correction reduces the yaw's variation strongly, what remains is mainly the reversal,
which is larger for 2a and 2b than for 1a and 1b.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from flexgantry_ros.core.calibration.iso230 import Iso230Result, evaluate_iso230
from flexgantry_ros.core.machine.correction import CorrectionTable, apply_correction, build_correction_table
from flexgantry_ros.core.machine.guideway import GuidewayEmulator, GuidewayModel, guideway_params
from flexgantry_ros.core.machine.laser import BridgeTruth, LaserInterferometer, LaserParams
from flexgantry_ros.core.paper import CONFIGURATIONS, TABLE2
from flexgantry_ros.core.protocols.sweep import SweepParams, SweepPlan, plan_sweep

SAMPLE_PERIOD = 0.1  # s, as the laser node samples
SETTLING_TIME = 0.5  # s, left out at the start of each dwell
GUIDEWAY_SEED = 21


@dataclasses.dataclass(frozen=True)
class Outcome:
    before: Iso230Result
    after: Iso230Result
    table: CorrectionTable
    model: GuidewayModel


def measure(plan: SweepPlan, name: str, table: CorrectionTable | None, laser_seed: int) -> Iso230Result:
    """Run the sweep on the emulated machine and evaluate the laser's readings."""
    # The machine's true pivot distance is Table 2's identified one; the calibration's p1 misses it by 0.3 %.
    truth = BridgeTruth(pivot_distance=TABLE2[name].pivot_distance, yaw_jitter_std=0.3e-6, mounting_offset=2e-4)
    laser = LaserInterferometer(LaserParams(), truth, np.random.default_rng(laser_seed))
    t = np.arange(1, int(plan.trajectory.duration / SAMPLE_PERIOD) + 1) * SAMPLE_PERIOD
    positions, _ = plan.trajectory.evaluate(t)
    y1, y2 = positions[0], positions[1]
    if table is not None:
        y1, y2 = apply_correction(table, y1, y2)
    guideway = GuidewayEmulator(
        guideway_params(name),
        np.random.default_rng(GUIDEWAY_SEED),
        initial_position=float(plan.trajectory.start_position[0]),
    )
    # Two batches, as a node would see them: the guideway state and the laser's draws carry over.
    half = t.size // 2
    yaw = np.concatenate(
        [
            laser.measure(y1[s], y2[s]) + guideway.yaw(0.5 * (y1[s] + y2[s]))
            for s in (slice(None, half), slice(half, None))
        ]
    )
    keys = plan.sample_keys(t, SETTLING_TIME)
    return evaluate_iso230(plan.targets, keys.target_index, keys.direction, keys.run, yaw)


@cache
def outcome(name: str, irregularity: float = 0.0) -> Outcome:
    plan = plan_sweep(SweepParams(irregularity=irregularity))
    before = measure(plan, name, None, laser_seed=1)
    p1 = 1.003 / TABLE2[name].pivot_distance
    table = build_correction_table(before.positions, before.mean, p1)
    after = measure(plan, name, table, laser_seed=2)
    return Outcome(before, after, table, GuidewayModel(guideway_params(name), np.random.default_rng(GUIDEWAY_SEED)))


@pytest.mark.parametrize("name", CONFIGURATIONS)
def test_correction_reduces_the_range_of_the_mean_yaw_at_least_fivefold(name: str) -> None:
    result = outcome(name)
    assert result.before.range_mean > 10e-6
    assert result.after.range_mean <= result.before.range_mean / 5
    assert result.after.accuracy < result.before.accuracy


@pytest.mark.parametrize("name", CONFIGURATIONS)
def test_what_remains_is_mainly_the_reversal(name: str) -> None:
    result = outcome(name)
    # The bidirectional table leaves the reversal as it was ...
    assert result.after.axis_reversal == pytest.approx(result.before.axis_reversal, rel=0.1)
    # ... and it dominates the corrected axis: its systematic deviation is mostly B, not M.
    assert result.after.axis_reversal > 3 * result.after.range_mean
    assert result.after.systematic < result.after.axis_reversal + 2 * result.after.range_mean


def test_reversal_remains_larger_for_coaxial_links() -> None:
    remaining = {name: outcome(name).after.axis_reversal for name in CONFIGURATIONS}
    assert min(remaining["2a"], remaining["2b"]) > 2 * max(remaining["1a"], remaining["1b"])


@pytest.mark.parametrize("name", CONFIGURATIONS)
def test_measured_curve_recovers_the_true_one_within_the_repeatability(name: str) -> None:
    result = outcome(name)
    true = result.model.true_curve(result.before.positions)
    measured = result.before.mean - np.mean(result.before.mean)
    deviation = np.abs(measured - (true - np.mean(true)))
    assert np.all(deviation <= result.before.repeatability_bidirectional)
    # Far inside it in fact: the run-to-run scatter of a dwell mean is small against the reversal in R_i.
    assert np.max(deviation) < 0.1 * result.before.axis_repeatability


def test_irregular_targets_work_the_same_way() -> None:
    regular, irregular = outcome("2a"), outcome("2a", irregularity=4e-3)
    assert np.ptp(np.diff(irregular.table.positions)) > 1e-3 and irregular.table.uniform_spacing is None
    assert irregular.after.range_mean <= irregular.before.range_mean / 5
    assert irregular.after.axis_reversal == pytest.approx(regular.after.axis_reversal, rel=0.3)
