"""Result files: YAML documents written next to earlier ones, never over them."""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml


def write_new_yaml(directory: str | os.PathLike[str], stem: str, document: Mapping[str, Any]) -> Path:
    """Write ``document`` to a new file ``<stem>_<UTC time>[_<n>].yaml`` in ``directory``.

    The file is created exclusively (``O_EXCL``), so an earlier result is never overwritten, even by a
    concurrent writer; ``_2``, ``_3`` … are appended on a name clash. Returns the path written.
    """
    folder = Path(directory).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    base = f"{stem}_{_dt.datetime.now(_dt.timezone.utc).strftime('%Y%m%dT%H%M%SZ')}"
    text = yaml.safe_dump(dict(document), sort_keys=False)
    for n in range(1, 10_000):
        path = folder / (f"{base}.yaml" if n == 1 else f"{base}_{n}.yaml")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        return path
    raise FileExistsError(f"no free file name for {base} in {folder}")
