"""A laser PC's export merged into a bag of the axes (issue 11): the clock offset recovered from the data, the merged
bag calibrated to the original's d_G, refusals where the data do not determine the offset, one error line for a
malformed export."""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_bag_calibration import T0, write_bag
from test_pivot_calibration import S, Streams
from test_pivot_calibration import streams as small_streams

from flexgantry_ros.cli import calibrate_bag as calibrate_command
from flexgantry_ros.cli import import_laser as command
from flexgantry_ros.core.calibration.clock_offset import (
    AxesRecord,
    ClockOffsetOptions,
    OffsetUndetermined,
    check_offset,
    estimate_clock_offset,
    estimate_stamp_uncertainty,
)
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, YAW_TOPIC
from flexgantry_ros.core.io import bags
from flexgantry_ros.core.io.bag_calibration import BagResult, PivotDistanceFromBag, calibrate_bag
from flexgantry_ros.core.io.laser_import import (
    LaserCsvFormat,
    LaserExport,
    LaserExportError,
    axes_record,
    merge_laser_into_bag,
    read_laser_csv,
    stated_stamp_uncertainty,
)
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.simulation.pivot_experiment import SimulationResult, simulate_pivot_experiment
from flexgantry_ros.core.simulation.sweep_experiment import SweepSimulationResult
from flexgantry_ros.core.timeseries import stamp_to_ns

CONFIG = Path(__file__).resolve().parents[2] / "config"
OFFSET_NS = 7_345_600_000  # laser stamp + offset = axes stamp: 73.456 sample periods of 0.1 s
PERIOD_NS = 100_000_000  # the laser's sample period in config/1a.yaml
JITTER_NS = 1_000_000  # the laser PC's stamps: 1 ms rms of jitter
#: A simulation with the drives' records and the laser's readings (Section 5.1's or 5.2's).
Recorded = SimulationResult | SweepSimulationResult


@pytest.fixture(scope="module")
def run() -> SimulationResult:
    """The emulated Section 5.1 experiment of configuration 1a (seed 0)."""
    return simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", seed=0)


def streams(run: SimulationResult, laser: bool = True) -> Streams:
    """What the run published, for `write_bag` (which puts it on T0, wall time)."""
    assert run.readings is not None
    yaw = (run.readings.kept_ns, run.readings.yaw) if laser else (np.empty(0, np.int64), np.empty(0))
    return Streams(list(run.events), {a: (r.frame_ends_ns, r.measured_position) for a, r in run.drives.items()}, yaw)


