"""The direction-dependent correction (issue 12, beyond the paper): a table per approach direction, switched at rest."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import (
    CorrectionTable,
    DirectionalCorrection,
    build_correction_table,
    build_directional_correction,
)
from flexgantry_ros.core.machine.table_check import check_correction
from flexgantry_ros.core.protocols.generator import DirectionBlend, SetpointGenerator
from flexgantry_ros.core.protocols.sweep import SweepParams, plan_sweep

P1 = 1.4
SWEEP = SweepParams(start=-0.1, interval=0.05, count=5, repetitions=2, dwell=1.0, overrun=0.005, overrun_dwell=0.5,
                    grid=0.01)
POSITIONS = np.array([-0.1, -0.05, 0.0, 0.05, 0.1])
MEAN = np.array([4.0, -2.0, 1.0, 3.0, -6.0]) * 1e-6
REVERSAL = np.array([2.0, 2.5, 3.0, 2.5, 2.0]) * 1e-6  # B_i = up - down, rad


def correction() -> DirectionalCorrection:
    return build_directional_correction(POSITIONS, MEAN + REVERSAL / 2, MEAN - REVERSAL / 2, P1)


def test_each_direction_gets_its_curve_half_and_half_and_their_mean_is_the_papers_table() -> None:
    both = correction()
    plain = build_correction_table(POSITIONS, MEAN, P1)
    for table in both.tables():
        assert_array_equal(table.y2, -table.y1)
    assert_allclose(0.5 * (both.positive.y1 + both.negative.y1), plain.y1, rtol=0, atol=1e-18)
    # One mean removed from both curves: the tables differ by the reversal itself, which the correction cancels.
    assert_allclose(both.positive.x_rel_correction(POSITIONS) - both.negative.x_rel_correction(POSITIONS),
                    -REVERSAL / P1, rtol=1e-12)
    assert both.reversal_step() == pytest.approx((3e-6 / (2 * P1), 3e-6 / (2 * P1)), rel=1e-12)


def test_tables_of_different_positions_or_a_bad_p1_are_refused() -> None:
    one = build_correction_table(POSITIONS, MEAN, P1)
    other = CorrectionTable(POSITIONS + 0.01, one.y1, one.y2, P1)
    with pytest.raises(ConfigurationError, match="positive table's positions"):
        DirectionalCorrection(one, other)
    with pytest.raises(ConfigurationError, match="p1"):
        build_directional_correction(POSITIONS, MEAN, MEAN, 0.0)
    with pytest.raises(ConfigurationError, match="one value per position"):
        build_directional_correction(POSITIONS, MEAN, MEAN[:3], P1)


def test_the_bound_is_checked_for_either_table() -> None:
    one = build_correction_table(POSITIONS, MEAN, P1)
    huge = CorrectionTable(POSITIONS, one.y1 + np.array([0, 0, 1e-3, 0, 0]), one.y2 - np.array([0, 0, 1e-3, 0, 0]),
                           P1)
    check_correction(DirectionalCorrection(one, one))
    with pytest.raises(ConfigurationError, match=r"^correction table \(negative direction\) relative correction .* "
                                                 r"at row 2 .* beyond the bound 0.001 m$"):
        check_correction(DirectionalCorrection(one, huge))


def test_the_table_of_the_approach_direction_holds_at_every_target_and_the_switch_lies_in_the_overrun_rest() -> None:
    plan = plan_sweep(SWEEP)
    blend = DirectionBlend(plan.trajectory)
    dwells = plan.trajectory.dwells
    # Every blend covers an overrun dwell (at rest beyond the end targets) whole. The pass ends going down and a
    # next pass starts going up: that blend is the start hold (the plan is cyclic), at rest at the low overrun.
    overruns = [(p.start_time, p.end_time) for p in dwells if p.metadata["role"] == "overrun"]
    assert [(s, e) for s, e, _, _ in blend.windows] == [(0.0, SWEEP.start_delay), *overruns[:-1]]
    assert [(a, b) for _, _, a, b in blend.windows] == [(0.0, 1.0), (1.0, 0.0)] * SWEEP.repetitions
    for phase in dwells:
        if phase.metadata["role"] != "target":
            continue
        t = np.linspace(phase.start_time, phase.end_time, 7)[:-1]
        w, rate = blend.weight(t)
        assert_array_equal(w, 1.0 if phase.metadata["direction"] > 0 else 0.0)
        assert_array_equal(rate, 0.0)


def test_corrected_setpoints_switch_smoothly_at_rest_and_a_plain_table_is_applied_as_before() -> None:
    plan = plan_sweep(SWEEP)
    both = correction()
    grid_ns = 10_000_000
    stamps = np.arange(0, plan.trajectory.end_ns * 2 + 1, grid_ns, dtype=np.int64)
    directional = SetpointGenerator(plan.trajectory, 0, "sweep", 2, both)
    positions, velocities = directional.setpoints(stamps)
    uncorrected = SetpointGenerator(plan.trajectory, 0, "sweep", 2).setpoints(stamps)
    # x_lin is never touched: the halves are opposite.
    assert_allclose(positions[0] + positions[1], uncorrected[0][0] + uncorrected[0][1], rtol=0, atol=1e-15)
    # No setpoint step: between grid points the correction moves by far less than the tables' difference.
    step = np.max(np.abs(np.diff(positions[0] - uncorrected[0][0])))
    assert step < 0.05 * both.reversal_step()[0]
    # The corrections' velocity setpoints are their positions' derivative (trapezoidal check over the whole run).
    correction_position = positions[0] - uncorrected[0][0]
    correction_velocity = velocities[0] - uncorrected[1][0]
    integrated = np.concatenate([[0.0], np.cumsum(0.5 * (correction_velocity[1:] + correction_velocity[:-1])
                                                  * grid_ns / 1e9)])
    assert np.max(np.abs(integrated - (correction_position - correction_position[0]))) < 1e-9
    # The same table for both directions is the plain table (to rounding of w c + (1 - w) c: 1e-15 m).
    plain = both.positive
    same = SetpointGenerator(plan.trajectory, 0, "sweep", 2, DirectionalCorrection(plain, plain)).setpoints(stamps)
    reference = SetpointGenerator(plan.trajectory, 0, "sweep", 2, plain).setpoints(stamps)
    assert_allclose(same[0], reference[0], rtol=0, atol=1e-15)
    assert_allclose(same[1], reference[1], rtol=0, atol=1e-15)
