"""The calibration run, through its public interface: complete, partial and error results, what waits and what is
decided, reset and restart, the choice of p1 for a sweep, sources, and the files it writes."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_array_equal
from test_bag_sweep_calibration import P1, sweep_streams
from test_pivot_calibration import PARAMS, S, Streams, messages, streams
from test_pivot_calibration import feed as feed_one

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot import SampleRejected, fit_samples
from flexgantry_ros.core.calibration.run import (
    ANGULAR_EXPERIMENT,
    PIVOT_EXPERIMENT,
    CalibrationResult,
    CalibrationRun,
    Progress,
)
from flexgantry_ros.core.machine.correction import (
    CorrectionTable,
    DirectionalCorrection,
    build_directional_correction,
    read_correction_csv,
    read_correction_yaml,
)
from flexgantry_ros.core.protocols.schedule import PhaseEvent


def in_stamp_order(data: Streams) -> list[tuple[str, object]]:
    """Every input of ``data`` as it arrives from a live testbench: by stamp (a phase event at its start)."""
    items: list[tuple[int, str, object]] = [(e.start_ns, "phase", e) for e in data.events]
    items += [(int(t), "yaw", (t, v)) for t, v in zip(*data.yaw, strict=True)]
    for axis, (t, x) in data.encoders.items():
        items += [(int(a), axis, (a, b)) for a, b in zip(t, x, strict=True)]
    return [(kind, item) for _, kind, item in sorted(items, key=lambda i: i[0])]


def shifted(data: Streams, by_ns: int) -> Streams:
    """The same experiment ``by_ns`` later."""
    return Streams([dataclasses.replace(e, start_ns=e.start_ns + by_ns, end_ns=e.end_ns + by_ns) for e in data.events],
                   {axis: (t + by_ns, x) for axis, (t, x) in data.encoders.items()}, (data.yaw[0] + by_ns, data.yaw[1]))


def feed(run: CalibrationRun, data: Streams, seed: int | None = 0, live: bool = True) -> list[Progress]:
    """Every input of ``data`` in a random interleaving of the streams (in stamp order when ``seed`` is None), the
    run processing after each (publishers ``live``)."""
    out = []
    for kind, item in messages(data, np.random.default_rng(seed)) if seed is not None else in_stamp_order(data):
        feed_one(run, kind, item)
        out.append(run.process(phases=live, encoders=live, yaw=live))
    return out


def results(progress: list[Progress]) -> list[CalibrationResult]:
    return [p.result for p in progress if p.result is not None]


def step_then_sweep() -> Streams:
    """A step experiment, then a two-pass sweep after it."""
    step = streams(loss=0.0)
    sweep = sweep_streams(step.events[-1].start_ns + 2 * S)
    def joined(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]])

    return Streams(step.events + sweep.events,
                   {axis: joined(step.encoders[axis], sweep.encoders[axis]) for axis in step.encoders},
                   joined(step.yaw, sweep.yaw))


def test_a_whole_experiment_gives_one_complete_result_with_the_d_g_to_publish() -> None:
    run = CalibrationRun(PARAMS)
    (result,) = results(feed(run, streams(loss=0.0)))
    assert result.experiment == PIVOT_EXPERIMENT and result.status == "complete" and result.error is None
    assert result.fit == fit_samples(PARAMS, run.samples)
    assert result.pivot_distance == result.document["pivot_distance_m"] == result.fit.pivot_distance
    assert result.document["missing"] == [] and result.stem == "pivot_distance_synthetic"
    assert result.reply.startswith(f"d_G = {result.fit.pivot_distance!r} m; pivot distance identified")
    # Over: nothing more is decided until the next experiment starts.
    assert run.finished and run.process(phases=True, encoders=True, yaw=True) == Progress()


@pytest.mark.fault("results")
def test_lost_encoder_samples_give_a_partial_result_without_a_d_g_to_publish() -> None:
    run = CalibrationRun(PARAMS)
    progress = feed(run, streams())
    (result,) = results(progress)
    assert result.status == "partial" and result.fit is not None and result.pivot_distance is None
    assert result.summary.startswith("pivot distance identified from partial data: ")
    assert "had no encoder samples of both Y drives" in result.summary
    assert result.reply.startswith("d_G = ") and "PARTIAL: " in result.reply
    assert [severity for severity, _ in result.log] == ["warning", "info"]
    # Each growth of the count of samples without encoder data is told once.
    warnings = [p.encoder_gap_warning for p in progress if p.encoder_gap_warning is not None]
    counts = [int(w.split("(")[-1].split()[0]) for w in warnings]
    assert counts == sorted(set(counts)) and counts[-1] == result.document["samples_without_encoder_data"]


@pytest.mark.fault("results")
def test_too_few_samples_give_an_error_result_that_says_why() -> None:
    run = CalibrationRun(PARAMS, dropped=lambda: {"/laser_interferometer/yaw": 2})
    result = run.fit()
    assert result.status == "error" and result.fit is None and result.pivot_distance is None
    assert result.error is not None and "at least 3 samples" in result.error
    assert result.reply == f"calibration failed: {result.error}" and result.log[0][0] == "error"
    assert result.document["dropped_messages"] == {"/laser_interferometer/yaw": 2}
    assert not run.finished  # ~/fit: the experiment goes on


def test_a_stream_that_delivered_is_waited_for_without_a_publisher_and_decided_at_the_end() -> None:
    run = CalibrationRun(PARAMS)
    for event in streams().events:
        run.add_phase_fields(event.to_fields())
    run.add_yaw(S, 1e-5)  # in the first dwell's window
    # No encoder sample ever came and no encoder publisher is there: decided, counted as without encoder data.
    assert run.process(phases=False, encoders=False, yaw=False).blocked_ns is None
    assert run.completeness().samples_without_encoder_data == 1
    run = CalibrationRun(PARAMS)
    for event in streams().events:
        run.add_phase_fields(event.to_fields())
    run.add_encoder("y1", S // 2, 1e-3)
    run.add_yaw(S, 1e-5)
    # y1 has delivered: its source may come back, so the sample waits for it.
    assert run.process(phases=False, encoders=False, yaw=False).blocked_ns == S
    assert run.end_of_input().blocked_ns is None and run.completeness().samples_without_encoder_data == 1


@pytest.mark.parametrize("how", ["reset", "new experiment"])
def test_reset_and_a_new_experiment_forget_the_old_one(how: str) -> None:
    """After a reset (``~/reset``), or once the next experiment's opening hold arrives, the run calibrates the next
    experiment as a fresh run would."""
    data, later = streams(), shifted(streams(), 100 * S)
    run = CalibrationRun(PARAMS)
    if how == "reset":
        feed(run, Streams(data.events[:-1], data.encoders, data.yaw))  # never done
        run.reset()
        assert not run.finished and not run.done and run.samples.stamps_ns.size == 0
    else:
        (first,) = results(feed(run, data))
        assert run.finished
        assert run.add_phase_fields(later.events[0].to_fields()).restarted and not run.finished and not run.done
        later = Streams(later.events[1:], later.encoders, later.yaw)
    (result,) = results(feed(run, later, seed=None))
    (fresh,) = results(feed(CalibrationRun(PARAMS), shifted(streams(), 100 * S), seed=None))
    assert result.document == fresh.document and result.fit == fresh.fit


@pytest.mark.fault("results")
def test_a_refused_input_says_why() -> None:
    run = CalibrationRun(PARAMS)
    with pytest.raises(SampleRejected, match="non-finite yaw"):
        run.add_yaw(S, float("nan"))
    with pytest.raises(SampleRejected, match="lacks field"):
        run.add_phase_fields({"kind": "dwell"})


@pytest.mark.fault("foreign")
def test_a_second_publisher_on_an_input_makes_the_result_partial_and_is_remembered() -> None:
    seen: dict[str, list[str]] = {"/laser_interferometer/yaw": ["/laser_interferometer", "/intruder"]}
    run = CalibrationRun(PARAMS, publishers=lambda: seen)
    run.note_publishers()
    seen = {"/laser_interferometer/yaw": ["/laser_interferometer"]}  # gone again: still remembered
    (result,) = results(feed(run, streams(loss=0.0)))
    assert result.status == "partial" and result.pivot_distance is None
    assert result.document["missing"] == [
        "2 nodes published on /laser_interferometer/yaw (/intruder, /laser_interferometer): data of another source "
        "may be mixed in"]


def sweep_run(params: CalibrationParams, data: Streams | None = None) -> tuple[CalibrationRun, list[Progress]]:
    run = CalibrationRun(params)
    return run, feed(run, sweep_streams() if data is None else data)


def test_a_sweep_gives_its_table_once_the_first_pass_is_decided_then_its_result() -> None:
    run, progress = sweep_run(dataclasses.replace(PARAMS, p1=P1))
    decided = [i for i, p in enumerate(progress) if p.table is not None]
    (result,) = results(progress)
    (at,) = decided
    assert at < next(i for i, p in enumerate(progress) if p.result is not None)
    decision = progress[at].table
    assert decision is not None and decision.table is not None and decision.error is None
    assert decision.p1_source == "parameter p1" and decision.files == ()
    assert result.experiment == ANGULAR_EXPERIMENT and result.status == "complete" and result.pivot_distance is None
    assert result.table is decision.table and [p.pass_index for p in result.passes] == [0, 1]
    assert result.reply.startswith("angular correction evaluated; result in ")


def cut_at(data: Streams, end_ns: int) -> Streams:
    """The inputs stamped up to ``end_ns``: a recording stopped there."""
    return Streams([e for e in data.events if e.start_ns <= end_ns],
                   {axis: (t[t <= end_ns], x[t <= end_ns]) for axis, (t, x) in data.encoders.items()},
                   (data.yaw[0][data.yaw[0] <= end_ns], data.yaw[1][data.yaw[0] <= end_ns]))


@pytest.mark.fault("results")
def test_a_result_asked_for_during_the_first_pass_does_not_decide_the_sweeps_table() -> None:
    # ~/fit while the first pass runs (phase events): the table must still come from the whole first pass (it used
    # to be decided from the samples so far, or refused for a run missing, for the rest of the experiment).
    data = sweep_streams()
    second = next(e.start_ns for e in data.events if e.kind == "hold" and e.pass_index == 1)
    (whole,) = [p.table for p in sweep_run(dataclasses.replace(PARAMS, p1=P1))[1] if p.table is not None]
    run = CalibrationRun(dataclasses.replace(PARAMS, p1=P1))
    inputs = in_stamp_order(data)
    during = sum(1 for kind, item in inputs if (item.start_ns if kind == "phase" else item[0]) < second) * 3 // 4
    later = []
    for k, (kind, item) in enumerate(inputs):
        if k == during:
            assert run.fit().table is None
        feed_one(run, kind, item)
        later += [p.table] if (p := run.process(phases=True, encoders=True, yaw=True)).table is not None else []
    assert len(later) == 1 and later[0].table is not None and whole is not None and whole.table is not None
    assert later[0].table.y1.tolist() == whole.table.y1.tolist()


@pytest.mark.fault("results")
def test_data_that_end_during_the_first_pass_give_no_table() -> None:
    data = sweep_streams()
    second = next(e.start_ns for e in data.events if e.kind == "hold" and e.pass_index == 1)
    last_run = max(e.start_ns for e in data.events if e.kind == "dwell" and e.start_ns < second)
    run = CalibrationRun(dataclasses.replace(PARAMS, p1=P1))
    progress = feed(run, cut_at(data, last_run - S), seed=None)
    progress.append(run.end_of_input())
    assert all(p.table is None for p in progress)
    result = run.finish()
    assert result.status != "complete" and result.table is None
    assert "no correction table: the first pass may not be whole (the experiment has not finished" in str(
        result.document.get("error"))


@pytest.mark.parametrize("source", ["parameter", "file", "own fit", "none", "unusable file"])
def test_p1_comes_from_the_parameter_else_the_result_file_else_the_own_fit(source: str, tmp_path: Path) -> None:
    """The parameter wins over the file, the file over the run's own Section 5.1 fit of the experiment before."""
    result_file = tmp_path / "pivot.yaml"
    result_file.write_text("status: complete\np1_rad_per_m: 1.25\n" if source != "unusable file"
                           else "error: too few levels\n")
    params = dataclasses.replace(PARAMS, p1=P1 if source == "parameter" else 0.0,
                                 pivot_result_file="" if source in ("own fit", "none") else str(result_file))
    run = CalibrationRun(params)
    found = results(feed(run, step_then_sweep() if source != "none" else sweep_streams(), seed=None))
    *steps, sweep = found
    own = steps[0].fit.p1 if steps and steps[0].fit is not None else None
    expected = {"parameter": (P1, "parameter p1"), "file": (1.25, f"file {result_file}"),
                "own fit": (own, "this node's Section 5.1 fit")}
    if source in expected:
        p1, p1_source = expected[source]
        assert sweep.error is None and sweep.table is not None and sweep.table.p1 == p1
        assert sweep.document["p1_source"] == p1_source and sweep.document["p1_rad_per_m"] == p1
    else:
        assert sweep.status == "error" and sweep.table is None and sweep.error is not None
        assert ("give the calibration the p1 parameter or a pivot_result_file" in sweep.error if source == "none"
                else sweep.document["p1_source"].startswith(f"file {result_file} (unusable: "))


