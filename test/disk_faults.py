"""Full disks for the tests of every layer: a real small tmpfs (needs root to mount) and a file that fails as one."""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest


class FillingFile:
    """A file that takes ``room`` more bytes and then fails as a full disk does: a partial write, then ENOSPC."""

    def __init__(self, file: Any, room: int) -> None:
        self._file, self.room = file, room

    def write(self, data: Any) -> int:
        data = memoryview(data).cast("B")
        if len(data) > self.room:
            self._file.write(data[:self.room])
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return int(self._file.write(data))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._file, name)


@contextmanager
def mounted_small_disk(mount: Path, size: str = "600k") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted on ``mount`` (created) for the block; the test is skipped where mounting fails."""
    mount.mkdir(exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


@contextmanager
def mounted_read_only_disk(mount: Path, folders: tuple[str, ...] = ()) -> Iterator[Path]:
    """A read-only tmpfs mounted on ``mount`` (created) for the block, holding the empty ``folders``: mounted
    writable, the folders made, then remounted read-only. The test is skipped where mounting fails."""
    with mounted_small_disk(mount, "100k"):
        for folder in folders:
            (mount / folder).mkdir(parents=True)
        subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
        yield mount
