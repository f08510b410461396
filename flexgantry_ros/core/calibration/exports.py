"""The Section 5.2 correction table in the formats that motion controllers load: one module, one table model.

Every format is rendered from `flexgantry_ros.core.machine.correction.CorrectionTable` (positions ``x_lin`` and
the corrections ``y1``, ``y2`` added to the two Y drives' setpoints, m) through `export_table`. A table carries its
direction of motion (`DirectedTable`: both, positive, negative; default both, as the paper's bidirectional table of
Section 5.2); a direction-dependent correction hands a positive and a negative table.

Common rules (`ExportOptions`): units as the controller wants them, values rounded to the controller's increment
(`ExportOptions.resolution`, default 0.1 um), at most `ExportOptions.max_points` points (each format's documented
default; more is refused, never silently thinned), equidistant positions: a table on irregular targets (ISO 230-2
spacing) is resampled linearly, as the controllers interpolate linearly, onto an equidistant grid inside the
measured range, and `ExportReport.max_difference` states by how much the exported curve differs from the measured one
at the measured positions (also written in the file's comment). Every file states where it came from
(configuration, p1, UTC time, source file). Bad input (too many points, a table a machine must not get: positions
beyond the travel, corrections beyond the joints' skew limit, `flexgantry_ros.core.machine.table_check`; an
unknown or empty axis name; a label that is not one line a controller's file can hold) raises `ConfigurationError`
before any file is written; files are written with
`flexgantry_ros.core.files.write_new_text` (complete under a temporary name, then linked, never over a file).

What was checked against which documentation (Beckhoff Information System, infosys.beckhoff.com, and the SINUMERIK
840D sl / 828D function manual "K3: Compensations", section "Interpolatory compensation"), and what is assumed:

- ``twincat-nc``, ``twincat-nc-csv``: Tc2_MC2 ``MC_TableBasedPositionCompensation`` (inputs ``pTable : POINTER TO
  ST_PositionCompensationTableElement``, ``TableSize``, ``TableParameter : ST_PositionCompensationTableParameter``;
  "an equidistant, monotonically increasing table"). ``ST_PositionCompensationTableParameter`` = ``MinPosition``,
  ``MaxPosition`` : LREAL, ``NoOfTableElements`` : UDINT, ``Direction`` : ``E_WorkDirection`` (default
  ``WorkDirectionBoth``), ``Modulo`` : BOOL; ``E_WorkDirection``: ``WorkDirectionNone`` 0, ``WorkDirectionBoth`` 1,
  ``WorkDirectionPositive`` 2, ``WorkDirectionNegative`` 3. Found in the documentation. The element's fields
  ``Position``, ``Compensation`` (LREAL, axis unit) are as the issue states; the element's own page was not found.
  Assumed: the compensation is added to the axis position of the drive (the sign of this project's table), the
  table is indexed by the drive's own position (equal to ``x_lin`` within the correction, micrometres), no point
  limit is documented (default `MAX_POINTS` ``twincat-nc`` = 10000). The CSV layout (``Position,Compensation``
  with ``#`` comment lines) is this project's, for a PLC file reader; it is not a Beckhoff format.
- ``sinumerik-cec``: ``%_N_NC_CEC_INI`` / ``CHANDATA(1)`` / ``$AN_CEC[t,N]`` / ``$AN_CEC_INPUT_AXIS[t]=(AXn)`` /
  ``$AN_CEC_OUTPUT_AXIS[t]`` / ``$AN_CEC_STEP[t]`` / ``$AN_CEC_MIN[t]`` / ``$AN_CEC_MAX[t]`` /
  ``$AN_CEC_DIRECTION[t]`` (0 both, 1 positive, -1 negative) / ``$AN_CEC_MULT_BY_TABLE[t]=0`` /
  ``$AN_CEC_IS_MODULO[t]=0`` / ``M17``, ``;`` comments, positions and values in mm: as the function manual's table
  example. The value is the compensation added to the output axis (the manual's sag example). Points: MD18342
  ``$MN_MM_CEC_MAX_POINTS[t]`` on the 840D sl; the 828D has eight tables of 200 points, the default here.
- ``isg``: TwinCAT CNC (ISG kernel) leadscrew error compensation list ``kw.ssfk.*``: ``kopf.log_achs_nr``,
  ``kopf.log_achs_name``, ``kw.ssfk.unit`` 1 (metric, 0.1 um), ``kw.ssfk.interval`` (P-COMP-00018, spacing in
  0.1 um, > 0 for equidistant points), ``kw.ssfk.kw_startpos`` (P-COMP-00019, 0.1 um), ``kw.ssfk.kw_nr_max``
  (P-COMP-00020, count), ``kw.ssfk.bilateral`` 1 (P-COMP-00021), ``kw.ssfk.table[i].pos`` / ``.neg`` (P-COMP-00023/24,
  0.1 um integers), at most ``kw.ssfk.max_points`` (P-COMP-00059, default 1500); axis designations begin with A, B, C,
  U, V, W, X, Y, Z or Q (P-CHAN-00006). One list per axis (the start-up list names one file per logical axis).
  The documented example computes a value as ``actual - programmed`` (the error the CNC removes), so the value
  written is the negated correction. Assumed: ``#`` starts a comment line (the ISG lists' examples use it).

The labels in the comments (configuration, source, time) are one line each; in the ``twincat-nc`` declaration without
``(*`` or ``*)``; in the SINUMERIK and ISG files printable ASCII (assumed: their documented examples are ASCII).
See `flexgantry_ros.core.machine.table_check.check_label`.
"""

