"""Result files: never overwritten; a directory that cannot take one is one ResultFileError with the path and the
reason, and leaves no file behind."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest
from disk_faults import mounted_read_only_disk

from flexgantry_ros.core.files import (
    MAX_RESULT_FILE_BYTES,
    ResultFileError,
    directory_problem,
    load_yaml_bounded,
    write_new_text,
    write_new_yaml,
)
from flexgantry_ros.core.machine.correction import CorrectionTable, write_correction_csv, write_correction_yaml


def test_written_in_full_and_never_over_an_earlier_file(tmp_path: Path) -> None:
    first = write_new_yaml(tmp_path, "r", {"a": 1})
    second = write_new_yaml(tmp_path, "r", {"a": 2})
    assert first != second and first.read_text() == "a: 1\n" and second.read_text() == "a: 2\n"
    assert sorted(os.listdir(tmp_path)) == sorted([first.name, second.name])


@pytest.mark.fault("files")
def test_directory_that_is_a_file(tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.write_text("not a directory")
    with pytest.raises(ResultFileError, match=f"^cannot write {target}: exists and is not a directory$") as info:
        write_new_yaml(target, "r", {"a": 1})
    assert info.value.errno == errno.ENOTDIR and info.value.path == target
    assert target.read_text() == "not a directory"


@pytest.mark.fault("files")
def test_directory_below_a_file(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(ResultFileError, match="cannot create the directory: Not a directory"):
        write_new_yaml(tmp_path / "file" / "results", "r", {"a": 1})


@pytest.mark.fault("files")
def test_empty_directory_name_is_not_the_working_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ResultFileError, match="the result directory is empty"):
        write_new_yaml("", "r", {"a": 1})
    assert os.listdir(tmp_path) == []


def _fail(code: int) -> object:
    def fail(*args: object) -> None:
        raise OSError(code, os.strerror(code))
    return fail


@pytest.mark.fault("files")
def test_full_disk_leaves_no_temporary_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A full disk shows when the data goes out (fsync): the error names the file, nothing is left."""
    monkeypatch.setattr(os, "fsync", _fail(errno.ENOSPC))
    with pytest.raises(ResultFileError, match=rf"^cannot write {tmp_path}/r_\d{{8}}T\d{{6}}Z\.yaml: No space left on "
                                              "device$") as info:
        write_new_yaml(tmp_path, "r", {"a": 1})
    assert info.value.errno == errno.ENOSPC
    assert os.listdir(tmp_path) == []


@pytest.mark.fault("files")
def test_read_only_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Read-only (root ignores permission bits, so the refusal is the open's): the reason and the path."""
    real_open = open

    def read_only(file: object, mode: str = "r", *args: object, **kwargs: object) -> object:
        if "x" in mode or "w" in mode:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
        return real_open(file, mode, *args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr("builtins.open", read_only)
    with pytest.raises(ResultFileError, match="Permission denied$") as info:
        write_new_text(tmp_path, "r", "x", ".txt")
    assert info.value.errno == errno.EACCES
    assert os.listdir(tmp_path) == []


@pytest.mark.fault("files")
def test_link_refused_leaves_no_temporary_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "link", _fail(errno.EPERM))
    with pytest.raises(ResultFileError, match="Operation not permitted"):
        write_new_text(tmp_path, "r", "x", ".txt")
    assert os.listdir(tmp_path) == []


@pytest.mark.fault("files")
def test_correction_table_writers_raise_the_same(tmp_path: Path) -> None:
    table = CorrectionTable(np.array([-0.1, 0.1]), np.array([1e-6, 0.0]), np.array([-1e-6, 0.0]), 1.4)
    target = tmp_path / "results"
    target.write_text("")
    for writer in (write_correction_csv, write_correction_yaml):
        with pytest.raises(ResultFileError, match="exists and is not a directory"):
            writer(target, "t", table)


def test_is_an_oserror() -> None:
    assert issubclass(ResultFileError, OSError)


@pytest.mark.fault("files")
def test_a_directory_on_a_read_only_file_system(tmp_path: Path) -> None:
    """Issue 25: removing the temporary file that was never made failed with EROFS, which replaced the
    ResultFileError and killed the calibration node (a real read-only tmpfs, not a mock)."""
    with mounted_read_only_disk(tmp_path / "disk", ("results",)) as disk:
        with pytest.raises(ResultFileError, match=rf"^cannot write {disk}/results/r_\d{{8}}T\d{{6}}Z\.yaml: "
                                                  "Read-only file system$") as info:
            write_new_yaml(disk / "results", "r", {"a": 1})
        assert info.value.errno == errno.EROFS
        assert os.listdir(disk / "results") == []


@pytest.mark.fault("files")
def test_a_directory_that_cannot_take_a_file_is_said_before_a_run(tmp_path: Path) -> None:
    """`directory_problem` (the main job's --output-dir check) creates nothing and says why."""
    (tmp_path / "file").write_text("")
    assert directory_problem(tmp_path / "file") == f"cannot write {tmp_path / 'file'}: exists and is not a directory"
    assert directory_problem(tmp_path / "file" / "out") == (f"cannot write {tmp_path / 'file' / 'out'}: "
                                                            f"{tmp_path / 'file'} is not a directory")
    assert directory_problem(tmp_path / "new" / "out") is None
    assert not (tmp_path / "new").exists()
    with mounted_read_only_disk(tmp_path / "disk") as disk:
        assert directory_problem(disk) == f"cannot write {disk}: Read-only file system"
        assert directory_problem(disk / "out") == (f"cannot write {disk / 'out'}: cannot create the directory in "
                                                   f"{disk}: Read-only file system")


def test_a_value_written_twice_is_not_an_alias(tmp_path: Path) -> None:
    """The suite's readers refuse anchors and aliases (`flexgantry_ros.core.files`): a result that holds one
    list twice is written as two lists, and reads back."""
    shared = [1.0, 2.0]
    path = write_new_yaml(tmp_path, "r", {"a": shared, "b": shared})
    assert "&" not in path.read_text() and "*" not in path.read_text()
    assert load_yaml_bounded(path, MAX_RESULT_FILE_BYTES, "result file") == {"a": shared, "b": shared}
