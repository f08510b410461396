"""Dwells detected in the Y encoder positions (``dwells.source: positions``): on the emulator's data the samples
and results of the phase events, or a difference explained sample by sample; gaps exclude dwells; no standstill
is a clear error; bad thresholds are refused."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sweep_data import short_sweep_files, waiting_first_pass
from test_bag_calibration import run_command, write_bag
from test_pivot_calibration import PARAMS, S, Streams, streams

from flexgantry_ros.core.calibration.dwell_detection import DwellDetector
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.calibration.pivot import fit_samples
from flexgantry_ros.core.calibration.run import CalibrationResult, CalibrationRun
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.bag_calibration import PivotDistanceFromBag, calibrate_bag
from flexgantry_ros.core.io.params_files import load_params_files, node_parameters
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.simulation import pivot_experiment as sim
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.simulation.sweep_experiment import simulate_sweep_experiment

CONFIG = Path(__file__).resolve().parents[2] / "config"
POSITIONS = dataclasses.replace(PARAMS, dwell_source="positions")


@dataclass(frozen=True)
class Recording:
    """What the emulated suite published in a Section 5.1 run (as `simulate_pivot_experiment` computes it)."""

    params: CalibrationParams
    data: Streams


@pytest.fixture(scope="module")
def step_run() -> Recording:
    """Configuration 1a, seed 0: the phase events, both Y encoders and the laser readings."""
    run = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", 0)
    assert run.readings is not None
    params = from_values(CalibrationParams, node_parameters(load_params_files([CONFIG / "1a.yaml"]),
                                                            CALIBRATION_NODE))
    encoders = {axis: (r.frame_ends_ns, r.measured_position) for axis, r in run.drives.items()}
    return Recording(params, Streams(list(run.events), encoders, (run.readings.kept_ns, run.readings.yaw)))


def calibrated(params: CalibrationParams, data: Streams) -> tuple[CalibrationRun, CalibrationResult]:
    """The calibration node's run fed with everything (as the simulations feed it) and its result."""
    run, progress = sim.calibrate(params, data.events, {axis: _Record(*data.encoders[axis])  # type: ignore[misc]
                                                        for axis in data.encoders}, *data.yaw)
    assert progress.result is not None
    return run, progress.result


@dataclass(frozen=True)
class _Record:
    """The part of `DriveRecord` that `calibrate` reads."""

    frame_ends_ns: np.ndarray
    measured_position: np.ndarray


def test_the_step_profile_from_positions_selects_the_phase_samples_but_the_first_and_last_dwell(
        step_run: Recording) -> None:
    phases_run, by_phases = calibrated(step_run.params, step_run.data)
    positions = dataclasses.replace(step_run.params, dwell_source="positions")
    positions_run, by_positions = calibrated(positions, step_run.data)
    assert by_phases.status == by_positions.status == "complete", by_positions.document["missing"]
    assert by_phases.document["dwells_expected"] == 97 and by_positions.document["dwells_detected"] == 95
    a, b = phases_run.samples, positions_run.samples
    # The one difference: the data begin with a standstill (the generator's opening hold and the first dwell, at the
    # first level) and end in one (the last dwell, and the rest after the experiment for as long as the recording
    # lasts), and those are no dwells. Every other dwell is the generator's, sample for sample.
    inner = (a.dwell_index > 0) & (a.dwell_index < 96)
    assert np.array_equal(b.stamps_ns, a.stamps_ns[inner])
    assert np.array_equal(b.x_rel, a.x_rel[inner]) and np.array_equal(b.phi, a.phi[inner])
    assert np.array_equal(b.dwell_index, a.dwell_index[inner] - 1)
    assert by_phases.fit is not None and by_positions.fit is not None
    # The fit of the phase events' samples of those dwells is the same to the last digit; with the two dwells at
    # x_rel = 0 more, d_G differs by a fraction of its uncertainty.
    assert fit_samples(positions, a.without_dwells([0, 96])).pivot_distance == by_positions.fit.pivot_distance
    difference = abs(by_positions.fit.pivot_distance - by_phases.fit.pivot_distance)
    assert 0.0 < difference < 0.5 * by_phases.fit.pivot_distance_stderr
    # The levels found are the profile's: 17 distinct x_rel, each within a micrometre of its design value.
    events = [e for e in phases_run.selector._phases if e.kind == "dwell"][1:-1]  # noqa: SLF001
    found = [e for e in positions_run.selector._phases if e.kind == "dwell"]  # noqa: SLF001
    assert len({e.x_rel_target for e in found}) == 17
    assert max(abs(f.x_rel_target - e.x_rel_target) for e, f in zip(events, found, strict=True)) < 1e-6


