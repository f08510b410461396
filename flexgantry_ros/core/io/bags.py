"""ROS-free rosbag2 recording and reading on top of rosbags (Jazzy metadata version 9, MCAP by default).

`BagWriter` stores serialized CDR bytes exactly as they arrived (a subscription with ``raw=True`` can go straight
to disk), together with each topic's message definition and offered QoS, so ``ros2 bag play`` and other readers
can use the bag. `read_messages` decodes a bag with the Jazzy typestore; a damaged bag raises `BagError`, which
names the file and the problem.

Crash behaviour of MCAP bags. rosbags' MCAP writer keeps the current chunk in memory and writes it as one record
when it is full; the summary (index, statistics) and ``metadata.yaml`` are written only on close. `BagWriter`
flushes every finished chunk to the operating system, so a SIGKILL of the recording process loses at most the
chunk in progress (``chunk_size`` bytes of messages). Such a bag, or one cut short on disk, cannot be opened by an
indexed reader; ``read_messages(path, salvage=True)`` scans the ``.mcap`` files record by record instead and yields

- every message of every chunk that is complete in the file, and
- every complete unchunked message record,

in file order (the order they were written), stopping at the first incomplete or invalid record. The chunk that
was being written when the file ended is dropped entirely, even where part of it is on disk. ``metadata.yaml`` is
not needed. Salvage applies to MCAP storage only; sqlite3 bags are read through their database.

Damaged bags. rosbags' readers trust the lengths, offsets and names they read from a file, so a flipped bit or a
cut file comes out of them as almost any exception (``ReaderError``, but also ``OverflowError``, ``KeyError``,
``MemoryError`` for a length of exabytes, ``struct.error`` …). Every reading function here turns whatever the reader
raises into one `BagError` that names the file and the problem; nothing else escapes (the seeded fuzz test
``test/core/test_bag_fuzz.py`` holds this over hundreds of corrupted bags).

Write failures (a full disk, an I/O error). `BagWriter` keeps a reserve file of `RESERVE_SIZE` bytes in the bag
directory, freed at close (all but `METADATA_RESERVE` for the last chunk and the summary, the rest for
``metadata.yaml``), so that a bag can still be closed on a disk that has filled up.
When writing a chunk fails, the writer returns to the end of the last chunk that was written completely (the
file is cut back there, the message counts and times are those of the messages in it) and raises
`BagWriteError`; `BagWriter.close` then closes that bag normally: a complete, readable bag of every message up to
that chunk, its ``metadata.yaml`` counting exactly those and saying why writing stopped (``custom_data``,
`WRITE_FAILURE_KEY`). A sqlite3 bag is committed every ``chunk_size`` bytes of messages and rolls back to its
last commit in the same way.

Metadata. ``metadata.yaml`` (and its copy in an MCAP file) has the fields of Jazzy's version 9, in the order
Jazzy's ``ros2 bag record`` writes them, with ``ros_distro`` ``jazzy`` (the message definitions stored are Jazzy's)
where rosbags writes ``rosbags``, and infinite QoS durations as Jazzy stores them (`RMW_DURATION_INFINITE`). A bag
without messages starts at the time given as ``start_ns`` (the recorder: its clock when it opened the bag; default
0, the epoch), where rosbags and Jazzy's rosbag2 write the largest int64, 9223372036854775807 ns (rosbag2 starts a
bag's metadata at that value and lowers it with each message written), a date in the year 2262. What still differs
from a bag of ``ros2 bag record``: the storage file is ``<name>.mcap``, not ``<name>_0.mcap`` (``metadata.yaml``
lists it, so readers find it); the ``rosbag2`` metadata record of an MCAP file holds the bag information
(``serialized_metadata``) but no ``ROS_DISTRO`` key, and its channels no ``topic_type_hash`` (Jazzy's rosbag2 reads
these only from an MCAP file opened without its ``metadata.yaml``, and then logs that the key is missing).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import re
import sqlite3
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from io import BytesIO, StringIO
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import PendingChunk, decompress  # decompress: none, lz4, zstd, CRC check
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from flexgantry_ros.core.files import (
    MAX_BAG_FILE_BYTES,
    MAX_BAG_METADATA_BYTES,
    MAX_SALVAGED_BAG_FILE_BYTES,
    FileRefusedError,
    check_regular_file,
    read_bytes_bounded,
    read_text_bounded,
)

__all__ = [
    "BagError",
    "BagWriteError",
    "BagMessage",
    "BagTopic",
    "BagWriter",
    "JAZZY",
    "bag_topics",
    "diagnostic_array",
    "joint_state",
    "new_bag_path",
    "offered_qos",
    "read_messages",
    "serialize",
    "vector3_stamped",
    "write_failure",
]

JAZZY: Typestore = get_typestore(Stores.ROS2_JAZZY)
"""The ROS 2 Jazzy message types, used to write message definitions and to decode."""

DEFAULT_CHUNK_SIZE = 2**20
"""rosbags' MCAP chunk size, bytes of uncompressed message records."""

