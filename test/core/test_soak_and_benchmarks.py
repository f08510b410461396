"""The pure parts of the soak tool and the benchmarks (doc/speed.md "Speed"), without running the suite: their argument
checks, the soak's memory summary from a small synthetic ``memory.csv`` and its figure, the benchmark's message
counts from a synthetic log folder, the recording overhead of the bag benchmark, and the long designs both write."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from flexgantry_ros.bringup import bag_benchmark, benchmark, soak
from flexgantry_ros.bringup.experiment import RunResult
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.testbench import FAST_PACING

CONFIG = Path(__file__).resolve().parents[2] / "config"

HOUR = 3600.0


def _memory_csv(path: Path) -> Path:
    """Ten hours sampled every half hour: a leak of 2 MiB/h after a start-up spike in the first tenth, a flat
    process, and a process that shows up only once (too few samples for a slope)."""
    rows: list[soak.Sample] = []
    for i in range(21):
        t = i * 0.5 * HOUR
        leaking = 100.0 + (300.0 if t < 0.1 * 10 * HOUR else 0.0) + 2.0 * t / HOUR
        rows += [(t / 40.0, t, "calibration", round(leaking * 1024)), (t / 40.0, t, "sim_clock", 69 * 1024)]
    rows.append((1.0, 40.0, "player", 50 * 1024))
    sampler = soak.MemorySampler(path, period=5.0, rows=rows)
    sampler.write()
    return path


def test_the_soak_summary_gives_each_process_its_memory_and_growth_from_memory_csv(tmp_path: Path) -> None:
    rows = soak.read_samples(_memory_csv(tmp_path / "memory.csv"))
    assert len(rows) == 43 and rows[0] == (0.0, 0.0, "calibration", 400 * 1024)
    by_process = {g.process: g for g in soak.growth(rows)}
    assert set(by_process) == {"calibration", "sim_clock"}  # the player's one sample gives no slope
    leak, flat = by_process["calibration"], by_process["sim_clock"]
    # The first tenth (the spike) is left out of the slope and the early value, not of the peak.
    assert leak.slope_mib_per_h == pytest.approx(2.0, abs=1e-3)
    assert leak.early_mib == pytest.approx(102.0, abs=1e-3) and leak.end_mib == pytest.approx(120.0, abs=1e-3)
    assert leak.peak_mib == pytest.approx(401.0, abs=1e-3)
    assert flat.slope_mib_per_h == pytest.approx(0.0, abs=1e-9) and flat.end_mib == 69.0
    header, *lines = soak.summary_lines(rows)
    assert header.split()[0] == "process" and len(lines) == 2
    assert lines[0].split() == ["calibration", "102.0", "120.0", "401.0", "2.00"]


def test_a_damaged_memory_csv_is_refused_naming_the_line(tmp_path: Path) -> None:
    path = _memory_csv(tmp_path / "memory.csv")
    with path.open("a", encoding="utf-8") as f:
        f.write("12.0,480.0,calibration,lots\n")
    with pytest.raises(ValueError, match=r"memory.csv:45: expected wall_s,machine_s,process,rss_kib"):
        soak.read_samples(path)
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="expected the header wall_s,machine_s,process,rss_kib"):
        soak.read_samples(tmp_path / "other.csv")
    assert soak.main(["--summarize", str(tmp_path / "other.csv")]) == 1


def test_soak_summarize_writes_the_figure_beside_the_samples(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    path = _memory_csv(tmp_path / "memory.csv")
    assert soak.main(["--summarize", str(path)]) == 0
    figure = tmp_path / "memory.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "calibration" in out and "2.00" in out and str(figure) in out


def test_the_memory_sampler_writes_what_it_read_back(tmp_path: Path) -> None:
    rows: list[soak.Sample] = [(0.5, 12.25, "y1/drive_emulator", 108_000), (5.5, 212.0, "recorder", 88_000)]
    soak.MemorySampler(tmp_path / "memory.csv", 5.0, rows=list(rows)).write()
    with (tmp_path / "memory.csv").open(newline="") as f:
        assert next(csv.reader(f)) == list(soak.COLUMNS)
    assert soak.read_samples(tmp_path / "memory.csv") == rows


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("tool", "argv", "words"), [
    (soak, ["--hours", "0"], "--hours and --period must be > 0"),
    (soak, ["--hours", "nan"], "--hours and --period must be > 0"),
    (soak, ["--period", "-5"], "--hours and --period must be > 0"),
    (soak, ["--config", "3c"], "invalid choice: '3c'"),
    (benchmark, ["--config", "3c"], "invalid choice: '3c'"),
    (benchmark, ["--slow-rate", "0"], "--slow-rate 0.0: expected a real-time factor > 0"),
    (benchmark, ["--simulation-runs", "0"], "--simulation-runs 0: expected at least 1"),
    (benchmark, ["--fast-runs", "0"], "--fast-runs 0: expected at least 1"),
    (benchmark, ["--clock-step", "4", "--lag", "2"], "'lag' = 2.0 s must be >= 'clock_step' = 4.0 s"),
    (benchmark, ["--lag", "55"], "lag"),
    (bag_benchmark, ["--config", "1c"], "invalid choice: '1c'"),
    (bag_benchmark, ["--pairs", "0"], "--pairs 0: expected at least 1 (or --skip-pairs)"),
])
def test_bad_arguments_exit_2_with_one_error_line_before_anything_runs(
        tool: object, argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        tool.parse_args(argv)  # type: ignore[attr-defined]
    assert info.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and words in errors[0], errors


def test_the_defaults_are_accepted() -> None:
    assert soak.parse_args([]).hours == 10.0 and soak.parse_args([]).summarize is None
    assert benchmark.parse_args([]).simulation_runs == 3
    # The fast runs' clock: the runner's as fast as possible, or what is given (earlier versions': 0.5 s, 2 s).
    assert (benchmark.parse_args([]).clock_step, benchmark.parse_args([]).lag) == FAST_PACING
    given = benchmark.parse_args(["--clock-step", "0.5", "--lag", "2"])
    assert (given.clock_step, given.lag) == (0.5, 2.0)
    assert bag_benchmark.parse_args(["--pairs", "0", "--skip-pairs"]).pairs == 0


def test_the_benchmark_counts_the_messages_of_every_nodes_log(tmp_path: Path) -> None:
    (tmp_path / "calibration.log").write_text(
        "[INFO] [1.0] [calibration]: started\n"
        "[INFO] [2.0] [calibration]: message counts: published {'/calibration/result': 1} received "
        "{'/y1/joint_states': 400, '/y2/joint_states': 400, '/laser_interferometer/yaw': 399} dropped {}\n")
    (tmp_path / "y1_drive_emulator.log").write_text(
        "[INFO] [2.0] [drive_emulator]: message counts: published {'/y1/joint_states': 400, '/y1/ground_truth': "
        "400, '/sim_progress': 401} received {'/setpoint': 405} dropped {'/setpoint': 2}\n")
    (tmp_path / "notes.txt").write_text("message counts: published {'/x': 1000} received {'/x': 1000} dropped {}\n")
    assert benchmark.message_counts(tmp_path) == (1 + 400 + 400 + 401, 400 + 400 + 399 + 405)


def _run(ratio: float, d_g: float) -> RunResult:
    return RunResult({"pivot_distance_m": d_g}, wall_time=100.0, sim_time=100.0 * ratio, log_dir=Path("."),
                     exit_codes={}, cpu_seconds={})


def test_the_recording_overhead_is_the_medians_ratio_and_each_pairs() -> None:
    pairs = [(_run(40.0, 0.7157), _run(36.0, 0.7157)), (_run(44.0, 0.7157), _run(33.0, 0.7157)),
             (_run(20.0, 0.7157), _run(20.0, 0.7157))]
    overhead = bag_benchmark.recording_overhead(pairs)
    assert overhead.plain == 40.0 and overhead.recorded == 33.0 and overhead.same_result
    assert overhead.cost == pytest.approx(7.0 / 40.0) and overhead.per_pair == pytest.approx((0.1, 0.25, 0.0))
    assert overhead.line() == ("median 40.0x plain, 33.0x recorded: recording costs 17.5 % of the speed (per pair: "
                               "+10.0 %, +25.0 %, +0.0 %); same d_G in every run: yes")
    different = bag_benchmark.recording_overhead([(_run(40.0, 0.7157), _run(36.0, 0.7158))])
    assert not different.same_result and different.line().endswith("same d_G in every run: NO")


def _duration(design: Path) -> float:
    values = node_parameters(load_params_files([design]), "/trajectory_generator")
    generator = TrajectoryGenerator(from_values(TrajectoryGeneratorParams, values), 0)
    return (generator.end_ns - generator.t0_ns) / 1e9


@pytest.mark.parametrize("configuration", ["1a", "2b"])
def test_the_long_designs_repeat_the_profile_just_long_enough_and_change_nothing_else(
        configuration: str, tmp_path: Path) -> None:
    design = CONFIG / f"{configuration}.yaml"
    path, duration = bag_benchmark.hour_design(design, tmp_path / "hour.yaml")
    written, original = yaml.safe_load(path.read_text()), yaml.safe_load(design.read_text())
    repetitions = written["/trajectory_generator"]["ros__parameters"].pop("repetitions")
    original["/trajectory_generator"]["ros__parameters"].pop("repetitions")
    assert written == original
    assert duration == _duration(path) >= HOUR
    assert soak.repetitions_for(design, HOUR) == (repetitions, duration)
    fewer = soak.soak_design(design, repetitions - 1, tmp_path / "fewer.yaml")
    assert _duration(fewer) < HOUR


def test_the_benchmark_exits_1_with_one_line_when_the_results_disagree(capsys: pytest.CaptureFixture[str]) -> None:
    fast = {"pivot_distance_m": "0.7157770628342348", "n_samples": "3395"}
    assert benchmark.disagreements([fast], 0.7157770628342348, None) == []
    assert benchmark.disagreements([fast], 0.7157770628342348, dict(fast)) == []
    assert benchmark.exit_code([]) == 0 and capsys.readouterr().err == ""
    # The ROS-free simulation's d_G one ulp away ("NOT the same as the suite's"), with and without the slow run.
    off = 0.7157770628342349
    found = benchmark.disagreements([fast], off, None)
    assert found == ["the fast run's d_G = 0.7157770628342348 m is not the ROS-free simulation's "
                     "0.7157770628342349 m"]
    assert benchmark.exit_code(found) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("error: the results disagree: the fast run's d_G")
    # A slow run with one sample fewer, and both faults at once: still one line.
    slow = {**fast, "n_samples": "3394"}
    assert benchmark.disagreements([fast], 0.7157770628342348, slow) == [
        "the slow run's d_G = 0.7157770628342348 m from 3394 samples is not the fast run's 0.7157770628342348 m "
        "from 3395"]
    assert benchmark.exit_code(benchmark.disagreements([fast], off, slow)) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert "simulation's" in line and "slow run's" in line
    # Repeated fast runs: each is compared with the simulation, the slow run with the first.
    assert benchmark.disagreements([fast, fast], 0.7157770628342348, dict(fast)) == []
    other = {**fast, "pivot_distance_m": "0.7157770628342349"}
    assert benchmark.disagreements([fast, other, fast], 0.7157770628342348, dict(fast)) == [
        "fast run 2's d_G = 0.7157770628342349 m is not the ROS-free simulation's 0.7157770628342348 m"]
    assert benchmark.spread([100.0, 130.0, 90.0]) == "median 100.0x real time, min 90.0x, max 130.0x over 3 runs"


def test_the_bag_benchmark_names_the_values_the_offline_result_differs_in() -> None:
    online = {"pivot_distance_m": "0.7157", "n_samples": "31395", "status": "complete", "result_file": "/x.yaml",
              "_wall_time": "3.0"}
    offline = {"pivot_distance_m": 0.7157, "n_samples": 31395, "status": "complete"}
    assert bag_benchmark.offline_disagreement(offline, online) is None
    assert bag_benchmark.offline_disagreement({**offline, "n_samples": 31394, "extra": 1}, online) == (
        "the offline calibration of the one-hour recording differs from the online result in extra, n_samples")


def test_the_memory_sampler_samples_the_processes_the_runner_names(tmp_path: Path) -> None:
    """The runner hands the sampler its process groups' ids by label (`ProcessGroup.pids`); each row names the
    node with its namespace; a process that ended since is left out; a sample comes once per period."""
    import os
    import subprocess
    import sys

    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    ended.wait()
    sampler = soak.MemorySampler(tmp_path / "memory.csv", period=3600.0)
    sampler(12.5, {"y1": os.getpid(), "recorder": ended.pid})
    sampler(13.0, {"y1": os.getpid()})  # within the period: no sample
    ((_, machine, process, rss),) = sampler.rows
    assert (machine, process) == (12.5, "y1/drive_emulator") and rss > 10_000  # this Python's KiB
    assert soak.PROCESS_NAMES["sim_clock"] == "sim_clock" and soak.PROCESS_NAMES["x3"] == "x3/drive_emulator"


def test_the_runner_gives_the_ids_of_its_running_processes(tmp_path: Path) -> None:
    import os
    import sys

    from flexgantry_ros.processes import ProcessGroup

    with ProcessGroup(dict(os.environ), tmp_path) as group:
        sleeping = group.start("sleeping", [sys.executable, "-c", "import time; time.sleep(60)"])
        done = group.start("done", [sys.executable, "-c", "pass"])
        done.wait()
        assert group.pids() == {"sleeping": sleeping.pid}
    assert group.pids() == {}
