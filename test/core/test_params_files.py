"""A params file rcl cannot read is named with one line that says why (core check run before rclpy.init)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flexgantry_ros.core.io.params_files import params_file_problem

VALID = {
    "empty": b"",
    "comment only": b"# nothing set\n",
    "wildcard": b"/**:\n  ros__parameters:\n    configuration: '1a'\n",
    "nested namespace": b"/y1:\n  drive_emulator:\n    ros__parameters:\n      axis: y1\n",
    "nested parameters": b"/calibration:\n  ros__parameters:\n    design:\n      pivot_distance: 0.7096\n",
}

# (file bytes, words the reason must contain)
INVALID = {
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\xff", ["UTF-8"]),
    "latin-1": ("/**:\n  ros__parameters:\n    name: caf\u00e9\n".encode("latin-1"), ["UTF-8", "byte 37"]),
    "unclosed list": (b"/**:\n  ros__parameters:\n    a: [1, 2\n", ["YAML", "line"]),
    "tab indentation": (b"/**:\n\tros__parameters: {}\n", ["YAML"]),
    "scalar document": (b"123\n", ["map node names", "int"]),
    "list document": (b"- a\n- b\n", ["map node names", "list"]),
    "value before ros__parameters": (b"node:\n  x: 1\n", ["'/node/x'", "ros__parameters"]),
    "ros__parameters not a mapping": (b"/**:\n  ros__parameters: 3\n", ["ros__parameters must be a mapping"]),
}


@pytest.mark.parametrize("text", VALID.values(), ids=VALID.keys())
def test_valid_files_pass(tmp_path: Path, text: bytes) -> None:
    path = tmp_path / "params.yaml"
    path.write_bytes(text)
    assert params_file_problem(path) is None


@pytest.mark.fault("files")
@pytest.mark.parametrize("case", INVALID.values(), ids=INVALID.keys())
def test_malformed_file_is_one_line_with_the_reason(tmp_path: Path, case: tuple[bytes, list[str]]) -> None:
    text, words = case
    path = tmp_path / "params.yaml"
    path.write_bytes(text)
    problem = params_file_problem(path)
    assert problem is not None and "\n" not in problem
    for word in words:
        assert word in problem, problem


@pytest.mark.fault("files")
def test_missing_file(tmp_path: Path) -> None:
    assert params_file_problem(tmp_path / "nope.yaml") == "no such file"


@pytest.mark.fault("files")
def test_directory(tmp_path: Path) -> None:
    assert params_file_problem(tmp_path) == "is a directory, not a params file"


@pytest.mark.fault("files")
def test_broken_link(tmp_path: Path) -> None:
    (tmp_path / "link.yaml").symlink_to(tmp_path / "gone.yaml")
    assert params_file_problem(tmp_path / "link.yaml") == "is a broken link"


def test_installed_params_files_pass() -> None:
    config = Path(__file__).parents[2] / "config"
    files = sorted(config.glob("*.yaml"))
    assert files
    for path in files:
        assert params_file_problem(path) is None, path
