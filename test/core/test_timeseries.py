"""Tests of the stamped series: the Hermite interpolation the drives read their setpoints with, to the last bit."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from flexgantry_ros.core.timeseries import ADDED, CONFLICT, DUPLICATE, NS_PER_S, StampedSeries


def reference_hermite(stamps: np.ndarray, values: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cubic Hermite interpolation written out as one numpy expression, point by point in the same order."""
    p_out = np.where(q <= stamps[0], values[0, 0], values[-1, 0]).astype(float)
    v_out = np.zeros(len(q))
    inside = (q > stamps[0]) & (q < stamps[-1])
    qi = q[inside]
    i = np.searchsorted(stamps, qi, side="right") - 1
    h = (stamps[i + 1] - stamps[i]).astype(float) / NS_PER_S
    s = (qi - stamps[i]).astype(float) / NS_PER_S / h
    p0, p1 = values[i, 0], values[i + 1, 0]
    m0, m1 = values[i, 1] * h, values[i + 1, 1] * h
    s2, s3 = s * s, s * s * s
    p_out[inside] = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
    dp = (6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1
    v_out[inside] = dp / h
    return p_out, v_out


def random_series(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Irregular stamps (ns) and samples (position m, velocity m/s, effort), some positions exactly -0.0."""
    stamps = np.cumsum(rng.integers(1, 200_000_000, size=n)) + 10**9
    values = np.stack([rng.normal(size=n) * 1e-3, rng.normal(size=n) * 1e-2, np.zeros(n)], axis=1)
    values[rng.random(n) < 0.1, 0] = -0.0
    return stamps, values


@pytest.mark.parametrize("seed", range(6))
def test_hermite_gives_the_expression_bit_for_bit_in_every_order(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stamps, values = random_series(rng, int(rng.integers(2, 300)))
    series = StampedSeries.from_arrays(stamps, values)
    # Increasing stamps over several chunks, before, on and after the samples, and the same stamps shuffled.
    q = np.sort(np.concatenate([rng.integers(stamps[0] - 10**8, stamps[-1] + 10**8, size=40_000), stamps]))
    expected = reference_hermite(stamps, values, q)
    for order in (np.arange(len(q)), rng.permutation(len(q))):
        position, velocity = series.hermite(q[order])
        assert_array_equal(position, expected[0][order], strict=True)
        assert_array_equal(velocity, expected[1][order], strict=True)
        assert position.tobytes() == expected[0][order].tobytes()  # signed zeros too
        assert series.hermite_position(q[order]).tobytes() == position.tobytes()


def test_hermite_of_one_sample_and_of_no_stamps() -> None:
    series = StampedSeries.from_arrays(np.array([5]), np.array([[0.25, 1.0, 0.0]]))
    position, velocity = series.hermite(np.array([3, 5, 9]))
    assert_array_equal(position, [0.25, 0.25, 0.25])
    assert_array_equal(velocity, [0.0, 0.0, 0.0])
    assert series.hermite(np.array([], dtype=np.int64))[0].shape == (0,)
    with pytest.raises(ValueError, match="empty"):
        StampedSeries(3).hermite(np.array([1]))


def test_from_arrays_is_appending_one_by_one() -> None:
    stamps, values = random_series(np.random.default_rng(7), 50)
    appended = StampedSeries(3)
    for stamp, sample in zip(stamps.tolist(), values.tolist(), strict=True):
        assert appended.append(stamp, sample) == ADDED
    built = StampedSeries.from_arrays(stamps, values)
    assert (len(built), built.first_ns, built.horizon_ns) == (len(appended), appended.first_ns, appended.horizon_ns)
    q = np.arange(stamps[0], stamps[-1], 12_345_678)
    assert_array_equal(built.interpolate(q), appended.interpolate(q))
    assert built.append(int(stamps[3]), values[3].tolist()) == DUPLICATE
    assert built.append(int(stamps[3]), [1.0, 0.0, 0.0]) == CONFLICT
    with pytest.raises(ValueError, match="increase"):
        StampedSeries.from_arrays(stamps[::-1], values)
    with pytest.raises(ValueError, match="fit"):
        StampedSeries.from_arrays(stamps[:-1], values)


def test_interpolations_see_samples_added_and_dropped_after_a_read() -> None:
    series = StampedSeries(2)
    series.append(0, (0.0, 0.0))
    series.append(NS_PER_S, (1.0, 0.0))
    assert series.hermite(np.array([2 * NS_PER_S]))[0][0] == 1.0
    series.append(3 * NS_PER_S, (3.0, 0.0))
    assert series.interpolate(np.array([2 * NS_PER_S]))[0, 0] == 2.0
    assert series.hermite(np.array([2 * NS_PER_S]))[0][0] == 2.0
    series.discard_before(2 * NS_PER_S)
    assert series.hermite(np.array([0]))[0][0] == 1.0