def test_a_sweep_from_positions_gives_the_phase_statistics_and_table(tmp_path: Path) -> None:
    sweep, detected = short_sweep_files(tmp_path)
    args = (CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml")
    a = simulate_sweep_experiment(args[0], sweep, args[1], 1.4, 0)
    b = simulate_sweep_experiment(args[0], detected, args[1], 1.4, 0)
    # The same samples and yaw statistics; the table's corrections bit for bit. The positions differ: a detected
    # target is the measured x_lin of its first dwell, within the position tolerance of the planned one.
    assert b.table.y1.tolist() == a.table.y1.tolist() and b.table.y2.tolist() == a.table.y2.tolist()
    assert np.max(np.abs(b.table.positions - a.table.positions)) < 1e-7
    for pa, pb in zip(a.passes, b.passes, strict=True):
        assert pa.n_samples == pb.n_samples == 5 * 2 * 2 * 35
        da, db = pa.statistics.to_dict(), pb.statistics.to_dict()
        assert da.pop("positions_m") != db.pop("positions_m")
        assert db == da  # every ISO 230-2 figure, per target and of the axis, bit for bit
    assert len(a.passes) == len(b.passes) == 2


def test_concluding_a_sweep_whose_machine_waits_after_the_first_pass_gives_the_table(tmp_path: Path) -> None:
    # A PLC runs the first pass and waits in the overrun below the first target for the table: the data cannot show
    # that the pass is over (the overrun's standstill goes on), so only the end of the experiment (the node's ~/fit)
    # decides the pass, and it must give the table then, before the second pass runs.
    data = waiting_first_pass(tmp_path)
    t, x1 = data.encoders["y1"]
    x_lin = 0.5 * (x1 + data.encoders["y2"][1])
    waiting = t >= 104_600_000_000
    assert np.ptp(x_lin[waiting]) < 1e-6 and abs(x_lin[waiting][0] + 0.325) < 1e-5
    run = CalibrationRun(data.params)
    for axis, (stamps, positions) in data.encoders.items():
        for stamp, position in zip(stamps.tolist(), positions.tolist(), strict=True):
            run.add_encoder(axis, stamp, position)
    for stamp, yaw in zip(*(a.tolist() for a in data.yaw), strict=True):
        run.add_yaw(stamp, yaw)
    assert run.process(phases=False, encoders=True, yaw=True).table is None
    concluded = run.conclude()
    assert concluded.table is not None and concluded.table.table is not None, concluded.table
    # The table of the whole run (decided once the second pass moved), bit for bit; and the first pass's result.
    assert concluded.table.table.y1.tolist() == data.whole.table.y1.tolist()
    assert concluded.table.table.y2.tolist() == data.whole.table.y2.tolist()
    assert concluded.result is not None and concluded.result.status == "complete"
    assert concluded.result.passes[0].statistics.to_dict() == data.whole.passes[0].statistics.to_dict()
    assert run.conclude().table is None  # decided once


def gap(data: Streams, axis: str, start_ns: int, end_ns: int) -> Streams:
    """The streams without ``axis``'s encoder samples in ``[start_ns, end_ns)``."""
    t, x = data.encoders[axis]
    keep = (t < start_ns) | (t >= end_ns)
    return Streams(data.events, {**data.encoders, axis: (t[keep], x[keep])}, data.yaw)


def feed_all(params: CalibrationParams, data: Streams) -> tuple[CalibrationRun, CalibrationResult]:
    run = CalibrationRun(params)
    for axis, (t, x) in data.encoders.items():
        for stamp, position in zip(t.tolist(), x.tolist(), strict=True):
            run.add_encoder(axis, stamp, position)
    for stamp, yaw in zip(*data.yaw, strict=True):
        run.add_yaw(int(stamp), float(yaw))
    result = run.end_of_input().result
    assert result is not None
    return run, result


@pytest.mark.fault("results")
def test_a_gap_in_the_encoder_data_excludes_its_dwell() -> None:
    data = streams(loss=0.0)
    dwell = next(e for e in data.events if e.kind == "dwell" and e.dwell_index == 2)
    _, whole = feed_all(POSITIONS, data)
    assert whole.status == "complete" and whole.document["dwells_detected"] == 4  # not the first and the last
    # 0.2 s of y1 missing near the end of dwell 2: the standstill before the gap (1.15 s) is not used.
    run, result = feed_all(POSITIONS, gap(data, "y1", dwell.end_ns - 300_000_000, dwell.end_ns - 100_000_000))
    assert result.status == "partial" and result.document["dwells_detected"] == 3
    (problem,) = [m for m in result.document["missing"] if "gap" in m]
    assert problem.startswith("1 standstills of the Y drives bordered on a gap in the encoder data")
    kept = set(run.samples.stamps_ns.tolist())
    assert not any(dwell.start_ns <= t < dwell.end_ns for t in kept)
    assert len(kept) < whole.document["n_samples"]


@pytest.mark.fault("results")
def test_data_without_a_standstill_give_an_error_that_says_what_was_looked_for() -> None:
    t = np.arange(50_000_000, 10 * S, 50_000_000)
    moving = Streams([], {"y1": (t, 1e-4 * t / S), "y2": (t, -1e-4 * t / S)}, (t[::2], np.zeros(len(t[::2]))))
    _, result = feed_all(POSITIONS, moving)
    assert result.status == "error" and result.document["dwells_detected"] == 0
    assert result.error is not None and result.error.startswith("no dwell found in the Y drives' encoder positions")
    assert "dwells.min_time = 1.0 s" in result.error


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("values", "expected"), [
    ({"dwells.source": "guess"}, "expected one of phases, positions"),
    ({"dwells.min_time": -1.0}, "outside its allowed range"),
    ({"dwells.position_tolerance": 0.0}, "outside its allowed range"),
    ({"dwells.source": "positions", "dwells.min_time": 0.5, "settling_time": 0.5}, "more than settling_time"),
    ({"dwells.source": "positions", "dwells.level_tolerance": 1e-6, "dwells.position_tolerance": 2e-6},
     "more than dwells.position_tolerance"),
])
def test_bad_thresholds_are_refused(values: dict[str, object], expected: str) -> None:
    with pytest.raises(ConfigurationError, match=expected):
        from_values(CalibrationParams, values, CALIBRATION_NODE)


