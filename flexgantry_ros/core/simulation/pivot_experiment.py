"""The Section 5.1 experiment without ROS: the node suite's arithmetic in one process, for tests and seed sweeps.

`simulate_pivot_experiment` reads the same parameter files as the nodes and runs the same core objects in the
same order on the same stamps, so for one configuration and run seed it identifies the same d̄_G as the suite of
separate processes (doc/design.md "Time": every node computes by stamp, never by arrival, so the suite's result does not
depend on message timing and can be reproduced offline). What each node does, and how it is reproduced here:

- ``trajectory_generator``: the node's `~flexgantry_ros.core.protocols.generator.TrajectoryGenerator` from
  ``t0 = 0`` (the sim clock's start), caught up once to past the last frame any drive computes: the setpoints on the
  absolute grid ``k * grid`` and the phase events.
- ``drive_emulator`` (y1, y2): the node's own `~flexgantry_ros.core.machine.drive_emulator.DriveEmulator`, given
  the whole setpoint stream and advanced to the end of the run in one call. The node computes each frame from the
  samples it holds then; the bracketing samples of every tick are the same ones, so the numbers are the same. The
  encoder reading at each frame end and the true position every ``ground_truth_period`` are kept. The X drive is
  not emulated: nothing of the calibration depends on it (the Y drives' mass share depends on the X *setpoint*,
  and the laser and the calibration read only the Y drives).
- ``laser_interferometer``: the node's `~flexgantry_ros.core.machine.laser.LaserEmulator`, given the drives' whole
  ground truth and caught up once to the end: samples at ``k * sample_period``, k >= 1, true positions linearly
  interpolated from the ground truth, all measured in one call (the draws do not depend on the batching).
- ``calibration``: the node's own `~flexgantry_ros.core.calibration.run.CalibrationRun`, fed with the phase
  events, the encoder readings and the laser samples (`calibrate`), with the parameters of the design file only, as
  the node (`CalibrationParams`).

A protection trip (`~flexgantry_ros.core.machine.protection`) stops the run as it stops the suite (`publish`,
`first_trip`): the drives' first own trip, at its frame's end T, reaches the other Y drive and the trajectory
generator at once (the nodes learn of it from ``/diagnostics``); the other drive trips with it at its next frame,
the generator stops the experiment at T (a ``stopped`` phase with the reason, the setpoints held from T on) and the
calibration ends with the partial result of the dwells before T that says why. The run is computed once as
planned, to find the trip, then again with the stop: up to T the two are the same. Of trips in the same frame the
first of `Y_AXES` is the one named (the suite names whichever reaches the generator first).

Every node's parameters are its own dataclass (`TrajectoryGeneratorParams`, `DriveEmulatorParams`,
`LaserInterferometerParams`, `CalibrationParams`), built from the files with
`~flexgantry_ros.core.parameters.from_values` as the node declares them, defaults included: one schema, nothing kept
here. Files are merged as ``--params-file`` arguments are: see `load_params_files` and `node_parameters`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.calibration.pivot import Completeness, PivotSamples
from flexgantry_ros.core.calibration.pivot_fit import PivotFit
from flexgantry_ros.core.calibration.run import CalibrationResult, CalibrationRun, Progress
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.interfaces import Y_AXES
from flexgantry_ros.core.io.params_files import PathLike, load_params_files
from flexgantry_ros.core.machine.drive_emulator import DriveEmulator, DriveEmulatorParams
from flexgantry_ros.core.machine.laser import LaserEmulator, LaserInterferometerParams, LaserOutput
from flexgantry_ros.core.machine.protection import Trip
from flexgantry_ros.core.paper import TABLE2, TABLE2_HALF_UNIT
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.generator import SetpointBatch, TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.seeds import source_seeds
from flexgantry_ros.core.timeseries import StampedSeries, seconds_to_ns

#: Fully qualified names of the nodes whose parameters the experiment reads.
TRAJECTORY_NODE = "/trajectory_generator"
LASER_NODE = "/laser_interferometer"
Y_DRIVE_NODES = {"y1": "/y1/drive_emulator", "y2": "/y2/drive_emulator"}



#: Band of Table 2's mean error column (mean absolute residual) that an emulation must fall in, rad.
MEAN_ERROR_BAND = (0.3e-6, 1.5e-6)


# -- what the nodes compute ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DriveRecord:
    """What one emulated Y drive published.

    Attributes
    ----------
    frame_ends_ns : ndarray of int64, shape (n_frames,)
        Stamps of ``joint_states``, ns.
    measured_position : ndarray, shape (n_frames,)
        Encoder readings at those stamps, m.
    ground_truth_ns : ndarray of int64, shape (n_truth,)
        Stamps of ``ground_truth``, ns.
    true_position : ndarray, shape (n_truth,)
        True positions at those stamps, m.
    saturated_frames : int
        Frames in which a velocity or force limit was active.
    motor_force : ndarray, shape (n_frames,)
        Motor force (the published effort) at the frame ends, N.
    joint_force : ndarray, shape (n_frames,)
        Force of the joints on the drive at the frame ends, ``-k (x - x_anchor)`` with the coupling stiffness ``k``
        and the other drive's setpoint ``x_anchor``, N (zeros without joints).
    trips : tuple of Trip
        The drive's trips (`flexgantry_ros.core.machine.protection`; empty for an undisturbed run). After a trip
        the drive holds where it stopped.
    """

    frame_ends_ns: NDArray[np.int64]
    measured_position: NDArray[np.float64]
    ground_truth_ns: NDArray[np.int64]
    true_position: NDArray[np.float64]
    saturated_frames: int
    motor_force: NDArray[np.float64]
    joint_force: NDArray[np.float64]
    trips: tuple[Trip, ...] = ()


def _series(stamps_ns: NDArray[np.int64], *channels: NDArray[np.float64]) -> StampedSeries:
    return StampedSeries.from_arrays(stamps_ns, np.stack(channels, axis=1))


def y_drive_parameters(sections: Mapping[str, Mapping[str, Any]], seeds: Mapping[str, int]
                       ) -> dict[str, DriveEmulatorParams]:
    """The Y drive_emulators' parameters from merged params-file sections, each with its seed as the runner
    passes it (``seeds``: `flexgantry_ros.core.seeds.source_seeds` of the run seed), by axis."""
    return {axis: from_values(DriveEmulatorParams, {**node_parameters(sections, fqn), "seed": seeds[axis]}, fqn)
            for axis, fqn in Y_DRIVE_NODES.items()}


def setpoint_margin_ns(drives: Mapping[str, DriveEmulatorParams]) -> int:
    """How far past the run's end the setpoints must reach for every drive's frames up to its first ground truth
    at or after the end (`simulate_y_drive`), ns: a ground-truth period and two frames."""
    return max(seconds_to_ns(p.ground_truth_period) + 2 * seconds_to_ns(p.publish_period) for p in drives.values())


def simulate_y_drive(params: DriveEmulatorParams, setpoints: Mapping[str, StampedSeries], until_ns: int,
                     partner_trips: Sequence[Trip] = ()) -> DriveRecord:
    """Run one Y drive_emulator from stamp 0 until the first ground-truth stamp at or after ``until_ns``.

    Parameters
    ----------
    params : DriveEmulatorParams
        The node's parameters (its ``seed`` is that of the encoder's error curve).
    setpoints : mapping of str to StampedSeries
        The setpoint samples (position m, velocity m/s, effort) by joint: the axis's own, reaching past the last
        position tick of the last frame, the X slide's (for the mass share) and the other Y drive's (the anchor of
        the joints' coupling spring and the skew's reference). Only read.
    until_ns : int
        Stamp up to which the drive's outputs are needed, ns.
    partner_trips : sequence of Trip
        The other Y drive's own trips, in stamp order: the drive learns of each once it has computed the frame
        that ends at the trip's stamp (as the node from ``/diagnostics``, without delay), and trips at its next.
    """
    emulator = DriveEmulator(params, 0, setpoints)
    truth_ns = seconds_to_ns(params.publish_period) * params.ground_truth_every
    pieces = []
    for trip in partner_trips:
        pieces.append(emulator.advance(trip.stamp_ns))
        emulator.add_partner_trip(trip)
    pieces.append(emulator.advance(-(-until_ns // truth_ns) * truth_ns))
    stamps, measured, position, force = (np.concatenate([getattr(f, name) for f in pieces]) for name in
                                         ("stamps_ns", "measured_position", "position", "force"))
    truth = np.concatenate([f.ground_truth for f in pieces])
    joint_force = np.zeros(len(stamps))
    if emulator.coupling_stiffness > 0.0 and params.partner_axis is not None:
        anchor = setpoints[params.partner_axis].hermite_position(stamps)
        joint_force = -emulator.coupling_stiffness * (position - anchor)
    return DriveRecord(stamps, measured, stamps[truth], position[truth],
                       sum(int(f.saturated.sum()) for f in pieces), force, joint_force,
                       tuple(trip for f in pieces for trip in f.trips))


def first_trip(records: Mapping[str, DriveRecord]) -> Trip | None:
    """The trip that stops the experiment: the Y drives' earliest own trip (not one taken over from the other
    drive, nor a stop), of trips in the same frame the first of `Y_AXES`; None when no drive tripped."""
    own = [trip for axis in Y_AXES for trip in records[axis].trips if trip.kind not in ("partner", "stop")]
    return min(own, key=lambda trip: trip.stamp_ns, default=None)


def publish(generator: TrajectoryGenerator, until_ns: int, stop: Trip | None = None) -> list[SetpointBatch]:
    """What the trajectory generator publishes from where it is up to ``until_ns`` (ns), in order.

    With ``stop``, the generator learns of that trip once it has published the setpoint at the trip's stamp (a
    drive computes a frame once the setpoints reach its end) and stops the experiment there, as the node does
    (`TrajectoryGenerator.stop` with `Trip.stop_reason`): a ``stopped`` phase, the setpoints held from then on.
    """
    batches = []
    if stop is not None and generator.setpoints.stopped is None and stop.stamp_ns <= until_ns:
        batches.append(generator.catch_up(stop.stamp_ns))
        stopped = generator.stop(stop.stamp_ns, stop.stop_reason)
        if stopped is not None and stopped.announce_now:
            batches.append(SetpointBatch(np.empty(0, dtype=np.int64), np.empty((3, 0)), np.empty((3, 0)),
                                         (stopped.event,), (0,)))
    batches.append(generator.catch_up(until_ns))
    return batches


def setpoint_series(batches: Sequence[SetpointBatch]) -> dict[str, StampedSeries]:
    """The setpoints the Y drives read (their own, the other's, the X slide's), by joint, from what the
    generator published."""
    stamps = np.concatenate([batch.stamps_ns for batch in batches])
    positions = np.concatenate([batch.positions for batch in batches], axis=1)
    velocities = np.concatenate([batch.velocities for batch in batches], axis=1)
    efforts = np.zeros(len(stamps))
    return {joint: _series(stamps, positions[i], velocities[i], efforts)
            for i, joint in enumerate((*Y_DRIVE_NODES, "x3"))}


#: Publishes a run from a fresh trajectory generator, stopped by the trip given (None: as planned): the generator and
#: what it published, in order.
Publisher = Callable[[Trip | None], tuple[TrajectoryGenerator, list[SetpointBatch]]]


@dataclass(frozen=True)
class GantryRun:
    """What the trajectory generator and the Y drives published (`simulate_gantry`).

    Attributes
    ----------
    generator : TrajectoryGenerator
        The generator, where it stopped publishing.
    batches : list of SetpointBatch
        What it published, in order (setpoints and phase events).
    records : mapping of str to DriveRecord
        What the Y drives published, by axis.
    stop : Trip or None
        The trip that stopped the experiment (`first_trip`), None when it ran as planned.
    """

    generator: TrajectoryGenerator
    batches: list[SetpointBatch]
    records: Mapping[str, DriveRecord]
    stop: Trip | None

    @property
    def events(self) -> list[PhaseEvent]:
        """The phase events published, in order."""
        return [event for batch in self.batches for event in batch.events]


def simulate_gantry(publisher: Publisher, drives: Mapping[str, DriveEmulatorParams], until_ns: int) -> GantryRun:
    """The trajectory generator and the Y drives as the suite runs them up to ``until_ns`` (ns), a trip included.

    The run is published as planned and the drives run on it (`simulate_y_drive`); when one trips
    (`first_trip`), it is published again stopped by that trip (``publisher(trip)``, `publish`) and the drives run
    again, each learning of the other's own trips up to the stop: up to the trip's stamp the two runs are the same.
    """
    generator, batches = publisher(None)
    setpoints = setpoint_series(batches)
    records = {axis: simulate_y_drive(params, setpoints, until_ns) for axis, params in drives.items()}
    stop = first_trip(records)
    if stop is None:
        return GantryRun(generator, batches, records, None)
    generator, batches = publisher(stop)
    setpoints = setpoint_series(batches)
    stopped = {}
    for axis, params in drives.items():
        partner = records.get(params.partner_axis or "")
        learnt = [trip for trip in (partner.trips if partner is not None else ())
                  if trip.kind not in ("partner", "stop") and trip.stamp_ns <= stop.stamp_ns]
        stopped[axis] = simulate_y_drive(params, setpoints, until_ns, learnt)
    return GantryRun(generator, batches, stopped, stop)


def laser_parameters(sections: Mapping[str, Any], seed: int) -> LaserInterferometerParams:
    """The laser_interferometer's parameters from merged params files, with the run's noise ``seed``."""
    return dataclasses.replace(from_values(LaserInterferometerParams, node_parameters(sections, LASER_NODE),
                                           LASER_NODE), seed=seed)


def ground_truth(records: Mapping[str, DriveRecord]) -> dict[str, StampedSeries]:
    """The Y drives' published ground truth as the laser reads it, by axis."""
    return {axis: _series(records[axis].ground_truth_ns, records[axis].true_position) for axis in Y_AXES}


