"""The Section 5.2 angular correction table: from a measured yaw curve to position corrections of the two Y drives.

Building (`build_correction_table`). From the mean bidirectional yaw ``phi_i`` at the targets ``P_i`` (rad), the
mean of the whole curve removed ("free of average values"; the plain mean over the targets, as the paper takes
it), the identified slope ``p1 = dphi / dx_rel`` (rad/m) gives the relative displacement that cancels it::

    x_rel_corr_i = -(phi_i - mean(phi)) / p1,    y1_i = +x_rel_corr_i / 2,    y2_i = -x_rel_corr_i / 2

Applying it (`apply_correction`) adds ``y1(x_lin)`` to the y1 setpoint and ``y2(x_lin)`` to the y2 setpoint, both
interpolated linearly at the commanded ``x_lin = (y1 + y2) / 2`` and clamped to the end values outside the table.
The yaw then changes by ``(y1 - y2) / d_G = x_rel_corr / d_G ~ -(phi - mean(phi))``: the curve is flattened, not
doubled. The opposite halves leave ``x_lin`` unchanged. The table is bidirectional: one column per drive for
both directions of motion, so the reversal stays.

Direction-dependent correction (beyond the paper). `build_directional_correction` builds one table per approach
direction (`DirectionalCorrection`) from ISO 230-2's mean unidirectional deviations in the same way, with the
mean of the bidirectional curve removed from both, so that their mean is the paper's table and their difference
cancels the reversal ``B_i``. The trajectory generator applies the table of the current direction of motion
(`flexgantry_ros.core.protocols.generator`).

Layouts. `CorrectionTable.to_flat` (`DirectionalCorrection.to_flat`) / `correction_from_flat` give the data, dimensions
and offset of a ``std_msgs/Float64MultiArray`` (without importing ROS): rows are the table positions, columns
``position``, ``y1_correction``, ``y2_correction`` in m, row-major; a direction-dependent correction has the columns
``position``, ``y1_positive``, ``y2_positive``, ``y1_negative``, ``y2_negative`` (`DIRECTIONAL_COLUMNS`) in one message.
`write_correction_yaml` and `write_correction_csv` write new files next to earlier ones, never over them, one file per
correction (``direction_mode`` bidirectional or directional in its header); `read_correction_yaml` and
`read_correction_csv` read either back and validate it.

A table is finite, with increasing positions, by construction; what a machine allows (its travel, the joints' skew
limit) is checked where a table reaches one, by `flexgantry_ros.core.machine.table_check.check_correction`.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, invalid
from flexgantry_ros.core.files import (
    MAX_TABLE_FILE_BYTES,
    load_yaml_text,
    read_text_bounded,
    write_new_text,
    write_new_yaml,
)
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]

COLUMNS: tuple[str, str, str] = ("position", "y1_correction", "y2_correction")
"""Column names of every layout, all in m."""

ROW_LABEL = "position"
"""Label of the flat layout's first dimension (one row per table position)."""

COLUMN_LABEL = ",".join(COLUMNS)
"""Label of the flat layout's second dimension: the column names, in order."""

REFERENCE_AXIS = "x_lin"
"""The table is indexed by the mean Y position ``(y1 + y2) / 2``."""

DIRECTION_MODE = "bidirectional"
"""One correction for both directions of motion (the only mode the paper's procedure gives)."""

DIRECTIONAL_MODE = "directional"
"""A correction per direction of motion (`DirectionalCorrection`, beyond the paper)."""

DIRECTIONAL_COLUMNS: tuple[str, str, str, str, str] = (
    "position", "y1_positive", "y2_positive", "y1_negative", "y2_negative")
"""Column names of a direction-dependent correction's layouts, all in m."""

DIRECTIONAL_COLUMN_LABEL = ",".join(DIRECTIONAL_COLUMNS)
"""Label of a direction-dependent correction's flat layout's second dimension."""

UNITS = "m"
"""Unit of positions and corrections in every layout."""

# Gaps between positions within this fraction of the mean gap count as uniform spacing (decimal inputs are inexact).
_UNIFORM_RTOL = 1e-9

MAX_ROWS = 100_000
"""Most positions of a table (the paper's has 33; a sweep has at most 10,000 targets)."""