RESERVE_SIZE = 256 * 1024
"""Bytes kept free for the summary and ``metadata.yaml`` while a bag is written (a reserve file, removed at close).

The summary of one of the suite's bags (message definitions, channels, one index entry per chunk, statistics) and
its ``metadata.yaml`` take about 30 KiB; the reserve leaves room for thousands of chunks more."""

METADATA_RESERVE = 64 * 1024
"""The part of the reserve kept until the storage file is closed, for ``metadata.yaml`` (about 3 KiB for the suite's
bags; a topic adds about 600 bytes)."""

ROS_DISTRO = "jazzy"
"""``ros_distro`` of the bags written: their message definitions are ROS 2 Jazzy's."""

RMW_DURATION_INFINITE = (9223372036, 854775807)
"""``(sec, nsec)`` of an infinite duration (no deadline, lifespan or liveliness lease) as Jazzy's ``ros2 bag record``
stores it: the graph reports Fast DDS's infinite that way. rosbag2 reads Foxy's (0x7FFFFFFF, 0xFFFFFFFF) as
infinite too, but no longer writes it."""

WRITE_FAILURE_KEY = "write_failure"
"""Key of ``metadata.yaml``'s ``custom_data`` that says why writing stopped early, in a bag closed after a
`BagWriteError` (absent in a complete recording)."""

_RESERVE_NAME = ".reserve"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = 2, 3, 4, 5, 6, 15
_NO_MESSAGE_NS = 2**63 - 1  # rosbags' (and rosbag2's) start time of a file without messages


class BagError(ValueError):
    """A bag cannot be written or read as asked: the message names the file and what is wrong."""


class BagWriteError(BagError):
    """Writing to a bag failed (disk full, I/O error): the bag holds what was written up to its last complete chunk
    and `BagWriter.close` closes it there; the message names the file, the error and what the bag holds."""


@dataclass(frozen=True)
class BagMessage:
    """One message read from a bag; unpacks as ``topic, t_ns, msgtype, message``."""

    topic: str
    t_ns: int
    msgtype: str
    message: Any

    def __iter__(self) -> Iterator[Any]:
        return iter((self.topic, self.t_ns, self.msgtype, self.message))