from __future__ import annotations

import datetime as _dt
import enum
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.files import write_new_text
from flexgantry_ros.core.machine.correction import Correction, CorrectionTable, DirectionalCorrection, PathLike
from flexgantry_ros.core.machine.table_check import AXIS_TRAVEL, check_correction, check_label, joint_skew_limit

FloatArray = NDArray[np.float64]


class Direction(enum.Enum):
    """Direction of motion a table applies to."""

    BOTH = "both"
    POSITIVE = "positive"
    NEGATIVE = "negative"


FORMATS: tuple[str, ...] = ("twincat-nc", "twincat-nc-csv", "sinumerik-cec", "isg")
"""The export formats, by the names the command and the calibration's ``export_formats`` parameter take."""

MAX_POINTS: dict[str, int] = {"twincat-nc": 10_000, "twincat-nc-csv": 10_000, "sinumerik-cec": 200, "isg": 1500}
"""Default largest number of points per format (module docstring: where each comes from)."""

DEFAULT_RESOLUTION = 1e-7
"""Default increment of positions and values, m (0.1 um: the ISG list's unit)."""

UNIT_SCALE: dict[str, float] = {"m": 1.0, "mm": 1e3, "um": 1e6}
"""Factors from m to the axis units a TwinCAT NC table may be written in."""

_TWINCAT_DIRECTION = {Direction.BOTH: "WorkDirectionBoth", Direction.POSITIVE: "WorkDirectionPositive",
                      Direction.NEGATIVE: "WorkDirectionNegative"}
TWINCAT_WORK_DIRECTION: dict[Direction, int] = {Direction.BOTH: 1, Direction.POSITIVE: 2, Direction.NEGATIVE: 3}
"""Tc2_MC2 ``E_WorkDirection`` values of the directions (module docstring), as a PLC holds them."""
_CEC_DIRECTION = {Direction.BOTH: 0, Direction.POSITIVE: 1, Direction.NEGATIVE: -1}
_DRIVES = ("y1", "y2")
# Axis names each controller accepts: IEC 61131-3 identifiers (used in the PLC variable names), SINUMERIK machine
# axis names (AX1 ... or names like Y1), ISG axis designations (P-CHAN-00006: a leading A, B, C, U, V, W, X, Y, Z, Q).
_AXIS_NAME = {
    "twincat-nc": re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,31}"),
    "sinumerik-cec": re.compile(r"[A-Z][A-Z0-9_]{0,31}"),
    "isg": re.compile(r"[ABCUVWXYZQ][A-Za-z0-9_]{0,15}"),
}
# Grid rounding slack, in increments: decimal positions are inexact in binary.
_SLACK = 1e-6