MAX_FILE_BYTES = MAX_TABLE_FILE_BYTES
"""Largest table file read (`flexgantry_ros.core.files.MAX_TABLE_FILE_BYTES`)."""


@dataclass(frozen=True)
class FlatDimension:
    """One ``std_msgs/MultiArrayDimension``: label, size, stride (elements)."""

    label: str
    size: int
    stride: int


@dataclass(frozen=True)
class FlatTable:
    """A ``std_msgs/Float64MultiArray`` as plain Python: ``msg.data = data``, ``msg.layout.dim = dims``.

    Attributes
    ----------
    data : tuple of float
        Row-major values, m: ``data[data_offset + k * row + column]`` with ``k`` columns.
    dims : tuple of FlatDimension
        ``(ROW_LABEL, n, k n)`` and ``(COLUMN_LABEL, 3, 3)`` for a `CorrectionTable`, ``(DIRECTIONAL_COLUMN_LABEL,
        5, 5)`` for a `DirectionalCorrection`.
    data_offset : int
        ``layout.data_offset``; 0 when written by ``to_flat``.
    """

    data: tuple[float, ...]
    dims: tuple[FlatDimension, ...]
    data_offset: int = 0


#: `flexgantry_ros.core.errors.invalid` for a correction table's parts.
_problem = functools.partial(invalid, owner="correction table ")


def _column(value: ArrayLike, name: str) -> FloatArray:
    array = np.array(value, dtype=float)
    if array.ndim != 1:
        raise _problem(name, value, "a 1-D sequence of values in m")
    bad = ~np.isfinite(array)
    if np.any(bad):
        raise _problem(
            name, value, f"finite values in m ({int(np.sum(bad))} NaN or inf, first at row {int(np.argmax(bad))})"
        )
    array.setflags(write=False)
    return array


def _to_flat(columns: Sequence[str], rows: FloatArray) -> FlatTable:
    """A ``Float64MultiArray`` layout of ``rows`` (shape (n, k), m) with the column names ``columns``."""
    n, k = rows.shape
    return FlatTable(data=tuple(float(v) for v in rows.ravel()),
                     dims=(FlatDimension(ROW_LABEL, n, k * n), FlatDimension(",".join(columns), k, k)))


def _from_flat(data: Sequence[float], dims: Sequence[Any], columns: Sequence[str], data_offset: int) -> FloatArray:
    """The rows (shape (n, k), m) of a ``Float64MultiArray`` layout, checked against `_to_flat`'s for ``columns``."""
    label, k = ",".join(columns), len(columns)
    if len(dims) != 2:
        raise _problem("layout", [d.label for d in dims], f"2 dimensions ({ROW_LABEL!r}, {label!r})")
    n = int(dims[0].size)
    expected = ((ROW_LABEL, n, k * n), (label, k, k))
    for dim, (name, size, stride) in zip(dims, expected, strict=True):
        if (dim.label, int(dim.size), int(dim.stride)) != (name, size, stride):
            raise _problem("layout dimension", (dim.label, dim.size, dim.stride),
                           f"(label, size, stride) = {(name, size, stride)!r}")
    if data_offset < 0 or len(data) < data_offset + k * n:
        raise _problem("data length", len(data), f"at least data_offset + {k} * {n} = {data_offset + k * n} values")
    return np.asarray(data[data_offset : data_offset + k * n], dtype=float).reshape(n, k)


