"""Files a user names, read and written safely (every layer's files go through here; the formats are elsewhere).

Reading: a regular file of bounded size, read so that nothing blocks and nothing expands.

Every file the suite reads (params files, truth files, correction tables, laser exports, result files, joint files,
bag metadata) goes through `read_text_bounded`, YAML through `load_yaml_bounded`. The file is opened with
``O_NONBLOCK``, so that a FIFO never blocks the open (nor a signal that waits for it), and checked with ``fstat`` on
the open descriptor, so that what is checked is what is read: anything but a regular file (a FIFO, a link to
``/dev/zero``, a directory) is refused, and so is a file larger than the bound its kind states (the ``MAX_*``
constants below). The read itself is bounded too, for a file that grows while it is read. YAML is loaded with
`BoundedLoader`: no anchors or aliases (they expand without bound, and rcl refuses aliases in a params file), at
most `MAX_YAML_DEPTH` nested collections (deeper ones exhaust the recursion of PyYAML's composer).

Writing (`write_new_text`, `write_new_yaml`): a result is a new file next to earlier ones, never over them.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno as _errno
import os
import re
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

PathLike = str | os.PathLike[str]

MAX_PARAMS_FILE_BYTES = 4 * 1024 * 1024
"""ROS 2 params files (design, truth, sweep, machine, bridge): the installed ones are at most 3 kB; 4 MiB is more than
a thousand times that."""

MAX_TABLE_FILE_BYTES = 64 * 1024 * 1024
"""Correction tables (CSV, YAML): a table of `flexgantry_ros.core.machine.correction.MAX_ROWS` rows in CSV is
about 6 MB."""

MAX_LASER_EXPORT_BYTES = 256 * 1024 * 1024
"""A laser's export (CSV): an hour at 1 kHz of 40-byte lines is 144 MB."""

MAX_RESULT_FILE_BYTES = 16 * 1024 * 1024
"""Result files read back (``--pivot-result``, ``pivot_result_file``, a sweep's result): a Section 5.1 result is
about 1 kB, a Section 5.2 result 20 kB for the paper's 33 targets (about 6 MB for the most a sweep has, 10,000)."""

MAX_JOINT_FILE_BYTES = 1024 * 1024
"""Joint description files: a joint of a few links is about 1 kB."""

MAX_BAG_METADATA_BYTES = 16 * 1024 * 1024
"""A bag's ``metadata.yaml``: about 5 kB for a run of the suite, a few kB more per file and topic."""

MAX_SALVAGED_BAG_FILE_BYTES = 4 * 1024 * 1024 * 1024
"""A bag's storage file read whole to salvage what it holds (a bag that was not closed): 4 GiB, what a machine
with a few GiB of memory can hold; the suite's recordings of a run are tens of MB."""

MAX_BAG_FILE_BYTES = 1024**4
"""A bag's storage file read by rosbags (through its index, a chunk at a time, so its size needs no tight bound):
1 TiB, checked so that a FIFO or a device is refused rather than opened."""

MAX_SOAK_LOG_BYTES = 256 * 1024 * 1024
"""A soak's ``memory.csv`` read back (``flexgantry_ros.bringup.soak --summarize``): a day at one sample a second of
eight processes is about 30 MB."""

MAX_YAML_DEPTH = 32
"""Most nested collections (mappings, sequences) of a YAML document: the suite's deepest (a params file's
namespaces, node, ``ros__parameters`` and a nested parameter) have fewer than 8."""


class FileRefusedError(OSError):
    """A file that is not read: not a regular file, or larger than its kind's bound.

    ``path`` and ``reason`` say which and why; the message is ``<path>: <reason>``, one line.
    """

    def __init__(self, path: PathLike, reason: str) -> None:
        super().__init__(f"{os.fspath(path)}: {reason}")
        self.path = os.fspath(path)
        self.reason = reason