@dataclass(frozen=True)
class DirectedTable:
    """A correction table and the direction of motion it applies to."""

    table: CorrectionTable
    direction: Direction = Direction.BOTH


def directed_tables(correction: Correction) -> list[DirectedTable]:
    """The tables of a correction with their directions: one for both, or the positive and the negative one."""
    if isinstance(correction, DirectionalCorrection):
        return [DirectedTable(correction.positive, Direction.POSITIVE),
                DirectedTable(correction.negative, Direction.NEGATIVE)]
    return [DirectedTable(correction)]


@dataclass(frozen=True)
class Provenance:
    """Where a table came from, written in every file's comment.

    Attributes
    ----------
    configuration : str
        Machine configuration label (e.g. 1a); "" when not known.
    source : str
        The result file the table was read from or written to.
    created_utc : str
        UTC time of the export, ISO 8601; default now.
    """

    configuration: str = ""
    source: str = ""
    created_utc: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))


@dataclass(frozen=True)
class ExportOptions:
    """Options of an export (all have defaults).

    Attributes
    ----------
    resolution : float
        Increment positions and values are rounded to, m, > 0 (default 0.1 um). The ISG list is written in 0.1 um
        integers, so its resolution must be a multiple of 0.1 um.
    max_points : int or None
        Largest number of points per table; None: the format's default (`MAX_POINTS`).
    travel : tuple of float or None
        The controller's travel (min, max), m; a table beyond it is refused. None: the axis's travel
        (`flexgantry_ros.core.machine.table_check.AXIS_TRAVEL`).
    max_x_rel : float or None
        Largest relative correction ``|y1 - y2|`` of a table, m: the joints' skew limit. None: that of the
        provenance's configuration when it is one of Table 1 (`joint_skew_limit`), else the bound without known
        joints (`flexgantry_ros.core.machine.table_check.FALLBACK_MAX_X_REL`).
    unit : str
        TwinCAT NC axis unit (`UNIT_SCALE`), default mm. SINUMERIK is written in mm, ISG in 0.1 um.
    axes : tuple of str
        Output axis names of the y1 and the y2 drive (TwinCAT NC: variable name part; SINUMERIK: machine axes;
        ISG: ``kopf.log_achs_name``).
    input_axis : str
        SINUMERIK input axis: the Y position axis.
    logical_axes : tuple of int
        ISG logical axis numbers (``kopf.log_achs_nr``) of the y1 and the y2 drive.
    """

    resolution: float = DEFAULT_RESOLUTION
    max_points: int | None = None
    travel: tuple[float, float] | None = None
    max_x_rel: float | None = None
    unit: str = "mm"
    axes: tuple[str, str] = ("Y1", "Y2")
    input_axis: str = "AX1"
    logical_axes: tuple[int, int] = (2, 3)


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote.

    Attributes
    ----------
    paths : tuple of Path
        The files written (empty when only rendered).
    count : int
        Points per exported table.
    start, step : float
        First position and spacing of the exported grid, m.
    max_difference : float
        Largest ``|exported - measured|`` of any drive's correction at the measured positions, m, with the exported
        table interpolated linearly (resampling and rounding together).
    """

    paths: tuple[Path, ...]
    count: int
    start: float
    step: float
    max_difference: float


@dataclass(frozen=True)
class ControllerTable:
    """One drive's table as a controller gets it: on the export's equidistant grid, rounded to its resolution.

    Attributes
    ----------
    drive : str
        ``y1`` or ``y2``.
    direction : Direction
    positions, corrections : ndarray, shape (n,)
        Equidistant increasing positions and the corrections added to the drive there, m.
    """

    drive: str
    direction: Direction
    positions: FloatArray
    corrections: FloatArray


@dataclass(frozen=True)
class _Grid:
    """An equidistant grid in increments and the tables' values on it (rounded, m)."""

    start: int
    step: int
    count: int
    resolution: float
    values: dict[tuple[Direction, str], FloatArray]
    max_difference: float

    @property
    def positions(self) -> FloatArray:
        return np.asarray((self.start + self.step * np.arange(self.count)) * self.resolution, dtype=float)


