"""Dwells detected in the Y encoder positions (``dwells.source: positions``): on the emulator's data the samples
and results of the phase events, or a difference explained sample by sample; gaps exclude dwells; no standstill
is a clear error; bad thresholds are refused."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from sweep_data import short_sweep_files, waiting_first_pass
from test_bag_calibration import run_command, write_bag
from test_pivot_calibration import PARAMS, S, Streams, streams

from flexgantry_ros.core.calibration.dwell_detection import DwellDetector, protocol_dwells
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams, calibration_params
from flexgantry_ros.core.calibration.pivot import fit_samples
from flexgantry_ros.core.calibration.run import CalibrationResult, CalibrationRun, Progress
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.bag_calibration import PivotDistanceFromBag, calibrate_bag
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.real_testbench import real_testbench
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


def cut(data: Streams, end_ns: int) -> Streams:
    """The streams up to ``end_ns``: the recording stopped there (or ``~/fit`` was called)."""
    t_yaw, yaw = data.yaw
    return Streams([e for e in data.events if e.start_ns <= end_ns],
                   {axis: (t[t <= end_ns], x[t <= end_ns]) for axis, (t, x) in data.encoders.items()},
                   (t_yaw[t_yaw <= end_ns], yaw[t_yaw <= end_ns]))


#: Detected dwells of the emulated step profile: its 97 less the first and the last, which the data begin and end in.
STEP_DWELLS = 95


@pytest.mark.fault("results")
@pytest.mark.parametrize("cut_s", [30.35, 169.6, 171.1, 302.5, 349.9, 392.0])
def test_step_data_cut_off_mid_experiment_give_a_partial_result(step_run: Recording, cut_s: float) -> None:
    positions = dataclasses.replace(step_run.params, dwell_source="positions")
    data = cut(step_run.data, round(cut_s * S))
    into = cut_s - max(e.start_ns for e in step_run.data.events if e.kind == "dwell" and e.start_ns <= cut_s * S) / S
    # The drives came to rest less than dwells.min_time (1 s) before the end: they move, the experiment goes on.
    _, result = feed_all(positions, data)
    moving = [m for m in result.document["missing"] if m.startswith("the encoder data end while the Y drives move")]
    assert result.status == ("partial" if into < 1.0 else "complete") and len(moving) == (into < 1.0)
    # With the experiment's dwell count known, any cut is seen, inside a dwell too (the data then end in a long
    # standstill, as after the experiment); only a cut inside the last dwell (from 394.6 s) loses nothing: the
    # standstill the data end in is never a dwell.
    _, known = feed_all(dataclasses.replace(positions, dwell_expected=STEP_DWELLS), data)
    assert known.status == "partial" and known.pivot_distance is None
    (count,) = [m for m in known.document["missing"] if "dwells.expected" in m]
    assert count.startswith(f"{known.document['dwells_detected']} dwells found") and "data end before" in count
    assert known.document["dwells_detected"] < STEP_DWELLS


def test_the_whole_step_run_with_its_dwell_count_is_complete_with_the_same_pivot_distance(
        step_run: Recording) -> None:
    positions = dataclasses.replace(step_run.params, dwell_source="positions")
    _, unknown = feed_all(positions, step_run.data)
    _, known = feed_all(dataclasses.replace(positions, dwell_expected=STEP_DWELLS), step_run.data)
    assert unknown.status == known.status == "complete", known.document["missing"]
    assert known.document["dwells_detected"] == STEP_DWELLS
    assert known.document["pivot_distance_m"] == unknown.document["pivot_distance_m"] == 0.7157588604796865
    # A count that does not match is said too: standstills of another experiment, or a wrong parameter.
    _, wrong = feed_all(dataclasses.replace(positions, dwell_expected=STEP_DWELLS - 1), step_run.data)
    assert wrong.status == "partial" and any("more than the experiment has" in m for m in wrong.document["missing"])


@pytest.mark.fault("results")
@pytest.mark.parametrize("cut_s", [20.0, 61.0, 75.3])
def test_a_sweep_cut_off_before_its_pass_is_whole_gives_a_partial_result(tmp_path: Path, cut_s: float) -> None:
    data = waiting_first_pass(tmp_path)
    whole = Streams([], data.encoders, data.yaw)
    _, complete = feed_all(data.params, whole)
    assert complete.status == "complete", complete.document["missing"]
    _, result = feed_all(data.params, cut(whole, round(cut_s * S)))
    assert result.status in ("partial", "error")
    (problem,) = [m for m in result.document["missing"] if m.startswith("pass 0 of the sweep is not whole")]
    assert "dwells.sweep_runs = 2 expected" in problem


@pytest.mark.fault("results")
def test_a_sweep_cut_off_after_a_whole_pass_on_the_way_to_or_at_the_next_pass_gives_a_partial_result(
        tmp_path: Path) -> None:
    # Both passes of the short sweep (dwells.sweep_runs = 2, no dwells.expected): pass 0 ends in the overrun at
    # -325 mm (to 105.9 s), pass 1 moves to its first target at -320 mm (arriving before 106.6 s, 4 s dwell).
    data = waiting_first_pass(tmp_path)
    encoders, yaw = data.corrected_pass()
    joined = {axis: (np.concatenate([data.encoders[axis][0], t]), np.concatenate([data.encoders[axis][1], x]))
              for axis, (t, x) in encoders.items()}
    whole = Streams([], joined, (np.concatenate([data.yaw[0], yaw[0]]), np.concatenate([data.yaw[1], yaw[1]])))
    outcomes = {cut_s: feed_all(data.params, cut(whole, round(cut_s * S)))[1] for cut_s in (105.4, 106.2, 108.2)}
    assert feed_all(data.params, whole)[1].status == "complete"
    # In the overrun the data may end (a PLC waiting there for the table: the first pass is the experiment) ...
    assert outcomes[105.4].status == "complete", outcomes[105.4].document["missing"]
    # ... but not on the way to the next pass's first target, nor at it: the experiment went on.
    (moving,) = outcomes[106.2].document["missing"]
    assert outcomes[106.2].status == "partial"
    assert moving.startswith("the encoder data end while the Y drives move after pass 0 of the sweep was whole")
    (at_target,) = outcomes[108.2].document["missing"]
    assert outcomes[108.2].status == "partial"
    assert at_target.startswith("the encoder data end with the Y drives at rest at target 0 (x_lin = -0.320000 m)")
    # Without dwells.sweep_runs the four runs are one pass: whole, it ends in the overrun (complete); cut at the third
    # run's first target, whole runs end at a target (partial).
    one_pass = dataclasses.replace(data.params, dwell_sweep_runs=0)
    assert feed_all(one_pass, whole)[1].status == "complete", feed_all(one_pass, whole)[1].document["missing"]
    (run_begun,) = feed_all(one_pass, cut(whole, round(108.2 * S)))[1].document["missing"]
    assert run_begun.endswith("after 2 whole runs of the sweep: the next run had begun")


@pytest.mark.fault("results")
def test_a_reset_forgets_the_gaps_of_the_experiment_before(step_run: Recording) -> None:
    positions = dataclasses.replace(step_run.params, dwell_source="positions")
    dwell = next(e for e in step_run.data.events if e.kind == "dwell" and e.dwell_index == 3)
    data = gap(step_run.data, "y1", dwell.end_ns - 300_000_000, dwell.end_ns - 100_000_000)
    reset_ns = dwell.end_ns + 10 * S
    run = CalibrationRun(positions)
    for start, end in ((0, reset_ns), (reset_ns, None)):
        for axis, (t, x) in data.encoders.items():
            keep = (t >= start) & ((t < end) if end is not None else True)
            for stamp, position in zip(t[keep].tolist(), x[keep].tolist(), strict=True):
                run.add_encoder(axis, stamp, position)
        t, yaw = data.yaw
        keep = (t >= start) & ((t < end) if end is not None else True)
        for stamp, value in zip(t[keep].tolist(), yaw[keep].tolist(), strict=True):
            run.add_yaw(stamp, value)
        run.process(phases=False, encoders=True, yaw=True)
        if end is not None:
            assert any("gap" in m for m in run.fit().document["missing"])  # the first experiment's
            run.reset()
    result = run.end_of_input().result
    assert result is not None and result.status == "complete", result.document["missing"]


@pytest.mark.fault("results")
def test_calibrate_bag_of_a_recording_stopped_mid_experiment_exits_partial_with_either_dwell_source(
        tmp_path: Path, step_run: Recording, capsys: pytest.CaptureFixture[str]) -> None:
    design = tmp_path / "design.yaml"
    design.write_text((CONFIG / "1a.yaml").read_text())
    counted = tmp_path / "counted.yaml"
    section = "/calibration:\n  ros__parameters:\n"
    counted.write_text(design.read_text().replace(section, f"{section}    dwells:\n      expected: {STEP_DWELLS}\n"))
    for cut_s, params in ((169.6, design), (171.1, counted)):
        bag = tmp_path / f"bag_{cut_s}"
        write_bag(bag, cut(step_run.data, round(cut_s * S)))
        for dwells in ("phases", "positions"):
            code, out, err = run_command([str(bag), "--params", str(params), "--no-files", "--calibration",
                                          "pivot_distance", "--dwells", dwells], capsys)
            assert code == 3, (cut_s, dwells, out, err)  # PARTIAL, as the main job's code


@pytest.mark.parametrize("between", ["", "reset", "fit, reset"])
def test_the_pass_after_a_reset_that_follows_a_sweeps_table_is_its_corrected_pass(tmp_path: Path,
                                                                                   between: str) -> None:
    # A PLC waits after the first pass; ~/fit gives the table, the operator writes it, ~/reset, the corrected pass
    # runs: that pass is pass 1 of the sweep, measured with the table, and no (residual) table is built from it;
    # also when the operator resets twice, or asks for a result before the machine moves.
    data = waiting_first_pass(tmp_path)
    run = CalibrationRun(data.params)
    feed(run, data.encoders, data.yaw)
    first = run.result_now()
    assert first.table is not None and first.table.table is not None
    assert first.result is not None and sorted(k for k in first.result.document if k.startswith("pass_")) == ["pass_0"]
    assert run.reset().startswith("samples discarded; the next experiment is pass 1 of the sweep")
    for step in filter(None, between.split(", ")):
        if step == "fit":
            assert run.result_now().table is None
        else:
            assert run.reset().startswith("samples discarded; the next experiment is pass 1 of the sweep")
    progress = feed(run, *data.corrected_pass())
    concluded = run.result_now()
    assert progress.table is None and concluded.table is None  # no second table
    result = concluded.result
    assert result is not None and result.status == "complete", result.document["missing"]
    assert sorted(k for k in result.document if k.startswith("pass_")) == ["pass_1"]
    assert "p1_rad_per_m" not in result.document and result.table is None
    # The corrected pass's figures are those of the whole two-pass run's pass 1 (the positions but for nm: a target
    # is the x_lin of its first dwell in the experiment).
    (mine,) = result.passes
    whole = data.whole.passes[1].statistics.to_dict()
    ours = mine.statistics.to_dict()
    assert np.max(np.abs(np.subtract(ours.pop("positions_m"), whole.pop("positions_m")))) < 1e-7
    assert mine.pass_index == 1 and ours == whole
    # The experiment after the corrected pass is a first pass again.
    assert run.reset() == "samples discarded"


def feed(run: CalibrationRun, encoders: dict[str, tuple[np.ndarray, np.ndarray]],
         yaw: tuple[np.ndarray, np.ndarray]) -> Progress:
    """Feed encoders and yaw (each stream in stamp order) and decide what can be decided."""
    for axis, (stamps, positions) in encoders.items():
        for stamp, position in zip(stamps.tolist(), positions.tolist(), strict=True):
            run.add_encoder(axis, stamp, position)
    for stamp, value in zip(*(a.tolist() for a in yaw), strict=True):
        run.add_yaw(stamp, value)
    return run.process(phases=False, encoders=True, yaw=True)


@pytest.mark.fault("results")
def test_data_cut_inside_a_step_dwell_are_partial_with_the_count_from_the_design_files_protocol(
        tmp_path: Path, step_run: Recording, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: with dwells from positions, data cut more than dwells.min_time into a dwell (or ~/fit called early)
    were complete (90 of 95 dwells) unless the user set dwells.expected. The design file describes the protocol:
    the calibration counts the dwells its step profile has (95 for 1a) and says what is missing."""
    sections = load_params_files([CONFIG / "1a.yaml"])
    assert protocol_dwells(sections) == STEP_DWELLS
    bag = tmp_path / "cut"
    data = cut(step_run.data, round(171.1 * S))  # 1.6 s into a dwell: the data end in a standstill
    write_bag(bag, Streams([], data.encoders, data.yaw))
    code, out, err = run_command([str(bag), "--config", "1a", "--output-dir", str(tmp_path / "results"),
                                  "--calibration", "pivot_distance"], capsys)
    assert code == 3, out + err
    (file,) = (tmp_path / "results").glob("pivot_distance_1a_*.yaml")
    document = yaml.safe_load(file.read_text(encoding="utf-8"))
    assert document["status"] == "partial" and document["dwells_detected"] < STEP_DWELLS
    assert f"{document['dwells_detected']} dwells found (and 0 standstills left out at gaps) where dwells.expected = " \
           f"{STEP_DWELLS}: the data end before the experiment's last dwell" in document["missing"]
    # The whole run is complete with the count; a file that sets dwells.expected (0: not known) is taken at its word.
    whole = calibration_params({**sections, CALIBRATION_NODE: {**sections[CALIBRATION_NODE],
                                                               "dwells.source": "positions"}})
    assert whole.dwell_expected == STEP_DWELLS
    _, result = feed_all(whole, Streams([], step_run.data.encoders, step_run.data.yaw))
    assert result.status == "complete" and result.document["dwells_detected"] == STEP_DWELLS
    unknown = calibration_params({**sections, CALIBRATION_NODE: {**sections[CALIBRATION_NODE],
                                                                 "dwells.source": "positions", "dwells.expected": 0}})
    assert unknown.dwell_expected == 0
    # On the real testbench the node reads its own section only: the bring-up hands it the count (~/fit early is
    # then partial, as the cut bag).
    bench = real_testbench(CONFIG / "twincat_bridge.yaml", CONFIG / "1a.yaml")
    (calibration,) = [n for n in bench.nodes if n.label == "calibration"]
    assert calibration.overrides["dwells.expected"] == STEP_DWELLS