def test_phase_events_are_not_used_with_positions_and_events_come_in_sequence() -> None:
    data = streams(loss=0.0)
    run = CalibrationRun(POSITIONS)
    for event in data.events:
        assert not run.add_phase_fields(event.to_fields()).restarted
    assert run.selector.completeness().dwells_expected == 0  # ignored
    detector = DwellDetector("step", 1.0, 1e-6, 1e-5, 100_000_000)
    for axis, (t, x) in data.encoders.items():
        for stamp, position in zip(t.tolist(), x.tolist(), strict=True):
            detector.add(axis, stamp, position)
    decided = list(detector.events())
    detector.flush()
    events: list[PhaseEvent] = decided + list(detector.events())
    assert [e.index for e in events] == list(range(len(events)))
    # The first and the last dwell are standstills the data begin with and end in: the opening hold and the last
    # move cover them.
    assert [e.kind for e in events] == ["hold", "dwell", *["move", "dwell"] * 3, "move", "done"]
    assert events[0].start_ns == min(int(t[0]) for t, _ in data.encoders.values())
    assert all(a.end_ns == b.start_ns for a, b in zip(events, events[1:], strict=False))
    assert decided and decided[-1].kind == "dwell"  # all but the last dwell are decided before the end


def test_calibrate_bag_detects_the_dwells_of_a_bag_without_phase_events(
        tmp_path: Path, step_run: Recording, capsys: pytest.CaptureFixture[str]) -> None:
    data = step_run.data
    write_bag(tmp_path / "bag", Streams([], data.encoders, data.yaw))
    design = tmp_path / "design.yaml"
    design.write_text((CONFIG / "1a.yaml").read_text())
    code, out, err = run_command([str(tmp_path / "bag"), "--params", str(design), "--no-files",
                                  "--calibration", "pivot_distance"], capsys)
    assert code == 0, err
    assert "the bag has no phase events (/trajectory_generator/phase): the dwells are detected" in out
    (result,) = calibrate_bag(tmp_path / "bag", [
        lambda: PivotDistanceFromBag(dataclasses.replace(step_run.params, dwell_source="positions"))]).results
    _, online = calibrated(dataclasses.replace(step_run.params, dwell_source="positions"),
                           Streams([], data.encoders, data.yaw))
    assert result.document["pivot_distance_m"] == online.document["pivot_distance_m"]  # to the last digit
    assert result.document["dwells_detected"] == 95 and result.document["status"] == "complete"


def test_sweep_dwells_are_targets_when_passed_through_and_overruns_where_the_motion_reverses() -> None:
    # x_lin (m) held 2 s at each point, 0.5 s linear moves between; encoders every 50 ms; after each arrival one
    # sample overshoots by 5 µm (beyond the position tolerance, within the level tolerance).
    points = [-0.01, 0.0, 0.01, 0.015, 0.01, 0.0, -0.01]
    knots_t, knots_x = [0], [points[0]]
    for point in points[1:]:
        knots_t += [knots_t[-1] + 2 * S, knots_t[-1] + 5 * S // 2]
        knots_x += [knots_x[-1], point]
    knots_t.append(knots_t[-1] + 2 * S)
    knots_x.append(points[-1])
    t = np.arange(0, knots_t[-1] + 1, 50_000_000)
    x = np.interp(t, knots_t, knots_x)
    arrivals = np.searchsorted(t, knots_t[2::2])
    x[arrivals + 1] += 5e-6 * np.sign(np.diff(points))
    detector = DwellDetector("sweep", 1.0, 1e-6, 1e-5, 100_000_000)
    for stamp, position in zip(t.tolist(), x.tolist(), strict=True):
        detector.add("y1", stamp, position)
        detector.add("y2", stamp, position)
    detector.flush()
    dwells = [(e.target_index, e.direction, e.dwell_index) for e in detector.events() if e.kind == "dwell"]
    # The standstills the data begin with and end in are no dwells; the one at 15 mm reverses: an overrun.
    assert dwells == [(0, 1, 0), (1, 1, 1), (-1, 1, -1), (1, -1, 2), (0, -1, 3)]
    assert detector.dwells == 4
