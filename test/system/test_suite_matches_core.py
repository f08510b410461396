"""The process suite and the ROS-free simulation of the same configuration and seed agree to the last digit.

This is what makes the statistical tests of the core (Table 2, the seed sweep) statements about the node suite:
every node computes by stamp, so the suite's result does not depend on message timing and equals the core's.
"""

from __future__ import annotations

from pathlib import Path

from flexgantry_ros.bringup.experiment import RunOptions, run
from flexgantry_ros.core.experiment import simulate_pivot_experiment

CONFIG = Path(__file__).resolve().parents[2] / "config"


def test_full_protocol_as_processes_equals_the_core_simulation(tmp_path: Path) -> None:
    design, truth = CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml"
    outcome = run(RunOptions(design=design, truth=truth, configuration="1a", seed=5, output_dir=tmp_path,
                             timeout=120.0, progress=False))
    core = simulate_pivot_experiment(design, truth, seed=5).fit.to_dict()
    suite = outcome.result
    assert int(suite["n_samples"]) == core["n_samples"] == 97 * 35
    for key in ("pivot_distance_m", "p1_rad_per_m", "p0_rad", "residual_mean_abs_rad", "pivot_distance_stderr_m"):
        assert float(suite[key]) == core[key], key