def _refuse(fmt: str, what: str) -> ConfigurationError:
    return ConfigurationError(f"export {fmt}: {what}")


def _check_tables(fmt: str, tables: Sequence[DirectedTable]) -> None:
    directions = [t.direction for t in tables]
    if not tables:
        raise _refuse(fmt, "no table to export")
    if len(set(directions)) != len(directions) or (Direction.BOTH in directions and len(directions) > 1):
        raise _refuse(fmt, f"directions {[d.value for d in directions]} are invalid: expected one table for both "
                           "directions, or at most one positive and one negative table")


def _grid(fmt: str, tables: Sequence[DirectedTable], options: ExportOptions, limit: int) -> _Grid:
    """The common equidistant grid of the tables and their values, rounded (module docstring)."""
    res = float(options.resolution)
    if not (math.isfinite(res) and res > 0.0):
        raise _refuse(fmt, f"resolution {options.resolution!r} is invalid: expected a finite increment > 0 m")
    low = max(float(t.table.positions[0]) for t in tables)
    high = min(float(t.table.positions[-1]) for t in tables)
    for t in tables:
        if t.table.count > limit:
            raise _refuse(fmt, f"the table has {t.table.count} points: the controller takes at most {limit} "
                               "(max_points)")
    if not high > low:
        raise _refuse(fmt, "the positive and negative tables do not share a range of positions")
    gaps = np.concatenate([np.diff(t.table.positions) for t in tables])
    uniform = all(t.table.uniform_spacing is not None for t in tables) and len(
        {(t.table.start, t.table.count) for t in tables}) == 1
    count = tables[0].table.count if uniform else min(limit, int(math.ceil((high - low) / float(np.min(gaps)))) + 1)
    count = max(count, 2)
    start = math.ceil(low / res - _SLACK)
    step = math.floor((high / res - start) / (count - 1) + _SLACK)
    if step < 1:
        raise _refuse(fmt, f"resolution {res!r} m is too coarse for {count} points over [{low!r}, {high!r}] m")
    positions = (start + step * np.arange(count)) * res
    values: dict[tuple[Direction, str], FloatArray] = {}
    difference = 0.0
    for t in tables:
        for drive, measured in zip(_DRIVES, (t.table.y1, t.table.y2), strict=True):
            exported = np.round(np.interp(positions, t.table.positions, measured) / res) * res
            values[(t.direction, drive)] = exported
            difference = max(difference, float(np.max(np.abs(np.interp(t.table.positions, positions, exported)
                                                                   - measured))))
    return _Grid(start, step, count, res, values, difference)


def _check_axis(fmt: str, name: str, what: str) -> str:
    pattern = _AXIS_NAME["twincat-nc" if fmt.startswith("twincat-nc") else fmt]
    if not pattern.fullmatch(name):
        raise _refuse(fmt, f"{what} {name!r} is not a valid axis name: expected {pattern.pattern}")
    return name


def _comment_lines(fmt: str, tables: Sequence[DirectedTable], grid: _Grid, provenance: Provenance) -> list[str]:
    table = tables[0].table
    return [
        f"flexgantry_ros correction table export ({fmt}), paper Section 5.2",
        f"configuration: {provenance.configuration or '(not stated)'}",
        f"p1: {table.p1!r} rad/m",
        f"created: {provenance.created_utc}",
        f"source: {provenance.source or '(not stated)'}",
        f"directions: {', '.join(t.direction.value for t in tables)}",
        f"grid: {grid.count} points from {grid.start * grid.resolution:.9g} m every {grid.step * grid.resolution:.9g} m"
        f" (measured: {table.count} points{'' if table.uniform_spacing is not None else ', irregular'})",
        f"resolution: {grid.resolution!r} m; largest difference from the measured table at its positions: "
        f"{grid.max_difference!r} m",
        "correction sign: the value is added to the drive's position setpoint"
        + (" (ISG: negated, the list holds the error)" if fmt == "isg" else ""),
    ]