@dataclass(frozen=True, eq=False)
class CorrectionTable:
    """Position-indexed corrections of the two Y drives.

    Attributes
    ----------
    positions : ndarray, shape (n,)
        Table positions ``x_lin``, m, strictly increasing, n >= 2, within ``[travel_min, travel_max]``.
    y1, y2 : ndarray, shape (n,)
        Corrections added to the y1 and y2 setpoints at those positions, m.
    p1 : float
        Slope ``dphi / dx_rel`` the table was computed with, rad/m (> 0); NaN when unknown (a table received as a
        message, which does not carry it).
    travel_min, travel_max : float
        Ends of the Y travel the table must lie in, m.
    """

    positions: FloatArray
    y1: FloatArray
    y2: FloatArray
    p1: float = math.nan
    travel_min: float = TRAVEL_MIN
    travel_max: float = TRAVEL_MAX

    def __post_init__(self) -> None:
        for name in ("positions", "y1", "y2"):
            object.__setattr__(self, name, _column(getattr(self, name), name))
        n = self.positions.size
        if n > MAX_ROWS:
            raise _problem("positions", f"<{n} values>", f"at most {MAX_ROWS} positions")
        if n < 2:
            raise _problem("positions", self.positions.tolist(), "at least 2 positions to interpolate between")
        if self.y1.size != n or self.y2.size != n:
            raise _problem(
                "lengths", (n, self.y1.size, self.y2.size), "one y1 and one y2 correction per position (equal lengths)"
            )
        gaps = np.diff(self.positions)
        if np.any(gaps <= 0.0):
            row = int(np.argmax(gaps <= 0.0))
            raise _problem(
                "positions",
                self.positions.tolist(),
                f"strictly increasing positions; row {row + 1} ({self.positions[row + 1]!r} m) does not "
                f"follow row {row} ({self.positions[row]!r} m)",
            )
        for name in ("travel_min", "travel_max"):
            if not math.isfinite(getattr(self, name)):
                raise _problem(name, getattr(self, name), "a finite value")
        if not (self.p1 > 0.0 and math.isfinite(self.p1)) and not math.isnan(self.p1):
            raise _problem("p1", self.p1, "a finite slope > 0 rad/m, or NaN when unknown")
        if not self.travel_max > self.travel_min:
            raise _problem("travel_max", self.travel_max, f"a position > travel_min = {self.travel_min!r} m")
        if self.positions[0] < self.travel_min or self.positions[-1] > self.travel_max:
            raise _problem(
                "positions",
                (float(self.positions[0]), float(self.positions[-1])),
                f"positions within the travel [{self.travel_min!r}, {self.travel_max!r}] m",
            )

    @property
    def count(self) -> int:
        """Number of table positions."""
        return int(self.positions.size)

    @property
    def start(self) -> float:
        """First table position, m."""
        return float(self.positions[0])

    @property
    def uniform_spacing(self) -> float | None:
        """Distance between neighbouring positions when it is the same for all, m; None for irregular (ISO 230-2)
        spacing. The files state it as ``step_m``."""
        gaps = np.diff(self.positions)
        mean = float(np.mean(gaps))
        return mean if np.all(np.abs(gaps - mean) <= _UNIFORM_RTOL * mean) else None

    def interpolate(self, x_lin: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Corrections at the given positions, linearly interpolated, clamped to the end values outside.

        Parameters
        ----------
        x_lin : array_like, shape S
            Mean Y positions, m.

        Returns
        -------
        y1, y2 : ndarray, shape S
            Corrections of the two drives, m.
        """
        x = np.asarray(x_lin, dtype=float)
        return np.interp(x, self.positions, self.y1), np.interp(x, self.positions, self.y2)

    def x_rel_correction(self, x_lin: ArrayLike) -> FloatArray:
        """Relative correction ``y1 - y2`` at the given positions, m, shape of `x_lin`."""
        y1, y2 = self.interpolate(x_lin)
        return y1 - y2

    def rows(self) -> FloatArray:
        """The table's columns side by side, one row per position, in the order of `COLUMNS`: shape (n, 3), m (the
        layout of `to_flat` and the files)."""
        return np.column_stack([self.positions, self.y1, self.y2])

    def to_flat(self) -> FlatTable:
        """The table in ``std_msgs/Float64MultiArray`` layout (see `FlatTable`)."""
        return _to_flat(COLUMNS, self.rows())

    @classmethod
    def from_flat(
        cls,
        data: Sequence[float],
        dims: Sequence[FlatDimension],
        p1: float = math.nan,
        data_offset: int = 0,
        travel_min: float = TRAVEL_MIN,
        travel_max: float = TRAVEL_MAX,
    ) -> CorrectionTable:
        """A table from a ``Float64MultiArray`` layout, checked against the one `to_flat` writes.

        Parameters
        ----------
        data : sequence of float
            ``msg.data``, m.
        dims : sequence of FlatDimension
            ``msg.layout.dim`` (any objects with ``label``, ``size``, ``stride`` attributes).
        p1 : float
            Slope the table was computed with, rad/m (the message does not carry it; NaN: unknown).
        data_offset : int
            ``msg.layout.data_offset``.
        travel_min, travel_max : float
            Ends of the Y travel, m.

        Raises
        ------
        ConfigurationError
            Naming what does not match: labels, sizes, strides, data length, or the table's own checks.
        """
        values = _from_flat(data, dims, COLUMNS, data_offset)
        return cls(values[:, 0], values[:, 1], values[:, 2], p1, travel_min, travel_max)

    def header(self) -> dict[str, Any]:
        """What every file layout states about the table: axis, start, spacing, count, units, mode, p1, travel.

        The spacing's key stays ``step_m`` (files of earlier versions, and the controllers' loaders, read it).
        """
        return {
            "reference_axis": REFERENCE_AXIS,
            "direction_mode": DIRECTION_MODE,
            "units": UNITS,
            "start_m": self.start,
            "step_m": self.uniform_spacing,
            "count": self.count,
            "p1_rad_per_m": float(self.p1),
            "travel_min_m": float(self.travel_min),
            "travel_max_m": float(self.travel_max),
        }


def build_correction_table(
    positions: ArrayLike, mean_yaw: ArrayLike, p1: float, travel_min: float = TRAVEL_MIN, travel_max: float = TRAVEL_MAX
) -> CorrectionTable:
    """The correction table of a measured mean bidirectional yaw curve.

    Parameters
    ----------
    positions : array_like, shape (n,)
        Target positions ``x_lin``, m, strictly increasing.
    mean_yaw : array_like, shape (n,)
        Mean bidirectional yaw at them, rad (e.g. `flexgantry_ros.core.calibration.iso230.Iso230Result.mean`); its mean
        is removed here.
    p1 : float
        Identified slope ``dphi / dx_rel``, rad/m (`flexgantry_ros.core.calibration.pivot_fit.PivotFit.p1`), > 0.
    travel_min, travel_max : float
        Ends of the Y travel, m.

    Returns
    -------
    CorrectionTable
        ``y1 = -(phi - mean(phi)) / (2 p1)``, ``y2 = -y1``.
    """
    phi = _column(mean_yaw, "mean_yaw")
    if not (math.isfinite(p1) and p1 > 0.0):
        raise _problem("p1", p1, "a finite slope > 0 rad/m")
    x_rel = -(phi - np.mean(phi)) / p1
    return CorrectionTable(np.asarray(positions, dtype=float), 0.5 * x_rel, -0.5 * x_rel, p1, travel_min, travel_max)


@dataclass(frozen=True, eq=False)
class DirectionalCorrection:
    """A direction-dependent correction: one `CorrectionTable` per direction of motion (beyond the paper).

    The paper's table (Section 5.2) corrects the mean bidirectional yaw and leaves the reversal ``B``; a controller
    that applies a table per approach direction (TwinCAT ``Direction`` positive/negative, SINUMERIK
    ``$AN_CEC_DIRECTION`` 1/-1) can remove it too. `build_directional_correction` builds both from ISO 230-2's mean
    unidirectional deviations; `flexgantry_ros.core.protocols.generator.SetpointGenerator` applies the table of the
    current direction of motion and blends between them at rest at each reversal.

    Attributes
    ----------
    positive, negative : CorrectionTable
        The tables applied while moving (and at rest after moving) towards +y and towards -y; same positions, same
        p1 and travel.
    """

    positive: CorrectionTable
    negative: CorrectionTable

    def __post_init__(self) -> None:
        a, b = self.positive, self.negative
        if a.count != b.count or not np.array_equal(a.positions, b.positions):
            raise _problem("negative.positions", b.positions.tolist()[:5], "the positive table's positions")
        same_p1 = a.p1 == b.p1 or (math.isnan(a.p1) and math.isnan(b.p1))
        if not same_p1 or (a.travel_min, a.travel_max) != (b.travel_min, b.travel_max):
            raise _problem("negative", (b.p1, b.travel_min, b.travel_max),
                           f"the positive table's p1 and travel {(a.p1, a.travel_min, a.travel_max)!r}")

    def tables(self) -> tuple[CorrectionTable, CorrectionTable]:
        """``(positive, negative)``."""
        return self.positive, self.negative

    @property
    def count(self) -> int:
        """Number of table positions."""
        return self.positive.count

    @property
    def p1(self) -> float:
        """Slope the tables were computed with, rad/m (NaN when unknown)."""
        return self.positive.p1

    def header(self) -> dict[str, Any]:
        """What every file layout states: the positive table's header (`CorrectionTable.header`: positions, p1 and
        travel are the same for both) with ``direction_mode`` `DIRECTIONAL_MODE`."""
        return {**self.positive.header(), "direction_mode": DIRECTIONAL_MODE}

    def rows(self) -> FloatArray:
        """Both tables' columns side by side, one row per position, in the order of `DIRECTIONAL_COLUMNS`: shape
        (n, 5), m (the layout of `to_flat` and the files)."""
        a, b = self.positive, self.negative
        return np.column_stack([a.positions, a.y1, a.y2, b.y1, b.y2])

    def to_flat(self) -> FlatTable:
        """Both tables in one ``std_msgs/Float64MultiArray`` layout, columns `DIRECTIONAL_COLUMNS`."""
        return _to_flat(DIRECTIONAL_COLUMNS, self.rows())

    @classmethod
    def from_flat(cls, data: Sequence[float], dims: Sequence[FlatDimension], p1: float = math.nan,
                  data_offset: int = 0, travel_min: float = TRAVEL_MIN,
                  travel_max: float = TRAVEL_MAX) -> DirectionalCorrection:
        """Both tables from a ``Float64MultiArray`` layout written by `to_flat` (as `CorrectionTable.from_flat`)."""
        v = _from_flat(data, dims, DIRECTIONAL_COLUMNS, data_offset)
        return cls(CorrectionTable(v[:, 0], v[:, 1], v[:, 2], p1, travel_min, travel_max),
                   CorrectionTable(v[:, 0], v[:, 3], v[:, 4], p1, travel_min, travel_max))

    def reversal_step(self) -> tuple[float, float]:
        """Largest change of the y1 and of the y2 correction between the two tables over the table, m.

        This is the setpoint step a switch between the tables would command at a reversal, wherever it lies
        (interpolation between rows and clamping outside the table stay within the rows' differences).
        """
        return (float(np.max(np.abs(self.positive.y1 - self.negative.y1))),
                float(np.max(np.abs(self.positive.y2 - self.negative.y2))))


def build_directional_correction(
    positions: ArrayLike, mean_up: ArrayLike, mean_down: ArrayLike, p1: float, travel_min: float = TRAVEL_MIN,
    travel_max: float = TRAVEL_MAX,
) -> DirectionalCorrection:
    """The direction-dependent correction of measured mean unidirectional yaw curves.

    As `build_correction_table` (Section 5.2: converted with p1 into x_rel, split half and half with opposite
    signs), per direction, with ONE mean removed from both curves: the mean of the bidirectional curve
    ``(phi_up + phi_down) / 2``. Removing each curve's own mean would leave the mean reversal between them. The
    mean of the two tables is then the bidirectional table of the same pass.

    Parameters
    ----------
    positions : array_like, shape (n,)
        Target positions ``x_lin``, m, strictly increasing.
    mean_up, mean_down : array_like, shape (n,)
        Mean unidirectional yaw at them approached going up (+y) and going down, rad
        (`flexgantry_ros.core.calibration.iso230.Iso230Result.mean_up`, ``mean_down``).
    p1 : float
        Identified slope ``dphi / dx_rel``, rad/m, > 0.
    travel_min, travel_max : float
        Ends of the Y travel, m.

    Returns
    -------
    DirectionalCorrection
        ``y1 = -(phi_dir - mean(phi)) / (2 p1)``, ``y2 = -y1`` per direction.
    """
    up, down = _column(mean_up, "mean_up"), _column(mean_down, "mean_down")
    if up.shape != down.shape:
        raise _problem("mean_down", f"<{down.size} values>", f"one value per position, as mean_up ({up.size})")
    if not (math.isfinite(p1) and p1 > 0.0):
        raise _problem("p1", p1, "a finite slope > 0 rad/m")
    centre = np.mean(0.5 * (up + down))
    where = np.asarray(positions, dtype=float)
    x_up, x_down = -(up - centre) / p1, -(down - centre) / p1
    return DirectionalCorrection(
        CorrectionTable(where, 0.5 * x_up, -0.5 * x_up, p1, travel_min, travel_max),
        CorrectionTable(where, 0.5 * x_down, -0.5 * x_down, p1, travel_min, travel_max),
    )


Correction = CorrectionTable | DirectionalCorrection
"""What the trajectory generator applies: one table for both directions, or one per direction."""


def correction_from_flat(data: Sequence[float], dims: Sequence[Any], p1: float = math.nan, data_offset: int = 0,
                         travel_min: float = TRAVEL_MIN, travel_max: float = TRAVEL_MAX) -> Correction:
    """A correction from a ``Float64MultiArray`` layout: a `DirectionalCorrection` when the column label is
    `DIRECTIONAL_COLUMN_LABEL`, else a `CorrectionTable` (whose checks then name what does not match)."""
    if len(dims) == 2 and dims[1].label == DIRECTIONAL_COLUMN_LABEL:
        return DirectionalCorrection.from_flat(data, dims, p1, data_offset, travel_min, travel_max)
    return CorrectionTable.from_flat(data, dims, p1, data_offset, travel_min, travel_max)


def apply_correction(table: CorrectionTable, y1: ArrayLike, y2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Corrected setpoints of the two Y drives.

    Parameters
    ----------
    table : CorrectionTable
    y1, y2 : array_like, shape S
        Uncorrected setpoints, m; the table is read at their mean ``x_lin``.

    Returns
    -------
    y1, y2 : ndarray, shape S
        Setpoints plus the interpolated corrections, m.
    """
    first, second = np.broadcast_arrays(np.asarray(y1, dtype=float), np.asarray(y2, dtype=float))
    c1, c2 = table.interpolate(0.5 * (first + second))
    return first + c1, second + c2


def apply_correction_rate(
    table: CorrectionTable, y1: ArrayLike, y2: ArrayLike, v1: ArrayLike, v2: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Velocity setpoints consistent with `apply_correction`: ``v + dc/dx_lin * (v1 + v2) / 2``.

    Parameters
    ----------
    table : CorrectionTable
    y1, y2 : array_like, shape S
        Uncorrected position setpoints, m.
    v1, v2 : array_like, shape S
        Uncorrected velocity setpoints, m/s.

    Returns
    -------
    v1, v2 : ndarray, shape S
        Corrected velocity setpoints, m/s. The table's slope is that of the segment containing ``x_lin`` (the
        right one at a table position) and 0 outside the table, where the correction is clamped.
    """
    first, second, rate1, rate2 = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (y1, y2, v1, v2)))
    x_lin = 0.5 * (first + second)
    segment = np.clip(np.searchsorted(table.positions, x_lin, side="right") - 1, 0, table.count - 2)
    inside = (x_lin >= table.positions[0]) & (x_lin < table.positions[-1])
    width = np.diff(table.positions)[segment]
    v_lin = 0.5 * (rate1 + rate2)
    slope1 = np.where(inside, np.diff(table.y1)[segment] / width, 0.0)
    slope2 = np.where(inside, np.diff(table.y2)[segment] / width, 0.0)
    return rate1 + slope1 * v_lin, rate2 + slope2 * v_lin


# -- files ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
    """How the files lay out one kind of correction: its ``direction_mode``, CSV columns and YAML lists."""

    mode: str
    columns: tuple[str, ...]
    yaml_keys: tuple[str, ...]


_LAYOUTS = (
    _Layout(DIRECTION_MODE, COLUMNS, ("positions_m", "y1_correction_m", "y2_correction_m")),
    _Layout(DIRECTIONAL_MODE, DIRECTIONAL_COLUMNS, ("positions_m", "y1_positive_correction_m",
                                                    "y2_positive_correction_m", "y1_negative_correction_m",
                                                    "y2_negative_correction_m")),
)


def _layout_of(correction: Correction) -> tuple[_Layout, FloatArray]:
    """The file layout of a correction and its columns as rows (`CorrectionTable.rows`, shape (n, k), m)."""
    return _LAYOUTS[1 if isinstance(correction, DirectionalCorrection) else 0], correction.rows()


def correction_document(table: Correction) -> dict[str, Any]:
    """The YAML document of a correction: the header's keys and the columns, under ``correction_table``
    (``positions_m``, ``y1_correction_m``, ``y2_correction_m``; a direction-dependent correction has
    ``y1_positive_correction_m``, ``y2_positive_correction_m``, ``y1_negative_correction_m`` and
    ``y2_negative_correction_m`` instead of the two columns)."""
    layout, rows = _layout_of(table)
    columns = {key: [float(v) for v in rows[:, i]] for i, key in enumerate(layout.yaml_keys)}
    return {"correction_table": {**table.header(), **columns}}


def write_correction_yaml(directory: PathLike, stem: str, table: Correction) -> Path:
    """Write the correction to a new ``<stem>_<UTC time>[_<n>].yaml``
    (`flexgantry_ros.core.files.write_new_yaml`)."""
    return write_new_yaml(directory, stem, correction_document(table))


def correction_csv_text(table: Correction) -> str:
    """The CSV layout: ``# key: value`` header lines (`CorrectionTable.header`; an empty value for irregular
    spacing), a column row (`COLUMNS`, or `DIRECTIONAL_COLUMNS`), one row per position.

    Values are written with 17 significant digits (the header's with Python's shortest repr), so reading gives back
    the same floats.
    """
    layout, rows = _layout_of(table)
    lines = [f"# {key}: {'' if value is None else value}" for key, value in table.header().items()]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(layout.columns)
    for row in rows:
        writer.writerow([f"{float(v):.17g}" for v in row])
    return "\n".join(lines) + "\n" + buffer.getvalue()


def write_correction_csv(directory: PathLike, stem: str, table: Correction) -> Path:
    """Write the correction to a new ``<stem>_<UTC time>[_<n>].csv``, never over an existing file."""
    return write_new_text(directory, stem, correction_csv_text(table), ".csv")


def write_correction_files(directory: PathLike, stem: str, table: Correction) -> tuple[Path, Path]:
    """Write the correction as a new CSV and a new YAML file (`write_correction_csv`, `write_correction_yaml`).

    Raises
    ------
    ResultFileError
        A file cannot be written (`flexgantry_ros.core.files`).
    """
    return write_correction_csv(directory, stem, table), write_correction_yaml(directory, stem, table)


def _is_number(value: object) -> bool:
    """True for a number, or text that is one (a CSV header's values are text)."""
    if isinstance(value, bool):
        return False
    try:
        float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return True


def _numbers(values: object, name: str, source: str) -> FloatArray:
    """A file's column as floats; ConfigurationError naming the column for anything that is not a number."""
    if not isinstance(values, (list, tuple, np.ndarray)) or any(
        isinstance(v, (bool, str, bytes, list, dict)) or not _is_number(v) for v in values
    ):
        raise ConfigurationError(f"{source}: column {name} must be a list of numbers (m), got {values!r}"[:300])
    return np.asarray(values, dtype=float)


def _read_text(path: PathLike) -> str:
    """A table file's text; ConfigurationError for a file not UTF-8, OSError if it cannot be read
    (`flexgantry_ros.core.files.FileRefusedError`: not a regular file, or larger than `MAX_FILE_BYTES`)."""
    try:
        return read_text_bounded(path, MAX_FILE_BYTES, "correction table")
    except UnicodeDecodeError as err:
        raise ConfigurationError(f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start})") from None


