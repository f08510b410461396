"""Offline Section 5.2 calibration of synthetic sweep bags: the statistics and table of the online code, p1 from
the parameters, a result file or the bag's own Section 5.1 experiment, and errors that say what is missing."""

from __future__ import annotations

import bisect
import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from test_bag_calibration import run_command, write_bag
from test_pivot_calibration import PARAMS, S, Streams, streams

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.bag_calibration import (
    AngularCorrectionFromBag,
    BagCalibration,
    PivotDistanceFromBag,
    calibrate_bag,
)
from flexgantry_ros.core.protocols.schedule import phase_events
from flexgantry_ros.core.protocols.sweep import SweepParams, plan_sweep

P1 = 1.397  # rad/m
SWEEP = SweepParams(start=-0.02, interval=0.01, count=3, repetitions=2, dwell=1.0, max_velocity=0.05)
TARGETS = np.array([-0.02, -0.01, 0.0])  # m
CURVE = np.array([4e-6, -3e-6, 1e-6])  # yaw at the targets, rad
NOISE = 1e-8  # rad


def sweep_streams(t0_ns: int = 0, drop_target: int | None = None) -> Streams:
    """A two-pass sweep: yaw every 100 ms at CURVE in the target dwells (none in the first pass's dwells at
    ``drop_target``), 0 elsewhere; both encoders at rest (x_rel = 0) every 50 ms."""
    rng = np.random.default_rng(7)
    events = phase_events(plan_sweep(SWEEP).trajectory, t0_ns, "sweep", passes=2)
    end = events[-1].start_ns + S // 2
    starts = [e.start_ns for e in events]
    t = np.arange(t0_ns + 100_000_000, end, 100_000_000)
    phase = [events[bisect.bisect_right(starts, int(s)) - 1] for s in t]
    in_dwell = np.array([p.kind == "dwell" and p.target_index >= 0 for p in phase])
    phi = np.where(in_dwell, CURVE[[max(p.target_index, 0) for p in phase]], 0.0) + rng.normal(0.0, NOISE, len(t))
    keep = np.array([not (p.target_index == drop_target and p.pass_index == 0) for p in phase])
    encoder_t = np.arange(t0_ns + 50_000_000, end, 50_000_000)
    return Streams(events, {axis: (encoder_t, np.full(len(encoder_t), 1e-3)) for axis in ("y1", "y2")},
                   (t[keep], phi[keep]))


def angular(p1: float = P1, pivot_result_file: str = "") -> AngularCorrectionFromBag:
    return AngularCorrectionFromBag(dataclasses.replace(PARAMS, p1=p1, pivot_result_file=pivot_result_file))


def both(p1: float = P1) -> list[Callable[[], BagCalibration]]:
    """Both calibrations, as the command runs them."""
    return [lambda: PivotDistanceFromBag(PARAMS), lambda: angular(p1)]