def _number(value: float, decimals: int) -> str:
    text = f"{value:.{decimals}f}"
    return "0." + "0" * decimals if re.fullmatch(r"-0\.?0*", text) else text


def _decimals(resolution: float, scale: float) -> int:
    return max(0, math.ceil(-math.log10(resolution * scale) - 1e-9))


def _twincat(fmt: str, tables: Sequence[DirectedTable], grid: _Grid, options: ExportOptions,
             provenance: Provenance) -> list[tuple[str, str, str]]:
    if options.unit not in UNIT_SCALE:
        raise _refuse(fmt, f"unit {options.unit!r} is invalid: expected one of {sorted(UNIT_SCALE)}")
    scale = UNIT_SCALE[options.unit]
    digits = _decimals(grid.resolution, scale)
    positions = grid.positions * scale
    names = [_check_axis(fmt, a, f"{d} axis") for d, a in zip(_DRIVES, options.axes, strict=True)]
    comments = [*_comment_lines(fmt, tables, grid, provenance), f"unit: {options.unit}"]
    documents: list[tuple[str, str, str]] = []
    if fmt == "twincat-nc-csv":
        for t in tables:
            for drive, name in zip(_DRIVES, names, strict=True):
                rows = [f"# {line}" for line in comments]
                rows += [f"# axis: {name} ({drive}), Direction: {_TWINCAT_DIRECTION[t.direction]}",
                         f"# MinPosition: {_number(positions[0], digits)}, MaxPosition: "
                         f"{_number(positions[-1], digits)}, NoOfTableElements: {grid.count}, Modulo: FALSE",
                         "Position,Compensation"]
                rows += [f"{_number(p, digits)},{_number(v * scale, digits)}"
                         for p, v in zip(positions, grid.values[(t.direction, drive)], strict=True)]
                documents.append((f"_twincat_nc_{name}_{t.direction.value}", ".csv", "\n".join(rows) + "\n"))
        return documents
    lines = [f"(* {line} *)" for line in comments] + ["VAR_GLOBAL"]
    for t in tables:
        for drive, name in zip(_DRIVES, names, strict=True):
            suffix = f"{name}_{t.direction.value.capitalize()}"
            elements = [f"        (Position := {_number(p, digits)}, Compensation := {_number(v * scale, digits)})"
                        for p, v in zip(positions, grid.values[(t.direction, drive)], strict=True)]
            lines += [f"    (* {drive} drive, axis {name} *)",
                      f"    aCompensation{suffix} : ARRAY[1..{grid.count}] OF ST_PositionCompensationTableElement := [",
                      ",\n".join(elements),
                      "    ];",
                      f"    stCompensationParameter{suffix} : ST_PositionCompensationTableParameter := ("
                      f"MinPosition := {_number(positions[0], digits)}, "
                      f"MaxPosition := {_number(positions[-1], digits)}, NoOfTableElements := {grid.count}, "
                      f"Direction := {_TWINCAT_DIRECTION[t.direction]}, Modulo := FALSE);"]
    lines.append("END_VAR")
    return [("_twincat_nc", ".st", "\n".join(lines) + "\n")]