def _table_from_header(header: Mapping[str, Any], layout: _Layout, columns: Sequence[ArrayLike],
                       source: str) -> Correction:
    """Check a file's header against its layout and columns and build the correction."""
    required = (
        "reference_axis",
        "direction_mode",
        "units",
        "start_m",
        "step_m",
        "count",
        "p1_rad_per_m",
        "travel_min_m",
        "travel_max_m",
    )
    if not isinstance(header, Mapping):
        raise ConfigurationError(f"{source}: expected a header mapping, got {header!r}")
    missing = [key for key in required if key not in header]
    if missing:
        raise ConfigurationError(f"{source}: header lacks {missing}; expected all of {list(required)}")
    for key, expected in (("reference_axis", REFERENCE_AXIS), ("direction_mode", layout.mode), ("units", UNITS)):
        if header[key] != expected:
            raise ConfigurationError(f"{source}: {key} = {header[key]!r} is invalid: expected {expected!r}"
                                     + (f" for the columns {','.join(layout.columns)}"
                                        if key == "direction_mode" else ""))
    try:
        p1, low, high = (float(header[key]) for key in ("p1_rad_per_m", "travel_min_m", "travel_max_m"))
    except (TypeError, ValueError) as err:
        raise ConfigurationError(
            f"{source}: p1_rad_per_m, travel_min_m and travel_max_m must be numbers: {err}"
        ) from None
    names = ("positions", *layout.columns[1:])
    values = [_numbers(column, name, source) for column, name in zip(columns, names, strict=True)]
    tables = [CorrectionTable(values[0], values[i], values[i + 1], p1, low, high) for i in range(1, len(values), 2)]
    table: Correction = tables[0] if len(tables) == 1 else DirectionalCorrection(*tables)
    written = table.header()
    for key in ("count", "start_m", "step_m"):
        stated, actual = header[key], written[key]
        if stated is not None and not _is_number(stated):
            raise ConfigurationError(f"{source}: header {key} = {stated!r} is invalid: expected a number")
        same = (
            stated == actual
            if stated is None or actual is None
            else math.isclose(float(stated), float(actual), rel_tol=1e-9, abs_tol=1e-12)
        )
        if not same:
            raise ConfigurationError(
                f"{source}: {key} = {stated!r} does not match the table's columns, which give {actual!r}"
            )
    return table


