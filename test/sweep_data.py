"""A short emulated Section 5.2 sweep for the tests of dwells detected from positions (core and node layers).

`short_sweep_files` writes ``config/sweep.yaml`` with 5 targets and 2 runs (two passes) and the same with the
calibration's dwells from positions; `waiting_first_pass` is what a PLC running that sweep gives the calibration up
to where it waits, after the first pass, in the overrun below the first target for the table.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.simulation.sweep_experiment import SweepSimulationResult, simulate_sweep_experiment

CONFIG = Path(__file__).resolve().parents[1] / "config"
#: The slope the sweeps are run with, rad/m (about 1a's).
P1 = 1.4
#: Where the short sweep's first pass has ended and the machine waits in the overrun at -325 mm (the second pass
#: begins at 105.9 s, after the simulation's table), ns.
WAITING_NS = 105_500_000_000


def short_sweep_files(tmp_path: Path) -> tuple[Path, Path]:
    """``config/sweep.yaml`` with 5 targets and 2 runs (two passes), and the same with the dwells from positions."""
    sweep = tmp_path / "sweep.yaml"
    short = ("    sweep:\n      start: -0.32\n      interval: 0.02\n      count: 5\n      overrun: 0.005\n"
             "      overrun_dwell: 0.5\n      x_rel: 0.0\n      passes: 2\n    repetitions: 2\n")
    text = (CONFIG / "sweep.yaml").read_text()
    body = text[text.index("/trajectory_generator:"):text.index("# The Y drives start")]
    head = body[:body.index("    sweep:")].replace("    repetitions: 3\n", "")
    sweep.write_text(head + short + text[text.index("# The Y drives start"):])
    detected = tmp_path / "positions.yaml"
    detected.write_text(sweep.read_text() + '/calibration:\n  ros__parameters:\n    dwells:\n      source: "positions"'
                        '\n      profile: "sweep"\n      sweep_runs: 2\n')
    return sweep, detected


@dataclass(frozen=True)
class WaitingFirstPass:
    """The short sweep of configuration 1a (seed 0) with dwells from positions, and its data up to `WAITING_NS`.

    Attributes
    ----------
    params : CalibrationParams
        The calibration's parameters (design file, the sweep file with dwells from positions, p1 = `P1`).
    parameters : dict
        The same as the node's parameter values by name.
    whole : SweepSimulationResult
        The whole two-pass run: its table and passes.
    encoders : dict of str to (ndarray, ndarray)
        y1's and y2's encoder stamps (ns) and readings (m) up to `WAITING_NS`.
    yaw : (ndarray, ndarray)
        The laser's stamps (ns) and readings (rad) up to `WAITING_NS`.
    """

    params: CalibrationParams
    parameters: dict[str, object]
    whole: SweepSimulationResult
    encoders: dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]
    yaw: tuple[NDArray[np.int64], NDArray[np.float64]]

    def corrected_pass(self) -> tuple[dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]],
                                      tuple[NDArray[np.int64], NDArray[np.float64]]]:
        """The rest of the whole run's data, after `WAITING_NS`: the second pass, with the table (as `encoders` and
        `yaw`)."""
        readings = self.whole.readings
        assert readings is not None
        encoders = {}
        for axis, record in self.whole.drives.items():
            keep = record.frame_ends_ns > WAITING_NS
            encoders[axis] = (record.frame_ends_ns[keep], record.measured_position[keep])
        later = readings.kept_ns > WAITING_NS
        return encoders, (readings.kept_ns[later], readings.yaw[later])


def waiting_first_pass(tmp_path: Path) -> WaitingFirstPass:
    """The short sweep's data up to where the machine waits for the table after the first pass (module docstring)."""
    _, detected = short_sweep_files(tmp_path)
    whole = simulate_sweep_experiment(CONFIG / "1a.yaml", detected, CONFIG / "1a_truth.yaml", P1, 0)
    design = load_params_files([CONFIG / "1a.yaml", detected])
    parameters = {**node_parameters(design, CALIBRATION_NODE), "p1": P1}
    params = dataclasses.replace(from_values(CalibrationParams, node_parameters(design, CALIBRATION_NODE)), p1=P1)
    readings = whole.readings
    assert readings is not None
    encoders = {}
    for axis in ("y1", "y2"):
        record = whole.drives[axis]
        keep = record.frame_ends_ns <= WAITING_NS
        encoders[axis] = (record.frame_ends_ns[keep], record.measured_position[keep])
    keep = readings.kept_ns <= WAITING_NS
    return WaitingFirstPass(params, parameters, whole, encoders, (readings.kept_ns[keep], readings.yaw[keep]))
