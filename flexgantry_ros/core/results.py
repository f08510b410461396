"""Result files: YAML documents written next to earlier ones, never over them."""

from __future__ import annotations

import datetime as _dt
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml


def write_new_yaml(directory: str | os.PathLike[str], stem: str, document: Mapping[str, Any]) -> Path:
    """Write ``document`` to a new file ``<stem>_<UTC time>[_<n>].yaml`` in ``directory`` (see `write_new_text`)."""
    return write_new_text(directory, stem, yaml.safe_dump(dict(document), sort_keys=False), ".yaml")


def write_new_text(directory: str | os.PathLike[str], stem: str, text: str, suffix: str) -> Path:
    """Write ``text`` to a new file ``<stem>_<UTC time>[_<n>]<suffix>`` in ``directory``.

    The file is created exclusively (``O_EXCL``), so an earlier result is never overwritten, even by a
    concurrent writer; ``_2``, ``_3`` … are appended on a name clash. Returns the path written.
    """
    folder = Path(directory).expanduser()
    # A label typed by a user must not name another directory.
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem) or "result"
    folder.mkdir(parents=True, exist_ok=True)
    base = f"{stem}_{_dt.datetime.now(_dt.timezone.utc).strftime('%Y%m%dT%H%M%SZ')}"
    # Written in full under a temporary name, then hard-linked to the final one: a reader never sees a partial
    # file, and link() fails rather than replace an existing result.
    tmp = folder / f".{base}.{os.getpid()}.tmp"
    tmp.write_text(text, encoding="utf-8")
    try:
        for n in range(1, 10_000):
            path = folder / (f"{base}{suffix}" if n == 1 else f"{base}_{n}{suffix}")
            try:
                os.link(tmp, path)
            except FileExistsError:
                continue
            return path
    finally:
        tmp.unlink()
    raise FileExistsError(f"no free file name for {base} in {folder}")