def read_correction_yaml(path: PathLike) -> Correction:
    """Read and validate a correction written by `write_correction_yaml` (either layout).

    Raises
    ------
    ConfigurationError
        For a file that is not UTF-8 YAML (or has anchors, aliases or too deep a nesting), a document without
        ``correction_table``, a missing or wrong header entry, a column or header value that is not a number, a
        header that does not match the columns, or a table that fails `CorrectionTable`'s checks.
    OSError
        The file cannot be read, is not a regular file or is larger than `MAX_FILE_BYTES`.
    """
    try:
        document = load_yaml_text(_read_text(path), name=str(path))
    except yaml.YAMLError as err:
        raise ConfigurationError(f"{path}: not valid YAML: {' '.join(str(err).split())}") from None
    if not isinstance(document, dict) or not isinstance(document.get("correction_table"), dict):
        raise ConfigurationError(f"{path}: expected a mapping with a 'correction_table' mapping")
    body = document["correction_table"]
    layout = _LAYOUTS[1] if body.get("direction_mode") == DIRECTIONAL_MODE else _LAYOUTS[0]
    missing = [key for key in layout.yaml_keys if not isinstance(body.get(key), list)]
    if missing:
        raise ConfigurationError(f"{path}: correction_table lacks the list(s) {missing}")
    return _table_from_header(body, layout, [body[key] for key in layout.yaml_keys], str(path))


