"""The main job checks every argument itself: one parser error (exit 2) instead of a traceback or a node's refusal."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest
from disk_faults import mounted_read_only_disk

from flexgantry_ros.bringup.experiment import command_lines, suite_of
from flexgantry_ros.cli import experiment
from flexgantry_ros.cli.experiment import parse_args
from flexgantry_ros.core.testbench import FAST_PACING, PACED_PACING
from flexgantry_ros.processes import package_share, suite_environment

# (arguments, words of the parser's error)
INVALID = {
    "negative seed": (["--seed", "-1"], ["--seed = -1", ">= 0"]),
    "domain id beyond Fast DDS's ports": (["--domain-id", "300"], ["--domain-id = 300", "0..232"]),
    "negative domain id": (["--domain-id", "-1"], ["--domain-id = -1", "0..232"]),
    "infinite p1": (["--section", "5.2", "--p1", "inf"], ["--p1 = inf", "finite"]),
    "nan p1": (["--section", "5.2", "--p1", "nan"], ["--p1 = nan"]),
    "negative rate": (["--rate", "-1"], ["--rate = -1.0", "[0, 10000]"]),
    "infinite rate": (["--rate", "inf"], ["--rate = inf"]),
    "zero step": (["--clock-step", "0"], ["--clock-step = 0.0", "[0.0001, 30] s"]),
    "nan step": (["--clock-step", "nan"], ["--clock-step = nan"]),
    "lag below step": (["--clock-step", "1.0", "--lag", "0.5"], ["--lag = 0.5 s", ">= --clock-step = 1.0 s"]),
    "zero timeout": (["--timeout", "0"], ["--timeout = 0.0", "> 0"]),
    "nan timeout": (["--timeout", "nan"], ["--timeout = nan"]),
    "negative stall timeout": (["--stall-timeout", "-5"], ["--stall-timeout = -5.0", "> 0"]),
    "lag beyond the stamp lead": (["--lag", "55"], ["--lag = 55.0", "[0.0001, 50] s"]),
    # Issue 25: the calibration node refused it at its start, and the main job exited 1.
    "p1 beyond any machine": (["--section", "5.2", "--p1", "1e300"], ["--p1 = 1e+300", "(0, 100] rad/m"]),
}


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("case", INVALID.values(), ids=INVALID.keys())
def test_invalid_argument_is_a_parser_error(case: tuple[list[str], list[str]], capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    argv, words = case
    with pytest.raises(SystemExit) as info:
        parse_args(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "flexgantry-experiment: error: " in err
    for word in words:
        assert word in err, err


@pytest.mark.fault("arguments")
def test_invalid_domain_in_the_environment(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "500")
    with pytest.raises(SystemExit):
        parse_args([])
    assert "ROS_DOMAIN_ID = '500'" in capsys.readouterr().err


@pytest.mark.fault("arguments")
def test_main_job_exits_2_without_traceback() -> None:
    done = subprocess.run([sys.executable, "-m", "flexgantry_ros.cli.experiment", "--seed", "-1"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "error: --seed = -1" in done.stderr


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("stem", ["123", "true", "null", "1e3"])
def test_label_from_a_params_file_name_is_passed_as_a_string(stem: str, tmp_path: Path) -> None:
    params = tmp_path / f"{stem}.yaml"
    params.write_text("/**:\n  ros__parameters: {}\n", encoding="utf-8")
    opts, *_ = parse_args(["--params", str(params), "--record", str(tmp_path / "bag"), "--output-dir",
                           str(tmp_path / "out dir")])
    assert opts.configuration == stem
    lines = command_lines(suite_of(opts), suite_environment(7))
    assert f"configuration:='{stem}'" in lines["calibration"]
    assert f"output_dir:='{tmp_path / 'out dir' / 'results'}'" in lines["calibration"]
    assert "name:='bag'" in lines["recorder"]


@pytest.mark.fault("files")
def test_malformed_params_file_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "design.yaml"
    params.write_bytes(b"\xff\xfe binary")
    with pytest.raises(SystemExit) as info:
        parse_args(["--params", str(params)])
    assert info.value.code == 2
    assert f"error: --params {params}: not a UTF-8 text file" in capsys.readouterr().err


@pytest.mark.fault("warnings")
def test_truth_far_from_the_design_is_warned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 9: a true pivot distance of 10 m (+1309 % from the design) was accepted without a word."""
    truth = tmp_path / "truth.yaml"
    truth.write_text("/**:\n  ros__parameters:\n    truth:\n      pivot_distance: 10.0\n", encoding="utf-8")
    parse_args(["--truth", str(truth)])
    err = capsys.readouterr().err
    assert ("flexgantry-experiment: warning: the emulated machine's truth.pivot_distance 10.0 m is +1309% from the "
            "design 0.7096 m (more than 10%)") in err
    parse_args([])  # the installed 1a truth: 0.87 % from the design
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "expected"), [
    ([], FAST_PACING),
    (["--rate", "0"], FAST_PACING),
    (["--rate", "2"], PACED_PACING),
    (["--rate", "2", "--clock-step", "0.1"], (0.1, PACED_PACING[1])),
    (["--lag", "3"], (3.0, 3.0)),  # a lag alone below the default step: the step follows it
    (["--lag", "30"], (FAST_PACING[0], 30.0)),
    (["--clock-step", "5"], (5.0, FAST_PACING[1])),
    (["--rate", "2", "--clock-step", "5"], (5.0, 5.0)),  # a step alone beyond the default lag: the lag follows it
])
def test_the_clock_step_and_lag_default_by_the_rate(argv: list[str], expected: tuple[float, float]) -> None:
    # As fast as possible: long steps and the longest lag (the speed); at a rate: a smooth clock. The sim_clock
    # gets what the runner resolved.
    opts, *_ = parse_args(argv)
    assert (opts.clock_step, opts.lag) == expected
    sim_clock = command_lines(suite_of(opts), suite_environment(7))["sim_clock"]
    assert f"clock_step:={expected[0]!r}" in sim_clock and f"lag:={expected[1]!r}" in sim_clock, sim_clock
    assert FAST_PACING != PACED_PACING


