"""Issue 25: every file the suite reads is a regular file of bounded size, read so that nothing blocks, and YAML
with anchors, aliases or deep nesting is refused in one line (`flexgantry_ros.core.files`).

A FIFO that nobody writes blocked the reader in ``open()`` (the trajectory generator, and with it SIGINT and
SIGTERM); a link to ``/dev/zero`` was read until memory ran out; YAML aliases expanded until memory ran out and deep
nesting ended in RecursionError.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from test_bags import _mcap_file, _recording, _write

from flexgantry_ros.bringup.soak import read_samples
from flexgantry_ros.cli import calibrate_bag
from flexgantry_ros.core.calibration.angular import read_pivot_result
from flexgantry_ros.core.errors import CalibrationError, JointModelError
from flexgantry_ros.core.files import MAX_YAML_DEPTH, FileRefusedError, read_text_bounded
from flexgantry_ros.core.io import bags
from flexgantry_ros.core.io.laser_import import LaserExportError, read_laser_csv
from flexgantry_ros.core.io.params_files import load_params_files, params_file_problem
from flexgantry_ros.core.machine.correction import read_correction_file
from flexgantry_ros.core.machine.joints import load_joint
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams

pytestmark = pytest.mark.fault("unbounded")

#: A FIFO read must end at once; this long a wait means it blocked.
BLOCKED_S = 5.0


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _zero(path: Path) -> Path:
    path.symlink_to("/dev/zero")
    return path


def _finishes(call: Callable[[], Any], fifo: Path) -> Any:
    """``call()``'s value (or the exception it raised, returned), failing the test if it blocks on ``fifo``."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = call()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["value"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(BLOCKED_S)
    if thread.is_alive():
        # Let the reader out of its open() (a writer that comes and goes), so the thread ends.
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        thread.join(BLOCKED_S)
        pytest.fail(f"reading the FIFO {fifo} blocked for {BLOCKED_S} s")
    return box["value"]


# --- the helper itself


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
def test_only_a_regular_file_is_read(tmp_path: Path, make: Callable[[Path], Path], kind: str) -> None:
    path = make(tmp_path / "file")
    error = _finishes(lambda: read_text_bounded(path, 100, "params file"), path)
    assert isinstance(error, FileRefusedError)
    assert str(error) == f"{path}: is {kind}, not a regular file; expected a params file"


def test_a_file_beyond_the_bound_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "big.yaml"
    path.write_bytes(b"x" * 101)
    with pytest.raises(FileRefusedError, match=r"101 bytes is too large for a params file \(at most 100\)$"):
        read_text_bounded(path, 100, "params file")
    assert read_text_bounded(path, 101, "params file") == "x" * 101


# --- params files: aliases and deep nesting (rcl refuses aliases too)

ALIASES = {
    "alias of a scalar": b"/**:\n  ros__parameters:\n    a: &x 1\n    b: *x\n",
    # Nine levels of nine aliases: 9**9 leaves once expanded (the 1.5 GB, MemoryError after 40 s).
    "alias bomb": ("/**:\n  ros__parameters:\n    a0: &a0 {k: 1}\n" + "".join(
        f"    a{i}: &a{i} {{{', '.join(f'k{j}: *a{i - 1}' for j in range(9))}}}\n" for i in range(1, 10))).encode(),
    "anchor alone": b"/**:\n  ros__parameters:\n    a: &x {b: 1}\n",
}


@pytest.mark.parametrize("text", ALIASES.values(), ids=ALIASES.keys())
def test_a_params_file_with_anchors_or_aliases_is_refused_in_one_line(tmp_path: Path, text: bytes) -> None:
    path = tmp_path / "params.yaml"
    path.write_bytes(text)
    problem = params_file_problem(path)
    assert problem is not None and "\n" not in problem
    assert problem.startswith("anchors and aliases (&name, *name) are not accepted") and "(line 3, column" in problem


@pytest.mark.parametrize("opening", ["[", "{a: "], ids=["lists", "mappings"])
def test_a_params_file_nested_too_deep_is_refused_in_one_line(tmp_path: Path, opening: str) -> None:
    closing = "]" if opening == "[" else "}"
    path = tmp_path / "params.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    a: {opening * 5000}1{closing * 5000}\n", encoding="utf-8")
    # Three mappings hold the value (the document, /**, ros__parameters): the refused opening is the one after
    # MAX_YAML_DEPTH - 3 of the value's.
    assert params_file_problem(path) == (f"nested deeper than {MAX_YAML_DEPTH} mappings and lists: not accepted "
                                         f"(line 3, column {8 + len(opening) * (MAX_YAML_DEPTH - 3)})")