def offered_qos(*, depth: int, reliable: bool = True, transient_local: bool = False,
                history: Literal["keep_last", "keep_all", "unknown"] = "keep_last") -> Qos:
    """A QoS profile as rosbag2 stores it (no deadline, lifespan or lease: ROS's "infinite", `RMW_DURATION_INFINITE`).

    ``history`` "unknown" with ``depth`` 0 is what the ROS graph reports for another process's publisher (DDS
    discovery does not carry the history), and so what ``ros2 bag record`` stores for it.
    """
    infinite = QosTime(sec=RMW_DURATION_INFINITE[0], nsec=RMW_DURATION_INFINITE[1])
    histories = {"keep_last": QosHistory.KEEP_LAST, "keep_all": QosHistory.KEEP_ALL, "unknown": QosHistory.UNKNOWN}
    return Qos(
        history=histories[history],
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


def new_bag_path(directory: str | Path, name: str = "") -> Path:
    """A bag path ``directory/name`` that does not exist yet: ``name`` (default ``recording_<UTC time>``, characters
    other than letters, digits, ``.``, ``_``, ``-`` replaced by ``_``), then ``name_2``, ``name_3`` …"""
    folder = Path(directory).expanduser()
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", name) if name else (
        "recording_" + _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ"))
    for n in range(1, 10_000):
        path = folder / (stem if n == 1 else f"{stem}_{n}")
        if not path.exists():
            return path
    raise FileExistsError(f"no free bag name for {stem} in {folder}")


@dataclass(frozen=True)
class _Committed:
    """The writer's counts and times at the end of the last chunk on disk, and that chunk's end in the file."""

    counts: dict[int, int]
    min_ns: int
    max_ns: int
    chunks: int
    offset: int


class BagWriter:
    """Write a new rosbag2 bag of serialized messages; use as a context manager.

    Parameters
    ----------
    path : str or Path
        The bag directory to create; it must not exist.
    storage : {"mcap", "sqlite3"}
        Storage plugin; MCAP is Jazzy's default.
    chunk_size : int
        MCAP: a chunk is written (and flushed) once its message records exceed this many bytes, which bounds what a
        crash of the recorder loses. sqlite3: the messages are committed once they exceed this many bytes (what a
        failing disk loses).
    start_ns : int
        Start time of the recording, ns since the epoch: ``metadata.yaml``'s ``starting_time`` when no message is
        written (otherwise the first message's time, as rosbag2 does).
    reserve : int
        Bytes kept free on the disk for the summary and ``metadata.yaml`` (see the module docstring).

    Leaving the ``with`` block normally writes the summary and ``metadata.yaml``: a complete bag. On an exception
    other than `BagWriteError` no summary is written: an MCAP bag keeps its finished chunks (readable with
    ``salvage=True``), a sqlite3 bag rolls back to its last commit. After a `BagWriteError` the bag is closed at
    its last complete chunk or commit (module docstring).
    """

    def __init__(self, path: str | Path, *, storage: Literal["mcap", "sqlite3"] = "mcap",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, start_ns: int = 0, reserve: int = RESERVE_SIZE) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists already; a bag is always written to a new path")
        plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise BagError(f"storage {storage!r} is not supported; expected 'mcap' or 'sqlite3'")
        if chunk_size <= 0:
            raise BagError(f"chunk_size must be a positive number of bytes, got {chunk_size}")
        if not 0 <= start_ns < _NO_MESSAGE_NS or reserve < 0:
            raise BagError(f"start_ns must be in [0, 2**63 - 1) ns and reserve >= 0 bytes, got {start_ns}, {reserve}")
        self.storage = storage
        self.chunk_size = chunk_size
        self.start_ns = start_ns
        self.reserve = reserve
        self.failure: str | None = None
        """Why writing stopped (the `BagWriteError` raised), None while it goes well."""
        self._writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        self._connections: dict[str, Connection] = {}
        self._open = False
        self._committed: _Committed | None = None
        self._uncommitted = 0

    def open(self) -> None:
        """Create the bag directory, its storage file and the reserve."""
        try:
            self._writer.open()
        except WriterError as err:
            raise FileExistsError(f"{self.path} exists already; a bag is always written to a new path") from err
        self._open = True
        if self.reserve:
            try:
                (self.path / _RESERVE_NAME).write_bytes(bytes(self.reserve))
            except OSError as err:
                self._writer.abort()
                self._open = False
                raise BagWriteError(f"{self.path}: no room for the bag's summary, {self.reserve} bytes "
                                    f"({_reason(err)})") from err
        self._commit()

    def close(self) -> None:
        """Write the remaining chunk (unless writing failed), the summary and ``metadata.yaml``.

        The reserve is freed first, for the remaining chunk and the summary. When the remaining chunk, or then the
        summary, does not fit, the bag returns to its last complete chunk (cutting the file back frees at least the
        reserve again) and is closed there.

        Raises
        ------
        BagWriteError
            The remaining chunk could not be written: the bag is closed at its last complete chunk, as after a
            failed `write`. Or the summary or ``metadata.yaml`` cannot be written either: an MCAP bag's finished
            chunks stay readable with ``salvage=True``.
        """
        if not self._open:
            return
        self._free_reserve(keep=min(self.reserve, METADATA_RESERVE))
        before = self._committed
        lost: BagWriteError | None = None
        if self.failure is None:
            try:
                self._flush(force=True)
            except (OSError, sqlite3.Error) as err:
                lost = self._fail(err)
        if not self._open:  # could not even return to the last complete chunk
            assert lost is not None
            raise lost
        self._open = False
        try:
            self._close_storage()
        except (OSError, sqlite3.Error) as err:
            if self._writer.storage is None:  # the storage file is closed, complete: metadata.yaml did not fit
                raise BagWriteError(f"{self.path}: cannot write metadata.yaml ({_reason(err)}); the storage file "
                                    f"{_describe(self.path)} is complete") from err
            if lost is None and self.storage == "mcap" and before is not None and before != self._committed:
                # The remaining chunk fitted but then the summary did not: close without that chunk.
                self._committed = before
                lost = self._fail(err)
                if self._writer.storage is None:  # could not return to the last complete chunk either
                    raise lost from err
                try:
                    self._close_storage()
                except (OSError, sqlite3.Error) as again:
                    raise self._not_closed(again) from again
            else:
                raise self._not_closed(err) from err
        if lost is not None:
            raise lost

    def _close_storage(self) -> None:
        """rosbags' close, with Jazzy's ``ros_distro`` and the start time of an empty bag (module docstring)."""
        writer: Any = self._writer  # rosbags' storage writers are internal to rosbags 0.11 (pinned): untyped here
        if not sum(writer.counts.values()):
            writer.min_timestamp = self.start_ns  # an empty bag starts when its recording started
            if self.storage == "mcap":
                writer.storage.message_start_time = self.start_ns
        storage_close = writer.storage.close

        def close_with_jazzy_metadata(version: int, metadata: str) -> None:
            if self.storage == "sqlite3":
                writer.storage.cursor.execute("UPDATE schema SET ros_distro = ?", (ROS_DISTRO,))
            try:
                storage_close(version, _jazzy_metadata(metadata))
            finally:
                writer.storage.close = storage_close
            self._free_reserve()  # the rest of the reserve, for metadata.yaml

        writer.storage.close = close_with_jazzy_metadata
        self._writer.close()
        meta = self.path / "metadata.yaml"
        info = _YAML.load(meta.read_text())
        text = StringIO()
        _YAML.dump({"rosbag2_bagfile_information": _as_jazzy(info["rosbag2_bagfile_information"])}, text)
        tmp = meta.with_suffix(".yaml.tmp")
        tmp.write_text(text.getvalue(), "utf8")
        tmp.replace(meta)

    def _not_closed(self, err: BaseException) -> BagWriteError:
        with contextlib.suppress(Exception):
            self._writer.abort()
        left = ("its finished chunks can be read with salvage=True" if self.storage == "mcap"
                else "its database holds what was committed, without metadata.yaml")
        return BagWriteError(f"{_describe(self.path)}: cannot close the bag ({_reason(err)}); {left}")

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None or issubclass(exc_type, BagWriteError):
            self.close()
        else:
            self._open = False
            self._free_reserve()
            self._writer.abort()

    def add_topic(self, topic: str, msgtype: str, *, qos_profiles: Sequence[Qos] = ()) -> None:
        """Register ``topic`` of ``msgtype`` (e.g. ``"sensor_msgs/msg/JointState"``) with its offered QoS."""
        self._check_writable()
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic!r} was added already")
        if msgtype not in JAZZY.fielddefs:
            raise BagError(f"{self.path}: message type {msgtype!r} of {topic!r} is not a ROS 2 Jazzy type")
        try:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=JAZZY, offered_qos_profiles=list(qos_profiles))
            if self.storage == "sqlite3":  # the topic's row, so that a rollback never loses it
                storage: Any = self._writer.storage
                storage.conn.commit()
                self._commit()
        except (OSError, sqlite3.Error) as err:  # sqlite3 writes at once; MCAP keeps the record for the next chunk
            self.failure = f"{_describe(self.path)}: cannot add topic {topic!r} to the bag ({_reason(err)})"
            raise BagWriteError(self.failure) from err

    def write(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Append the serialized CDR message ``data`` received on ``topic`` at time ``t_ns`` (ns since epoch).

        Raises
        ------
        BagWriteError
            Writing to the disk failed; the bag is back at its last complete chunk (see the module docstring), and
            every later write raises the same error.
        """
        self._check_writable()
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"{self.path}: topic {topic!r} was not added; call add_topic first")
        try:
            self._writer.write(connection, t_ns, data)
            self._uncommitted += len(data)
            self._flush(force=False)
        except (OSError, sqlite3.Error) as err:
            raise self._fail(err) from err

    def _flush(self, *, force: bool) -> None:
        """Write the chunk in progress (MCAP) or commit (sqlite3) once it holds ``chunk_size`` bytes of messages, or
        whatever it holds with ``force``."""
        # rosbags closes a chunk only at 1 MiB; closing it here makes the size configurable, and flushing the
        # finished chunk to the OS is what bounds the loss on a crash to the chunk in progress. The storage
        # writers' attributes are internal to rosbags 0.11 (pinned), hence untyped here.
        storage: Any = self._writer.storage
        if self.storage == "mcap":
            if storage.chunk.bio.tell() >= (1 if force else self.chunk_size):
                storage.close_chunk()
                storage.bio.flush()
                self._commit()
        elif self._uncommitted >= (1 if force else self.chunk_size):
            storage.conn.commit()
            self._commit()

    def _fail(self, err: BaseException) -> BagWriteError:
        """After a failed write: back to the last complete chunk or commit, the reason recorded; the error to raise."""
        try:
            self._roll_back()
        except (OSError, sqlite3.Error) as again:
            self._open = False
            with contextlib.suppress(Exception):
                self._writer.abort()
            self.failure = (f"{_describe(self.path)}: cannot write to the bag ({_reason(err)}), nor return to its "
                            f"last chunk ({_reason(again)}); read what it holds with salvage=True")
            return BagWriteError(self.failure)
        self.failure = (f"{_describe(self.path)}: cannot write to the bag ({_reason(err)}); it holds the "
                        f"{self.message_count} messages of its complete "
                        + ("chunks" if self.storage == "mcap" else "commits"))
        self._writer.set_custom_data(WRITE_FAILURE_KEY, self.failure)
        return BagWriteError(self.failure)

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` in ``metadata.yaml``'s ``custom_data`` (rosbag2's map of strings, `custom_data`)."""
        self._writer.set_custom_data(key, value)

    @property
    def message_count(self) -> int:
        """Messages in the bag so far (after a `BagWriteError`: those of its complete chunks)."""
        counts: dict[int, int] = self._writer.counts
        return sum(counts.values())

    def _check_writable(self) -> None:
        if self.failure is not None:
            raise BagWriteError(self.failure)
        if not self._open:
            raise BagError(f"{self.path}: the bag is not open; use BagWriter as a context manager")

    def _commit(self) -> None:
        """Remember the writer's state at the last complete chunk (MCAP) or commit (sqlite3): a failed write returns
        there."""
        writer: Any = self._writer
        mcap = self.storage == "mcap"
        self._committed = _Committed(dict(writer.counts), writer.min_timestamp, writer.max_timestamp,
                                     len(writer.storage.chunks) if mcap else 0,
                                     writer.storage.bio.tell() if mcap else 0)
        self._uncommitted = 0

    def _roll_back(self) -> None:
        """Forget every message after the last complete chunk or commit: in the counts, the times and the file."""
        writer: Any = self._writer
        saved, storage = self._committed, writer.storage
        if saved is None or storage is None:
            return
        writer.counts.update({cid: saved.counts.get(cid, 0) for cid in writer.counts})
        writer.min_timestamp, writer.max_timestamp = saved.min_ns, saved.max_ns
        self._free_reserve()
        if self.storage == "sqlite3":
            storage.conn.rollback()
            return
        storage.channel_stats.update({cid: saved.counts.get(cid, 0) for cid in storage.channel_stats})
        storage.message_start_time, storage.message_end_time = saved.min_ns, saved.max_ns
        del storage.chunks[saved.chunks:]
        storage.chunk = PendingChunk(_NO_MESSAGE_NS, 0, BytesIO(), defaultdict(list))
        # The buffered file may hold part of the failed chunk: drop it and cut the file back to the last chunk.
        with contextlib.suppress(OSError):
            storage.bio.close()
        storage.bio = storage.path.open("r+b")
        storage.bio.truncate(saved.offset)
        storage.bio.seek(saved.offset)

    def _free_reserve(self, keep: int = 0) -> None:
        """Give the reserve's room back to the disk, all of it or all but ``keep`` bytes."""
        with contextlib.suppress(FileNotFoundError):
            if keep:
                os.truncate(self.path / _RESERVE_NAME, keep)
            else:
                (self.path / _RESERVE_NAME).unlink()


_YAML = YAML(typ="safe")
_YAML.default_flow_style = False
_YAML.representer.sort_base_mapping_type_on_output = False  # in Jazzy's order (`_as_jazzy`), not sorted
_YAML.width = 4096  # a type hash on the line of its key, as Jazzy writes it

# The order of the fields of metadata.yaml as Jazzy's rosbag2 writes them (its YAML encoding of the bag metadata):
# of the bag, of a topic, of a QoS profile, of a file.
_BAG_FIELDS = ("version", "storage_identifier", "duration", "starting_time", "message_count",
               "topics_with_message_count", "compression_format", "compression_mode", "relative_file_paths", "files",
               "custom_data", "ros_distro")
_TOPIC_FIELDS = ("name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash")
_QOS_FIELDS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
               "liveliness_lease_duration", "avoid_ros_namespace_conventions")
