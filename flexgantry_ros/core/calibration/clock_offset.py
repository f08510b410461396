"""The offset between the laser PC's clock and the axes' clock, estimated from the data themselves.

On the real machine the laser interferometer is read by its own PC, which exports time-stamped readings
(`flexgantry_ros.core.io.laser_import`); the axes are recorded on the controller's clock. The two clocks differ by an
unknown offset ``τ``: a reading stamped ``t_L`` by the laser PC was taken at ``t_L + τ`` on the axes' clock.

Section 5.1: the measured yaw follows the encoders' relative position, φ ≈ p1·x_rel + p0 (Eq. 1 with p1 = 1/d_G),
x_rel = x1 − x2 interpolated at the reading's time. Over a step profile x_rel changes at every move, so only the true
offset lines the yaw's steps up with the encoders'. `estimate_clock_offset` fits, for each candidate ``τ``, the
linear model to the readings that fall in the axes' record:

1. a coarse search over every ``τ`` (step: the readings' median interval, or coarser so that at most
   `MAX_COARSE_LAGS` are tried) at which the two records overlap over at least ``min_overlap`` of the shorter one,
   with the encoders interpolated linearly, for the least fraction of the yaw's variance left unexplained (not
   the least residual: an export longer than the axes' record holds readings at rest, which p1 = 0 fits to their
   noise);
2. a refinement of the least mean squared residual, bounded to one coarse step on either side of the best
   candidate, to 0.1 µs, with the encoders interpolated linearly: the estimate, as the calibration pairs each
   reading with linearly interpolated encoders; and again with a shape-preserving cubic (PCHIP). The drives move
   smoothly between encoder samples; how far the two estimates differ is what the interpolation between encoder
   samples decides, a term of the uncertainty.

The deepest coarse minima outside the best one's valley are refined as well: the best of them is the runner-up.

The uncertainty (one standard deviation) combines, in quadrature, the interpolation term |τ_PCHIP − τ_linear| and
the larger of two statistical ones: the profile-likelihood interval (where the mean squared residual exceeds its
minimum by one residual variance over the degrees of freedom; the variance weighted by each reading's sensitivity
to τ, since the readings on the moves carry τ, and inflated by (1 + ρ)/(1 − ρ) for the residuals' lag-1
autocorrelation ρ), which unlike the curvature also holds for the V-shaped minimum of readings taken at the
encoders' own instants; and a moving-block bootstrap (`BOOTSTRAP_REPLICATES` resamples of blocks of
`BOOTSTRAP_BLOCK` consecutive readings, seeded).

p1's sign is left free: no sign convention of the laser is assumed.

Two models of the yaw, each a design-matrix builder under the one search, uncertainty and refusal path above
(``ClockOffsetOptions.model``; ``auto``, the default, takes the sweep model when x_lin's range over the axes'
record exceeds `AUTO_SWEEP_RATIO` times x_rel's, else the step model; `ClockOffset.model` says which was used):

- ``step`` (Section 5.1): φ = p1·x_rel + p0, as above.
- ``sweep`` (Section 5.2): φ = p1·x_rel + g_d(x_lin), x_lin = (x1 + x2)/2, with g_+ and g_− uniform cubic
  B-splines of x_lin (knots every ``knot_spacing``, default 10 mm, half the sweep's target interval: the rails'
  curve is smooth over that), one per direction of the last motion d, taken from the encoders' x_lin through a play
  operator of width ``reversal_play`` (the machine's reversal term switches within it; the readings between the
  two encoder samples where d changes are not used: their label would flip with their stamps' jitter, and the
  reversal's jump of the yaw would pin the estimate to those few readings). A sweep's x_rel is not 0
  in its second pass: the correction table shifts it from target to target, which the p1 term carries, so both
  passes share one model (p1 comes out as the table's). The readings on the moves carry τ: at a wrong τ they are
  paired with the wrong x_lin, which no curve of x_lin fits together with the dwells' readings. Solved through
  the normal equations, banded (`_BandedDesign`). The coarse step is `SWEEP_COARSE_STEP` (each candidate is a
  fit), its best is searched again on a grid of the readings' interval within a coarse step, and the refinement
  and the uncertainty's searches stay within one interval of it; `SWEEP_BOOTSTRAP_REPLICATES` replicates.
  A sweep of one pass only (or a few of its targets) is refused: its yaw is a curve of x_lin at offsets one or
  more targets' move and dwell apart, too (no free level per dwell is fitted for the same reason: a shift by one
  move and dwell would only relabel them); the second pass's x_rel tells them apart.

The estimate is refused (`OffsetUndetermined`) when the data do not determine it: too few readings in the overlap,
no ``τ`` with enough overlap, a best fit explaining less than ``min_explained`` of the yaw's variance (step: x_rel
constant, a yaw that does not follow it; sweep: a curve too flat against the noise, or only noise), a best ``τ``
at an end of the range searched, a best one's valley that takes in every ``τ`` searched (a fit about as good at
every offset: a sweep of one pass), another ``τ`` outside the
best one's valley that leaves unexplained less than ``ambiguity_ratio`` times the best's fraction of the yaw's
variance (several minima of equal depth, e.g. an export of one repetition of the profile, which fits the others as
well), or an uncertainty above ``max_uncertainty``.

An offset given instead of estimated is held to the same overlap (`check_offset`): at least ``min_overlap`` of the
shorter record shared and `MIN_READINGS` readings on encoder data, or it is refused.

The PC's clock also jitters: `estimate_stamp_uncertainty` says from the export's intervals how far its stamps lie
from the readings' instants, the calibration's ``yaw_stamp_uncertainty`` (a dwell's window then holds a reading
fewer, or more, than on one clock; `flexgantry_ros.core.calibration.pivot.readings_expected`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator
from scipy.linalg import solveh_banded
from scipy.optimize import brentq, minimize_scalar

from flexgantry_ros.core.errors import CalibrationError, require
from flexgantry_ros.core.timeseries import NS_PER_S

#: Most candidate offsets the coarse search evaluates; a longer range is searched with a coarser step.
MAX_COARSE_LAGS = 20_000
#: Fewest readings in the overlap for any estimate.
MIN_READINGS = 20
#: The bootstrap of the statistical uncertainty: replicates, readings per block, seed (the same data give the same
#: uncertainty).
BOOTSTRAP_REPLICATES = 50
BOOTSTRAP_BLOCK = 50
BOOTSTRAP_SEED = 11
#: Coarse minima outside the best one's valley that are refined to find the runner-up.
RUNNER_UP_CANDIDATES = 5
#: The sweep model's coarse step, s (or the readings' interval, if longer): each candidate is a least-squares fit of
#: the curves, and the valley of the true offset is wider than this (on the emulated sweeps of 1a and 2b the
#: unexplained fraction stays within 1.4 times its least over ±1 s, and below twice it over ±4 s); its best is then
#: refined on a grid of the readings' interval within one coarse step, before the bounded refinement.
SWEEP_COARSE_STEP = 2.0
#: The sweep model's bootstrap replicates (each a refinement of some 30 fits).
SWEEP_BOOTSTRAP_REPLICATES = 20
#: The sweep model's normal equations get this fraction of their largest diagonal entry added to the band's
#: diagonal, so that a curve's coefficient that hardly any reading touches stays determined (near 0).
RIDGE = 1e-10
#: ``model: auto`` takes the sweep model when x_lin's range over the axes' record exceeds this multiple of x_rel's.
AUTO_SWEEP_RATIO = 10.0
#: The models (`ClockOffsetOptions.model`).
MODELS = ("auto", "step", "sweep")
#: What each model fits the yaw φ with.
MODEL_FORMULAS = {"step": "p1·x_rel + p0", "sweep": "p1·x_rel + g_d(x_lin)"}


class OffsetUndetermined(CalibrationError):
    """The data do not determine the clock offset: the message says why and what would."""


@dataclass(frozen=True)
class ClockOffsetOptions:
    """How `estimate_clock_offset` searches and when it refuses (module docstring).

    Attributes
    ----------
    min_overlap : float
        Least fraction of the shorter record's span that the two records must share at a candidate offset, in (0, 1].
    offset_range : tuple of float, or None
        ``(low, high)``: search only offsets in this range, s (laser stamp + offset = axes stamp); None: every offset
        with enough overlap.
    ambiguity_ratio : float
        A candidate outside the best one's valley that leaves less than this multiple of the best's unexplained
        fraction of the yaw's variance makes the estimate ambiguous (> 1).
    min_explained : float
        Least fraction of the yaw's variance the best fit must explain, in [0, 1).
    max_uncertainty : float or None
        Largest accepted uncertainty, s; None: half the readings' median interval.
    max_encoder_gap : float
        A reading between two encoder samples further apart than this is not used, s (> 0).
    model : str
        ``step``: φ = p1·x_rel + p0 (Section 5.1); ``sweep``: φ = p1·x_rel + g_d(x_lin) (Section 5.2, one curve per
        direction of motion); ``auto``: the sweep model when x_lin's range over the axes' record exceeds
        `AUTO_SWEEP_RATIO` times x_rel's, else the step model.
    knot_spacing : float
        The sweep model: the interval of the curves' uniform cubic B-spline knots over x_lin, m (> 0).
    reversal_play : float
        The sweep model: the direction of motion is that of the last travel beyond this play (backlash) width of
        x_lin, m (> 0; more than the machine's reversal takes to switch, less than a sweep's overrun).
    """

    min_overlap: float = 0.9
    offset_range: tuple[float, float] | None = None
    ambiguity_ratio: float = 2.0
    min_explained: float = 0.9
    max_uncertainty: float | None = None
    max_encoder_gap: float = 1.0
    model: str = "auto"
    knot_spacing: float = 0.01
    reversal_play: float = 1e-4

    def __post_init__(self) -> None:
        checks: list[tuple[str, object, bool, str]] = [
            ("min_overlap", self.min_overlap, 0.0 < self.min_overlap <= 1.0, "a fraction in (0, 1]"),
            ("ambiguity_ratio", self.ambiguity_ratio, self.ambiguity_ratio > 1.0, "a ratio > 1"),
            ("min_explained", self.min_explained, 0.0 <= self.min_explained < 1.0, "a fraction in [0, 1)"),
            ("max_uncertainty", self.max_uncertainty,
             self.max_uncertainty is None or (math.isfinite(self.max_uncertainty) and self.max_uncertainty > 0.0),
             "an interval > 0 s"),
            ("max_encoder_gap", self.max_encoder_gap,
             math.isfinite(self.max_encoder_gap) and self.max_encoder_gap > 0.0, "an interval > 0 s"),
            ("model", self.model, self.model in MODELS, f"one of {', '.join(MODELS)}"),
            ("knot_spacing", self.knot_spacing, math.isfinite(self.knot_spacing) and self.knot_spacing > 0.0,
             "a length > 0 m"),
            ("reversal_play", self.reversal_play, math.isfinite(self.reversal_play) and self.reversal_play > 0.0,
             "a length > 0 m"),
        ]
        if self.offset_range is not None:
            low, high = self.offset_range
            checks.append(("offset_range", self.offset_range,
                           math.isfinite(low) and math.isfinite(high) and low < high, "low < high, in s"))
        for name, value, ok, expected in checks:
            require(ok, name, value, expected)


@dataclass(frozen=True)
class AxesRecord:
    """The two Y drives' encoder readings on the axes' clock.

    Attributes
    ----------
    stamps_ns : tuple of two int64 arrays, shapes (n1,), (n2,)
        Stamps of x1 (y1) and x2 (y2), ns, increasing.
    positions : tuple of two float arrays, shapes (n1,), (n2,)
        The readings, m.
    left_out : int
        Readings left out as the calibration leaves them out: recorded twice (the same stamp and position: held
        once) or late (older than a reading before them in the bag).
    """

    stamps_ns: tuple[NDArray[np.int64], NDArray[np.int64]]
    positions: tuple[NDArray[np.float64], NDArray[np.float64]]
    left_out: int = 0


@dataclass(frozen=True)
class ClockOffset:
    """An estimated clock offset: laser stamp + `offset_ns` = axes stamp.

    Attributes
    ----------
    offset_ns : int
        The estimate, ns.
    uncertainty : float
        Its standard uncertainty, s: statistical and interpolation terms combined (module docstring).
    statistical : float
        The statistical term, s.
    interpolation : float
        The interpolation term |τ_PCHIP − τ_linear|, s.
    coefficients : tuple of float
        The model's coefficients at the estimate: ``(p1 rad/m, p0 rad)`` (step model), ``(p1 rad/m,)`` (sweep
        model; its curves' coefficients are not given).
    residual_rms : float
        RMS of the residuals at the estimate, rad.
    explained : float
        Fraction of the yaw's variance the fit explains.
    readings : int
        Readings used (in the overlap, with encoder data).
    overlap : float
        Fraction of the shorter record's span the two share at the estimate.
    sample_period : float
        The readings' median interval, s.
    searched : tuple of float
        The range of offsets searched, s.
    runner_up : float or None
        The best offset outside the estimate's valley, s (None when every other candidate lies in it).
    runner_up_ratio : float
        The fraction of the yaw's variance it leaves unexplained over the estimate's (inf when there is none).
    model : str
        The model the estimate comes from: ``step`` or ``sweep``.
    """

    offset_ns: int
    uncertainty: float
    statistical: float
    interpolation: float
    coefficients: tuple[float, ...]
    residual_rms: float
    explained: float
    readings: int
    overlap: float
    sample_period: float
    searched: tuple[float, float]
    runner_up: float | None
    runner_up_ratio: float
    model: str = "step"

    @property
    def offset(self) -> float:
        """The estimate, s."""
        return self.offset_ns / NS_PER_S


Interpolant = Callable[[NDArray[np.float64]], NDArray[np.float64]]


class _BandedDesign:
    """A design matrix of dense columns and a band: row i holds ``values[i, k]`` in the band's column
    ``first[i] + k`` (the B-spline basis of the sweep model's curves), solved through its normal equations."""

    def __init__(self, dense: NDArray[np.float64], first: NDArray[np.intp], values: NDArray[np.float64],
                 width: int) -> None:
        self.dense, self.first, self.values, self.width = dense, first, values, width
        self.shape = (int(dense.shape[0]), int(dense.shape[1]) + width)

    def __matmul__(self, coef: NDArray[np.float64]) -> NDArray[np.float64]:
        q, band = self.dense.shape[1], self.values.shape[1]
        block = coef[q:][self.first[:, None] + np.arange(band)]
        return np.asarray(self.dense @ coef[:q] + (self.values * block).sum(axis=1), dtype=np.float64)

    def solve(self, y: NDArray[np.float64], weights: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The (weighted) least-squares coefficients from the normal equations: the band's block by a banded
        Cholesky factorization (a column no reading touches is held at 0), the dense columns (scaled to unit rms)
        through its Schur complement."""
        n, q = self.dense.shape
        band, width = self.values.shape[1], self.width
        w = np.ones(n) if weights is None else weights
        scale = np.sqrt((self.dense ** 2).mean(axis=0))
        scale[scale == 0.0] = 1.0
        dense = self.dense / scale
        starts = width - band + 1
        # The band's block in LAPACK's upper banded storage: banded[band - 1 + i - j, j] = block[i, j].
        banded = np.zeros((band, width))
        cross = np.zeros((width, q))
        rhs = np.zeros(width)
        for k in range(band):
            wv = w * self.values[:, k]
            rhs[k:k + starts] += np.bincount(self.first, wv * y, minlength=starts)
            for c in range(q):
                cross[k:k + starts, c] += np.bincount(self.first, wv * dense[:, c], minlength=starts)
            for m in range(k, band):
                banded[band - 1 - (m - k), m:m + starts] += np.bincount(self.first, wv * self.values[:, m],
                                                                        minlength=starts)
        diagonal = banded[band - 1]
        unused = diagonal <= 1e-12 * diagonal.max()
        banded[band - 1] += RIDGE * diagonal.max()  # a column few readings touch may still be degenerate
        banded[:, unused] = 0.0
        for offset in range(1, band):  # the entries of the unused columns' rows, too
            banded[band - 1 - offset, offset:][unused[:-offset]] = 0.0
        banded[band - 1, unused] = 1.0
        cross[unused] = 0.0
        rhs[unused] = 0.0
        try:
            solved = solveh_banded(banded, np.column_stack([rhs, cross]))
        except np.linalg.LinAlgError:
            full = np.diag(banded[band - 1])
            for offset in range(1, band):
                upper = np.diag(banded[band - 1 - offset, offset:], offset)
                full += upper + upper.T
            solved = np.linalg.lstsq(full, np.column_stack([rhs, cross]), rcond=None)[0]
        schur = (dense * w[:, None]).T @ dense - cross.T @ solved[:, 1:]
        coef_dense = np.linalg.lstsq(schur, dense.T @ (w * y) - cross.T @ solved[:, 0], rcond=None)[0]
        coef = np.concatenate([coef_dense / scale, solved[:, 0] - solved[:, 1:] @ coef_dense])
        return coef


Design = NDArray[np.float64] | _BandedDesign


class _StepModel:
    """Section 5.1: φ = p1·x_rel + p0."""

    name = "step"
    coarse_step: float | None = None
    grid_refinement = False
    bootstrap_replicates = BOOTSTRAP_REPLICATES
    follows = MODEL_FORMULAS["step"]
    needs = "x_rel must change during the record (a step profile)"
    ambiguous = "the yaw's steps do not tell the offsets apart"

    def design(self, problem: _Problem, u: NDArray[np.float64], ok: NDArray[np.bool_],
               interp: tuple[Interpolant, Interpolant]) -> tuple[NDArray[np.bool_], Design]:
        x1, x2 = (f(u[ok]) for f in interp)
        return ok, np.column_stack([x1 - x2, np.ones(len(x1))])

    def coarse(self, problem: _Problem, deltas: NDArray[np.float64]) -> NDArray[np.float64]:
        """`_Problem.unexplained` at each candidate, encoders interpolated linearly, vectorized."""
        out = np.empty(len(deltas))
        # Candidates in chunks, each with only the readings that can fall in the axes' record for one of them: an
        # export much longer than the axes' record costs its length once, not once per candidate.
        t, start, end = problem.t, problem.start, problem.end
        per_chunk = int(np.searchsorted(t, t[0] + (end - start), side="right"))
        chunk = max(1, 2_000_000 // max(per_chunk, 1))
        for k in range(0, len(deltas), chunk):
            d = deltas[k:k + chunk, None]
            i0 = int(np.searchsorted(t, start - float(d[-1, 0]), side="left"))
            i1 = int(np.searchsorted(t, end - float(d[0, 0]), side="right"))
            u = t[None, i0:i1] + d
            ok = problem.valid(u.ravel()).reshape(u.shape)
            x = np.where(ok, np.interp(u, problem.axes_t[0], problem.axes_x[0])
                         - np.interp(u, problem.axes_t[1], problem.axes_x[1]), 0.0)
            y = np.where(ok, problem.yaw[None, i0:i1], 0.0)
            n = ok.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                mx, my = x.sum(axis=1) / n, y.sum(axis=1) / n
                sxx = (np.where(ok, x - mx[:, None], 0.0) ** 2).sum(axis=1)
                syy = (np.where(ok, y - my[:, None], 0.0) ** 2).sum(axis=1)
                sxy = (np.where(ok, (x - mx[:, None]) * (y - my[:, None]), 0.0)).sum(axis=1)
                rss = np.where(sxx > 0.0, syy - sxy ** 2 / sxx, syy)
                out[k:k + chunk] = np.where((n > 3) & (syy > 0.0), np.maximum(rss, 0.0) / syy, np.inf)
        return out


class _SweepModel:
    """Section 5.2: φ = p1·x_rel + g_d(x_lin), g_+ and g_− uniform cubic B-splines of x_lin = (x1 + x2)/2 (knots
    every ``knot_spacing`` over the record's range of x_lin), d the direction of the last motion beyond
    ``reversal_play`` (a play operator on the encoders' x_lin; readings before the first such motion, and those
    between the two encoder samples where it changes, are not used)."""

    name = "sweep"
    coarse_step: float | None = SWEEP_COARSE_STEP
    grid_refinement = True
    bootstrap_replicates = SWEEP_BOOTSTRAP_REPLICATES
    follows = MODEL_FORMULAS["sweep"]
    needs = ("the yaw must follow x_lin over the sweep well above the laser's noise (a curve too flat, or only "
             "noise, does not carry the offset)")
    ambiguous = ("a curve of x_lin fits the yaw as well at offsets one or more targets' move and dwell apart: the "
                 "export must hold both passes of the sweep, whose correction table changes x_rel from target to "
                 "target")

    def __init__(self, axes_t: tuple[NDArray[np.float64], NDArray[np.float64]],
                 axes_x: tuple[NDArray[np.float64], NDArray[np.float64]], options: ClockOffsetOptions) -> None:
        self.stamps = axes_t[0]
        x_lin = 0.5 * (axes_x[0] + np.interp(axes_t[0], axes_t[1], axes_x[1]))
        half = 0.5 * options.reversal_play
        state = np.zeros(len(x_lin), dtype=np.intp)
        play, direction = float(x_lin[0]), 0
        for i, x in enumerate(x_lin.tolist()):
            if x - play > half:
                play, direction = x - half, 1
            elif play - x > half:
                play, direction = x + half, -1
            state[i] = direction
        self.state = state
        self.low = float(x_lin.min())
        self.spacing = options.knot_spacing
        self.intervals = max(1, math.ceil((float(x_lin.max()) - self.low) / self.spacing))
        self.basis = self.intervals + 3

    def design(self, problem: _Problem, u: NDArray[np.float64], ok: NDArray[np.bool_],
               interp: tuple[Interpolant, Interpolant]) -> tuple[NDArray[np.bool_], Design]:
        i = np.clip(np.searchsorted(self.stamps, u, side="right") - 1, 0, len(self.stamps) - 1)
        direction = self.state[i]
        # A reading between the encoder samples where the direction changes may be either side of the machine's
        # reversal (its yaw jumps there): not used, or its label would flip with its stamp's jitter.
        ok = ok & (direction != 0) & (self.state[np.minimum(i + 1, len(self.stamps) - 1)] == direction)
        x1, x2 = (f(u[ok]) for f in interp)
        position = (0.5 * (x1 + x2) - self.low) / self.spacing
        j = np.clip(np.floor(position).astype(np.intp), 0, self.intervals - 1)
        s = np.clip(position - j, 0.0, 1.0)
        values = np.column_stack([(1 - s) ** 3, 3 * s ** 3 - 6 * s ** 2 + 4, -3 * s ** 3 + 3 * s ** 2 + 3 * s + 1,
                                  s ** 3]) / 6.0
        first = j + np.where(direction[ok] > 0, 0, self.basis)
        return ok, _BandedDesign((x1 - x2)[:, None], first, values, 2 * self.basis)

    def coarse(self, problem: _Problem, deltas: NDArray[np.float64]) -> NDArray[np.float64]:
        """`_Problem.unexplained` at each candidate."""
        return np.array([problem.unexplained(float(d)) for d in deltas])


class _Problem:
    """The least-squares problem in the offset: readings on the laser's clock against the axes' record.

    Times are in s, the laser's relative to its first reading, the axes' relative to their first encoder sample, so
    that float64 keeps sub-µs resolution whatever the epochs; ``delta`` = offset − (axes origin − laser origin).
    """

    def __init__(self, laser_ns: NDArray[np.int64], yaw: NDArray[np.float64], axes: AxesRecord,
                 options: ClockOffsetOptions) -> None:
        self.options = options
        self.laser_origin = int(laser_ns[0])
        self.axes_origin = int(min(s[0] for s in axes.stamps_ns))
        self.t = (laser_ns - self.laser_origin) / NS_PER_S
        self.yaw = yaw
        self.axes_t = tuple((s - self.axes_origin) / NS_PER_S for s in axes.stamps_ns)
        self.axes_x = axes.positions
        self.start = max(float(t[0]) for t in self.axes_t)
        self.end = min(float(t[-1]) for t in self.axes_t)
        self.linear: tuple[Interpolant, Interpolant] = tuple(  # type: ignore[assignment]
            (lambda u, t=t, x=x: np.interp(u, t, x)) for t, x in zip(self.axes_t, self.axes_x, strict=True))
        self.pchip: tuple[Interpolant, Interpolant] = tuple(
            PchipInterpolator(t, x, extrapolate=False) for t, x in zip(self.axes_t, self.axes_x, strict=True))
        model = options.model
        if model == "auto":
            x2 = np.interp(self.axes_t[0], self.axes_t[1], self.axes_x[1])
            x_lin, x_rel = np.ptp(0.5 * (self.axes_x[0] + x2)), np.ptp(self.axes_x[0] - x2)
            model = "sweep" if x_lin > AUTO_SWEEP_RATIO * x_rel else "step"
        self.model: _StepModel | _SweepModel = (
            _SweepModel((self.axes_t[0], self.axes_t[1]), self.axes_x, options) if model == "sweep" else _StepModel())

    def shift(self) -> float:
        """offset − delta, s."""
        return (self.axes_origin - self.laser_origin) / NS_PER_S

    def valid(self, u: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The axes' times ``u`` (s) in the axes' record and between encoder samples close enough."""
        ok = (u >= self.start) & (u <= self.end)
        for t in self.axes_t:
            i = np.clip(np.searchsorted(t, u), 1, len(t) - 1)
            ok &= (t[i] - t[i - 1]) <= self.options.max_encoder_gap
        return ok

    def design(self, delta: float, interp: tuple[Interpolant, Interpolant]) -> tuple[NDArray[np.bool_], Design]:
        """The readings used at ``delta`` and the model's design matrix for them, shape (n, p)."""
        u = self.t + delta
        return self.model.design(self, u, self.valid(u), interp)

    def fit(self, delta: float, interp: tuple[Interpolant, Interpolant], weights: NDArray[np.float64] | None = None
            ) -> tuple[float, int, NDArray[np.float64], NDArray[np.bool_], Design]:
        """Mean squared residual (rad²), readings, coefficients, readings used and design matrix at ``delta``;
        ``weights`` (shape (n_readings,)) count each reading so many times (a bootstrap's resample)."""
        ok, a = self.design(delta, interp)
        n, p = int(a.shape[0]), int(a.shape[1])
        if n <= p + 1:
            return math.inf, n, np.zeros(p), ok, a
        y = self.yaw[ok]
        if isinstance(a, _BandedDesign):
            w_ok = None if weights is None else weights[ok]
            coef = a.solve(y, w_ok)
            residual = y - a @ coef
            if w_ok is None:
                return float(residual @ residual) / (n - p), n, coef, ok, a
            return float(w_ok @ residual ** 2) / max(float(w_ok.sum()) - p, 1.0), n, coef, ok, a
        if weights is None:
            coef = np.asarray(np.linalg.lstsq(a, y, rcond=None)[0], dtype=np.float64)
            residual = y - a @ coef
            return float(residual @ residual) / (n - p), n, coef, ok, a
        w = weights[ok]
        root = np.sqrt(w)
        coef = np.asarray(np.linalg.lstsq(a * root[:, None], y * root, rcond=None)[0], dtype=np.float64)
        residual = y - a @ coef
        return float(w @ residual ** 2) / max(float(w.sum()) - p, 1.0), n, coef, ok, a

    def unexplained(self, delta: float) -> float:
        """The fraction of the yaw's variance that the fit at ``delta`` leaves unexplained (inf: no fit)."""
        variance, n, _, ok, a = self.fit(delta, self.linear)
        y = self.yaw[ok]
        total = float(((y - y.mean()) ** 2).sum()) if n else 0.0
        return variance * (n - a.shape[1]) / total if total > 0.0 and math.isfinite(variance) else math.inf

    def overlap(self, delta: float) -> float:
        laser_span = float(self.t[-1] - self.t[0])
        axes_span = self.end - self.start
        shared = min(float(self.t[-1]) + delta, self.end) - max(float(self.t[0]) + delta, self.start)
        return max(shared, 0.0) / min(laser_span, axes_span)

    def coarse(self, deltas: NDArray[np.float64]) -> NDArray[np.float64]:
        """`unexplained` at each candidate ``delta``, encoders interpolated linearly."""
        return self.model.coarse(self, deltas)


def _checked(laser_ns: ArrayLike, yaw: ArrayLike, axes: AxesRecord
             ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The readings as arrays, once they are fit for the offset (ValueError, or OffsetUndetermined: too few)."""
    t_ns = np.asarray(laser_ns, dtype=np.int64)
    phi = np.asarray(yaw, dtype=np.float64)
    if t_ns.shape != phi.shape or t_ns.ndim != 1:
        raise ValueError(f"laser_ns and yaw must be of one shape (n,), got {t_ns.shape} and {phi.shape}")
    if len(t_ns) < MIN_READINGS:
        raise OffsetUndetermined(f"{len(t_ns)} laser readings; at least {MIN_READINGS} are needed")
    for stamps, x in zip(axes.stamps_ns, axes.positions, strict=True):
        if len(stamps) != len(x):
            raise ValueError(f"an axis has {len(stamps)} encoder stamps but {len(x)} positions")
        if len(stamps) < 2:
            raise OffsetUndetermined(f"{len(stamps)} encoder samples of an axis; at least 2 are needed")
    if np.any(np.diff(t_ns) <= 0) or any(np.any(np.diff(s) <= 0) for s in axes.stamps_ns):
        raise ValueError("stamps must be increasing")
    return t_ns, phi


def check_offset(laser_ns: ArrayLike, yaw: ArrayLike, axes: AxesRecord, offset_ns: int,
                 options: ClockOffsetOptions = ClockOffsetOptions()) -> tuple[float, int]:
    """The overlap of the two records at an offset given (not estimated), as `estimate_clock_offset` demands it of
    every offset it searches.

    Returns
    -------
    overlap : float
        Fraction of the shorter record's span the two share at ``offset_ns`` (laser stamp + offset = axes stamp).
    readings : int
        Readings that fall on encoder data there (in the axes' record, between encoder samples at most
        ``max_encoder_gap`` apart).

    Raises
    ------
    OffsetUndetermined
        The overlap is below ``options.min_overlap``, or fewer than `MIN_READINGS` readings fall on encoder data:
        the message gives both, found and needed.
    """
    t_ns, phi = _checked(laser_ns, yaw, axes)
    # The step model's problem: no sweep model's direction labels are needed to know where the records overlap.
    problem = _Problem(t_ns, phi, axes, dataclasses.replace(options, model="step"))
    delta = offset_ns / NS_PER_S - problem.shift()
    overlap = problem.overlap(delta)
    readings = int(problem.valid(problem.t + delta).sum())
    if overlap < options.min_overlap or readings < MIN_READINGS:
        raise OffsetUndetermined(
            f"at the offset given ({offset_ns / NS_PER_S:+.6f} s) the laser export ({problem.t[-1]:.1f} s) and the "
            f"axes' record ({problem.end - problem.start:.1f} s) share {overlap:.1%} of the shorter one, "
            f"{readings} readings on encoder data; at least {options.min_overlap:.0%} (min_overlap) and "
            f"{MIN_READINGS} readings are needed: the offset is wrong (laser stamp + offset = axes stamp), or leave "
            "it out to have it estimated")
    return overlap, readings


def estimate_clock_offset(laser_ns: ArrayLike, yaw: ArrayLike, axes: AxesRecord,
                          options: ClockOffsetOptions = ClockOffsetOptions()) -> ClockOffset:
    """Estimate the offset of the laser PC's clock from the data (module docstring).

    Parameters
    ----------
    laser_ns : array_like of int, shape (n,)
        The readings' stamps on the laser PC's clock, ns, increasing.
    yaw : array_like, shape (n,)
        The readings, rad.
    axes : AxesRecord
        The Y drives' encoder readings on the axes' clock.
    options : ClockOffsetOptions

    Returns
    -------
    ClockOffset

    Raises
    ------
    OffsetUndetermined
        The data do not determine the offset; the message says why.
    """
    t_ns, phi = _checked(laser_ns, yaw, axes)
    problem = _Problem(t_ns, phi, axes, options)
    period = float(np.median(np.diff(problem.t)))
    max_uncertainty = options.max_uncertainty if options.max_uncertainty is not None else period / 2

    # Every delta with any overlap, then those with enough of it (and in the range asked for).
    lo = problem.start - float(problem.t[-1])
    hi = problem.end - float(problem.t[0])
    if options.offset_range is not None:
        lo = max(lo, options.offset_range[0] - problem.shift())
        hi = min(hi, options.offset_range[1] - problem.shift())
    model = problem.model
    if model.coarse_step is not None:
        step = max(period, model.coarse_step)
    else:
        step = max(period, (hi - lo) / MAX_COARSE_LAGS) if hi > lo else period
    deltas = np.arange(lo, hi + 0.5 * step, step) if hi >= lo else np.empty(0)
    deltas = deltas[[problem.overlap(float(d)) >= options.min_overlap for d in deltas]]
    if len(deltas) < 3:
        searched = "" if options.offset_range is None else (f" in the offset range [{options.offset_range[0]}, "
                                                            f"{options.offset_range[1]}] s")
        raise OffsetUndetermined(
            f"the laser export ({problem.t[-1] - problem.t[0]:.1f} s) and the axes' record "
            f"({problem.end - problem.start:.1f} s) overlap over {options.min_overlap:.0%} of the shorter one at no "
            f"offset{searched}: they are not records of the same experiment, or give --min-overlap")
    searched_range = (float(deltas[0]) + problem.shift(), float(deltas[-1]) + problem.shift())
    unexplained = problem.coarse(deltas)
    if not np.isfinite(unexplained).any():
        raise OffsetUndetermined(f"fewer than {MIN_READINGS} readings fall on encoder data at any offset")
    best = int(np.nanargmin(unexplained))

    # The best one's valley: downhill to it from either side, and every candidate around it below ambiguity_ratio
    # times its unexplained fraction (so that noise on the valley's floor does not end it).
    msr = unexplained
    low_enough = msr <= options.ambiguity_ratio * msr[best]
    i0 = best
    while i0 > 0 and (low_enough[i0 - 1] or msr[i0 - 1] >= msr[i0]):
        i0 -= 1
    i1 = best
    while i1 < len(msr) - 1 and (low_enough[i1 + 1] or msr[i1 + 1] >= msr[i1]):
        i1 += 1
    outside = np.ones(len(msr), dtype=bool)
    outside[i0:i1 + 1] = False

    # The sweep model's coarse step may exceed the readings' interval: its best is first looked for on a grid of
    # the interval within a coarse step, and refined within an interval of that (the mean squared residual has a
    # kink wherever the readings fall on encoder samples, once every interval).
    center, bound = float(deltas[best]), step
    if model.grid_refinement and step > period:
        grid = center + period * np.arange(-math.ceil(step / period), math.ceil(step / period) + 1)
        center = float(grid[int(np.argmin([problem.fit(float(d), problem.linear)[0] for d in grid]))])
        bound = period

    def refine(center: float, interp: tuple[Interpolant, Interpolant]) -> tuple[float, float]:
        """The offset of least mean squared residual within ``bound`` of ``center``, and that residual."""
        found = minimize_scalar(lambda d: problem.fit(float(d), interp)[0], bounds=(center - bound, center + bound),
                                method="bounded", options={"xatol": 1e-7})
        return float(found.x), float(found.fun)

    delta, _ = refine(center, problem.linear)
    least = problem.unexplained(delta)
    delta_pchip, _ = refine(center, problem.pchip)
    variance, n, coef, ok, a = problem.fit(delta, problem.linear)
    y = phi[ok]
    residual = y - a @ coef
    explained = 1.0 - float(residual @ residual) / float(((y - y.mean()) ** 2).sum()) if n > 1 else 0.0
    if n < MIN_READINGS:
        raise OffsetUndetermined(f"only {n} readings fall on encoder data at the best offset; at least "
                                 f"{MIN_READINGS} are needed")
    if not explained >= options.min_explained:
        raise OffsetUndetermined(
            f"the yaw does not follow {model.follows} at any offset searched ({searched_range[0]:.4f} to "
            f"{searched_range[1]:.4f} s): the best fit explains {max(explained, 0.0):.1%} of its variance "
            f"(min_explained {options.min_explained:.0%}; {model.name} model); {model.needs}: give the offset")

    if best in (0, len(msr) - 1):
        raise OffsetUndetermined(
            f"the best fit lies at the end of the offsets searched ({searched_range[0]:.4f} to "
            f"{searched_range[1]:.4f} s): the offset is outside them, or not determined")
    if i0 == 0 and i1 == len(msr) - 1:
        raise OffsetUndetermined(
            f"the fit is about as good at every offset searched ({searched_range[0]:.4f} to "
            f"{searched_range[1]:.4f} s): each leaves less than {options.ambiguity_ratio} times the best's "
            f"unexplained fraction of the yaw's variance, or the best's valley reaches both ends; "
            f"{model.ambiguous}: give the offset, or a narrower --offset-range")
    # The coarse grid misses each minimum by up to half a step, which on a step profile costs far more than the
    # noise: the deepest coarse minima outside the valley are refined before they are compared with the best.
    runner_up: float | None = None
    runner_up_ratio = math.inf
    values: list[float] = msr.tolist()
    minima = [i for i in np.flatnonzero(outside).tolist() if math.isfinite(values[i])
              and values[i] <= values[max(i - 1, 0)] and values[i] <= values[min(i + 1, len(values) - 1)]]
    for i in sorted(minima, key=lambda i: values[i])[:RUNNER_UP_CANDIDATES]:
        found = minimize_scalar(lambda d: problem.unexplained(float(d)), bounds=(deltas[i] - step, deltas[i] + step),
                                method="bounded", options={"xatol": 1e-7})
        other, value = float(found.x), float(found.fun)
        if value / least < runner_up_ratio:
            runner_up, runner_up_ratio = other + problem.shift(), value / least
    if runner_up is not None and runner_up_ratio <= options.ambiguity_ratio:
        raise OffsetUndetermined(
            f"several offsets fit about equally well: {delta + problem.shift():.4f} s and {runner_up:.4f} s (the "
            f"yaw's variance left unexplained {runner_up_ratio:.2f} times the best's; ambiguity_ratio "
            f"{options.ambiguity_ratio}): give the offset, or a narrower --offset-range")

    # Statistical uncertainty: the profile-likelihood interval, where the residual sum of squares exceeds its
    # minimum by at most one residual variance (inflated for the residuals' lag-1 autocorrelation rho). Unlike the
    # curvature it holds for the V-shaped minimum of readings taken at the encoders' own instants, too.
    rho = float(np.corrcoef(residual[:-1], residual[1:])[0, 1]) if n > 2 else 0.0
    rho = min(max(rho if math.isfinite(rho) else 0.0, 0.0), 0.99)
    # The readings that carry the offset are those on the moves, and their residuals are not those of the dwells
    # (a jitter of the laser PC's stamps shows there only): the residual variance is weighted by each reading's
    # sensitivity to the offset, the change of the model over a quarter of the readings' interval either side.
    p = a.shape[1]
    ok_plus, a_plus = problem.design(delta + period / 4, problem.linear)
    ok_minus, a_minus = problem.design(delta - period / 4, problem.linear)
    sensitivity = np.zeros(len(phi))
    both = ok & ok_plus & ok_minus
    sensitivity[ok_plus] += a_plus @ coef
    sensitivity[ok_minus] -= a_minus @ coef
    weight = np.where(both, sensitivity, 0.0)[ok] ** 2
    weighted = float(weight @ residual ** 2) / float(weight.sum()) if weight.sum() > 0 else variance
    level = variance + max(weighted, variance) * (1 + rho) / (1 - rho) / (n - p)

    def excess(d: float) -> float:
        return float(problem.fit(d, problem.linear)[0] - level)

    sides = []
    for end in (delta - bound, delta + bound):
        sides.append(abs(brentq(excess, delta, end, xtol=1e-7) - delta) if excess(end) > 0.0 else math.inf)
    statistical = max(sides)
    # And a moving-block bootstrap: resampled blocks of BOOTSTRAP_BLOCK consecutive readings keep what the readings
    # of one move share (the move's own timing, the laser PC's jitter is not). The larger of the two is taken.
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    count = len(phi)
    starts = np.arange(0, max(count - BOOTSTRAP_BLOCK, 0) + 1)
    replicates = []
    for _ in range(model.bootstrap_replicates):
        picked = rng.choice(starts, size=-(-count // BOOTSTRAP_BLOCK))
        weights = np.bincount((picked[:, None] + np.arange(BOOTSTRAP_BLOCK)).ravel().clip(0, count - 1),
                              minlength=count).astype(float)
        found = minimize_scalar(lambda d, w=weights: problem.fit(float(d), problem.linear, w)[0],
                                bounds=(delta - bound, delta + bound), method="bounded", options={"xatol": 1e-7})
        replicates.append(float(found.x))
    statistical = max(statistical, float(np.std(replicates, ddof=1)))
    interpolation = abs(delta_pchip - delta)
    uncertainty = math.hypot(statistical, interpolation)
    offset_ns = problem.axes_origin - problem.laser_origin + int(round(delta * NS_PER_S))
    if not uncertainty <= max_uncertainty:
        raise OffsetUndetermined(
            f"the data determine the offset ({offset_ns / NS_PER_S:.4f} s) only to ±{uncertainty:.4f} s, more than "
            f"max_uncertainty {max_uncertainty:.4f} s: the yaw's "
            f"{'steps' if model.name == 'step' else 'changes over the moves'} are too few or too noisy")
    return ClockOffset(
        offset_ns=offset_ns, uncertainty=uncertainty, statistical=statistical, interpolation=interpolation,
        coefficients=tuple(float(c) for c in (coef if model.name == "step" else coef[:1])),
        residual_rms=math.sqrt(float(residual @ residual) / n),
        explained=explained, readings=n, overlap=problem.overlap(delta), sample_period=period,
        searched=searched_range, runner_up=runner_up, runner_up_ratio=runner_up_ratio, model=model.name)


def estimate_stamp_uncertainty(laser_ns: ArrayLike) -> float:
    """How far the laser PC's stamps lie from the instants of its readings, from the export's own stamps, s.

    The readings are taken every T (the median interval); the PC's clock stamps them with jitter e_k, so the
    interval between readings k and k + 1 is ``m·T + e_{k+1} − e_k`` (m = 1, or more where readings are missing).
    The estimate is the largest deviation of an interval from its whole number of T: a single stamp off by e
    shows as e, and Gaussian jitter over some 4,000 readings gives 5 to 6 times its rms, where the largest |e_k|
    is 3.5 to 4 times it. It is the calibration's ``yaw_stamp_uncertainty``
    (`flexgantry_ros.core.calibration.pivot.readings_expected`): stamped on one clock with the axes, readings on an
    exact grid give 0. An offset common to all stamps (the clocks' offset, or its estimate's error) is no part of
    it: it moves every reading alike, and a window's count with them.

    Parameters
    ----------
    laser_ns : array_like of int, shape (n,)
        The export's stamps, ns, increasing.
    """
    stamps = np.asarray(laser_ns, dtype=np.int64)
    if len(stamps) < 2:
        return 0.0
    intervals = np.diff(stamps)
    period = int(np.median(intervals))
    if period <= 0:
        return 0.0
    whole = np.maximum(np.rint(intervals / period), 1).astype(np.int64) * period
    return float(np.max(np.abs(intervals - whole))) / NS_PER_S