def test_the_nesting_a_params_file_needs_is_read(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("/y1:\n  drive_emulator:\n    ros__parameters:\n      a:\n        b:\n          c: [[1, 2]]\n",
                    encoding="utf-8")
    assert load_params_files([path]) == {"/y1/drive_emulator": {"a.b.c": [[1, 2]]}}


def test_calibrate_bag_refuses_a_params_file_with_aliases_as_a_bad_argument(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "design.yaml"
    params.write_bytes(ALIASES["alias bomb"])
    with pytest.raises(SystemExit) as info:
        calibrate_bag.main([str(tmp_path / "bag"), "--params", str(params)])
    assert info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(
        f"calibrate_bag: error: --params {params}: anchors and aliases (&name, *name) are not accepted")


# --- correction tables, laser exports, joint files, result files, bags


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
@pytest.mark.parametrize("suffix", [".csv", ".yaml"])
def test_the_generator_refuses_a_correction_file_that_is_no_file_and_runs_uncorrected(
        tmp_path: Path, make: Callable[[Path], Path], kind: str, suffix: str) -> None:
    path = make(tmp_path / f"table{suffix}")
    params = from_values(TrajectoryGeneratorParams, {"correction_file": str(path)})
    generator = _finishes(lambda: TrajectoryGenerator(params, 0), path)
    assert isinstance(generator, TrajectoryGenerator), generator
    assert generator.table is None
    assert generator.table_problem == (f"parameter 'correction_file': {path}: is {kind}, not a regular file; "
                                       "expected a correction table")
    with pytest.raises(FileRefusedError):
        read_correction_file(path)


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
def test_a_laser_export_that_is_no_file_is_one_error(tmp_path: Path, make: Callable[[Path], Path],
                                                     kind: str) -> None:
    path = make(tmp_path / "laser.csv")
    error = _finishes(lambda: read_laser_csv(path), path)
    assert isinstance(error, LaserExportError), error
    assert f"{path}: is {kind}, not a regular file; expected a laser export" in str(error)


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
def test_a_joint_file_that_is_no_file_is_refused(tmp_path: Path, make: Callable[[Path], Path], kind: str) -> None:
    path = make(tmp_path / "joint.yaml")
    error = _finishes(lambda: load_joint(path), path)
    assert isinstance(error, FileRefusedError), error
    assert error.reason == f"is {kind}, not a regular file; expected a joint file"


def test_a_joint_file_with_aliases_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "joint.yaml"
    path.write_text("links:\n  - &l {length: 0.1}\n  - *l\n", encoding="utf-8")
    with pytest.raises(JointModelError, match="anchors and aliases"):
        load_joint(path)


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
def test_a_result_file_that_is_no_file_is_refused(tmp_path: Path, make: Callable[[Path], Path], kind: str) -> None:
    path = make(tmp_path / "pivot_distance.yaml")
    error = _finishes(lambda: read_pivot_result(path), path)
    assert isinstance(error, CalibrationError), error
    assert f"is {kind}, not a regular file; expected a result file" in str(error)


def test_a_bag_whose_metadata_is_a_fifo_is_not_waited_for(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    fifo = _fifo(bag / "metadata.yaml")
    assert _finishes(lambda: bags.write_failure(bag), fifo) is None


@pytest.mark.parametrize(("make", "kind"), [(_fifo, "a FIFO"), (_zero, "a device")], ids=["FIFO", "/dev/zero"])
def test_a_bag_whose_storage_file_is_no_file_is_one_error(tmp_path: Path, make: Callable[[Path], Path],
                                                          kind: str) -> None:
    """rosbags opens a bag's files itself: a FIFO as its storage file blocked bag_topics and read_messages."""
    bag = tmp_path / "bag"
    _write(bag, _recording(20))
    file = _mcap_file(bag)
    file.unlink()
    make(file)
    for read in (lambda: bags.bag_topics(bag), lambda: list(bags.read_messages(bag))):
        error = _finishes(read, file)
        assert isinstance(error, bags.BagError), error
        assert str(error) == f"{file}: is {kind}, not a regular file; expected a bag file"


def test_salvaging_a_bag_file_that_links_to_dev_zero_is_one_error(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    _zero(bag / "bag.mcap")
    with pytest.raises(bags.BagError, match="is a device, not a regular file; expected a bag file"):
        list(bags.read_messages(bag, salvage=True))


def test_a_soak_log_that_is_a_fifo_is_refused(tmp_path: Path) -> None:
    fifo = _fifo(tmp_path / "memory.csv")
    error = _finishes(lambda: read_samples(fifo), fifo)
    assert isinstance(error, FileRefusedError), error
    assert error.reason == "is a FIFO, not a regular file; expected a memory.csv"