def test_an_unusable_result_file_is_told_when_the_sweep_starts(tmp_path: Path) -> None:
    bad = tmp_path / "missing.yaml"
    run = CalibrationRun(dataclasses.replace(PARAMS, pivot_result_file=str(bad)))
    news = [run.add_phase_fields(e.to_fields()) for e in sweep_streams().events[:2]]
    assert news[0].p1_problem is not None and news[0].p1_problem.startswith("parameter 'pivot_result_file': ")
    assert news[1].p1_problem is None  # once per sweep


def test_with_files_the_result_and_the_table_are_written_before_they_are_handed_out(tmp_path: Path) -> None:
    params = dataclasses.replace(PARAMS, p1=P1, output_dir=str(tmp_path))
    run = CalibrationRun(params, write_files=True)
    progress = feed(run, sweep_streams())
    (decision,) = [p.table for p in progress if p.table is not None]
    (result,) = results(progress)
    assert decision.table is not None and len(decision.files) == 2
    csv_file, yaml_file = decision.files
    for read, path in ((read_correction_csv, csv_file), (read_correction_yaml, yaml_file)):
        assert path.name.startswith("correction_table_synthetic_")
        assert read(path).y1.tolist() == decision.table.y1.tolist()
    assert str(csv_file) in decision.message and str(yaml_file) in decision.message
    assert result.path is not None and result.path.name.startswith("angular_correction_synthetic_")
    assert result.document["result_file"] == str(result.path)
    written: Mapping[str, object] = yaml.safe_load(result.path.read_text())
    assert written == {k: v for k, v in result.document.items() if k != "result_file"}


