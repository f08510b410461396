"""The laser PC's clock offset from a Y sweep (Section 5.2, issue 11): the sweep model φ = p1·x_rel + g_d(x_lin)
recovers the offset of an emulated two-pass sweep, the merged bag gives the original's correction table, and the
offset is refused where the sweep does not determine it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_bag_calibration import T0, write_bag
from test_laser_import import (
    CONFIG,
    OFFSET_NS,
    PERIOD_NS,
    axes_of,
    format_args,
    laser_clock,
    run_command,
    write_seconds_csv,
)
from test_pivot_calibration import Streams

from flexgantry_ros.cli import import_laser as command
from flexgantry_ros.core.calibration.clock_offset import (
    ClockOffsetOptions,
    OffsetUndetermined,
    estimate_clock_offset,
)
from flexgantry_ros.core.interfaces import YAW_TOPIC
from flexgantry_ros.core.io import bags
from flexgantry_ros.core.io.bag_calibration import AngularCorrectionFromBag, BagResult, calibrate_bag
from flexgantry_ros.core.io.laser_import import read_laser_csv
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.correction import CorrectionTable
from flexgantry_ros.core.simulation.sweep_experiment import SweepSimulationResult, simulate_sweep_experiment

P1 = {"1a": 1.397, "2b": 1.807}  # rad/m: Table 2's identified p1, the slope the sweep's table is computed with
JITTER_NS = 2_000_000  # the laser PC's stamps: 2 ms rms of jitter


class Sweeps(dict[str, SweepSimulationResult]):
    """The emulated Section 5.2 experiment (two passes, the table between them) of each configuration, seed 0,
    simulated when first asked for (~10 s each)."""

    def __missing__(self, configuration: str) -> SweepSimulationResult:
        run = simulate_sweep_experiment(CONFIG / f"{configuration}.yaml", CONFIG / "sweep.yaml",
                                        CONFIG / f"{configuration}_truth.yaml", P1[configuration], seed=0)
        self[configuration] = run
        return run


@pytest.fixture(scope="module")
def sweeps() -> Sweeps:
    return Sweeps()


@pytest.mark.parametrize(("configuration", "jitter_ns"), [("1a", JITTER_NS), ("2b", 2 * JITTER_NS)])
def test_the_offset_of_a_sweep_is_recovered_within_its_uncertainty(sweeps: Sweeps, configuration: str,
                                                                    jitter_ns: int) -> None:
    """The export with 2 ms (1a) or 4 ms (2b) rms of stamp jitter, the model chosen automatically (one estimate takes
    some 18 s: 2b's 2 ms and either's 3 ms were measured, not tested: doc/user_guide.md "Laser data from its own
    PC")."""
    run = sweeps[configuration]
    assert run.readings is not None
    estimate = estimate_clock_offset(*laser_clock(run, jitter_ns=jitter_ns), axes_of(run))
    assert estimate.model == "sweep"  # auto: x_lin travels 650 mm, x_rel some 20 µm
    # Not used: the readings before the first motion and those between the encoder samples of the 12 reversals.
    assert len(run.readings.kept_ns) - 30 <= estimate.readings < len(run.readings.kept_ns) - 12
    assert estimate.overlap > 0.99
    error_ns = estimate.offset_ns - OFFSET_NS
    # Within one sample period as the issue asks (in fact within a tenth of it: 6.3 ms for 1a, 1.5 ms for 2b), and
    # within 3 stated uncertainties (0.30 and 0.07 of one measured, of 21 and 22 ms).
    assert abs(error_ns) < PERIOD_NS / 10, (error_ns, estimate)
    assert abs(error_ns) <= 3.0 * estimate.uncertainty * 1e9, (error_ns, estimate)
    assert 0.0 < estimate.uncertainty <= 0.03
    # p1 comes out as the calibration's (the second pass's x_rel carries it), and no other offset comes close.
    assert estimate.coefficients[0] == pytest.approx(P1[configuration], rel=0.02)
    assert estimate.runner_up_ratio > 5.0 and estimate.explained > 0.95


def test_the_step_model_does_not_fit_a_sweep(sweeps: Sweeps) -> None:
    run = sweeps["1a"]
    with pytest.raises(OffsetUndetermined, match=r"does not follow p1·x_rel \+ p0 .* step model"):
        estimate_clock_offset(*laser_clock(run), axes_of(run), ClockOffsetOptions(model="step"))


def angular_result(bag: Path, run: SweepSimulationResult) -> BagResult:
    sections = {**load_params_files([CONFIG / "1a.yaml", CONFIG / "sweep.yaml"])}
    sections["/calibration"] = {**sections.get("/calibration", {}), "p1": run.p1}
    (result,) = calibrate_bag(bag, [lambda: AngularCorrectionFromBag.from_sections(sections)]).results
    assert result.error is None, result.error
    return result


def sweep_streams(run: SweepSimulationResult, yaw: tuple[np.ndarray, np.ndarray] | None) -> Streams:
    """What the run published (`write_bag` puts it on T0); ``yaw`` the readings (stamps on the run's clock), None:
    the run's own; an empty pair: none (the laser ran on its own PC)."""
    assert run.readings is not None
    return Streams(list(run.events), {a: (r.frame_ends_ns, r.measured_position) for a, r in run.drives.items()},
                   (run.readings.kept_ns, run.readings.yaw) if yaw is None else yaw)


def test_the_merged_sweep_bag_gives_the_original_table(sweeps: Sweeps,
                                                       tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The original (the run recorded with its laser) is the simulation's result: calibrate_bag of such a bag gives
    the simulation's statistics and table bit for bit (test/nodes/test_bag_sweep.py for the suite's own bag; the
    same here for `write_bag`'s, 0.0 difference measured), so the simulation stands for it and only the merged bag
    and the check of it are calibrated (11 s each here)."""
    run = sweeps["1a"]
    write_bag(tmp_path / "axes", sweep_streams(run, (np.empty(0, np.int64), np.empty(0))))
    fmt = write_seconds_csv(tmp_path / "laser.csv", *laser_clock(run, jitter_ns=0))
    merged = tmp_path / "merged"
    code, out, err = run_command([str(tmp_path / "axes"), str(tmp_path / "laser.csv"), "--output", str(merged),
                                  *format_args(fmt), "--model", "sweep"], capsys)
    assert code == command.EXIT_OK and err == "", out + err
    assert "model: sweep (φ = p1·x_rel + g_d(x_lin))" in out
    laser = read_laser_csv(tmp_path / "laser.csv", fmt)
    offset_ns = {t - s for t, s in zip((m.t_ns for m in bags.read_messages(merged, [YAW_TOPIC])),
                                       laser.stamps_ns.tolist(), strict=True)}
    assert len(offset_ns) == 1
    (estimated_ns,) = offset_ns
    assert f"clock offset: {estimated_ns / 1e9:+.6f} s ± " in out
    uncertainty = float(out.split(" s ± ")[1].split(" s")[0])
    error_ns = estimated_ns - OFFSET_NS
    assert abs(error_ns) < PERIOD_NS / 10 and abs(error_ns) <= uncertainty * 1e9, out
    # The merged bag's Section 5.2 result: the readings keep their values, all stamps move by the offset's error.
    # The emulated readings lie on the dwells' window edges, so that error trades, in each dwell, the reading at
    # one edge for the one at the other: the result is, to the last digit, that of the original with its stamps
    # moved by the error; every dwell keeps its 35 samples; the table is the original's within 1 % of its range.
    result = angular_result(merged, run)
    write_bag(tmp_path / "moved", sweep_streams(run, (laser.stamps_ns + estimated_ns - T0, laser.yaw)))
    assert angular_result(tmp_path / "moved", run).document == result.document
    for k, original in enumerate(run.passes):
        assert result.document[f"pass_{k}"]["n_samples"] == original.n_samples == 6930
    table = run.table
    assert isinstance(table, CorrectionTable) and result.table is not None
    np.testing.assert_array_equal(result.table.positions, table.positions)
    change = float(np.max(np.abs(result.table.y1 - table.y1)))
    assert change < 0.01 * float(np.ptp(table.y1)), (change, np.ptp(table.y1))


def test_a_sweep_that_does_not_determine_the_offset_is_refused(sweeps: Sweeps) -> None:
    run = sweeps["1a"]
    assert run.readings is not None
    stamps, yaw = laser_clock(run, jitter_ns=JITTER_NS)
    axes = axes_of(run)
    # A flat guideway: the yaw is only the laser's noise (0.6 µrad rms, as at rest), it follows no curve of x_lin.
    noise = np.random.default_rng(5).normal(0.0, 6e-7, len(yaw))
    with pytest.raises(OffsetUndetermined, match=r"does not follow p1·x_rel \+ g_d\(x_lin\) .* explains 0\.\d% "
                                                 r".*a curve too flat, or only noise"):
        estimate_clock_offset(stamps, noise, axes)
    # The first pass only: a curve of x_lin fits it about as well at offsets a move and dwell apart.
    first = run.readings.kept_ns < next(e.start_ns for e in run.events if e.pass_index == 1)
    with pytest.raises(OffsetUndetermined, match="about as good at every offset searched.*both passes"):
        estimate_clock_offset(stamps[first], yaw[first], axes)
    # The second pass only: the table flattened its yaw, which no curve of x_lin then follows well enough (79.2 %).
    with pytest.raises(OffsetUndetermined, match=r"does not follow p1·x_rel \+ g_d\(x_lin\) .* explains 79\.\d% "):
        estimate_clock_offset(stamps[~first], yaw[~first], axes)
    # Too short an overlap: two minutes of the sweep, a few targets, fit anywhere along it.
    short = (run.readings.kept_ns >= 500 * 10**9) & (run.readings.kept_ns < 620 * 10**9)
    with pytest.raises(OffsetUndetermined, match="about as good at every offset searched"):
        estimate_clock_offset(stamps[short], yaw[short], axes)
    # A range that misses the true offset.
    with pytest.raises(OffsetUndetermined, match="at the end of the offsets searched"):
        estimate_clock_offset(stamps, yaw, axes, ClockOffsetOptions(offset_range=(10.0, 30.0)))