def _sinumerik(fmt: str, tables: Sequence[DirectedTable], grid: _Grid, options: ExportOptions,
               provenance: Provenance) -> list[tuple[str, str, str]]:
    scale = UNIT_SCALE["mm"]
    digits = _decimals(grid.resolution, scale)
    source = _check_axis(fmt, options.input_axis, "input axis")
    names = [_check_axis(fmt, a, f"{d} axis") for d, a in zip(_DRIVES, options.axes, strict=True)]
    positions = grid.positions * scale
    lines = ["%_N_NC_CEC_INI"] + [f"; {line}" for line in _comment_lines(fmt, tables, grid, provenance)]
    lines.append("CHANDATA(1)")
    index = 0
    for t in tables:
        for drive, name in zip(_DRIVES, names, strict=True):
            lines.append(f"; table {index}: {drive} drive, compensation axis {name}, {t.direction.value} direction(s)")
            lines += [f"$AN_CEC[{index},{i}]={_number(v * scale, digits)}"
                      for i, v in enumerate(grid.values[(t.direction, drive)])]
            lines += [f"$AN_CEC_INPUT_AXIS[{index}]=({source})",
                      f"$AN_CEC_OUTPUT_AXIS[{index}]=({name})",
                      f"$AN_CEC_STEP[{index}]={_number(grid.step * grid.resolution * scale, digits)}",
                      f"$AN_CEC_MIN[{index}]={_number(positions[0], digits)}",
                      f"$AN_CEC_MAX[{index}]={_number(positions[-1], digits)}",
                      f"$AN_CEC_DIRECTION[{index}]={_CEC_DIRECTION[t.direction]}",
                      f"$AN_CEC_MULT_BY_TABLE[{index}]=0",
                      f"$AN_CEC_IS_MODULO[{index}]=0"]
            index += 1
    lines.append("M17")
    return [("_sinumerik_cec", ".ini", "\n".join(lines) + "\n")]


def _isg(fmt: str, tables: Sequence[DirectedTable], grid: _Grid, options: ExportOptions,
         provenance: Provenance) -> list[tuple[str, str, str]]:
    unit = 1e-7  # kw.ssfk.unit 1: 0.1 um
    ratio = grid.resolution / unit
    if abs(ratio - round(ratio)) > _SLACK:
        raise _refuse(fmt, f"resolution {grid.resolution!r} m is invalid: expected a multiple of 0.1 um")
    present = {t.direction for t in tables}
    positive = Direction.POSITIVE if Direction.POSITIVE in present else Direction.BOTH
    negative = Direction.NEGATIVE if Direction.NEGATIVE in present else Direction.BOTH
    if not {positive, negative} <= present:
        raise _refuse(fmt, "the ISG list needs values for both directions: a table for both, or a positive and a "
                           "negative table")
    documents = []
    for drive, name, number in zip(_DRIVES, options.axes, options.logical_axes, strict=True):
        _check_axis(fmt, name, f"{drive} axis")
        if not (isinstance(number, int) and 1 <= number <= 64):
            raise _refuse(fmt, f"logical axis number {number!r} of {drive} is invalid: expected 1 ... 64")
        lines = [f"# {line}" for line in _comment_lines(fmt, tables, grid, provenance)]
        lines += [f"kopf.log_achs_nr {number}", f"kopf.log_achs_name {name}", "kw.ssfk.unit 1",
                  f"kw.ssfk.interval {int(round(grid.step * ratio))}",
                  f"kw.ssfk.kw_startpos {int(round(grid.start * ratio))}",
                  f"kw.ssfk.kw_nr_max {grid.count}", "kw.ssfk.bilateral 1"]
        for key, direction in (("pos", positive), ("neg", negative)):
            errors = -np.rint(grid.values[(direction, drive)] / unit).astype(np.int64)
            lines += [f"kw.ssfk.table[{i}].{key} {int(e)}" for i, e in enumerate(errors)]
        documents.append((f"_isg_{name}", ".lis", "\n".join(lines) + "\n"))
    return documents


_RENDER = {"twincat-nc": _twincat, "twincat-nc-csv": _twincat, "sinumerik-cec": _sinumerik, "isg": _isg}