@pytest.fixture(scope="module")
def recorded(run: SimulationResult, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The run recorded with the laser (``original``) and without it (``axes``: the laser ran on its own PC)."""
    tmp = tmp_path_factory.mktemp("laser_import")
    write_bag(tmp / "original", streams(run))
    write_bag(tmp / "axes", streams(run, laser=False))
    return {"original": tmp / "original", "axes": tmp / "axes", "tmp": tmp}


def laser_clock(run: Recorded, seed: int = 1, jitter_ns: int = JITTER_NS) -> tuple[np.ndarray, np.ndarray]:
    """The readings as the laser PC stamps them: on its own clock, OFFSET_NS behind the axes', with jitter."""
    assert run.readings is not None
    rng = np.random.default_rng(seed)
    true_ns = T0 + run.readings.kept_ns
    return true_ns - OFFSET_NS + np.round(rng.normal(0.0, jitter_ns, len(true_ns))).astype(np.int64), run.readings.yaw


def write_seconds_csv(path: Path, stamps_ns: np.ndarray, yaw: np.ndarray) -> LaserCsvFormat:
    """The export in the default format: s since the epoch to the µs, yaw in rad, comma separated."""
    lines = ["time_s,yaw_rad"] + [f"{t // 10**9}.{t % 10**9 // 1000:06d},{phi!r}"
                                  for t, phi in zip(stamps_ns.tolist(), yaw.tolist(), strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return LaserCsvFormat()


def write_iso_csv(path: Path, stamps_ns: np.ndarray, yaw: np.ndarray) -> LaserCsvFormat:
    """The export as German laser software writes it: metadata lines, ';' separated, decimal comma, local time with
    its UTC offset to the ms, yaw in µrad."""
    zone = dt.timezone(dt.timedelta(hours=1))
    lines = ["Export XD Laser", "Achse;Gierwinkel", "Index;Zeit;Gierwinkel;Temperatur"]
    for i, (t, phi) in enumerate(zip(stamps_ns.tolist(), yaw.tolist(), strict=True)):
        when = dt.datetime.fromtimestamp(round(t / 1e6) / 1e3, zone).isoformat(timespec="milliseconds")
        lines.append(f"{i};{when};{phi * 1e6:.6f}".replace(".", ",") + ";20,1")
    path.write_text("\n".join(lines) + "\n")
    return LaserCsvFormat(time_column="Zeit", yaw_column="Gierwinkel", delimiter=";", decimal=",", header_rows=3,
                          time_format="iso", yaw_unit="urad")


def run_command(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = command.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def pivot_result(bag: Path) -> BagResult:
    sections = load_params_files([CONFIG / "1a.yaml"])
    (result,) = calibrate_bag(bag, [lambda: PivotDistanceFromBag.from_sections(sections)]).results
    assert result.error is None, result.error
    return result


def format_args(fmt: LaserCsvFormat) -> list[str]:
    return ["--time-column", fmt.time_column, "--yaw-column", fmt.yaw_column, "--delimiter", fmt.delimiter,
            "--decimal", fmt.decimal, "--header-rows", str(fmt.header_rows), "--time-format", fmt.time_format,
            "--yaw-unit", fmt.yaw_unit]


@pytest.mark.parametrize("writer", [write_seconds_csv, write_iso_csv], ids=["seconds", "iso"])
def test_the_offset_is_recovered_and_the_merged_bag_gives_the_original_pivot_distance(
        run: SimulationResult, recorded: dict[str, Path], capsys: pytest.CaptureFixture[str],
        writer: Callable[[Path, np.ndarray, np.ndarray], LaserCsvFormat]) -> None:
    csv_path = recorded["tmp"] / f"{writer.__name__}.csv"
    fmt = writer(csv_path, *laser_clock(run, jitter_ns=0))
    merged = recorded["tmp"] / f"merged_{writer.__name__}"
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--output", str(merged), *format_args(fmt)],
                                 capsys)
    assert code == 0 and err == "", out + err
    laser = read_laser_csv(csv_path, fmt)
    estimate = estimate_clock_offset(laser.stamps_ns, laser.yaw, axes_record(recorded["axes"]))
    assert f"clock offset: {estimate.offset:+.6f} s ± {estimate.uncertainty:.6f} s" in out
    # Recovered within one sample period, as the issue asks. In fact within 0.1 ms and its uncertainty of the offset
    # of the export as written: the ISO times, to the ms, put every reading 0.4 ms earlier.
    true_ns = T0 + run.readings.kept_ns  # type: ignore[union-attr]
    written = int(np.median(true_ns - laser.stamps_ns))
    assert written == OFFSET_NS + (400_000 if fmt.time_format == "iso" else 0)
    assert abs(estimate.offset_ns - OFFSET_NS) < PERIOD_NS
    error_ns = estimate.offset_ns - written
    assert abs(error_ns) < 100_000 and abs(error_ns) <= estimate.uncertainty * 1e9, (error_ns, estimate)
    assert 0.0 < estimate.uncertainty < 1e-3 and estimate.runner_up_ratio > 100.0

    # The merged bag: the axes' messages as they were, the readings on the axes' clock.
    messages = list(bags.read_messages(merged))
    yaw = [m for m in messages if m.topic == YAW_TOPIC]
    assert len(yaw) == len(laser.stamps_ns) and len(messages) - len(yaw) == sum(
        1 for _ in bags.read_messages(recorded["axes"]))
    stamps = np.array([stamp_to_ns(m.message.header.stamp) for m in yaw])
    np.testing.assert_array_equal(stamps, laser.stamps_ns + estimate.offset_ns)
    np.testing.assert_allclose([m.message.vector.z for m in yaw], run.readings.yaw, rtol=1e-12, atol=1e-18)
    assert all(m.message.header.frame_id == "laser" and math.isnan(m.message.vector.x) for m in yaw)

    # d_G of the merged bag. The readings keep their values; all their stamps move by one amount, the offset's error
    # (µs), far below the 0.1 s sample interval. A dwell's window [start + settling, end) of 35 intervals then still
    # holds 35 readings: every dwell is whole and the result complete. But the simulation's readings lie exactly on
    # the windows' edges, so a shift of either sign trades, in every dwell, the reading at one edge for the one at the
    # other (the one at the dwell's end, when the next move starts). So d_G is that of the original with the stamps
    # moved by the offset's error (and the yaw as the export writes it), to the last digit, and within one standard
    # error of the original's.
    original, result = pivot_result(recorded["original"]), pivot_result(merged)
    assert original.document["pivot_distance_m"] == run.fit.pivot_distance  # the original is the run, exactly
    assert result.document["status"] == "complete" and result.document["n_samples"] == original.document["n_samples"]
    moved = recorded["tmp"] / f"moved_{writer.__name__}"
    write_bag(moved, dataclasses.replace(streams(run), yaw=(laser.stamps_ns + estimate.offset_ns - T0, laser.yaw)))
    assert pivot_result(moved).document == result.document
    se = original.document["pivot_distance_stderr_m"]
    change = result.document["pivot_distance_m"] - original.document["pivot_distance_m"]
    assert abs(change) < se, (change, se)


def test_an_offset_given_is_applied_as_it_is(run: SimulationResult, recorded: dict[str, Path],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    csv_path = recorded["tmp"] / "given.csv"
    write_seconds_csv(csv_path, *laser_clock(run, jitter_ns=0))
    merged = recorded["tmp"] / "merged_given"
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--output", str(merged),
                                  "--offset", "7.3456"], capsys)
    assert code == 0, out + err
    assert "clock offset: +7.345600 s as given" in out
    stamps = [m.t_ns for m in bags.read_messages(merged, [YAW_TOPIC])]
    np.testing.assert_array_equal(stamps, T0 + run.readings.kept_ns)  # type: ignore[union-attr]
    # No jitter, no offset error: the original's readings, d_G to the last digit.
    assert pivot_result(merged).document["pivot_distance_m"] == run.fit.pivot_distance


@pytest.mark.fault("results")
def test_an_offset_given_at_which_the_records_do_not_overlap_is_refused(
        run: SimulationResult, recorded: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """A wrong --offset merged nothing usable (exit 0, and calibrate_bag failed after): now refused before the bag
    is written, with the overlap found and needed."""
    csv_path = recorded["tmp"] / "wrong.csv"
    write_seconds_csv(csv_path, *laser_clock(run, jitter_ns=0))
    merged = recorded["tmp"] / "merged_wrong"
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--output", str(merged),
                                  "--offset", "1000"], capsys)
    assert code == command.EXIT_REFUSED and not merged.exists(), out + err
    (line,) = err.splitlines()
    assert line.startswith("error: at the offset given (+1000.000000 s) the laser export (398.5 s) and the axes' "
                           "record (398.5 s) share 0.0% of the shorter one, 0 readings on encoder data; at least 90% "
                           "(min_overlap) and 20 readings are needed"), line
    # 100 s off: a quarter of the record hangs over. Refused at the default min_overlap, taken at a lower one.
    laser = read_laser_csv(csv_path)
    axes = axes_record(recorded["axes"])
    with pytest.raises(OffsetUndetermined, match=r"share 74\.\d% of the shorter one, 29\d\d readings"):
        check_offset(laser.stamps_ns, laser.yaw, axes, OFFSET_NS + 100 * S)
    overlap, readings = check_offset(laser.stamps_ns, laser.yaw, axes, OFFSET_NS + 100 * S,
                                     ClockOffsetOptions(min_overlap=0.7))
    assert 0.74 < overlap < 0.76 and 2900 < readings < 3000
    assert check_offset(laser.stamps_ns, laser.yaw, axes, OFFSET_NS) == (pytest.approx(1.0, abs=1e-3),
                                                                        len(laser.stamps_ns))


@pytest.mark.fault("results")
def test_encoder_readings_recorded_twice_are_kept_once_and_said_and_conflicting_ones_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = small_streams(loss=0.0)
    write_bag(tmp_path / "clean", dataclasses.replace(data, yaw=(np.empty(0, np.int64), np.empty(0))))
    clean = axes_record(tmp_path / "clean")
    assert clean.left_out == 0
    # Readings 10 to 14 of y1 and 3 of y2 recorded again, the same stamp and position: held once, and counted.
    again = {"y1": np.r_[np.arange(len(data.encoders["y1"][0])), np.arange(10, 15)],
             "y2": np.r_[np.arange(len(data.encoders["y2"][0])), [3]]}
    twice = dataclasses.replace(data, yaw=(np.empty(0, np.int64), np.empty(0)), encoders={
        axis: (t[again[axis]], x[again[axis]]) for axis, (t, x) in data.encoders.items()})
    write_bag(tmp_path / "twice", twice)
    held = axes_record(tmp_path / "twice")
    assert held.left_out == 6
    for kept, expected in zip((*held.stamps_ns, *held.positions), (*clean.stamps_ns, *clean.positions),
                              strict=True):
        np.testing.assert_array_equal(kept, expected)
    # A reading older than the newest before it in the bag (late) is left out too, as the calibration refuses it.
    with bags.BagWriter(tmp_path / "late") as writer:
        for topic in ENCODER_TOPICS.values():
            writer.add_topic(topic, "sensor_msgs/msg/JointState")
        received = [(T0 + int(t), ENCODER_TOPICS[axis], T0 + int(t), float(x))
                    for axis, (ts, xs) in data.encoders.items() for t, x in zip(ts, xs, strict=True)]
        t1, x1 = data.encoders["y1"]
        received.append((T0 + int(t1[-1]) + 1, ENCODER_TOPICS["y1"], T0 + int(t1[5]) + 1, float(x1[5])))  # late
        for log_ns, topic, stamp_ns, x in sorted(received):
            axis = next(a for a, tp in ENCODER_TOPICS.items() if tp == topic)
            writer.write(topic, log_ns, bags.serialize(bags.joint_state(stamp_ns, [axis], [x], [0.0], [0.0])))
    held_late = axes_record(tmp_path / "late")
    assert held_late.left_out == 1
    np.testing.assert_array_equal(held_late.stamps_ns[0], clean.stamps_ns[0])
    csv_path = tmp_path / "laser.csv"
    write_seconds_csv(csv_path, T0 + data.yaw[0], data.yaw[1])
    code, out, err = run_command([str(tmp_path / "twice"), str(csv_path), "--offset", "0", "--output",
                                  str(tmp_path / "merged")], capsys)
    assert code == command.EXIT_OK, out + err
    assert "encoder readings of y1 and y2 (6 recorded twice or late, left out as the calibration does)" in out
    # The same stamp with another position: which one is the axis's? Refused, naming the stamp and both values.
    t, x = data.encoders["y2"]
    conflict = dataclasses.replace(twice, encoders={**twice.encoders, "y2": (np.r_[t, t[7]], np.r_[x, x[7] + 1e-6])})
    write_bag(tmp_path / "conflict", conflict)
    with pytest.raises(bags.BagError, match=rf"two readings of joint 'y2' on /y2/joint_states stamped {T0 + t[7]} ns"):
        axes_record(tmp_path / "conflict")
    code, out, err = run_command([str(tmp_path / "conflict"), str(csv_path), "--offset", "0"], capsys)
    assert code == command.EXIT_REFUSED and len(err.splitlines()) == 1 and "one stamp, one reading expected" in err
    # A reading that is no position (NaN, recorded twice or not) is refused in one line, not a scipy traceback.
    nan = dataclasses.replace(twice, encoders={**twice.encoders, "y2": (np.r_[t, t[-1] + S], np.r_[x, np.nan])})
    write_bag(tmp_path / "nan", nan)
    code, out, err = run_command([str(tmp_path / "nan"), str(csv_path), "--offset", "0"], capsys)
    assert code == command.EXIT_REFUSED and len(err.splitlines()) == 1 and "reads nan m" in err, out + err


def axes_of(run: Recorded) -> AxesRecord:
    d = run.drives
    return AxesRecord((T0 + d["y1"].frame_ends_ns, T0 + d["y2"].frame_ends_ns),
                      (d["y1"].measured_position, d["y2"].measured_position))


def test_the_uncertainty_is_of_the_size_of_the_error() -> None:
    """Six runs, each with its own noise (seeds 1 to 6), exported by laser PCs whose stamps jitter by 1 to 4 ms rms:
    the error is within 3 stated uncertainties, and beyond 2 at most once in six (here 2.43, seed 1's jitter).

    Each draw is a run of its own: the error of the offset under jitter has a part from the run's noise, which draws
    of the jitter alone over one run share (over seed 0's, 40 of them at 2 ms, the mean error was -0.13 ms and one
    draw reached 3.67 uncertainties). Redrawing both, 117 draws of 0.5 to 4 ms measured with a scratch script: error
    / uncertainty rms 0.56, none beyond 2.15; error / statistical term alone rms 0.92 to 0.94 (doc/user_guide.md
    "Laser data
    from its own PC")."""
    ratios = []
    for seed in range(1, 7):
        run = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", seed=seed)
        stamps, yaw = laser_clock(run, seed=seed, jitter_ns=JITTER_NS * (1 + seed % 4))
        estimate = estimate_clock_offset(stamps, yaw, axes_of(run))
        ratios.append(abs(estimate.offset_ns - OFFSET_NS) / (estimate.uncertainty * 1e9))
        assert estimate.uncertainty < 2e-3
    assert max(ratios) <= 3.0 and sum(r > 2.0 for r in ratios) <= 1, ratios


def test_an_export_longer_than_the_axes_record_gives_the_same_offset(run: SimulationResult) -> None:
    """The laser PC logged at rest for 450 s before and after the experiment, longer than the axes' record: at
    offsets that put the axes' record on the rest, p1 = 0 fits the readings to their noise (0.3 µrad, the
    instrument's and less structural jitter than on the moves), better in residual than the true offset; in the
    fraction of the yaw's variance explained it is no fit at all."""
    stamps, yaw = laser_clock(run, jitter_ns=0)
    rest = 4_500
    rng = np.random.default_rng(3)
    longer = np.concatenate([stamps[0] - np.arange(rest, 0, -1) * PERIOD_NS, stamps,
                             stamps[-1] + np.arange(1, rest + 1) * PERIOD_NS])
    at_rest = yaw[0] + rng.normal(0.0, 3e-7, rest)
    estimate = estimate_clock_offset(longer, np.concatenate([at_rest, yaw, at_rest[::-1]]), axes_of(run))
    assert estimate.searched[1] - estimate.searched[0] > 900.0  # every offset with the axes on the rest, too
    assert abs(estimate.offset_ns - OFFSET_NS) < 10_000 and abs(estimate.readings - len(stamps)) <= 2


def test_the_estimate_is_refused_when_the_data_do_not_determine_it(run: SimulationResult) -> None:
    stamps, yaw = laser_clock(run)
    axes = axes_of(run)
    # Even with a third of either record hanging over, the ends of the profile tell its three repetitions apart.
    assert abs(estimate_clock_offset(stamps, yaw, axes, ClockOffsetOptions(min_overlap=0.6)).offset_ns
               - OFFSET_NS) < 1_000_000
    # An export of the second repetition only fits the first and the third as well.
    dwells = [e.start_ns for e in run.events if e.kind == "dwell"]
    period = dwells[32] - dwells[0]
    second = (stamps >= T0 - OFFSET_NS + dwells[32] - 2 * S) & (stamps < T0 - OFFSET_NS + dwells[64] - 2 * S)
    with pytest.raises(OffsetUndetermined, match="several offsets fit about equally well"):
        estimate_clock_offset(stamps[second], yaw[second], axes)
    # ... unless the search is limited to offsets near the true one (a rough idea of the clocks is enough).
    found = estimate_clock_offset(stamps[second], yaw[second], axes,
                                  ClockOffsetOptions(offset_range=(-0.4 * period / S, 0.4 * period / S)))
    assert abs(found.offset_ns - OFFSET_NS) < 1_000_000
    # A range that misses the true offset: its best fit lies at one end.
    with pytest.raises(OffsetUndetermined, match="at the end of the offsets searched"):
        estimate_clock_offset(stamps, yaw, axes, ClockOffsetOptions(offset_range=(10.0, 30.0)))
    # x_rel held constant: the yaw follows nothing.
    still = AxesRecord(axes.stamps_ns, (np.full(len(axes.positions[0]), 1e-3), np.full(len(axes.positions[1]), 0.0)))
    with pytest.raises(OffsetUndetermined, match="does not follow p1·x_rel"):
        estimate_clock_offset(stamps, yaw, still)
    # A yaw drowned in noise.
    noisy = yaw + np.random.default_rng(5).normal(0.0, 3e-4, len(yaw))
    with pytest.raises(OffsetUndetermined, match="does not follow|only to"):
        estimate_clock_offset(stamps, noisy, axes)
    # Records of different experiments, hours apart.
    with pytest.raises(OffsetUndetermined, match="overlap over 90% of the shorter one at no offset in"):
        estimate_clock_offset(stamps, yaw, axes, ClockOffsetOptions(offset_range=(3600.0, 3700.0)))
    with pytest.raises(OffsetUndetermined, match="at least 20 are needed"):
        estimate_clock_offset(stamps[:10], yaw[:10], axes)


def test_the_options_are_checked() -> None:
    for bad in ({"min_overlap": 0.0}, {"min_explained": 1.0}, {"ambiguity_ratio": 1.0}, {"offset_range": (3.0, 1.0)},
                {"max_uncertainty": -1.0}):
        with pytest.raises(ConfigurationError, match=next(iter(bad))):
            ClockOffsetOptions(**bad)  # type: ignore[arg-type]
    for bad_format in ({"time_format": "hours"}, {"yaw_unit": "grad"}, {"delimiter": ";;"},
                       {"decimal": ",", "delimiter": ","}, {"time_column": "0"}, {"header_rows": 0,
                                                                                  "yaw_column": "yaw"}):
        with pytest.raises(ConfigurationError):
            LaserCsvFormat(**bad_format)  # type: ignore[arg-type]


def test_the_csv_options_read_units_and_times_exactly(tmp_path: Path) -> None:
    path = tmp_path / "e.csv"
    path.write_text("# t\tx\tyaw\n\n1765000000.000000001\t0\t1.5\n1765000000.1\t0\t-2\n")
    read = read_laser_csv(path, LaserCsvFormat(time_column="1", yaw_column="3", delimiter="\t", yaw_unit="arcsec"))
    np.testing.assert_array_equal(read.stamps_ns, [1_765_000_000_000_000_001, 1_765_000_000_100_000_000])
    np.testing.assert_allclose(read.yaw, np.array([1.5, -2.0]) * math.pi / 648_000, rtol=1e-15)
    path.write_text("t;yaw\n1765000000000,5;0,25\n1765000000100;1e-1\n")
    read = read_laser_csv(path, LaserCsvFormat(time_column="t", yaw_column="yaw", delimiter=";", decimal=",",
                                               time_format="ms", yaw_unit="mm/m"))
    np.testing.assert_array_equal(read.stamps_ns, [1_765_000_000_000_500_000, 1_765_000_000_100_000_000])
    np.testing.assert_allclose(read.yaw, [0.25e-3, 0.1e-3], rtol=1e-15)
    path.write_text("2026-12-19T18:44:38.123456789Z,1\n2026-12-19 19:44:38.2+01:00,2\n2026-12-19T18:44:39,3\n")
    read = read_laser_csv(path, LaserCsvFormat(header_rows=0, time_format="iso", yaw_unit="urad"))
    epoch = int(dt.datetime(2026, 12, 19, 18, 44, 38, tzinfo=dt.timezone.utc).timestamp()) * 10**9
    np.testing.assert_array_equal(read.stamps_ns - epoch, [123_456_789, 200_000_000, 1_000_000_000])


@pytest.mark.fault("files")
@pytest.mark.parametrize(("content", "expected"), [
    ("time,yaw\n1.0,1e-5\n1.1,abc\n", "e.csv:3: the yaw 'abc' is not a number of rad"),
    ("time,yaw\n1.0,1e-5\n1.1\n", "e.csv:3: 1 field(s) separated by ',', the time and yaw columns need 2"),
    ("time,yaw\n1.0,1e-5\n0.9,1e-5\n", "e.csv:3: the time '0.9' is not after the previous reading's"),
    ("time,yaw\n1.0,1e-5\n1.0,1e-5\n", "e.csv:3: the time '1.0' is not after the previous reading's"),
    ("time,yaw\n1.0,1e-5\n1.2.3,1e-5\n", "e.csv:3: the time '1.2.3' is not a number of s"),
    ("time,yaw\n1.0,nan\n", "e.csv:2: the yaw 'nan' is not a number of rad"),
    ("time,yaw\n", "e.csv: no readings after the 1 header line(s)"),
    ("", "e.csv: no readings after the 1 header line(s)"),
    (b"\xff\xfe\x00\x01garbage", "e.csv: cannot be read as a UTF-8 text file"),
    ("time,yaw\n1.0,\"1e-5\n", "e.csv:2: not CSV"),
])
def test_a_malformed_export_is_one_error_line_with_its_line_number(
        recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], content: str | bytes, expected: str) -> None:
    path = recorded["tmp"] / "e.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(LaserExportError) as info:
        read_laser_csv(path)
    assert str(info.value).startswith(str(path)) and expected.split("e.csv", 1)[1] in str(info.value)
    code, out, err = run_command([str(recorded["axes"]), str(path)], capsys)
    assert code == command.EXIT_REFUSED and "Traceback" not in out + err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1 and "e.csv" in err


