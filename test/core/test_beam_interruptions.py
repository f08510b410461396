"""Laser beam interruptions (issue 9): no readings in the windows; the calibration leaves the dwells they touch
out of the fit, says which, and marks the result partial; everything else is the uninterrupted run's."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_array_equal

from flexgantry_ros.core.calibration.pivot_fit import fit_pivot_distance
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.laser import BeamInterruptions
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment

CONFIG = Path(__file__).resolve().parents[2] / "config"
S = 1_000_000_000


def test_scheduled_windows_are_half_open_and_parsed_from_their_text() -> None:
    beam = BeamInterruptions(" 1.0-1.5, 3-4 ")
    assert beam.windows == ((1.0, 1.5), (3.0, 4.0))
    t = np.array([0.9, 1.0, 1.4, 1.5, 2.0, 3.0, 3.99, 4.0]) * S
    assert beam.blocked(t.astype(np.int64)).tolist() == [False, True, True, False, False, True, True, False]
    assert BeamInterruptions("").none


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("text", ["1-", "a-b", "2", "3-1", "-1-2"])
def test_a_malformed_window_is_refused_with_the_expected_form(text: str) -> None:
    with pytest.raises(ConfigurationError, match="truth.beam.interruptions"):
        BeamInterruptions(text)


def test_random_interruptions_are_seeded_independent_of_how_stamps_are_asked_and_of_the_stated_share() -> None:
    beam = BeamInterruptions(rate=0.02, duration=2.0, seed=7)
    t = np.arange(0, 5000 * S, S // 10, dtype=np.int64)
    at_once = beam.blocked(t)
    cuts = [0, 1, 999, 1000, 25_000, 49_999, len(t)]
    assert_array_equal(np.concatenate([beam.blocked(t[a:b]) for a, b in itertools.pairwise(cuts)]), at_once)
    # 0.02 interruptions of 2 s per second: about 4 % of the time (a Poisson count of about 100 over 5000 s).
    assert 0.025 < at_once.mean() < 0.055
    assert not np.array_equal(BeamInterruptions(rate=0.02, duration=2.0, seed=8).blocked(t), at_once)


@pytest.mark.fault("protections")
def test_an_interrupted_dwell_is_left_out_and_the_rest_is_the_uninterrupted_run(tmp_path: Path) -> None:
    clean = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", 2)
    dwell = 10
    stamps = clean.samples.stamps_ns[clean.samples.dwell_index == dwell]
    window = (float(stamps[0]) / S - 0.05, float(stamps[len(stamps) // 2]) / S)  # the first half of its window
    truth = yaml.safe_load((CONFIG / "1a_truth.yaml").read_text())
    truth.setdefault("/laser_interferometer", {"ros__parameters": {}})["ros__parameters"][
        "truth.beam.interruptions"] = f"{window[0]!r}-{window[1]!r}"
    (tmp_path / "truth.yaml").write_text(yaml.safe_dump(truth))

    interrupted = simulate_pivot_experiment(CONFIG / "1a.yaml", tmp_path / "truth.yaml", 2)
    assert not interrupted.completeness.complete
    assert list(interrupted.completeness.short_dwells) == [dwell]
    kept, expected = interrupted.completeness.short_dwells[dwell]
    assert expected == 35 and 0 < kept < 35
    assert any("left out of the fit" in p for p in interrupted.completeness.problems)
    others = clean.samples.without_dwells([dwell])
    assert_array_equal(interrupted.samples.phi, others.phi)
    assert interrupted.fit == fit_pivot_distance(others.x_rel, others.phi, 0.7096)