_FILE_FIELDS = ("path", "starting_time", "duration", "message_count")
_TIME_FIELDS = ("sec", "nsec")


def _ordered(mapping: dict[str, Any], order: tuple[str, ...]) -> dict[str, Any]:
    """``mapping`` with the keys of ``order`` first, in that order."""
    return {**{k: mapping[k] for k in order if k in mapping}, **{k: v for k, v in mapping.items() if k not in order}}


def _as_jazzy(info: dict[str, Any]) -> dict[str, Any]:
    """rosbags' bag information (``metadata.yaml`` without its top-level key) as Jazzy writes it: ``ros_distro``
    ``jazzy`` where rosbags writes ``rosbags``, and the fields in Jazzy's order."""
    def qos(profile: dict[str, Any]) -> dict[str, Any]:
        return _ordered({k: _ordered(v, _TIME_FIELDS) if isinstance(v, dict) else v for k, v in profile.items()},
                        _QOS_FIELDS)

    topics = [{"topic_metadata": {**_ordered(t["topic_metadata"], _TOPIC_FIELDS), "offered_qos_profiles": [
        qos(q) for q in t["topic_metadata"]["offered_qos_profiles"]]}, "message_count": t["message_count"]}
              for t in info["topics_with_message_count"]]
    return _ordered({**info, "ros_distro": ROS_DISTRO, "topics_with_message_count": topics,
                     "files": [_ordered(f, _FILE_FIELDS) for f in info["files"]]}, _BAG_FIELDS)