@pytest.mark.fault("files")
def test_a_column_name_not_in_the_header_names_the_header(tmp_path: Path) -> None:
    path = tmp_path / "e.csv"
    path.write_text("t,phi\n1,2\n")
    with pytest.raises(LaserExportError, match=r"e.csv:1: no column named 'yaw' for the yaw; the header names 't', "
                                               r"'phi'"):
        read_laser_csv(path, LaserCsvFormat(time_column="t", yaw_column="yaw"))


@pytest.mark.fault("files")
def test_bags_that_cannot_take_the_readings_are_refused(run: SimulationResult, recorded: dict[str, Path],
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    laser = LaserExport("x.csv", *laser_clock(run))
    with pytest.raises(bags.BagError, match="already holds 3986 readings on /laser_interferometer/yaw"):
        merge_laser_into_bag(recorded["original"], laser, OFFSET_NS, recorded["tmp"] / "twice")
    assert not (recorded["tmp"] / "twice").exists()
    csv_path = recorded["tmp"] / "refused.csv"
    write_seconds_csv(csv_path, *laser_clock(run))
    for bag, expected in ((recorded["tmp"] / "missing", "no such bag directory"),
                          (recorded["tmp"] / "refused.csv", "no such bag directory")):
        code, out, err = run_command([str(bag), str(csv_path)], capsys)
        assert code == command.EXIT_REFUSED and expected in err and len(err.strip().splitlines()) == 1
    with bags.BagWriter(recorded["tmp"] / "no_encoders") as writer:
        writer.add_topic("/other", "std_msgs/msg/Float64")
    code, out, err = run_command([str(recorded["tmp"] / "no_encoders"), str(csv_path)], capsys)
    assert code == command.EXIT_REFUSED and "0 readings of joint 'y1' on /y1/joint_states" in err
    with pytest.raises(SystemExit) as usage:
        command.main([str(recorded["axes"]), str(csv_path), "--offset", "7", "--offset-range", "0", "10"])
    assert usage.value.code == command.EXIT_REFUSED and "give one of them" in capsys.readouterr().err
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--offset-range", "10", "30"], capsys)
    assert code == command.EXIT_REFUSED and err.startswith("error: the best fit lies at the end of the offsets")


def test_the_default_output_is_a_new_bag_beside_the_axes_one(run: SimulationResult, recorded: dict[str, Path],
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    csv_path = recorded["tmp"] / "default.csv"
    write_seconds_csv(csv_path, *laser_clock(run))
    axes = recorded["tmp"] / "default"
    shutil.copytree(recorded["axes"], axes)
    for name in ("default_laser", "default_laser_2"):
        code, out, err = run_command([str(axes), str(csv_path)], capsys)
        assert code == 0, err
        assert f"to {recorded['tmp'] / name}" in out and (recorded["tmp"] / name / "metadata.yaml").is_file()
    # The readings are received at their stamps.
    assert all(m.t_ns == stamp_to_ns(m.message.header.stamp)
               for m in bags.read_messages(recorded["tmp"] / "default_laser", [YAW_TOPIC]))


def calibrated(bag: Path, results: Path, capsys: pytest.CaptureFixture[str],
               params: Path = CONFIG / "1a.yaml") -> tuple[int, str, dict[str, object]]:
    """``calibrate_bag`` of a merged bag: exit code, output, the Section 5.1 result file's content ({} for none)."""
    code = calibrate_command.main([str(bag), "--params", str(params), "--output-dir", str(results)])
    out, err = capsys.readouterr()
    paths = sorted(results.glob("pivot_distance_*.yaml"))
    return code, out + err, yaml.safe_load(paths[0].read_text()) if paths else {}


def stated_in(out: str) -> float:
    """The stamp uncertainty import_laser printed, s."""
    return float(out.split("stamp uncertainty: ± ")[1].split(" s")[0])


@pytest.mark.fault("stamps")
def test_an_export_whose_stamps_jitter_by_2_ms_gives_a_complete_and_unbiased_result(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: the laser PC's stamps jitter by 2 ms rms, so in a dwell whose window's edges fall on readings (35
    intervals) the reading at one edge leaves the window or the one past the other comes in: 34 to 36 readings. The
    calibration held every dwell to 35 and dropped those with 34 whole (main: exit 3, partial every time, here 16 to
    32 of 97 dwells, 17 to 33 % of the samples). import_laser now states how far the stamps may lie from the
    readings' instants (9.9 to 12.1 ms here) in the merged bag; calibrate_bag takes it, a dwell is whole with
    floor((3.5 s − 2u) / 0.1 s) = 34 readings, and the result is complete. Five runs (seeds 1 to 5), each with its
    own jitter: the jitter moves d_G by at most 0.34 standard errors from the run's own, each d_G's confidence
    interval holds the truth, and the mean error (+4.8 µm) lies within 0.5 standard errors of the mean of 0: the
    result is unbiased."""
    truth = yaml.safe_load((CONFIG / "1a_truth.yaml").read_text())["/**"]["ros__parameters"]["truth"][
        "pivot_distance"]
    errors, variances = [], []
    for seed in range(1, 6):
        run = simulate_pivot_experiment(CONFIG / "1a.yaml", CONFIG / "1a_truth.yaml", seed=seed)
        axes, export, merged = tmp_path / f"axes_{seed}", tmp_path / f"laser_{seed}.csv", tmp_path / f"merged_{seed}"
        write_bag(axes, streams(run, laser=False))
        write_seconds_csv(export, *laser_clock(run, seed=seed, jitter_ns=2 * JITTER_NS))
        code, out, err = run_command([str(axes), str(export), "--output", str(merged)], capsys)
        assert code == command.EXIT_OK, out + err
        stated = stated_in(out)
        assert 4 * JITTER_NS / 1e9 < stated < PERIOD_NS / 2e9, out
        assert stated_stamp_uncertainty(merged) == pytest.approx(stated, abs=1e-6)
        code, out, document = calibrated(merged, tmp_path / f"results_{seed}", capsys)
        assert code == calibrate_command.EXIT_OK, out
        assert f"note: yaw_stamp_uncertainty {stated:.6f} s, as the bag states it" in out
        assert document["status"] == "complete" and document["missing"] == [] and document["dwells_short"] == {}
        assert document["n_dwells"] == sum(e.kind == "dwell" for e in run.events)
        d_g, se = float(document["pivot_distance_m"]), float(document["pivot_distance_stderr_m"])  # type: ignore[arg-type]
        assert abs(d_g - run.fit.pivot_distance) < 0.5 * se, (seed, d_g, run.fit.pivot_distance, se)
        assert document["pivot_distance_ci_low_m"] < truth < document["pivot_distance_ci_high_m"], (seed, document)  # type: ignore[operator]
        errors.append(d_g - truth)
        variances.append(se**2)
    assert abs(float(np.mean(errors))) < 2.0 * math.sqrt(sum(variances)) / len(errors), errors


@pytest.mark.fault("stamps")
def test_the_stamp_uncertainty_given_wins_and_a_beam_interruption_stays_partial(
        run: SimulationResult, recorded: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The stamp uncertainty is the user's where given (``--stamp-uncertainty``, or the params file's
    ``yaw_stamp_uncertainty`` over the bag's); readings lost to a beam interruption are no jitter: their dwell stays
    short and the result partial; a bag stating something that is no uncertainty is refused in one line."""
    stamps, yaw = laser_clock(run, jitter_ns=2 * JITTER_NS)
    export, given = tmp_path / "laser.csv", tmp_path / "given"
    write_seconds_csv(export, stamps, yaw)
    offset = ["--offset", f"{OFFSET_NS / 1e9}"]  # the estimate is tested above; given here, as it is cheaper
    code, out, err = run_command([str(recorded["axes"]), str(export), "--output", str(given), *offset,
                                  "--stamp-uncertainty", "0.004"], capsys)
    assert code == command.EXIT_OK and "stamp uncertainty: ± 0.004000 s (as given)" in out, out + err
    assert stated_stamp_uncertainty(given) == 0.004
    code, out, document = calibrated(given, tmp_path / "results_given", capsys)
    assert code == calibrate_command.EXIT_OK and document["status"] == "complete", out
    # The params file's 0 (stamps on the axes' clock) over the bag's 4 ms: the dwells that lost an edge reading are
    # short again, as on main.
    design = yaml.safe_load((CONFIG / "1a.yaml").read_text())
    design["/calibration"]["ros__parameters"]["yaw_stamp_uncertainty"] = 0.0
    (tmp_path / "zero.yaml").write_text(yaml.safe_dump(design))
    code, out, document = calibrated(given, tmp_path / "results_zero", capsys, tmp_path / "zero.yaml")
    assert code == calibrate_command.EXIT_PARTIAL and document["status"] == "partial", out
    assert document["dwells_short"] and all(e == 35 for _, e in document["dwells_short"].values())  # type: ignore[attr-defined]
    assert "note: yaw_stamp_uncertainty" not in out

    # The beam blocked over the first half of dwell 10's window: its readings are missing from the export.
    dwell = 10
    window = run.samples.stamps_ns[run.samples.dwell_index == dwell]
    blocked = (run.readings.kept_ns >= window[0] - S // 20) & (run.readings.kept_ns < window[len(window) // 2])  # type: ignore[union-attr]
    write_seconds_csv(tmp_path / "interrupted.csv", stamps[~blocked], yaw[~blocked])
    code, out, err = run_command([str(recorded["axes"]), str(tmp_path / "interrupted.csv"), "--output",
                                  str(tmp_path / "interrupted"), *offset], capsys)
    assert code == command.EXIT_OK, out + err
    # The gap is a whole number of intervals, no deviation (it would be half of one): the estimate is the jitter's,
    # within 0.1 ms of the one without the gap (11.1 ms).
    assert abs(stated_in(out) - estimate_stamp_uncertainty(stamps)) < 1e-4, out
    code, out, document = calibrated(tmp_path / "interrupted", tmp_path / "results_interrupted", capsys)
    assert code == calibrate_command.EXIT_PARTIAL and document["status"] == "partial", out
    assert list(document["dwells_short"]) == [dwell]  # type: ignore[call-overload]
    kept, expected = document["dwells_short"][dwell]  # type: ignore[index]
    assert expected == 34 and kept < 20

    # A stamp uncertainty in the bag that is no number of s >= 0: refused in one line, exit 1.
    for text in ("abc", "-0.001", "nan"):
        spoilt = tmp_path / f"spoilt_{text}"
        shutil.copytree(given, spoilt)
        meta = spoilt / "metadata.yaml"
        meta.write_text(meta.read_text().replace("yaw_stamp_uncertainty: '0.004'", f"yaw_stamp_uncertainty: '{text}'"))
        code, out, document = calibrated(spoilt, tmp_path / f"results_{text}", capsys)
        assert code == calibrate_command.EXIT_FAILED and document == {}, out
        (line,) = [line for line in out.splitlines() if line.startswith("error:")]
        assert f"metadata.yaml states yaw_stamp_uncertainty = '{text}': expected a number of s >= 0" in line
    with pytest.raises(SystemExit) as usage:
        command.main([str(recorded["axes"]), str(export), "--stamp-uncertainty", "-1"])
    assert usage.value.code == command.EXIT_REFUSED and "--stamp-uncertainty = -1.0" in capsys.readouterr().err


@pytest.mark.fault("implausible")
def test_an_export_in_urad_read_as_rad_is_refused_naming_the_unit_option(
        run: SimulationResult, recorded: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: the export in µrad with --yaw-unit left at rad was merged (exit 0), and calibrate_bag then gave d_G
    = 7.16e-07 m, complete. Now refused before the bag is written: one line with the d_G implied and the unit that
    fits."""
    csv_path = recorded["tmp"] / "urad.csv"
    fmt = write_iso_csv(csv_path, *laser_clock(run, jitter_ns=0))
    merged = recorded["tmp"] / "merged_urad_as_rad"
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--output", str(merged),
                                  *format_args(dataclasses.replace(fmt, yaw_unit="rad"))], capsys)
    assert code == command.EXIT_REFUSED and not merged.exists(), out + err
    (line,) = err.splitlines()
    assert line.startswith(f"error: {csv_path}: the yaw read in rad (--yaw-unit rad) and the axes' x_rel imply an "
                           "implausible d_G: identified d_G = 7.1"), line
    assert "from the design 0.7096 m: expected within 25% of it (plausibility.max_deviation)" in line
    assert "is --yaw-unit the export's unit; with --yaw-unit urad it gives d_G = 0.7157" in line
    assert line.endswith(" m?")
    # Read in its unit it is merged (the test above), also with a design file given.
    code, out, err = run_command([str(recorded["axes"]), str(csv_path), "--output", str(merged), "--params",
                                  str(CONFIG / "1a.yaml"), *format_args(fmt)], capsys)
    assert code == 0 and merged.exists(), out + err


@pytest.mark.fault("implausible")
def test_a_bag_whose_yaw_is_in_urad_gives_an_error_not_a_complete_d_g(
        run: SimulationResult, recorded: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: such a bag (merged before the import checked the unit) gave exit 0, status complete, d_G =
    7.16e-07 m. The calibration's plausibility gate makes it an error that says what was expected."""
    from flexgantry_ros.cli import calibrate_bag

    assert run.readings is not None
    bag = recorded["tmp"] / "urad_as_rad"
    write_bag(bag, dataclasses.replace(streams(run), yaw=(run.readings.kept_ns, run.readings.yaw * 1e6)))
    out_dir = recorded["tmp"] / "urad_results"
    code = calibrate_bag.main([str(bag), "--output-dir", str(out_dir)])
    out, _ = capsys.readouterr()
    assert code == calibrate_bag.EXIT_FAILED, out
    (file,) = out_dir.glob("pivot_distance_1a_*.yaml")
    document = yaml.safe_load(file.read_text(encoding="utf-8"))
    assert document["status"] == "error"
    assert document["pivot_distance_m"] == pytest.approx(run.fit.pivot_distance * 1e-6, rel=1e-9)
    assert document["error"].startswith(f"identified d_G = {document['pivot_distance_m']:.6g} m is -100.0% from the "
                                        "design 0.7096 m: expected within 25% of it (plausibility.max_deviation)")
    assert "calibration failed: identified d_G" in out