def calibrate(params: CalibrationParams, events: Sequence[PhaseEvent], records: Mapping[str, DriveRecord],
              laser_ns: NDArray[np.int64], phi: NDArray[np.float64]) -> tuple[CalibrationRun, Progress]:
    """The calibration node's run fed with what the trajectory generator, the Y drives and the laser published.

    Parameters
    ----------
    params : CalibrationParams
        The calibration's parameters.
    events : sequence of PhaseEvent
        The phase events published.
    records : mapping of str to DriveRecord
        The Y drives' outputs by axis ("y1", "y2").
    laser_ns : ndarray of int64, shape (n,)
        Stamps of the laser readings, ns.
    phi : ndarray, shape (n,)
        The readings, rad.

    Returns
    -------
    run : CalibrationRun
    progress : Progress
        What it decided once everything published was in (`CalibrationRun.end_of_input`): the correction table of
        a sweep whose first pass is in, the result of an experiment whose end is in.
    """
    run = CalibrationRun(params)
    for event in events:
        run.add_phase_fields(event.to_fields())
    for axis, record in records.items():
        for stamp, position in zip(record.frame_ends_ns.tolist(), record.measured_position.tolist(), strict=True):
            run.add_encoder(axis, stamp, position)
    for stamp, yaw in zip(laser_ns.tolist(), phi.tolist(), strict=True):
        run.add_yaw(stamp, yaw)
    return run, run.end_of_input()