def _jazzy_metadata(text: str) -> str:
    """The bag information YAML that rosbags stores in the storage file, as Jazzy writes it (`_as_jazzy`)."""
    out = StringIO()
    _YAML.dump(_as_jazzy(_YAML.load(text)), out)
    return out.getvalue().strip()


def read_messages(path: str | Path, topics: Iterable[str] | None = None, *,
                  salvage: bool = False, serialized: bool = False) -> Iterator[BagMessage]:
    """Decode the messages of a rosbag2 bag in time order.

    Parameters
    ----------
    path : str or Path
        The bag directory.
    topics : iterable of str, optional
        Only these topics; all when None.
    salvage : bool
        Scan the MCAP files record by record instead of using their index, for bags whose recorder was killed or
        whose file was cut short; yields in file order what is complete (see the module docstring) and then stops.
    serialized : bool
        Yield each message's CDR bytes as recorded instead of decoding it (a player publishes them as they are).

    Yields
    ------
    BagMessage
        ``(topic, t_ns, msgtype, message)``, with ``t_ns`` the receive time in ns and ``message`` a rosbags
        message object of the Jazzy type (``bytes`` with ``serialized``).

    Raises
    ------
    BagError
        The bag directory is missing (on the call), or the bag is truncated or corrupt (while iterating); the
        message says which file and what is wrong.
    """
    path = Path(path)
    wanted = None if topics is None else set(topics)
    if not path.is_dir():
        raise BagError(f"{path}: no such bag directory")
    return _salvage(path, wanted, serialized) if salvage else _read(path, wanted, serialized)


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag as its recorder stored it.

    Attributes
    ----------
    topic : str
    msgtype : str
        ROS type name, e.g. ``"sensor_msgs/msg/JointState"``.
    qos_profiles : tuple of rosbags Qos
        The QoS its publishers offered when it was recorded (empty when not stored).
    message_count : int
        Messages recorded on it.
    """

    topic: str
    msgtype: str
    qos_profiles: tuple[Qos, ...]
    message_count: int


def bag_topics(path: str | Path) -> list[BagTopic]:
    """The topics of a complete (closed) bag, from its index and ``metadata.yaml``, without reading messages.

    Raises
    ------
    BagError
        The bag is missing, was not closed (no ``metadata.yaml``), or its index is truncated or corrupt.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: no such bag directory")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: has no metadata.yaml, so the recorder did not close it; "
                       "read what was saved with salvage=True")
    _check_files(path)
    try:
        with AnyReader([path], default_typestore=JAZZY) as reader:
            return [BagTopic(c.topic, c.msgtype, tuple(getattr(c.ext, "offered_qos_profiles", ())), c.msgcount)
                    for c in reader.connections]
    except Exception as err:  # whatever rosbags raises on a damaged file (module docstring)
        raise _damaged(_describe(path), err) from err