def test_a_sweep_bag_gives_the_statistics_and_the_table_and_no_pivot_result(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", sweep_streams())
    report = calibrate_bag(tmp_path / "bag", both())
    (result,) = report.results  # the sweep's x_rel is constant: the pivot calibration gives none, and no error
    assert result.calibration == "angular_correction" and result.error is None and result.warnings == []
    document = result.document
    assert document["p1_source"] == "parameter p1" and document["p1_rad_per_m"] == P1
    assert document["dropped_messages"] == {}
    for k in (0, 1):
        assert document[f"pass_{k}"]["runs_up"] == [2] * 3 and document[f"pass_{k}"]["runs_down"] == [2] * 3
        assert document[f"pass_{k}"]["n_samples"] == 3 * 2 * 2 * 5  # 0.5 s .. 0.9 s into each 1 s dwell
    # The table of the first pass: the curve, its mean removed, as x_rel through p1, half to each drive.
    table = result.table
    assert table is not None and table.p1 == P1
    assert_allclose(table.positions, TARGETS, rtol=0.0, atol=1e-12)
    assert_allclose(table.y1, -(CURVE - CURVE.mean()) / (2.0 * P1), rtol=0.0, atol=3.0 * NOISE / P1)
    assert table.y2.tolist() == (-table.y1).tolist()
    assert document["table_count"] == 3 and result.online is None and result.online_table is None


def test_the_bag_s_own_section_5_1_experiment_gives_p1_to_the_sweep_after_it(tmp_path: Path) -> None:
    step = streams(loss=0.0)  # a complete Section 5.1 result: a partial one is built on only when allowed
    offset = step.events[-1].start_ns + 2 * S
    sweep = sweep_streams(offset)
    data = Streams(step.events + sweep.events,
                   {axis: tuple(np.concatenate(pair) for pair in zip(step.encoders[axis], sweep.encoders[axis],
                                                                      strict=True)) for axis in step.encoders},
                   tuple(np.concatenate(pair) for pair in zip(step.yaw, sweep.yaw, strict=True)))
    write_bag(tmp_path / "bag", data)
    pivot, sweep_result = calibrate_bag(tmp_path / "bag", both(p1=0.0)).results
    assert pivot.calibration == "pivot_distance" and pivot.error is None
    assert sweep_result.error is None
    assert sweep_result.document["p1_source"] == "this node's Section 5.1 fit"
    assert sweep_result.document["p1_rad_per_m"] == pivot.document["p1_rad_per_m"]


def test_a_sweep_lacking_a_target_s_data_gives_an_error_naming_it(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    write_bag(tmp_path / "bag", sweep_streams(drop_target=1))
    (result,) = calibrate_bag(tmp_path / "bag", both()).results
    assert result.error is not None and result.table is None
    assert "fewer than 2 runs" in result.error
    assert "target 1 (-10.000 mm) up: 0 run(s)" in result.error and "target 1 (-10.000 mm) down" in result.error
    assert "target 0" not in result.error and "target 2" not in result.error
    assert result.document["error"] == result.error and "pass_1" in result.document  # the second pass is complete
    design = tmp_path / "design.yaml"
    design.write_text('/calibration:\n  ros__parameters:\n    configuration: "synthetic"\n')
    code, out, _ = run_command([str(tmp_path / "bag"), "--params", str(design), "--p1", str(P1), "--no-files"],
                               capsys)
    assert code == 1 and "calibration failed" in out and "target 1 (-10.000 mm) up" in out


def test_without_p1_the_result_says_how_to_give_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_bag(tmp_path / "bag", sweep_streams())
    (result,) = calibrate_bag(tmp_path / "bag", both(p1=0.0)).results
    assert result.table is None and result.document["p1_source"] == "none"
    assert result.error is not None and "give the calibration the p1 parameter or a pivot_result_file" in result.error
    design = tmp_path / "design.yaml"
    design.write_text('/calibration:\n  ros__parameters:\n    configuration: "synthetic"\n')
    code, out, _ = run_command([str(tmp_path / "bag"), "--params", str(design), "--output-dir",
                                str(tmp_path / "results")], capsys)
    assert code == 1 and "--p1 P1 (rad/m) or --pivot-result FILE" in out
    assert not list((tmp_path / "results").glob("correction_table_*"))
    # Given a Section 5.1 result file, the command writes the table beside the result.
    pivot_file = tmp_path / "pivot.yaml"
    pivot_file.write_text(f"status: complete\np1_rad_per_m: {P1}\n")
    code, out, err = run_command([str(tmp_path / "bag"), "--params", str(design), "--pivot-result", str(pivot_file),
                                  "--output-dir", str(tmp_path / "results")], capsys)
    assert code == 0, out + err
    assert f"p1 = {P1:.5f} rad/m (file {pivot_file})" in out
    assert len(list((tmp_path / "results").glob("correction_table_synthetic_*.csv"))) == 1
    assert len(list((tmp_path / "results").glob("correction_table_synthetic_*.yaml"))) == 1


def test_an_unusable_pivot_result_file_is_named_in_the_result(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", sweep_streams())
    failed = tmp_path / "failed.yaml"
    failed.write_text("error: too few levels\n")
    (result,) = calibrate_bag(tmp_path / "bag", [lambda: angular(0.0, str(failed))]).results
    assert result.table is None and result.error is not None
    assert result.document["p1_source"].startswith(f"file {failed} (unusable: {failed}: a Section 5.1 result "
                                                     "with status None: expected a complete one; its error: too few "
                                                     "levels")
    assert any("parameter 'pivot_result_file'" in w and "too few levels" in w for w in result.warnings)


def test_a_step_bag_gives_the_angular_calibration_no_result_and_no_error(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", streams())
    (result,) = calibrate_bag(tmp_path / "bag", both()).results
    assert result.calibration == "pivot_distance" and result.error is None


@pytest.mark.parametrize(("values", "match"), [({"p1": -1.0}, "'p1'.*outside its allowed range"),
                                               ({"p1": 1}, "'p1'.*float"),
                                               ({"min_runs": 1}, "'min_runs'.*outside its allowed range")])
def test_invalid_sweep_parameters_are_refused_with_the_reason(values: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        AngularCorrectionFromBag.from_sections({"/calibration": values})



@pytest.mark.fault("implausible")
@pytest.mark.parametrize("content", ["partial", "error", "not yaml: [", "p1_rad_per_m: 1.4\n"])
def test_a_pivot_result_that_is_not_complete_or_unreadable_is_a_bad_argument(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str) -> None:
    """Issue 25: a partial --pivot-result was built on (exit 0, complete); an unreadable one exited 1."""
    write_bag(tmp_path / "bag", sweep_streams())
    pivot_file = tmp_path / "pivot.yaml"
    pivot_file.write_text(f"status: {content}\nmissing: [a dwell lacks samples]\np1_rad_per_m: {P1}\n"
                          if content in ("partial", "error") else content)
    design = tmp_path / "design.yaml"
    design.write_text('/calibration:\n  ros__parameters:\n    configuration: "synthetic"\n')
    argv = [str(tmp_path / "bag"), "--params", str(design), "--pivot-result", str(pivot_file), "--output-dir",
            str(tmp_path / "results")]
    with pytest.raises(SystemExit) as info:
        run_command(argv, capsys)
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()[-1:]
    assert line.startswith(f"calibrate_bag: error: --pivot-result: {pivot_file}: "), line
    if content == "partial":
        assert "the Section 5.1 result is partial (a dwell lacks samples): expected a complete one" in line
        code, out, err = run_command([*argv, "--allow-partial-pivot-result"], capsys)
        assert code == 3, out + err
        (file,) = (tmp_path / "results").glob("angular_correction_synthetic_*.yaml")
        document = yaml.safe_load(file.read_text(encoding="utf-8"))
        assert document["status"] == "partial" and document["missing"] == [
            f"p1 from a partial Section 5.1 result ({pivot_file}): a dwell lacks samples"]