# -- the experiment ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulationResult:
    """One emulated run of the Section 5.1 experiment.

    Attributes
    ----------
    fit : PivotFit
        The calibration's result.
    samples : PivotSamples
        The samples it fitted.
    truth_pivot_distance : float
        The emulated machine's effective d_G, m (unknown to the calibration).
    configuration : str
        The configuration label of the design file (its ``configuration`` parameter).
    seed : int
        The run seed.
    source_seeds : mapping of str to int
        Seeds of the noise sources derived from it (`flexgantry_ros.core.seeds.source_seeds`).
    saturated_frames : int
        Frames of the Y drives in which a limit was active (0 for the paper's protocol).
    wall_time : float
        Wall-clock time of the simulation, s.
    process_time : float
        CPU time of this process during the simulation, s (`time.process_time`: what other processes on the
        machine take does not count).
    machine_time : float
        Machine time the run covers, s: the protocol from the clock's start to its end.
    drives : mapping of str to DriveRecord
        What the Y drives published ("y1", "y2"), with their motor and joint forces.
    completeness : Completeness
        What the phase events promised against what the calibration kept (complete for an undisturbed run).
    result : CalibrationResult
        The calibration's result as the node publishes it: its ``status`` (complete or partial), its ``summary``
        (the message of ``/calibration/result``) and its ``document`` (the key/values).
    events : tuple of PhaseEvent
        The phase events the trajectory generator published.
    readings : LaserOutput
        What the laser published: ``kept_ns`` and ``yaw`` (with the drives' records, everything a recording of the
        run holds).
    stop : Trip or None
        The trip that stopped the experiment (see the module docstring), None when it ran as planned.
    """

    fit: PivotFit
    samples: PivotSamples
    truth_pivot_distance: float
    configuration: str
    seed: int
    source_seeds: Mapping[str, int]
    saturated_frames: int
    wall_time: float
    process_time: float
    machine_time: float
    drives: Mapping[str, DriveRecord]
    completeness: Completeness
    result: CalibrationResult
    events: tuple[PhaseEvent, ...] = ()
    readings: LaserOutput | None = None
    stop: Trip | None = None