def custom_data(path: str | Path) -> dict[str, Any]:
    """``metadata.yaml``'s ``custom_data``: what the bag's writer stated about it; empty when it states nothing or
    has no readable ``metadata.yaml`` (which reading the bag reports)."""
    try:
        text = read_text_bounded(Path(path) / "metadata.yaml", MAX_BAG_METADATA_BYTES, "bag's metadata.yaml")
        info = _YAML.load(text)["rosbag2_bagfile_information"]
        data = info.get("custom_data") or {}
    except Exception:  # unreadable, not YAML, not a mapping: no statement about the recording
        return {}
    return dict(data) if isinstance(data, dict) else {}


def write_failure(path: str | Path) -> str | None:
    """Why writing the bag stopped early, as its writer recorded in ``metadata.yaml`` (`WRITE_FAILURE_KEY`), or None:
    a complete recording, or no readable ``metadata.yaml``."""
    reason = custom_data(path).get(WRITE_FAILURE_KEY)
    return reason if isinstance(reason, str) else None


def _read(path: Path, wanted: set[str] | None, serialized: bool) -> Iterator[BagMessage]:
    where = _describe(path)
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: has no metadata.yaml, so the recorder did not close it; "
                       "read what was saved with salvage=True")
    _check_files(path)
    try:
        with AnyReader([path], default_typestore=JAZZY) as reader:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not connections:
                return
            count = 0
            for connection, t_ns, data in reader.messages(connections=connections):
                count += 1
                yield BagMessage(connection.topic, t_ns, connection.msgtype,
                                 bytes(data) if serialized else reader.deserialize(data, connection.msgtype))
            listed = sum(c.msgcount for c in connections)
    except Exception as err:  # whatever rosbags raises on a damaged file (module docstring)
        raise _damaged(where, err) from err
    # An index or summary that was overwritten can read as "no messages"; metadata.yaml is the independent count.
    if count != listed:
        raise BagError(f"{where}: holds {count} messages on the topics read but metadata.yaml lists {listed}; "
                       "the bag is truncated or corrupt")