class YAMLRefusedError(yaml.MarkedYAMLError):  # type: ignore[misc]  # PyYAML ships no type information
    """A YAML document with anchors or aliases, or nested deeper than `MAX_YAML_DEPTH` (a ``yaml.YAMLError``, so a
    caller that reports YAML errors reports it too): the message is one line with the line and column."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem=problem, problem_mark=mark)

    def __str__(self) -> str:
        return f"{self.problem} (line {self.problem_mark.line + 1}, column {self.problem_mark.column + 1})"


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _check(path: PathLike, info: os.stat_result, max_bytes: int, what: str) -> None:
    if not stat.S_ISREG(info.st_mode):
        raise FileRefusedError(path, f"is {_kind(info.st_mode)}, not a regular file; expected a {what}")
    if info.st_size > max_bytes:
        raise FileRefusedError(path, f"{info.st_size} bytes is too large for a {what} (at most {max_bytes})")


def check_regular_file(path: PathLike, max_bytes: int, what: str) -> None:
    """Refuse ``path`` unless it is a regular file of at most ``max_bytes`` (a link is followed), without opening
    it: for a file a library opens and reads itself (a bag's storage files, read by rosbags).

    Raises
    ------
    FileRefusedError, OSError
        As `read_bytes_bounded`.
    """
    _check(path, os.stat(path), max_bytes, what)


def read_bytes_bounded(path: PathLike, max_bytes: int, what: str) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    Parameters
    ----------
    path : path-like
        The file; a link is followed.
    max_bytes : int
        The largest file read (one of this module's ``MAX_*`` constants).
    what : str
        What the file is, for the message (``"params file"``, ``"correction table"`` …).

    Raises
    ------
    FileRefusedError
        ``path`` is not a regular file (a FIFO, a device, a directory), or is larger than ``max_bytes``.
    OSError
        It cannot be opened or read (no such file, no permission).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    with os.fdopen(fd, "rb", buffering=0) as handle:
        _check(path, os.fstat(fd), max_bytes, what)
        chunks, size = [], 0
        while size <= max_bytes:
            chunk = handle.read(max_bytes + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > max_bytes:
            raise FileRefusedError(path, f"grew beyond {max_bytes} bytes while read: too large for a {what}")
        return b"".join(chunks)


def read_text_bounded(path: PathLike, max_bytes: int, what: str, encoding: str = "utf-8") -> str:
    """The text of the regular file ``path``, at most ``max_bytes`` bytes (`read_bytes_bounded`).

    Raises
    ------
    FileRefusedError, OSError
        As `read_bytes_bounded`.
    UnicodeDecodeError
        The file is not text in ``encoding``.
    """
    return read_bytes_bounded(path, max_bytes, what).decode(encoding)


class BoundedLoader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML ships no type information
    """``yaml.SafeLoader`` that refuses anchors, aliases and more than `MAX_YAML_DEPTH` nested collections
    (`YAMLRefusedError`, naming the line), before it builds anything."""

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise YAMLRefusedError("anchors and aliases (&name, *name) are not accepted: they can expand without "
                                   "bound, and rcl does not read aliases", event.start_mark)
        if isinstance(event, yaml.CollectionStartEvent):
            if self._depth >= MAX_YAML_DEPTH:
                raise YAMLRefusedError(f"nested deeper than {MAX_YAML_DEPTH} mappings and lists: not accepted",
                                       event.start_mark)
            self._depth += 1
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)


def load_yaml_text(text: str, loader: type[BoundedLoader] = BoundedLoader, name: str = "") -> Any:
    """The YAML document ``text`` loaded with ``loader`` (a `BoundedLoader`), its errors naming ``name`` (the file).

    Raises
    ------
    yaml.YAMLError
        Not YAML; `YAMLRefusedError` for anchors, aliases or a nesting deeper than `MAX_YAML_DEPTH`.
    """
    instance = loader(text)
    if name:
        instance.name = name  # the marks of its errors: the file, not "<unicode string>"
    try:
        return instance.get_single_data()
    finally:
        instance.dispose()


def load_yaml_bounded(path: PathLike, max_bytes: int, what: str, loader: type[BoundedLoader] = BoundedLoader) -> Any:
    """The YAML document of the regular file ``path`` (`read_text_bounded`, UTF-8), loaded with ``loader``
    (`load_yaml_text`).

    Raises
    ------
    FileRefusedError, OSError, UnicodeDecodeError
        As `read_text_bounded`.
    yaml.YAMLError
        As `load_yaml_text`.
    """
    return load_yaml_text(read_text_bounded(path, max_bytes, what), loader, os.fspath(path))


class ResultFileError(OSError):
    """A result file could not be written: ``path`` (the file or directory) and ``reason`` say where and why.

    Nothing of the file is left behind (no temporary file). ``errno`` is the operating system's code when there is
    one (e.g. ``ENOSPC`` for a full disk, ``EACCES`` for a read-only directory).
    """

    def __init__(self, path: str | os.PathLike[str], reason: str, code: int | None = None) -> None:
        super().__init__(f"cannot write {os.fspath(path)}: {reason}")
        self.path = Path(path)
        self.reason = reason
        self.errno = code


def _reason(error: OSError) -> str:
    return error.strerror or str(error)


class _Dumper(yaml.SafeDumper):  # type: ignore[misc]  # PyYAML ships no type information
    """A value that appears twice is written twice, not as an anchor and an alias: the suite's readers refuse
    those (`flexgantry_ros.core.files.BoundedLoader`)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def write_new_yaml(directory: str | os.PathLike[str], stem: str, document: Mapping[str, Any]) -> Path:
    """Write ``document`` to a new file ``<stem>_<UTC time>[_<n>].yaml`` in ``directory`` (see `write_new_text`)."""
    return write_new_text(directory, stem, yaml.dump(dict(document), Dumper=_Dumper, sort_keys=False), ".yaml")


def directory_problem(directory: str | os.PathLike[str]) -> str | None:
    """Why `write_new_text` could not write into ``directory`` (one line, `ResultFileError`'s message), or None.

    Nothing is created: the directory, or the nearest of its parents that exists (where `write_new_text` would
    create it), must be a directory in which an unnamed temporary file can be made (removed at once), so a
    read-only file system or a directory without write permission is found before a run, not at its end.
    """
    if not os.fspath(directory).strip():
        return str(ResultFileError("''", "the result directory is empty"))
    folder = Path(directory).expanduser()
    existing = folder
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        where = "exists and is not a directory" if existing == folder else f"{existing} is not a directory"
        return str(ResultFileError(folder, where))
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        where = "" if existing == folder else f"cannot create the directory in {existing}: "
        return str(ResultFileError(folder, where + _reason(error)))
    return None


def write_new_text(directory: str | os.PathLike[str], stem: str, text: str, suffix: str) -> Path:
    """Write ``text`` to a new file ``<stem>_<UTC time>[_<n>]<suffix>`` in ``directory``.

    The file is created exclusively (``O_EXCL``), so an earlier result is never overwritten, even by a
    concurrent writer; ``_2``, ``_3`` … are appended on a name clash. Returns the path written.

    Raises
    ------
    ResultFileError
        ``directory`` is empty (it would be the working directory), is not a directory or cannot be created, or
        the file cannot be written (read-only, full disk): the message names the path and the reason, and no
        temporary file is left.
    """
    if not os.fspath(directory).strip():
        raise ResultFileError("''", "the result directory is empty; name one (the working directory is not taken "
                                    "for one)")
    folder = Path(directory).expanduser()
    # A label typed by a user must not name another directory.
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem) or "result"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ResultFileError(folder, "exists and is not a directory", _errno.ENOTDIR) from None
    except OSError as error:
        raise ResultFileError(folder, f"cannot create the directory: {_reason(error)}", error.errno) from None
    if not folder.is_dir():
        raise ResultFileError(folder, "exists and is not a directory", _errno.ENOTDIR)
    base = f"{stem}_{_dt.datetime.now(_dt.timezone.utc).strftime('%Y%m%dT%H%M%SZ')}"
    # Written in full under a temporary name, then hard-linked to the final one: a reader never sees a partial
    # file, and link() fails rather than replace an existing result.
    tmp = folder / f".{base}.{os.getpid()}.tmp"
    made = False
    try:
        try:
            with open(tmp, "x", encoding="utf-8") as handle:
                made = True
                handle.write(text)
                handle.flush()
                # A full disk may only show when the data goes out: before the file is given its name.
                os.fsync(handle.fileno())
        except OSError as error:
            raise ResultFileError(tmp.with_name(f"{base}{suffix}"), _reason(error), error.errno) from None
        for n in range(1, 10_000):
            path = folder / (f"{base}{suffix}" if n == 1 else f"{base}_{n}{suffix}")
            try:
                os.link(tmp, path)
            except FileExistsError:
                continue
            except OSError as error:
                raise ResultFileError(path, _reason(error), error.errno) from None
            return path
    finally:
        # Only the file this call made: on a read-only file system, unlinking one that was never made fails with
        # EROFS. A failure to remove it must not replace the error said above, nor hide a result written in full.
        if made:
            with contextlib.suppress(OSError):
                tmp.unlink()
    raise ResultFileError(folder / f"{base}{suffix}", "no free file name", _errno.EEXIST)