def simulate_pivot_experiment(
    design_file: PathLike, truth_file: PathLike | None = None, seed: int = 0,
    emulator_files: Sequence[PathLike] = (),
) -> SimulationResult:
    """Emulate the Section 5.1 pivot-distance experiment as the node suite runs it (see module docstring).

    Parameters
    ----------
    design_file : path-like
        Design params file (``config/<cfg>.yaml``): the trajectory generator and the calibration read only it.
    truth_file : path-like, optional
        The emulated machine's truth (``config/<cfg>_truth.yaml``), read after the design file by the drives and
        the laser. Without it, the nodes' truth defaults apply.
    seed : int
        Run seed; the same seed gives the same result.
    emulator_files : sequence of path-like
        Further params files of the emulated machine, read after the truth file by the drives and the laser (for
        example ``config/monolithic.yaml``).

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigurationError
        A parameter has the wrong type or an invalid value.
    CalibrationError
        The samples do not allow a fit.
    """
    started, started_cpu = time.perf_counter(), time.process_time()
    design = load_params_files([design_file])
    emulated = load_params_files([design_file, *([truth_file] if truth_file is not None else []), *emulator_files])
    seeds = source_seeds(seed)

    trajectory = from_values(TrajectoryGeneratorParams, node_parameters(design, TRAJECTORY_NODE), TRAJECTORY_NODE)
    if trajectory.profile != "step":
        raise ConfigurationError(f"{design_file}: {TRAJECTORY_NODE} profile = {trajectory.profile!r}, expected 'step'")
    end_ns = TrajectoryGenerator(trajectory, 0).end_ns

    drives = y_drive_parameters(emulated, seeds)
    # Setpoints past the last frame any drive computes, so every position tick lies between two samples.
    margin_ns = setpoint_margin_ns(drives)

    def publisher(stop: Trip | None) -> tuple[TrajectoryGenerator, list[SetpointBatch]]:
        generator = TrajectoryGenerator(trajectory, 0)
        return generator, publish(generator, end_ns + margin_ns + generator.grid_ns, stop)

    gantry = simulate_gantry(publisher, drives, end_ns)
    records = gantry.records

    laser = LaserEmulator(laser_parameters(emulated, seeds["laser"]), 0, ground_truth(records))
    readings = laser.catch_up(end_ns)

    params = from_values(CalibrationParams, node_parameters(design, CALIBRATION_NODE), CALIBRATION_NODE)
    # The calibration node's own run, fed with everything the run published; its result: whole dwells only, marked
    # complete or partial (a stopped experiment: partial, saying where and why it stopped).
    run, progress = calibrate(params, gantry.events, records, readings.kept_ns, readings.yaw)
    result = progress.result if progress.result is not None else run.finish()
    if result.fit is None:
        raise CalibrationError(str(result.error))
    return SimulationResult(
        fit=result.fit,
        samples=run.samples,
        truth_pivot_distance=laser.params.truth.pivot_distance,
        configuration=params.configuration,
        seed=seed,
        source_seeds=MappingProxyType(seeds),
        saturated_frames=sum(r.saturated_frames for r in records.values()),
        wall_time=time.perf_counter() - started,
        process_time=time.process_time() - started_cpu,
        machine_time=end_ns / 1e9,
        drives=MappingProxyType(records),
        completeness=run.completeness(),
        result=result,
        events=tuple(gantry.events),
        readings=readings,
        stop=gantry.stop,
    )