def _check_files(path: Path) -> None:
    """BagError unless the bag's files are regular files of bounded size (`flexgantry_ros.core.files`): rosbags
    opens them itself, and would wait for a FIFO's writer or read a link to a device."""
    try:
        check_regular_file(path / "metadata.yaml", MAX_BAG_METADATA_BYTES, "bag's metadata.yaml")
        for file in sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3")):
            check_regular_file(file, MAX_BAG_FILE_BYTES, "bag file")
    except FileRefusedError as err:
        raise BagError(str(err)) from None
    except OSError as err:  # a broken link
        raise _damaged(str(path), err) from err


def _describe(path: Path) -> str:
    """The bag's storage file when there is one, else the directory, for error messages."""
    files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    return str(files[0]) if len(files) == 1 else str(path)


def _reason(err: BaseException) -> str:
    text = " ".join(str(err).split())  # one line, whatever the reader put in its message
    if len(text) > 200:
        text = text[:200] + " …"
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _damaged(where: str, err: Exception) -> BagError:
    """The `BagError` for what a reader raised on the bag ``where``."""
    if isinstance(err, BagError):
        return err
    if isinstance(err, OSError) and not isinstance(err, FileNotFoundError):
        return BagError(f"{where}: cannot be read ({_reason(err)})")
    return BagError(f"{where}: cannot be read, the bag is truncated or corrupt ({_reason(err)})")


def _salvage(path: Path, wanted: set[str] | None, serialized: bool) -> Iterator[BagMessage]:
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: salvage reads MCAP files and there is no *.mcap file in the bag")
    for file in files:
        yield from _salvage_file(file, wanted, serialized)


def _salvage_file(file: Path, wanted: set[str] | None, serialized: bool) -> Iterator[BagMessage]:
    try:
        data = read_bytes_bounded(file, MAX_SALVAGED_BAG_FILE_BYTES, "bag file")
    except OSError as err:
        raise _damaged(str(file), err) from err
    if not data.startswith(_MCAP_MAGIC):
        raise BagError(f"{file}: not an MCAP file (the magic bytes are missing)")
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[str, str]] = {}
    types: dict[str, Any] = {}
    store: Typestore | None = None
    for op, record in _records(data, len(_MCAP_MAGIC)):
        if op in (_OP_FOOTER, _OP_DATA_END):
            return
        if op != _OP_CHUNK:
            inner = [(op, record)]
        else:
            try:
                _, _, size, crc = struct.unpack_from("<QQQI", record)
                (n,) = struct.unpack_from("<I", record, 28)
                compression = record[32:32 + n].decode()
                (length,) = struct.unpack_from("<Q", record, 32 + n)
                body = decompress(record[40 + n:40 + n + length], compression, size, crc)
            except Exception:  # whatever the decompressor raises: the chunk is damaged
                return  # a damaged chunk ends what can be trusted
            inner = list(_records(body, 0))
        for iop, irec in inner:
            try:
                if iop == _OP_SCHEMA:
                    sid, name, encoding, text = _parse_schema(irec)
                    schemas[sid] = (name, encoding, text)
                    if encoding == "ros2msg":
                        types.update(get_types_from_msg(text, name))
                        store = None
                elif iop == _OP_CHANNEL:
                    cid, sid, topic = _parse_channel(irec)
                    channels[cid] = (topic, schemas[sid][0] if sid in schemas else "")
                elif iop == _OP_MESSAGE:
                    cid, t_ns = struct.unpack_from("<H4xQ", irec)
            except Exception:  # a record or message definition that does not parse
                return  # an invalid record ends what can be trusted
            if iop == _OP_MESSAGE:
                topic, msgtype = channels.get(cid, ("", ""))
                if not msgtype or (wanted is not None and topic not in wanted):
                    continue
                if serialized:
                    yield BagMessage(topic, t_ns, msgtype, bytes(irec[22:]))
                    continue
                try:
                    if store is None:
                        store = _typestore(types)
                    message = store.deserialize_cdr(irec[22:], msgtype)
                except Exception as err:  # whatever rosbags raises on a damaged definition or message
                    raise BagError(f"{file}: message on {topic!r} at t = {t_ns} ns does not decode as {msgtype} "
                                   f"({_reason(err)})") from err
                yield BagMessage(topic, t_ns, msgtype, message)