def _design(tmp_path: Path, name: str, old: str, new: str) -> Path:
    """The installed 1a design file with the line ``old`` replaced by ``new``."""
    text = (package_share() / "config" / "1a.yaml").read_text(encoding="utf-8")
    lines = [new if line.split("#")[0].strip() == old else line for line in text.splitlines()]
    assert lines != text.splitlines(), old
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _parser_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one error line of parse_args on ``argv`` (exit 2)."""
    with pytest.raises(SystemExit) as info:
        parse_args(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = [line for line in err.splitlines() if "error:" in line]
    return line


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("old", "new", "words"), [
    ("dwell: 4.0", "    dwell: .nan", ["parameter 'dwell' of /trajectory_generator = nan is invalid"]),
    ("x_lin: 0.0", "    x_lin: 0.5", ["x_lin = 0.5 m is invalid", "beyond the travel"]),
], ids=["nan dwell", "x_lin beyond the travel"])
def test_a_profile_the_plan_refuses_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      old: str, new: str, words: list[str]) -> None:
    """Issue 25: the plan was built only when the run started: a traceback and exit 1."""
    design = _design(tmp_path, "design.yaml", old, new)
    line = _parser_error(["--params", str(design), "--output-dir", str(tmp_path / "out")], capsys)
    assert line.startswith(f"flexgantry-experiment: error: {design}: "), line
    for word in words:
        assert word in line, line


@pytest.mark.fault("arguments")
def test_a_sweep_the_plan_refuses_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("/trajectory_generator:\n  ros__parameters:\n    profile: sweep\n    dwell: .nan\n",
                     encoding="utf-8")
    line = _parser_error(["--section", "5.2", "--p1", "1.4", "--sweep", str(sweep), "--output-dir",
                          str(tmp_path / "out")], capsys)
    assert f" + {sweep}: parameter 'dwell' of /trajectory_generator = nan is invalid" in line, line


@pytest.mark.fault("unbounded")
def test_a_params_file_with_aliases_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: the aliases expanded until memory ran out (here: a few, refused as rcl refuses them)."""
    design = tmp_path / "design.yaml"
    design.write_text("/**:\n  ros__parameters:\n    a: &x {b: 1}\n    c: *x\n", encoding="utf-8")
    line = _parser_error(["--params", str(design)], capsys)
    assert line.startswith(f"flexgantry-experiment: error: --params {design}: anchors and aliases"), line


@pytest.mark.fault("arguments")
def test_an_output_dir_that_is_a_file_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: exit 1 with a traceback from mkdir, once the run started."""
    target = tmp_path / "out"
    target.write_text("")
    line = _parser_error(["--output-dir", str(target)], capsys)
    assert line == f"flexgantry-experiment: error: --output-dir: cannot write {target}: exists and is not a directory"


@pytest.mark.fault("arguments")
def test_an_output_dir_on_a_read_only_file_system_is_a_parser_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: an uncaught OSError from mkdtemp (a real read-only tmpfs)."""
    with mounted_read_only_disk(tmp_path / "disk") as disk:
        line = _parser_error(["--output-dir", str(disk / "out")], capsys)
    assert line == (f"flexgantry-experiment: error: --output-dir: cannot write {disk / 'out'}: cannot create the "
                    f"directory in {disk}: Read-only file system")


@pytest.mark.fault("arguments")
def test_an_output_dir_that_fails_during_the_run_is_one_error_line(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A directory that fails after the check (made read-only, a full disk): exit 1 and one line, no traceback."""
    def run(opts: object) -> None:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(tmp_path / "out" / "run_x"))

    monkeypatch.setattr(experiment, "run", run)
    assert experiment.main(["--section", "5.1", "--output-dir", str(tmp_path / "out"), "--no-progress"]) == 1
    assert capsys.readouterr().err == f"error: [Errno 30] Read-only file system: '{tmp_path / 'out' / 'run_x'}'\n"