def test_the_directional_mode_builds_writes_and_exports_a_table_per_direction(tmp_path: Path) -> None:
    """correction_mode directional: the run hands out a DirectionalCorrection built from the first pass's mean
    unidirectional deviations, writes it as one CSV and one YAML file with both tables, and exports each with its
    direction; the bidirectional table of the same data is the mean of the two."""
    params = dataclasses.replace(PARAMS, p1=P1, output_dir=str(tmp_path), correction_mode="directional",
                                 export_formats=("sinumerik-cec",))
    progress = feed(CalibrationRun(params, write_files=True), sweep_streams())
    (decision,) = [p.table for p in progress if p.table is not None]
    (result,) = results(progress)
    correction = decision.table
    assert isinstance(correction, DirectionalCorrection) and result.table is correction
    assert decision.message.startswith("direction-dependent correction (a table per approach direction) of ")
    first = result.passes[0].statistics
    expected = build_directional_correction(first.positions, first.mean_up, first.mean_down, P1)
    assert_array_equal(correction.positive.y1, expected.positive.y1)
    assert_array_equal(correction.negative.y2, expected.negative.y2)
    bidirectional = results(feed(CalibrationRun(dataclasses.replace(PARAMS, p1=P1)), sweep_streams()))[0].table
    assert isinstance(bidirectional, CorrectionTable)
    np.testing.assert_allclose(0.5 * (correction.positive.y1 + correction.negative.y1), bidirectional.y1,
                               rtol=0, atol=1e-18)
    csv_file, yaml_file, cec = decision.files
    for read, path in ((read_correction_csv, csv_file), (read_correction_yaml, yaml_file)):
        assert path.name.startswith("correction_table_synthetic_directional_")
        back = read(path)
        assert isinstance(back, DirectionalCorrection)
        assert back.positive.y1.tolist() == correction.positive.y1.tolist()
        assert back.negative.y1.tolist() == correction.negative.y1.tolist()
    text = cec.read_text()
    # y1 and y2 of the positive direction, then of the negative one.
    assert [f"$AN_CEC_DIRECTION[{t}]={d}" in text.splitlines() for t, d in enumerate((1, 1, -1, -1))] == [True] * 4
    assert result.document["table_direction_mode"] == "directional"