# -- comparison with the paper -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Table2Check:
    """One Table 2 quantity of a run beside the paper's value.

    Attributes
    ----------
    quantity : str
        Field name of `flexgantry_ros.core.paper.Table2Row`.
    value : float
        The run's value (SI: rad/m, rad, m, or a fraction).
    paper : float
        Table 2's value, same unit.
    low, high : float
        The accepted interval, same unit.
    stderr : float
        The run's standard error of ``value`` (nan where the check does not use one).
    """

    quantity: str
    value: float
    paper: float
    low: float
    high: float
    stderr: float

    @property
    def within(self) -> bool:
        """Whether ``value`` lies in ``[low, high]``."""
        return self.low <= self.value <= self.high


def table2_checks(fit: PivotFit, configuration: str, n_stderr: float = 3.0) -> tuple[Table2Check, ...]:
    """Compare a fit with Table 2's row for ``configuration``.

    p1, φ_max, d̄_G and the deviation from the design are accepted within half a unit of Table 2's last printed
    digit or ``n_stderr`` standard errors of the fit, whichever is larger: SE(φ_max) = x_span·SE(p1),
    SE(deviation) = SE(d̄_G)/d_design. The mean error (mean absolute residual) is accepted in `MEAN_ERROR_BAND`.

    Raises
    ------
    KeyError
        ``configuration`` is not one of Table 2's.
    """
    paper, half = TABLE2[configuration], TABLE2_HALF_UNIT
    x_span = fit.phi_max / fit.p1
    rows = (
        ("p1", fit.p1, fit.p1_stderr),
        ("phi_max", fit.phi_max, x_span * fit.p1_stderr),
        ("pivot_distance", fit.pivot_distance, fit.pivot_distance_stderr),
        ("deviation", fit.deviation, fit.pivot_distance_stderr / fit.design_pivot_distance),
    )
    checks = []
    for name, value, stderr in rows:
        reference = float(getattr(paper, name))
        tolerance = max(float(getattr(half, name)), n_stderr * stderr)
        checks.append(Table2Check(name, value, reference, reference - tolerance, reference + tolerance, stderr))
    checks.append(Table2Check("mean_error", fit.residual_mean_abs, paper.mean_error, *MEAN_ERROR_BAND, math.nan))
    return tuple(checks)
