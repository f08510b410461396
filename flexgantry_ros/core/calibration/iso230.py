"""ISO 230-2 evaluation of a bidirectional sweep: deviations at targets ``P_i``, runs ``j``, directions up and down.

The standard is written for positioning deviations; here the measured quantity is the yaw (E_CY in ISO 230-1
terms) at rest at each target, in rad. Input is one value per sample with its target index ``i``, approach
direction (+1 up, -1 down) and run ``j``; several samples of one dwell (raw laser samples) are first averaged to
the run's deviation ``x_ij``, so dwell means and raw samples give the same result when every dwell has the same
number of samples, and the statistics always describe the scatter between runs, not between samples of a dwell.
A constant offset of all values (the laser's mounting offset) changes only the means, not B, s, R, E, M or A.

Per target ``i`` and direction (↑ up, ↓ down), over the ``n`` runs with data::

    x̄↑_i = mean_j x_ij↑              s↑_i = std_j x_ij↑ (n - 1)          R↑_i = 4 s↑_i    (↓ alike)
    x̄_i = (x̄↑_i + x̄↓_i) / 2         B_i = x̄↑_i - x̄↓_i
    R_i = max(2 s↑_i + 2 s↓_i + |B_i|, R↑_i, R↓_i)

and for the axis::

    B = max_i |B_i|      B̄ = mean_i B_i      R↑ = max_i R↑_i    R↓ = max_i R↓_i    R = max_i R_i
    E↑ = max x̄↑ - min x̄↑    E↓ alike    E = max(x̄↑, x̄↓) - min(x̄↑, x̄↓)     M = max x̄ - min x̄
    A↑ = max(x̄↑ + 2 s↑) - min(x̄↑ - 2 s↑)    A↓ alike    A = max(x̄↑ + 2 s↑, x̄↓ + 2 s↓) - min(x̄↑ - 2 s↑, x̄↓ - 2 s↓)

A sweep in which some target lacks a direction, or has fewer than ``min_runs`` runs in one, is not evaluated: the
gap is never filled. `evaluate_iso230` raises `IncompleteSweepError`, which lists every such target
(`find_gaps` returns the same list without raising).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import CalibrationError, ConfigurationError, require

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class SweepGap:
    """A target and direction with too few runs.

    Attributes
    ----------
    target_index : int
        Index of the target.
    position : float
        Its position, m.
    direction : int
        +1 (up) or -1 (down).
    runs : int
        Number of runs with data found there.
    """

    target_index: int
    position: float
    direction: int
    runs: int

    def __str__(self) -> str:
        arrow = "up" if self.direction > 0 else "down"
        return f"target {self.target_index} ({self.position * 1e3:.3f} mm) {arrow}: {self.runs} run(s)"


class IncompleteSweepError(CalibrationError):
    """Some targets lack data in a direction; `gaps` lists them all."""

    def __init__(self, gaps: tuple[SweepGap, ...], min_runs: int) -> None:
        self.gaps = gaps
        self.min_runs = min_runs
        listed = "; ".join(str(g) for g in gaps)
        super().__init__(
            f"{len(gaps)} target direction(s) have fewer than {min_runs} runs with data, "
            f"so the sweep is not evaluated: {listed}"
        )


@dataclass(frozen=True, eq=False)
class Iso230Result:
    """ISO 230-2 parameters of a bidirectional yaw sweep; per-target arrays have shape (m,), angles in rad.

    Attributes
    ----------
    positions : ndarray
        Target positions ``P_i``, m.
    runs_up, runs_down : ndarray of int
        Runs with data per target and direction.
    mean_up, mean_down : ndarray
        Mean unidirectional deviations x̄↑_i, x̄↓_i.
    mean : ndarray
        Mean bidirectional deviation x̄_i.
    std_up, std_down : ndarray
        Estimators of the unidirectional standard uncertainty s↑_i, s↓_i (n - 1 in the denominator).
    reversal : ndarray
        Reversal value B_i = x̄↑_i - x̄↓_i.
    repeatability_up, repeatability_down : ndarray
        Unidirectional repeatability R↑_i = 4 s↑_i, R↓_i.
    repeatability_bidirectional : ndarray
        Bidirectional repeatability R_i.
    axis_reversal : float
        B = max |B_i|.
    mean_reversal : float
        B̄ = mean B_i (signed).
    axis_repeatability_up, axis_repeatability_down, axis_repeatability : float
        R↑, R↓, R: maxima over the targets.
    systematic_up, systematic_down, systematic : float
        Unidirectional systematic deviations E↑, E↓ and the bidirectional E.
    range_mean : float
        Range of the mean bidirectional deviation M.
    accuracy_up, accuracy_down, accuracy : float
        Unidirectional accuracies A↑, A↓ and the bidirectional A.
    """

    positions: FloatArray
    runs_up: IntArray
    runs_down: IntArray
    mean_up: FloatArray
    mean_down: FloatArray
    mean: FloatArray
    std_up: FloatArray
    std_down: FloatArray
    reversal: FloatArray
    repeatability_up: FloatArray
    repeatability_down: FloatArray
    repeatability_bidirectional: FloatArray
    axis_reversal: float
    mean_reversal: float
    axis_repeatability_up: float
    axis_repeatability_down: float
    axis_repeatability: float
    systematic_up: float
    systematic_down: float
    systematic: float
    range_mean: float
    accuracy_up: float
    accuracy_down: float
    accuracy: float

    def to_dict(self) -> dict[str, float | int | list[float] | list[int]]:
        """Plain Python numbers and lists under unit-suffixed keys, ready for ``yaml.safe_dump``."""
        per_target = {
            "positions_m": self.positions,
            "mean_up_rad": self.mean_up,
            "mean_down_rad": self.mean_down,
            "mean_bidirectional_rad": self.mean,
            "std_up_rad": self.std_up,
            "std_down_rad": self.std_down,
            "reversal_rad": self.reversal,
            "repeatability_up_rad": self.repeatability_up,
            "repeatability_down_rad": self.repeatability_down,
            "repeatability_bidirectional_rad": self.repeatability_bidirectional,
        }
        axis = {
            "axis_reversal_B_rad": self.axis_reversal,
            "mean_reversal_B_rad": self.mean_reversal,
            "repeatability_up_R_rad": self.axis_repeatability_up,
            "repeatability_down_R_rad": self.axis_repeatability_down,
            "repeatability_R_rad": self.axis_repeatability,
            "systematic_up_E_rad": self.systematic_up,
            "systematic_down_E_rad": self.systematic_down,
            "systematic_E_rad": self.systematic,
            "range_M_rad": self.range_mean,
            "accuracy_up_A_rad": self.accuracy_up,
            "accuracy_down_A_rad": self.accuracy_down,
            "accuracy_A_rad": self.accuracy,
        }
        result: dict[str, float | int | list[float] | list[int]] = {
            key: [float(v) for v in values] for key, values in per_target.items()
        }
        result["runs_up"] = [int(v) for v in self.runs_up]
        result["runs_down"] = [int(v) for v in self.runs_down]
        result.update({key: float(value) for key, value in axis.items()})
        return result

    @classmethod
    def from_dict(cls, document: Mapping[str, Any]) -> Iso230Result:
        """The result from `to_dict` output (e.g. read back from a result file).

        Raises
        ------
        CalibrationError
            A key is missing or a value is not a number (the message names the key).
        """
        fields: dict[str, Any] = {}
        try:
            fields.update({name: np.asarray(document[key], dtype=float) for name, key in _PER_TARGET_KEYS.items()})
            fields.update({name: np.asarray(document[name], dtype=np.int64) for name in ("runs_up", "runs_down")})
            fields.update({name: float(document[key]) for name, key in _AXIS_KEYS.items()})
        except KeyError as exc:
            raise CalibrationError(f"ISO 230-2 result lacks {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"ISO 230-2 result holds a value that is not a number: {exc}") from None
        return cls(**fields)


_PER_TARGET_KEYS = {
    "positions": "positions_m", "mean_up": "mean_up_rad", "mean_down": "mean_down_rad",
    "mean": "mean_bidirectional_rad", "std_up": "std_up_rad", "std_down": "std_down_rad", "reversal": "reversal_rad",
    "repeatability_up": "repeatability_up_rad", "repeatability_down": "repeatability_down_rad",
    "repeatability_bidirectional": "repeatability_bidirectional_rad",
}
_AXIS_KEYS = {
    "axis_reversal": "axis_reversal_B_rad", "mean_reversal": "mean_reversal_B_rad",
    "axis_repeatability_up": "repeatability_up_R_rad", "axis_repeatability_down": "repeatability_down_R_rad",
    "axis_repeatability": "repeatability_R_rad", "systematic_up": "systematic_up_E_rad",
    "systematic_down": "systematic_down_E_rad", "systematic": "systematic_E_rad", "range_mean": "range_M_rad",
    "accuracy_up": "accuracy_up_A_rad", "accuracy_down": "accuracy_down_A_rad", "accuracy": "accuracy_A_rad",
}


def _cells(
    n_targets: int, target_index: ArrayLike, direction: ArrayLike, run: ArrayLike, value: ArrayLike | None
) -> FloatArray:
    """Run deviations ``x_ij`` per (target, direction up/down, run), shape (m, 2, runs); NaN where none."""
    index = np.asarray(target_index)
    arrays = [index, np.asarray(direction), np.asarray(run)]
    values = np.zeros(index.shape) if value is None else np.asarray(value, dtype=float)
    if any(a.ndim != 1 for a in arrays) or values.ndim != 1 or len({a.size for a in arrays} | {values.size}) != 1:
        raise CalibrationError(
            "target_index, direction, run and value must be 1-D arrays of one length (one entry per sample), got "
            f"shapes {[a.shape for a in arrays]} and {values.shape}"
        )
    if index.size and not all(np.issubdtype(a.dtype, np.integer) for a in arrays):
        raise CalibrationError(
            f"target_index, direction and run must be integer arrays, got dtypes {[str(a.dtype) for a in arrays]}"
        )
    index, dirs, runs = (a.astype(np.int64) for a in arrays)
    used = index != -1
    index, dirs, runs, values = index[used], dirs[used], runs[used], values[used]
    checks = (
        ((index >= 0) & (index < n_targets), f"target_index in [0, {n_targets}) or -1 (not a target sample)", index),
        ((dirs == 1) | (dirs == -1), "direction +1 (up) or -1 (down)", dirs),
        (runs >= 0, "run >= 0", runs),
        (np.isfinite(values), "finite values", values),
    )
    for ok, expected, data in checks:
        if not np.all(ok):
            bad = int(np.argmax(~ok))
            raise CalibrationError(
                f"expected {expected}, got {int(np.sum(~ok))} sample(s) outside it, the first being {data[bad]!r}"
            )
    # Run numbers need not be contiguous (a run may be missing everywhere): cells are indexed by their rank.
    run_ids, run_rank = np.unique(runs, return_inverse=True)
    n_runs = max(run_ids.size, 1)
    cell = (index * 2 + (dirs < 0)) * n_runs + run_rank.reshape(-1)
    size = n_targets * 2 * n_runs
    counts = np.bincount(cell, minlength=size)
    sums = np.bincount(cell, weights=values, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / counts, np.nan)
    result: FloatArray = means.reshape(n_targets, 2, n_runs)
    return result


def _check_targets(positions: ArrayLike) -> FloatArray:
    targets = np.asarray(positions, dtype=float)
    if targets.ndim != 1 or targets.size < 2 or not np.all(np.isfinite(targets)):
        raise ConfigurationError(f"positions must be >= 2 finite target positions in m, got {positions!r}")
    return targets


def _gaps(targets: FloatArray, cells: FloatArray, min_runs: int) -> tuple[SweepGap, ...]:
    runs = np.sum(np.isfinite(cells), axis=2)
    lacking = np.argwhere(runs < min_runs)
    return tuple(SweepGap(int(i), float(targets[i]), 1 if d == 0 else -1, int(runs[i, d])) for i, d in lacking)


def _check_min_runs(min_runs: int) -> None:
    require(not isinstance(min_runs, bool) and isinstance(min_runs, int) and min_runs >= 2, "min_runs", min_runs,
            "an integer >= 2 (s needs n - 1 >= 1)")


def find_gaps(
    positions: ArrayLike, target_index: ArrayLike, direction: ArrayLike, run: ArrayLike, min_runs: int = 2
) -> tuple[SweepGap, ...]:
    """Targets and directions with fewer than `min_runs` runs with data; empty when the sweep is complete.

    Parameters as `evaluate_iso230` (no values needed).
    """
    _check_min_runs(min_runs)
    targets = _check_targets(positions)
    return _gaps(targets, _cells(targets.size, target_index, direction, run, None), min_runs)


def evaluate_iso230(
    positions: ArrayLike,
    target_index: ArrayLike,
    direction: ArrayLike,
    run: ArrayLike,
    value: ArrayLike,
    min_runs: int = 2,
) -> Iso230Result:
    """ISO 230-2 parameters of a bidirectional sweep.

    Parameters
    ----------
    positions : array_like, shape (m,)
        Target positions, m (m >= 2); `target_index` indexes them.
    target_index : array_like of int, shape (n,)
        Target of each sample; -1 marks a sample that belongs to no target and is skipped (as
        `flexgantry_ros.core.protocols.sweep.SweepKeys` marks them).
    direction : array_like of int, shape (n,)
        Approach direction of each sample, +1 (up) or -1 (down).
    run : array_like of int, shape (n,)
        0-based run of each sample.
    value : array_like, shape (n,)
        Measured yaw, rad: one dwell mean per (target, direction, run), or raw samples (averaged per dwell).
    min_runs : int
        Fewest runs per target and direction, >= 2.

    Returns
    -------
    Iso230Result

    Raises
    ------
    IncompleteSweepError
        Listing every target and direction with fewer than `min_runs` runs.
    CalibrationError
        For arrays of different lengths, non-integer keys, keys out of range or non-finite values.
    ConfigurationError
        For invalid `positions` or `min_runs`.
    """
    _check_min_runs(min_runs)
    targets = _check_targets(positions)
    cells = _cells(targets.size, target_index, direction, run, value)
    gaps = _gaps(targets, cells, min_runs)
    if gaps:
        raise IncompleteSweepError(gaps, min_runs)
    runs = np.sum(np.isfinite(cells), axis=2)
    means = np.nanmean(cells, axis=2)
    stds = np.nanstd(cells, axis=2, ddof=1)
    mean_up, mean_down = means[:, 0], means[:, 1]
    std_up, std_down = stds[:, 0], stds[:, 1]
    reversal = mean_up - mean_down
    bidirectional = 0.5 * (mean_up + mean_down)
    rep_up, rep_down = 4.0 * std_up, 4.0 * std_down
    rep_bi = np.maximum.reduce([2.0 * std_up + 2.0 * std_down + np.abs(reversal), rep_up, rep_down])
    upper_up, upper_down = mean_up + 2.0 * std_up, mean_down + 2.0 * std_down
    lower_up, lower_down = mean_up - 2.0 * std_up, mean_down - 2.0 * std_down
    return Iso230Result(
        positions=targets,
        runs_up=runs[:, 0].astype(np.int64),
        runs_down=runs[:, 1].astype(np.int64),
        mean_up=mean_up,
        mean_down=mean_down,
        mean=bidirectional,
        std_up=std_up,
        std_down=std_down,
        reversal=reversal,
        repeatability_up=rep_up,
        repeatability_down=rep_down,
        repeatability_bidirectional=rep_bi,
        axis_reversal=float(np.max(np.abs(reversal))),
        mean_reversal=float(np.mean(reversal)),
        axis_repeatability_up=float(np.max(rep_up)),
        axis_repeatability_down=float(np.max(rep_down)),
        axis_repeatability=float(np.max(rep_bi)),
        systematic_up=float(np.ptp(mean_up)),
        systematic_down=float(np.ptp(mean_down)),
        systematic=float(np.ptp(means)),
        range_mean=float(np.ptp(bidirectional)),
        accuracy_up=float(np.max(upper_up) - np.min(lower_up)),
        accuracy_down=float(np.max(upper_down) - np.min(lower_down)),
        accuracy=float(max(np.max(upper_up), np.max(upper_down)) - min(np.min(lower_up), np.min(lower_down))),
    )