@pytest.mark.fault("results")
def test_a_result_that_cannot_be_filed_is_an_error_and_gives_no_d_g(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    run = CalibrationRun(dataclasses.replace(PARAMS, output_dir=str(blocker)), write_files=True)
    (result,) = results(feed(run, streams(loss=0.0)))
    assert result.fit is not None and result.status == "error" and result.pivot_distance is None
    assert result.path is None and result.document["result_file"] == ""
    assert result.error is not None and "result file not written" in result.error
    assert result.document["result_file_error"] in result.error


def _pivot_file(path: Path, status: str) -> Path:
    """A Section 5.1 result file of the calibration's layout with ``status``."""
    missing = ["3 of 95 dwells lack samples"] if status == "partial" else []
    path.write_text(yaml.safe_dump({"configuration": "synthetic", "status": status, "missing": missing,
                                    "p1_rad_per_m": 1.25}), encoding="utf-8")
    return path


@pytest.mark.fault("implausible")
def test_a_partial_pivot_result_file_gives_no_table_unless_allowed_and_then_a_partial_result(tmp_path: Path) -> None:
    """Issue 25: a Section 5.2 table was built on a partial Section 5.1 result and reported complete."""
    result_file = _pivot_file(tmp_path / "pivot.yaml", "partial")
    params = dataclasses.replace(PARAMS, p1=0.0, pivot_result_file=str(result_file))
    run = CalibrationRun(params)
    news = run.add_phase_fields(sweep_streams().events[0].to_fields())
    assert news.p1_problem == (f"parameter 'pivot_result_file': {result_file}: the Section 5.1 result is partial (3 "
                               "of 95 dwells lack samples): expected a complete one, or allow a partial one by name "
                               "(parameter allow_partial_pivot_result, option --allow-partial-pivot-result)")
    (sweep,) = results(feed(CalibrationRun(params), sweep_streams(), seed=None))
    assert sweep.status == "error" and sweep.table is None
    allowed = CalibrationRun(dataclasses.replace(params, allow_partial_pivot_result=True))
    (sweep,) = results(feed(allowed, sweep_streams(), seed=None))
    assert sweep.status == "partial" and sweep.table is not None and sweep.table.p1 == 1.25
    assert sweep.document["missing"] == [f"p1 from a partial Section 5.1 result ({result_file}): 3 of 95 dwells lack "
                                         "samples"]


@pytest.mark.fault("implausible")
def test_a_partial_own_fit_gives_the_sweep_no_p1_unless_allowed() -> None:
    """The run's own Section 5.1 fit is built on by the same rule as a result file."""
    step = streams()  # lost encoder samples: a partial result
    sweep = sweep_streams(step.events[-1].start_ns + 2 * S)
    data = Streams(step.events + sweep.events,
                   {a: tuple(np.concatenate([p, q]) for p, q in zip(step.encoders[a], sweep.encoders[a], strict=True))
                    for a in step.encoders},  # type: ignore[misc]
                   tuple(np.concatenate([p, q]) for p, q in zip(step.yaw, sweep.yaw, strict=True)))  # type: ignore[arg-type]
    first, second = results(feed(CalibrationRun(PARAMS), data, seed=None))
    assert first.status == "partial" and second.table is None
    assert second.document["p1_source"].startswith("this node's Section 5.1 fit (unusable: this node's Section 5.1 "
                                                   "fit: the Section 5.1 result is partial (")
    first, second = results(feed(CalibrationRun(dataclasses.replace(PARAMS, allow_partial_pivot_result=True)), data,
                                 seed=None))
    assert second.table is not None and second.table.p1 == first.fit.p1  # type: ignore[union-attr]
    assert second.status == "partial" and second.document["missing"][0].startswith(
        "p1 from a partial Section 5.1 result (this node's Section 5.1 fit): ")


@pytest.mark.fault("implausible")
@pytest.mark.parametrize("source", ["parameter", "file"])
def test_a_p1_no_machine_of_the_design_can_have_gives_the_sweep_no_table(source: str, tmp_path: Path) -> None:
    """p1 = 50 rad/m is d_G = 2 cm against the design's 0.71 m: its table would be 35 times the yaw's; before, the
    sweep built it and called the result complete."""
    result_file = tmp_path / "pivot.yaml"
    result_file.write_text("status: complete\np1_rad_per_m: 50.0\n")
    params = dataclasses.replace(PARAMS, p1=50.0 if source == "parameter" else 0.0,
                                 pivot_result_file="" if source == "parameter" else str(result_file))
    (sweep,) = results(feed(CalibrationRun(params), sweep_streams(), seed=None))
    assert sweep.status == "error" and sweep.table is None and sweep.error is not None
    assert "d_G = 1/p1 of p1 = 50.0 rad/m = 0.02 m is -97.2% from the design" in sweep.document["p1_source"]
    assert "plausibility.max_deviation" in sweep.document["p1_source"]


def stopped_at(data: Streams, at_ns: int, ahead_ns: int | None) -> tuple[list[tuple[str, object]], PhaseEvent]:
    """The inputs of ``data`` in stamp order with the experiment stopped at ``at_ns``: the ``stopped`` event comes
    once the generator has announced the events up to ``ahead_ns`` after the stop (it runs ahead of the drives), or,
    with None, after ``done``; with 0 as the simulations publish it, instead of the events from the stop on."""
    done = data.events[-1]
    assert done.kind == "done"
    announced = data.events if ahead_ns is None else [e for e in data.events if e.start_ns <= at_ns + ahead_ns]
    stop = PhaseEvent("stopped", at_ns, at_ns, announced[-1].index + 1, count=done.count, profile=done.profile,
                      reason="y1 tripped: skew x1 - x2 = 0.200 mm beyond the joints' limit 0.170 mm")
    inputs = [(kind, item) for kind, item in in_stamp_order(data) if kind != "phase" or item in announced]
    last = max(i for i, (kind, _) in enumerate(inputs) if kind == "phase")
    inputs.insert(last + 1, ("phase", stop))
    return inputs, stop


def run_inputs(params: CalibrationParams, inputs: list[tuple[str, object]]) -> CalibrationResult:
    run = CalibrationRun(params)
    for kind, item in inputs:
        feed_one(run, kind, item)
        if (progress := run.process(phases=True, encoders=True, yaw=True)).result is not None:
            return progress.result
    return run.end_of_input().result or run.finish()


@pytest.mark.fault("protections")
@pytest.mark.parametrize("experiment", ["step", "sweep, first pass", "sweep, second pass"])
def test_a_stop_after_phases_announced_ahead_or_done_gives_the_result_of_a_stop_at_once(experiment: str) -> None:
    """A ``stopped`` event whose instant lies before phases the calibration holds, ``done`` among them, ends the
    experiment there, as a stop announced at once (the simulations'): the same result, saying where and why."""
    if experiment == "step":
        data, params = streams(loss=0.0), PARAMS
    else:
        data, params = sweep_streams(), dataclasses.replace(PARAMS, p1=P1)
    first_pass = experiment == "sweep, first pass"
    dwells = [e for e in data.events
              if e.kind == "dwell" and (experiment == "step" or e.pass_index == int(not first_pass))]
    # In the first pass: in its first run, the next target's dwell announced 1.5 s ahead (not the pass's end, where
    # the table is decided); else in the last dwells, done announced.
    cut = dwells[1] if first_pass else dwells[-2]
    at = (cut.start_ns + cut.end_ns) // 2
    late, stop = stopped_at(data, at, 3 * S // 2 if first_pass else None)
    before, _ = stopped_at(data, at, 0)
    ahead, at_once = run_inputs(params, late), run_inputs(params, before)
    assert ahead.status == at_once.status and ahead.document == at_once.document
    assert ahead.error == at_once.error
    assert f"the testbench stopped at {at / 1e9:.3f} s: {stop.reason}" in ahead.summary
    if experiment == "step":
        assert ahead.status == "partial" and ahead.fit is not None and ahead.pivot_distance is None
        assert ahead.fit == at_once.fit and ahead.document["n_dwells"] == len(dwells) - 2


@pytest.mark.fault("protections")
def test_a_stop_in_the_first_pass_of_a_sweep_is_in_the_calibrations_error() -> None:
    """Stopped before the first sweep dwell: no table and an error that says the testbench stopped, when and why
    (it used to say only that the pass had no sweep dwells)."""
    data = sweep_streams()
    first = next(e for e in data.events if e.kind == "dwell" and e.target_index >= 0)
    at = first.start_ns - S // 10
    inputs, stop = stopped_at(data, at, 0)
    result = run_inputs(dataclasses.replace(PARAMS, p1=P1), inputs)
    assert result.status == "error" and result.table is None
    assert result.error == f"pass 0 has no sweep dwells; the testbench stopped at {at / 1e9:.3f} s: {stop.reason}"
