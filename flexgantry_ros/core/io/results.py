"""Result files: YAML documents written next to earlier ones, never over them."""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno as _errno
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml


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
    those (`flexgantry_ros.core.io.files.BoundedLoader`)."""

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