def render_export(fmt: str, tables: Sequence[DirectedTable], options: ExportOptions | None = None,
                  provenance: Provenance | None = None) -> tuple[list[tuple[str, str, str]], ExportReport]:
    """The files of an export, without writing them.

    Parameters
    ----------
    fmt : str
        One of `FORMATS`.
    tables : sequence of DirectedTable
        One table for both directions, or a positive and/or a negative one.
    options : ExportOptions, optional
    provenance : Provenance, optional

    Returns
    -------
    documents : list of (stem suffix, file suffix, text)
    report : ExportReport
        With no paths.

    Raises
    ------
    ConfigurationError
        An unknown format, too many points, a table a machine must not get (`check_correction`: positions beyond
        the travel, corrections beyond the skew limit), a bad resolution, unit, direction set or axis name, a
        provenance label the format cannot hold (`check_label`). (NaN cannot be in a `CorrectionTable`: its
        constructor refuses it.)
    """
    options = options or ExportOptions()
    provenance = provenance or Provenance()
    bound = options.max_x_rel if options.max_x_rel is not None else joint_skew_limit(provenance.configuration)[0]
    grid = _checked_grid(fmt, tables, options, bound)
    try:
        for what in ("configuration", "source", "created_utc"):
            check_label(getattr(provenance, what), what, fmt)
    except ConfigurationError as exc:
        raise _refuse(fmt, str(exc)) from None
    documents = _RENDER[fmt](fmt, tables, grid, options, provenance)
    return documents, _report(grid)


def _checked_grid(fmt: str, tables: Sequence[DirectedTable], options: ExportOptions,
                  max_x_rel: float | None) -> _Grid:
    if fmt not in _RENDER:
        raise ConfigurationError(f"export format {fmt!r} is unknown: expected one of {', '.join(FORMATS)}")
    _check_tables(fmt, tables)
    for t in tables:
        try:
            check_correction(t.table, max_x_rel, options.travel or AXIS_TRAVEL)
        except ConfigurationError as exc:
            where = "" if t.direction is Direction.BOTH else f"the {t.direction.value} direction's "
            raise _refuse(fmt, f"{where}{exc}") from None
    limit = MAX_POINTS[fmt] if options.max_points is None else int(options.max_points)
    if limit < 2:
        raise _refuse(fmt, f"max_points {options.max_points!r} is invalid: expected at least 2")
    if len(options.axes) != 2 or options.axes[0] == options.axes[1]:
        raise _refuse(fmt, f"axes {options.axes!r} are invalid: expected two different names, of the y1 and the y2 "
                           "drive")
    return _grid(fmt, tables, options, limit)


def _report(grid: _Grid) -> ExportReport:
    return ExportReport((), grid.count, grid.start * grid.resolution, grid.step * grid.resolution,
                        grid.max_difference)


def controller_tables(fmt: str, tables: Sequence[DirectedTable], options: ExportOptions | None = None
                      ) -> tuple[list[ControllerTable], ExportReport]:
    """The tables an export of ``fmt`` holds, as numbers in m (what a writer into a live controller sends).

    The same grid, rounding and checks as `render_export` (the file of that format holds these values in its
    unit; the skew limit is ``options.max_x_rel``, there is no provenance), one `ControllerTable` per direction and
    drive, y1 first.

    Raises
    ------
    ConfigurationError
        As `render_export`.
    """
    options = options or ExportOptions()
    grid = _checked_grid(fmt, tables, options, options.max_x_rel)
    out = [ControllerTable(drive, t.direction, grid.positions, grid.values[(t.direction, drive)])
           for t in tables for drive in _DRIVES]
    return out, _report(grid)


def export_table(directory: PathLike, stem: str, fmt: str, tables: Sequence[DirectedTable],
                 options: ExportOptions | None = None, provenance: Provenance | None = None) -> ExportReport:
    """Write an export to new files ``<stem><format part>_<UTC time>[_<n>].<ext>`` in ``directory``.

    Everything is rendered and checked before the first file is written (`render_export`); if a later file cannot
    be written, the ones already written are removed.

    Raises
    ------
    ConfigurationError
        As `render_export`.
    ResultFileError
        A file cannot be written.
    """
    documents, report = render_export(fmt, tables, options, provenance)
    written: list[Path] = []
    try:
        for part, suffix, text in documents:
            written.append(write_new_text(directory, stem + part, text, suffix))
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return ExportReport(tuple(written), report.count, report.start, report.step, report.max_difference)
