"""A laser interferometer's own export (CSV) read, and merged into a bag of the axes on the axes' clock.

On the real machine the laser is read by its own PC. `read_laser_csv` reads its time-stamped export, one reading a
line, with the columns, delimiter, decimal mark, header lines, time format and yaw unit of `LaserCsvFormat`; any
line that does not parse raises one `LaserExportError` naming the file, the line number and the problem.
`axes_record` reads the Y drives' encoders from a bag of the axes (``/y1/joint_states``, ``/y2/joint_states``),
`flexgantry_ros.core.calibration.clock_offset.estimate_clock_offset` estimates the offset between the two clocks, and
`merge_laser_into_bag` writes a new bag: every message of the axes' bag as it was, plus the readings on
``/laser_interferometer/yaw`` (geometry_msgs/Vector3Stamped, yaw in ``vector.z``, x and y NaN, as the
laser_interferometer node publishes them), stamped and received at laser stamp + offset. Its ``metadata.yaml``
states how far the readings' stamps may lie from their instants (``custom_data``, `STAMP_UNCERTAINTY_KEY`: the
laser PC's jitter, `flexgantry_ros.core.calibration.clock_offset.estimate_stamp_uncertainty`), which the offline
calibration takes for its ``yaw_stamp_uncertainty`` (`stated_stamp_uncertainty`). Before that,
`yaw_unit_problem` checks that the yaw and the x_rel it is paired with imply a d_G a machine of the design can have
(`flexgantry_ros.core.calibration.plausibility`), so that a yaw read in the wrong unit is refused with the unit
that fits.
"""

from __future__ import annotations

import csv
import datetime as _dt
import heapq
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.calibration.clock_offset import AUTO_SWEEP_RATIO, AxesRecord
from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.plausibility import pivot_distance_problem
from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.files import MAX_LASER_EXPORT_BYTES, read_text_bounded
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, Y_AXES, YAW_TOPIC
from flexgantry_ros.core.io.bags import (
    BagError,
    BagWriter,
    bag_topics,
    custom_data,
    offered_qos,
    read_messages,
    serialize,
    vector3_stamped,
)
from flexgantry_ros.core.timeseries import ADDED, CONFLICT, NS_PER_S, StampedSeries, stamp_to_ns

#: Time formats of the export's time column, with the ns per unit of the plain numbers.
TIME_FORMATS = {"s": NS_PER_S, "ms": 1_000_000, "us": 1_000, "ns": 1, "iso": 0}
#: Yaw units of the export's yaw column, in rad per unit (mm/m and µm/m: the slope, as laser software shows it).
YAW_UNITS = {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "µrad": 1e-6, "arcsec": math.pi / 648_000, "deg": math.pi / 180,
             "mm/m": 1e-3, "um/m": 1e-6, "µm/m": 1e-6}
#: frame_id of the imported readings (the laser_interferometer node's default).
LASER_FRAME_ID = "laser"
#: Key of the merged bag's ``custom_data`` stating the readings' stamp uncertainty, s: the calibration's parameter.
STAMP_UNCERTAINTY_KEY = "yaw_stamp_uncertainty"

_EPOCH = _dt.datetime(1970, 1, 1, tzinfo=_dt.timezone.utc)
_FRACTION = re.compile(r"(?<=\d\d:\d\d:\d\d)[.,](\d+)")


class LaserExportError(ConfigurationError):
    """A laser export cannot be read as asked: the message names the file, the line and the problem."""


@dataclass(frozen=True)
class LaserCsvFormat:
    """How a laser export is laid out.

    Attributes
    ----------
    time_column, yaw_column : str
        The column of the time stamps and of the yaw: a 1-based column number, or a name from the last header line.
    delimiter : str
        The field separator, one character (``","``, ``";"``, ``"\\t"`` …).
    decimal : str
        The decimal mark of the numbers, ``"."`` or ``","`` (then the delimiter must not be ``","``).
    header_rows : int
        Lines before the first reading (>= 0); with columns given by name the last of them holds the names.
    time_format : str
        A key of `TIME_FORMATS`: a number of s, ms, µs or ns (since any origin: the offset absorbs it), or an
        ISO-8601 date and time (``2026-12-19T18:44:38.125``, a naive one taken as UTC).
    yaw_unit : str
        A key of `YAW_UNITS`.
    """

    time_column: str = "1"
    yaw_column: str = "2"
    delimiter: str = ","
    decimal: str = "."
    header_rows: int = 1
    time_format: str = "s"
    yaw_unit: str = "rad"

    def __post_init__(self) -> None:
        require(len(self.delimiter) == 1 and self.delimiter not in "\r\n\"", "delimiter", self.delimiter,
                "one character")
        require(self.decimal in (".", ","), "decimal", self.decimal, "'.' or ','")
        if self.decimal == self.delimiter:
            raise ConfigurationError(f"decimal = delimiter = {self.decimal!r}: the two must differ")
        require(self.header_rows >= 0, "header_rows", self.header_rows, ">= 0")
        require(self.time_format in TIME_FORMATS, "time_format", self.time_format,
                f"one of {', '.join(TIME_FORMATS)}")
        require(self.yaw_unit in YAW_UNITS, "yaw_unit", self.yaw_unit, f"one of {', '.join(YAW_UNITS)}")
        for name in ("time_column", "yaw_column"):
            value = getattr(self, name)
            require(bool(value.strip()) and not (value.strip().isdecimal() and int(value) < 1), name, value,
                    "a column number >= 1 or a name")
            if not value.strip().isdecimal() and self.header_rows == 0:
                raise ConfigurationError(f"{name} = {value!r} is a name, but header_rows = 0: no line holds names")