def _typestore(types: dict[str, Any]) -> Typestore:
    """A typestore with the definitions stored in a bag: Jazzy's own when they are Jazzy's (building one costs
    about 0.1 s), else Jazzy's types with the bag's in their place."""
    if all(JAZZY.fielddefs.get(name) == definition for name, definition in types.items()):
        return JAZZY
    store = get_typestore(Stores.EMPTY)
    store.register({**JAZZY.fielddefs, **types})
    return store


def _records(data: bytes, offset: int) -> Iterator[tuple[int, bytes]]:
    """The complete ``(opcode, content)`` records of an MCAP byte stream from ``offset``, up to the first cut one."""
    while offset + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, offset)
        if offset + 9 + length > len(data):
            return
        yield op, data[offset + 9:offset + 9 + length]
        offset += 9 + length


def _string(record: bytes, offset: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", record, offset)
    return record[offset + 4:offset + 4 + n].decode(), offset + 4 + n


def _parse_schema(record: bytes) -> tuple[int, str, str, str]:
    (sid,) = struct.unpack_from("<H", record)
    name, offset = _string(record, 2)
    encoding, offset = _string(record, offset)
    text, _ = _string(record, offset)
    return sid, name, encoding, text


def _parse_channel(record: bytes) -> tuple[int, int, str]:
    cid, sid = struct.unpack_from("<HH", record)
    topic, _ = _string(record, 4)
    return cid, sid, topic


def serialize(message: Any) -> bytes:
    """CDR bytes of a rosbags message object, as a publisher would send them."""
    return bytes(JAZZY.serialize_cdr(message, message.__msgtype__))


def _header(t_ns: int, frame_id: str) -> Any:
    time = JAZZY.types["builtin_interfaces/msg/Time"]
    header = JAZZY.types["std_msgs/msg/Header"]
    return header(stamp=time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000), frame_id=frame_id)


def joint_state(t_ns: int, names: Sequence[str], position: ArrayLike, velocity: ArrayLike = (),
                effort: ArrayLike = ()) -> Any:
    """``sensor_msgs/msg/JointState`` stamped ``t_ns`` (ns): positions in m or rad, velocities per s, efforts N or N m.

    Each array is empty or of shape ``(len(names),)``.
    """
    return JAZZY.types["sensor_msgs/msg/JointState"](
        header=_header(t_ns, ""), name=list(names),
        position=np.asarray(position, dtype=np.float64).reshape(-1),
        velocity=np.asarray(velocity, dtype=np.float64).reshape(-1),
        effort=np.asarray(effort, dtype=np.float64).reshape(-1))


def vector3_stamped(t_ns: int, frame_id: str, vector: ArrayLike) -> Any:
    """``geometry_msgs/msg/Vector3Stamped`` stamped ``t_ns`` (ns); ``vector`` of shape ``(3,)``."""
    x, y, z = (float(v) for v in np.asarray(vector, dtype=np.float64).reshape(3))
    return JAZZY.types["geometry_msgs/msg/Vector3Stamped"](
        header=_header(t_ns, frame_id), vector=JAZZY.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z))


def diagnostic_array(t_ns: int, statuses: Sequence[tuple[int, str, str, str, dict[str, str]]]) -> Any:
    """``diagnostic_msgs/msg/DiagnosticArray`` stamped ``t_ns`` (ns).

    ``statuses`` holds ``(level, name, message, hardware_id, values)``, ``level`` 0 OK, 1 WARN, 2 ERROR, 3 STALE.
    """
    status = JAZZY.types["diagnostic_msgs/msg/DiagnosticStatus"]
    key_value = JAZZY.types["diagnostic_msgs/msg/KeyValue"]
    return JAZZY.types["diagnostic_msgs/msg/DiagnosticArray"](
        header=_header(t_ns, ""),
        status=[status(level=level, name=name, message=message, hardware_id=hardware_id,
                       values=[key_value(key=k, value=v) for k, v in values.items()])
                for level, name, message, hardware_id, values in statuses])
