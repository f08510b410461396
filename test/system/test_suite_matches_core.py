"""The process suite and the ROS-free simulation of the same configuration and seed agree to the last digit.

This is what makes the statistical tests of the core (Table 2, the seed sweep) statements about the node suite:
every node computes by stamp, so the suite's result does not depend on message timing and equals the core's.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from flexgantry_ros.bringup.experiment import RunOptions, run
from flexgantry_ros.core.machine.correction import DirectionalCorrection, read_correction_csv
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.simulation.sweep_experiment import simulate_sweep_experiment

CONFIG = Path(__file__).resolve().parents[2] / "config"


@pytest.mark.timeout(180)  # the run's own timeout is 120 s
def test_full_protocol_as_processes_equals_the_core_simulation(tmp_path: Path) -> None:
    design, truth = CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml"
    outcome = run(RunOptions(design=design, truth=truth, configuration="1a", seed=5, output_dir=tmp_path,
                             timeout=120.0, progress=False))
    core = simulate_pivot_experiment(design, truth, seed=5).fit.to_dict()
    suite = outcome.result
    assert int(suite["n_samples"]) == core["n_samples"] == 97 * 35
    for key in ("pivot_distance_m", "p1_rad_per_m", "p0_rad", "residual_mean_abs_rad", "pivot_distance_stderr_m"):
        assert float(suite[key]) == core[key], key


SHORT_SWEEP = """/trajectory_generator:
  ros__parameters:
    profile: "sweep"
    dwell: 1.0
    repetitions: 2
    start_delay: 1.0
    max_velocity: 0.05
    max_acceleration: 0.2
    sweep:
      start: -0.2
      interval: 0.1
      count: 5
      overrun: 0.005
      overrun_dwell: 0.5
      passes: 2
/y1/drive_emulator:
  ros__parameters:
    initial_position: -0.205
/y2/drive_emulator:
  ros__parameters:
    initial_position: -0.205
"""


@pytest.mark.timeout(180)  # the run's own timeout is 120 s
@pytest.mark.parametrize("mode", ["bidirectional", "directional"])
def test_the_sweep_as_processes_equals_the_core_simulation(tmp_path: Path, mode: str) -> None:
    """Section 5.2 (measure, correct, re-measure, as separate nodes) is as deterministic as Section 5.1, with the
    paper's table and with a table per approach direction (the calibration's correction_mode)."""
    design, truth = CONFIG / "2b.yaml", CONFIG / "2b_truth.yaml"
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(SHORT_SWEEP)
    p1 = 1.807
    outcome = run(RunOptions(design=design, truth=truth, configuration="2b", seed=3, output_dir=tmp_path,
                             timeout=120.0, progress=False, sweep_file=sweep, p1=p1, correction_mode=mode))
    core = simulate_sweep_experiment(design, sweep, truth, p1, seed=3, directional=mode == "directional")
    document = yaml.safe_load(Path(outcome.result["result_file"]).read_text())
    for k, result in enumerate(core.passes):
        assert document[f"pass_{k}"] == {"n_samples": result.n_samples, **result.statistics.to_dict()}
    assert document["table_direction_mode"] == mode
    suffix = "_directional" if mode == "directional" else ""
    (csv_file,) = (tmp_path / "results").glob(f"correction_table_2b{suffix}_2*.csv")
    table = read_correction_csv(csv_file)
    assert type(table) is type(core.table)
    tables = zip(table.tables(), core.table.tables(), strict=True) if isinstance(table, DirectionalCorrection) else [
        (table, core.table)]
    for read, computed in tables:
        assert read.y1.tolist() == computed.y1.tolist() and read.positions.tolist() == computed.positions.tolist()
    before, after = document["pass_0"], document["pass_1"]
    assert after["range_M_rad"] <= before["range_M_rad"] / 5.0
    if mode == "directional":  # the reversal too: what the paper's table leaves (issue 12)
        assert after["axis_reversal_B_rad"] <= before["axis_reversal_B_rad"] / 3.0
