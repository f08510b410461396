"""The main job's Section 5.2 builds on a complete Section 5.1 result file only, unless a partial one is allowed by
name (issue 25); a --pivot-result that cannot be used is a bad argument."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from flexgantry_ros.bringup.experiment import suite_of
from flexgantry_ros.cli.experiment import parse_args


def _result_file(path: Path, status: str) -> Path:
    path.write_text(yaml.safe_dump({"configuration": "1a", "status": status, "p1_rad_per_m": 1.397,
                                    "missing": ["5 of 95 dwells lack samples"] if status == "partial" else []}),
                    encoding="utf-8")
    return path


@pytest.mark.fault("implausible")
@pytest.mark.parametrize("status", ["partial", "error", "unreadable"])
def test_a_pivot_result_that_is_not_complete_is_a_parser_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               status: str) -> None:
    """A partial file ran Section 5.2 and reported complete (exit 0); an unreadable one exited 1 after the start."""
    path = tmp_path / "pivot.yaml"
    if status == "unreadable":
        path.write_bytes(b"\xff\xfe not a result")
    else:
        _result_file(path, status)
    with pytest.raises(SystemExit) as info:
        parse_args(["--section", "5.2", "--pivot-result", str(path)])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()[-1:]
    assert line.startswith(f"flexgantry-experiment: error: --pivot-result: {path}: "), line
    if status == "partial":
        assert line.endswith("the Section 5.1 result is partial (5 of 95 dwells lack samples): expected a complete "
                             "one, or allow a partial one by name (parameter allow_partial_pivot_result, option "
                             "--allow-partial-pivot-result)"), line


@pytest.mark.fault("implausible")
def test_a_partial_pivot_result_allowed_by_name_goes_to_the_calibration_with_the_permission(tmp_path: Path) -> None:
    """The calibration reads the file itself, so that its Section 5.2 result is partial and says why."""
    path = _result_file(tmp_path / "pivot.yaml", "partial")
    opts, sections, sweep_file, p1, _, _ = parse_args(["--section", "5.2", "--pivot-result", str(path),
                                                       "--allow-partial-pivot-result"])
    assert sections == ["5.2"] and p1 == 1.397
    assert opts.pivot_result == path.resolve() and opts.allow_partial_pivot_result
    bench = suite_of(replace(opts, sweep_file=sweep_file, p1=0.0))
    (calibration,) = [n for n in bench.nodes if n.label == "calibration"]
    assert calibration.overrides["p1"] == 0.0 and calibration.overrides["pivot_result_file"] == str(path.resolve())
    assert calibration.overrides["allow_partial_pivot_result"] is True