@dataclass(frozen=True)
class LaserExport:
    """The readings of a laser export.

    Attributes
    ----------
    path : str
    stamps_ns : ndarray of int64, shape (n,)
        Stamps on the laser PC's clock, ns, increasing.
    yaw : ndarray, shape (n,)
        The yaw, rad.
    """

    path: str
    stamps_ns: NDArray[np.int64]
    yaw: NDArray[np.float64]


def _number(text: str, decimal: str) -> Decimal:
    value = Decimal(text.strip().replace(decimal, ".") if decimal == "," else text.strip())
    if not value.is_finite():
        raise InvalidOperation
    return value


def _iso_ns(text: str) -> int:
    """An ISO-8601 date and time as ns since the epoch, to the ns given (naive: UTC)."""
    text = text.strip()
    fraction = _FRACTION.search(text)
    digits = fraction.group(1) if fraction else ""
    whole = _dt.datetime.fromisoformat(_FRACTION.sub("", text, count=1) if fraction else text)
    if whole.tzinfo is None:
        whole = whole.replace(tzinfo=_dt.timezone.utc)
    delta = whole - _EPOCH
    ns = (delta.days * 86_400 + delta.seconds) * NS_PER_S + delta.microseconds * 1_000
    return ns + (int(digits[:9].ljust(9, "0")) if digits else 0)


def _column(spec: str, names: list[str] | None, what: str, where: str) -> int:
    spec = spec.strip()
    if spec.isdecimal():
        return int(spec) - 1
    assert names is not None  # LaserCsvFormat: a name needs a header line
    stripped = [n.strip() for n in names]
    if spec not in stripped:
        raise LaserExportError(f"{where}: no column named {spec!r} for the {what}; the header names "
                               f"{', '.join(repr(n) for n in stripped)}")
    return stripped.index(spec)