def read_correction_file(path: str | Path) -> Correction:
    """A correction (one table, or a direction-dependent one) from a ``.csv`` or ``.yaml``/``.yml`` file as the
    calibration writes them; ConfigurationError or OSError says why not."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return read_correction_csv(path)
    if suffix in (".yaml", ".yml"):
        return read_correction_yaml(path)
    raise ConfigurationError(f"correction_file {str(path)!r}: expected a .csv or .yaml file")


def read_correction_csv(path: PathLike) -> Correction:
    """Read and validate a correction written by `write_correction_csv` (either layout).

    Raises
    ------
    ConfigurationError
        As `read_correction_yaml`, and for a column row other than ``position,y1_correction,y2_correction``
        (or `DIRECTIONAL_COLUMNS`) or a row that does not hold one number per column.
    """
    header: dict[str, Any] = {}
    body: list[str] = []
    for line in _read_text(path).splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            # Kept as text (numbers are converted where they are used): YAML 1.1 would read 1e-06 as a string.
            text = value.strip()
            header[key.strip()] = None if text == "" else text
        elif line.strip():
            body.append(line)
    rows = list(csv.reader(body))
    layout = next((one for one in _LAYOUTS if rows and tuple(rows[0]) == one.columns), None)
    if layout is None:
        raise ConfigurationError(
            f"{path}: expected the column row {','.join(COLUMNS)} (or {DIRECTIONAL_COLUMN_LABEL}), got "
            f"{','.join(rows[0]) if rows else 'no rows'}"
        )
    k = len(layout.columns)
    short = next((i for i, row in enumerate(rows[1:], start=1) if len(row) != k), None)
    if short is not None:
        raise ConfigurationError(f"{path}: every row must hold {k} numbers (m): row {short} is {rows[short]!r}")
    try:
        values = np.array([[float(v) for v in row] for row in rows[1:]], dtype=float).reshape(-1, k)
    except ValueError as err:
        raise ConfigurationError(f"{path}: every row must hold {k} numbers (m): {err}") from None
    return _table_from_header(header, layout, list(values.T), str(path))
