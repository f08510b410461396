"""The Section 5.2 experiment without ROS: Y sweeps measured, corrected and measured again, as the node suite runs it.

`simulate_sweep_experiment` reads the same parameter files as the nodes (the design file, the sweep option file
``config/sweep.yaml``, the truth file) and runs the same core objects on the same stamps as the suite
(`flexgantry_ros.core.simulation.pivot_experiment` explains the reproduction node by node):

- ``trajectory_generator``: the node's `~flexgantry_ros.core.protocols.generator.TrajectoryGenerator` with the sweep
  profile; with two passes it publishes nothing after the first pass until it has the correction table.
- ``drive_emulator`` (y1, y2) and ``laser_interferometer`` (with the guideway truth): as in the Section 5.1
  simulation. The second pass is computed by running the drives and the laser again from the start on the whole
  setpoint stream: their outputs up to the end of the first pass depend only on the setpoints up to there, which
  are the same, so the first pass comes out the same and the second continues it.
- ``calibration``: the node's `~flexgantry_ros.core.calibration.run.CalibrationRun` (with ``p1`` as its
  parameter): after the first pass the table from its statistics and the identified p1, at the end the statistics
  of both.

A protection trip stops the sweep as in Section 5.1 (`~flexgantry_ros.core.simulation.pivot_experiment`):
in the first pass no table and no second pass follow, and the simulation raises the calibration's message; in the
second, the result is partial and says where and why the testbench stopped.

With ``directional=True`` (beyond the paper) the calibration runs with ``correction_mode: directional``: it builds the
direction-dependent correction of the first pass (`flexgantry_ros.core.calibration.angular.directional_correction`)
and the second pass runs with it; the first pass is the same as without.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.calibration.angular import SweepCalibration, SweepPass
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.calibration.pivot import PivotSampleSelector
from flexgantry_ros.core.calibration.run import CalibrationResult, Progress
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.io.params_files import PathLike, load_params_files
from flexgantry_ros.core.machine.correction import Correction
from flexgantry_ros.core.machine.laser import LaserEmulator, LaserOutput, laser_from_parameters
from flexgantry_ros.core.machine.protection import Trip
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.generator import SetpointBatch, TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.seeds import source_seeds
from flexgantry_ros.core.simulation.pivot_experiment import (
    TRAJECTORY_NODE,
    DriveRecord,
    GantryRun,
    calibrate,
    ground_truth,
    laser_parameters,
    publish,
    setpoint_margin_ns,
    simulate_gantry,
    y_drive_parameters,
)


@dataclass(frozen=True)
class SweepSimulationResult:
    """One emulated run of the Section 5.2 experiment.

    Attributes
    ----------
    passes : tuple of SweepPass
        The calibration's evaluation of each pass (the first uncorrected, the second with the table).
    table : CorrectionTable or DirectionalCorrection
        The correction the calibration computed from the first pass (one per direction with ``directional=True``),
        that the second pass ran with.
    true_curve : ndarray, shape (count,)
        The emulated machine's mean bidirectional yaw at the targets in the first pass without the laser's noise
        and jitter (dwell means of the noise-free yaw over the calibration's samples), rad: what a perfect
        calibration would recover (unknown to the calibration).
    true_corrected : ndarray, shape (count,)
        The same for the second pass (nan without one), rad.
    p1 : float
        The slope the table was computed with, rad/m.
    configuration : str
    seed : int
    drives : mapping of str to DriveRecord
        What the Y drives published over the whole run.
    wall_time : float
        Wall-clock time of the simulation, s.
    events : tuple of PhaseEvent
        The phase events the trajectory generator published, both passes.
    readings : LaserOutput or None
        The laser's readings over the whole run.
    result : CalibrationResult or None
        The calibration's result as the node publishes it (``status``, ``summary``, ``document``): partial when a
        trip stopped the second pass (`flexgantry_ros.core.simulation.pivot_experiment`).
    """

    passes: tuple[SweepPass, ...]
    table: Correction
    true_curve: NDArray[np.float64]
    true_corrected: NDArray[np.float64]
    p1: float
    configuration: str
    seed: int
    drives: Mapping[str, DriveRecord] = field(repr=False)
    wall_time: float = 0.0
    events: tuple[PhaseEvent, ...] = field(default=(), repr=False)
    readings: LaserOutput | None = field(default=None, repr=False)
    result: CalibrationResult | None = field(default=None, repr=False)


def simulate_sweep_experiment(
    design_file: PathLike, sweep_file: PathLike, truth_file: PathLike | None, p1: float, seed: int = 0,
    emulator_files: Sequence[PathLike] = (), directional: bool = False,
) -> SweepSimulationResult:
    """Emulate the Section 5.2 experiment as the node suite runs it (see module docstring).

    Parameters
    ----------
    design_file : path-like
        Design params file (``config/<cfg>.yaml``).
    sweep_file : path-like
        The sweep's params file (``config/sweep.yaml``), read after the design file by every node.
    truth_file : path-like, optional
        The emulated machine's truth, read after them by the drives and the laser.
    p1 : float
        Identified slope of the Section 5.1 experiment, rad/m (the calibration's ``p1`` parameter).
    seed : int
        Run seed.
    emulator_files : sequence of path-like
        Further params files of the emulated machine (drives and laser).
    directional : bool
        Run the second pass with the direction-dependent correction of the first instead of the bidirectional
        table (beyond the paper).

    Returns
    -------
    SweepSimulationResult

    Raises
    ------
    ConfigurationError
        A parameter is invalid, or the sweep file does not select the sweep profile.
    CalibrationError
        A pass lacks data at some target (the message lists which), or p1 is not a slope > 0.
    """
    started = time.perf_counter()
    design = load_params_files([design_file, sweep_file])
    emulated = load_params_files([design_file, sweep_file, *([truth_file] if truth_file else []), *emulator_files])
    seeds = source_seeds(seed)
    trajectory = from_values(TrajectoryGeneratorParams, node_parameters(design, TRAJECTORY_NODE), TRAJECTORY_NODE)
    if trajectory.profile != "sweep":
        raise ConfigurationError(f"{sweep_file}: /trajectory_generator profile = {trajectory.profile!r}, "
                                 "expected 'sweep'")
    generator = TrajectoryGenerator(trajectory, 0)
    passes = trajectory.passes
    drives = y_drive_parameters(emulated, seeds)
    laser_p = laser_parameters(emulated, seeds["laser"])
    # The same machine without noise and jitter: the yaw the calibration should find.
    quiet_p = replace(laser_p, instrument=replace(laser_p.instrument, noise_std=0.0, resolution=1e-15),
                      truth=replace(laser_p.truth, yaw_jitter_std=0.0))
    # The calibration as the suite starts it for Section 5.2: with the identified p1 as its parameter.
    params = dataclasses.replace(
        from_values(CalibrationParams, node_parameters(design, CALIBRATION_NODE), CALIBRATION_NODE), p1=p1,
        correction_mode="directional" if directional else "bidirectional")
    margin_ns = setpoint_margin_ns(drives)
    # What the generator was asked to publish so far: up to a stamp, after taking a table (the second pass's).
    steps: list[tuple[int, Correction | None]] = []

    def publisher(stop: Trip | None) -> tuple[TrajectoryGenerator, list[SetpointBatch]]:
        replayed = TrajectoryGenerator(trajectory, 0)
        batches: list[SetpointBatch] = []
        for until_ns, table in steps:
            if table is not None:
                replayed.accept_table(table)
            batches += publish(replayed, until_ns, stop)
        return replayed, batches

    def run(until_ns: int, setpoint_end_ns: int, table: Correction | None = None
            ) -> tuple[GantryRun, Progress, PivotSampleSelector, Mapping[int, float], LaserOutput]:
        """Generator, drives, laser and selection from the start up to ``until_ns``; setpoints published up to the
        other, after taking ``table``."""
        steps.append((setpoint_end_ns + generator.grid_ns, table))
        gantry = simulate_gantry(publisher, drives, until_ns)
        readings = LaserEmulator(laser_p, 0, ground_truth(gantry.records)).catch_up(until_ns)
        clean = laser_from_parameters(quiet_p).measure(*readings.true_positions) - laser_p.truth.mounting_offset
        calibration, progress = calibrate(params, gantry.events, gantry.records, readings.kept_ns, readings.yaw)
        return gantry, progress, calibration.selector, dict(zip(readings.stamps_ns.tolist(), clean.tolist(),
                                                                strict=True)), readings

    def evaluate(selector: PivotSampleSelector, events: Sequence[PhaseEvent], phi: ArrayLike, pass_index: int,
                 exclude: Collection[int] = ()) -> SweepPass:
        """A pass of the experiment of ``events`` evaluated from the calibration's kept samples with the yaw ``phi``
        (one per sample, rad), without the dwells ``exclude``."""
        samples = selector.samples
        calibration = SweepCalibration(params.min_runs)
        calibration.add_events(events)
        calibration.add_samples(samples.stamps_ns, phi, samples.dwell_index)
        return calibration.evaluate(pass_index, exclude)

    def true_means(gantry: GantryRun, selector: PivotSampleSelector, clean: Mapping[int, float], pass_index: int
                   ) -> NDArray[np.float64]:
        phi = [clean[s] for s in selector.samples.stamps_ns.tolist()]
        return evaluate(selector, gantry.generator.events, phi, pass_index).statistics.mean

    first_end = generator.setpoints.boundaries_ns[1] if passes > 1 else generator.end_ns
    gantry, progress, selector, clean, readings = run(first_end,
                                                      first_end if passes > 1 else generator.end_ns + margin_ns)
    if gantry.stop is not None:
        # Stopped in the first pass: no corrected pass follows; the calibration's result says why.
        stopped = progress.result
        raise CalibrationError(stopped.summary if stopped is not None else gantry.stop.stop_reason)
    # The node builds the table once the first pass is decided (or, with one pass, at the end).
    if progress.table is None or progress.table.table is None:
        raise CalibrationError(progress.table.message if progress.table is not None else
                               "no correction table: the first pass was not decided")
    table = progress.table.table
    true_curve = true_means(gantry, selector, clean, 0)
    true_corrected = np.full(len(true_curve), np.nan)
    if passes > 1:
        gantry, progress, selector, clean, readings = run(generator.end_ns, generator.end_ns + margin_ns, table)
        true_corrected = true_means(gantry, selector, clean, passes - 1)
    result = progress.result
    if result is None or result.error is not None:
        raise CalibrationError(result.error if result is not None else "the sweep did not reach its end")
    return SweepSimulationResult(
        passes=result.passes,
        table=table,
        true_curve=true_curve,
        true_corrected=true_corrected,
        p1=p1,
        configuration=params.configuration,
        seed=seed,
        drives=MappingProxyType(gantry.records),
        wall_time=time.perf_counter() - started,
        events=tuple(gantry.events),
        readings=readings,
        result=result,
    )