def read_laser_csv(path: str | Path, fmt: LaserCsvFormat = LaserCsvFormat()) -> LaserExport:
    """Read a laser export (module docstring).

    Blank lines are skipped; every other line after the ``header_rows`` must hold a time and a yaw, the times
    strictly increasing.

    Raises
    ------
    LaserExportError
        The file cannot be read, or a line does not parse: the message names the file and the line (1-based).
    """
    path = Path(path)
    try:
        text = read_text_bounded(path, MAX_LASER_EXPORT_BYTES, "laser export", "utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise LaserExportError(f"{path}: cannot be read as a UTF-8 text file ({err})") from err
    rows = csv.reader(text.splitlines(), delimiter=fmt.delimiter, strict=True)
    names: list[str] | None = None
    stamps: list[int] = []
    yaw: list[float] = []
    time_col = yaw_col = -1
    scale = TIME_FORMATS[fmt.time_format]
    unit = YAW_UNITS[fmt.yaw_unit]
    try:
        for line, row in enumerate(rows, start=1):
            where = f"{path}:{line}"
            if line <= fmt.header_rows:
                names = row
                if line == fmt.header_rows:
                    time_col = _column(fmt.time_column, names, "time", where)
                    yaw_col = _column(fmt.yaw_column, names, "yaw", where)
                continue
            if time_col < 0:
                time_col = _column(fmt.time_column, None, "time", where)
                yaw_col = _column(fmt.yaw_column, None, "yaw", where)
            if not any(field.strip() for field in row):
                continue
            need = max(time_col, yaw_col) + 1
            if len(row) < need:
                raise LaserExportError(f"{where}: {len(row)} field(s) separated by {fmt.delimiter!r}, the time and "
                                       f"yaw columns need {need}")
            field = row[time_col]
            try:
                t_ns = _iso_ns(field) if scale == 0 else int((_number(field, fmt.decimal) * scale).to_integral_value())
            except (InvalidOperation, ValueError, OverflowError) as err:
                kind = "an ISO-8601 date and time" if scale == 0 else f"a number of {fmt.time_format}"
                raise LaserExportError(f"{where}: the time {field.strip()!r} is not {kind}") from err
            field = row[yaw_col]
            try:
                value = float(_number(field, fmt.decimal)) * unit
            except (InvalidOperation, ValueError, OverflowError) as err:
                raise LaserExportError(f"{where}: the yaw {field.strip()!r} is not a number of "
                                       f"{fmt.yaw_unit}") from err
            if stamps and t_ns <= stamps[-1]:
                raise LaserExportError(f"{where}: the time {row[time_col].strip()!r} is not after the previous "
                                       "reading's: an export must be in time order, one reading per stamp")
            stamps.append(t_ns)
            yaw.append(value)
    except csv.Error as err:
        raise LaserExportError(f"{path}:{rows.line_num}: not CSV ({err})") from err
    if not stamps:
        raise LaserExportError(f"{path}: no readings after the {fmt.header_rows} header line(s)")
    return LaserExport(str(path), np.array(stamps, dtype=np.int64), np.array(yaw, dtype=np.float64))


def axes_record(bag: str | Path) -> AxesRecord:
    """The Y drives' encoder readings of a bag (header stamps, ns; the position of the joint named like the axis).

    The readings are those the calibration takes, by the same rule (`StampedSeries.append`, in the bag's order): a
    reading recorded twice, the same stamp and position (a writer handing its history to a reader it matched anew),
    is kept once and counted in `AxesRecord.left_out`, as is one older than the newest (late: the calibration
    refuses it too); the same stamp with another position is a conflict the offset cannot be estimated through
    (which reading is the axis's?).

    Raises
    ------
    BagError
        The bag cannot be read, holds fewer than two readings of an axis, a non-finite position, or two readings
        of an axis with one stamp and different positions.
    """
    wanted = {topic: axis for axis, topic in ENCODER_TOPICS.items()}
    series = {axis: StampedSeries(1) for axis in Y_AXES}
    dropped = 0
    for message in read_messages(bag, wanted):
        axis = wanted[message.topic]
        msg = message.message
        names = list(msg.name)
        if axis not in names or len(msg.position) <= names.index(axis):
            continue
        stamp_ns, position = stamp_to_ns(msg.header.stamp), float(msg.position[names.index(axis)])
        if not math.isfinite(position):
            raise BagError(f"{bag}: joint {axis!r} on {ENCODER_TOPICS[axis]} stamped {stamp_ns} ns reads "
                           f"{position!r} m: the clock offset needs finite encoder positions")
        outcome = series[axis].append(stamp_ns, (position,))
        if outcome == CONFLICT:
            stamps, values = series[axis].arrays()
            kept = float(values[int(np.searchsorted(stamps, stamp_ns)), 0])
            raise BagError(f"{bag}: two readings of joint {axis!r} on {ENCODER_TOPICS[axis]} stamped {stamp_ns} ns, "
                           f"at {kept!r} m and {position!r} m: one stamp, one reading expected")
        dropped += outcome != ADDED
    for axis in Y_AXES:
        if len(series[axis]) < 2:
            raise BagError(f"{bag}: {len(series[axis])} readings of joint {axis!r} on {ENCODER_TOPICS[axis]}; the "
                           "clock offset needs the encoders of both Y drives")
    (t1, x1), (t2, x2) = (series[axis].arrays() for axis in Y_AXES)
    return AxesRecord((t1.copy(), t2.copy()), (x1[:, 0].copy(), x2[:, 0].copy()), dropped)


def implied_pivot_distance(laser: LaserExport, axes: AxesRecord, offset_ns: int) -> float | None:
    """The d_G (m) a step experiment's readings imply at a clock offset (ns): 1 / the slope of the yaw over
    x_rel = x1 − x2 of the encoders, interpolated linearly at laser stamp + offset (Eq. 16-17).

    None when the readings cannot say (fewer than three in the axes' record, or a record whose x_lin range exceeds
    `AUTO_SWEEP_RATIO` times its x_rel range: a sweep, whose yaw follows x_lin, not x_rel).
    """
    (t1, t2), (x1, x2) = axes.stamps_ns, axes.positions
    at = laser.stamps_ns + np.int64(offset_ns)
    inside = (at >= max(t1[0], t2[0])) & (at <= min(t1[-1], t2[-1]))
    if np.count_nonzero(inside) < 3:
        return None
    a = np.interp(at[inside], t1, x1)
    b = np.interp(at[inside], t2, x2)
    x_rel, x_lin = a - b, 0.5 * (a + b)
    if not np.ptp(x_rel) > 0.0 or np.ptp(x_lin) > AUTO_SWEEP_RATIO * np.ptp(x_rel):
        return None
    slope = float(np.polyfit(x_rel, laser.yaw[inside], 1)[0])
    return 1.0 / slope if slope != 0.0 else math.inf


def yaw_unit_problem(laser: LaserExport, axes: AxesRecord, offset_ns: int, yaw_unit: str,
                     params: CalibrationParams) -> str | None:
    """Why the readings, read in ``yaw_unit`` (a key of `YAW_UNITS`) and paired with the axes' x_rel at
    ``offset_ns``, cannot be a step experiment of the design ``params`` describe, or None.

    The message gives the d_G implied (`implied_pivot_distance`), why it is implausible (`pivot_distance_problem`)
    and the unit, if one does, with which the export gives a plausible d_G.
    """
    implied = implied_pivot_distance(laser, axes, offset_ns)
    if implied is None:
        return None
    problem = pivot_distance_problem(implied, params) if implied > 0.0 else (
        f"identified d_G = {implied:.6g} m is not > 0 (the yaw falls as x_rel grows)")
    if problem is None:
        return None
    # The export's numbers in unit u are a yaw YAW_UNITS[u] / YAW_UNITS[yaw_unit] times the one read: d_G scales
    # by the inverse.
    fitting = [(unit, implied * YAW_UNITS[yaw_unit] / factor) for unit, factor in YAW_UNITS.items()
               if implied > 0.0 and unit != yaw_unit and pivot_distance_problem(
                   implied * YAW_UNITS[yaw_unit] / factor, params) is None]
    hint = (f"; with --yaw-unit {fitting[0][0]} it gives d_G = {fitting[0][1]:.6g} m" if fitting else "")
    return (f"{laser.path}: the yaw read in {yaw_unit} (--yaw-unit {yaw_unit}) and the axes' x_rel imply an "
            f"implausible d_G: {problem}; is --yaw-unit the export's unit{hint}?")


def merge_laser_into_bag(axes_bag: str | Path, laser: LaserExport, offset_ns: int, out: str | Path,
                         frame_id: str = LASER_FRAME_ID, stamp_uncertainty: float = 0.0) -> int:
    """Write a new bag ``out``: the messages of ``axes_bag`` as they are, plus the readings on `YAW_TOPIC`, stamped
    and received at laser stamp + ``offset_ns``, and ``stamp_uncertainty`` (s) stated in its ``custom_data``;
    returns the readings written.

    Raises
    ------
    BagError
        The axes' bag cannot be read, or already holds `YAW_TOPIC`.
    FileExistsError
        ``out`` exists.
    """
    require(math.isfinite(stamp_uncertainty) and stamp_uncertainty >= 0.0, "stamp_uncertainty", stamp_uncertainty,
            "a number of s >= 0")
    topics = bag_topics(axes_bag)
    held = sum(t.message_count for t in topics if t.topic == YAW_TOPIC)
    if held:
        raise BagError(f"{axes_bag}: already holds {held} readings on {YAW_TOPIC}; the laser export is merged into "
                       "a bag of the axes only")
    storage = "sqlite3" if sorted(Path(axes_bag).glob("*.db3")) else "mcap"
    stamps = laser.stamps_ns + np.int64(offset_ns)

    def readings() -> Iterator[tuple[int, str, bytes]]:
        for t_ns, phi in zip(stamps.tolist(), laser.yaw.tolist(), strict=True):
            yield t_ns, YAW_TOPIC, serialize(vector3_stamped(t_ns, frame_id, [math.nan, math.nan, phi]))

    recorded = ((m.t_ns, m.topic, m.message) for m in read_messages(axes_bag, serialized=True))
    with BagWriter(out, storage=storage) as writer:  # type: ignore[arg-type]
        writer.set_custom_data(STAMP_UNCERTAINTY_KEY, repr(float(stamp_uncertainty)))
        for topic in topics:
            writer.add_topic(topic.topic, topic.msgtype, qos_profiles=topic.qos_profiles)
        if not any(t.topic == YAW_TOPIC for t in topics):  # else recorded with no message: its QoS is kept
            # As the recorder stores the laser_interferometer's publisher (the graph reports no history or depth).
            writer.add_topic(YAW_TOPIC, "geometry_msgs/msg/Vector3Stamped", qos_profiles=[
                offered_qos(depth=0, reliable=True, transient_local=True, history="unknown")])
        for t_ns, name, data in heapq.merge(recorded, readings(), key=lambda m: m[0]):
            writer.write(name, t_ns, data)
    return len(stamps)


def stated_stamp_uncertainty(bag: str | Path) -> float | None:
    """The readings' stamp uncertainty (s) a merged bag states (`STAMP_UNCERTAINTY_KEY`), None when it states none.

    Raises
    ------
    BagError
        The bag states something that is not a number of s >= 0.
    """
    text = custom_data(bag).get(STAMP_UNCERTAINTY_KEY)
    if text is None:
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise BagError(f"{bag}: metadata.yaml states {STAMP_UNCERTAINTY_KEY} = {text!r}: expected a number of s >= 0, "
                       "as import_laser writes it")
    return value
