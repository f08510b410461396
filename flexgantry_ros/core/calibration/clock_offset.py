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

A Y sweep (Section 5.2) holds x_rel at 0, so its yaw follows nothing of this model: its offset is refused. Fitting
the yaw's curve over x_lin = (x1 + x2)/2 as well (a cubic B-spline, at each ``τ``) was tried on the emulated sweep
and does not determine the offset either (README "Laser data from its own PC"); a sweep's offset comes from a step
experiment recorded in the same laser export, or is given.

The estimate is refused (`OffsetUndetermined`) when the data do not determine it: too few readings in the overlap,
no ``τ`` with enough overlap, a best fit explaining less than ``min_explained`` of the yaw's variance (x_rel
constant, a yaw that does not follow it), a best ``τ`` at an end of the range searched, another ``τ`` outside the
best one's valley that leaves unexplained less than ``ambiguity_ratio`` times the best's fraction of the yaw's
variance (several minima of equal depth, e.g. an export of one repetition of the profile, which fits the others as
well), or an uncertainty above ``max_uncertainty``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator
from scipy.optimize import brentq, minimize_scalar

from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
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
    """

    min_overlap: float = 0.9
    offset_range: tuple[float, float] | None = None
    ambiguity_ratio: float = 2.0
    min_explained: float = 0.9
    max_uncertainty: float | None = None
    max_encoder_gap: float = 1.0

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
        ]
        if self.offset_range is not None:
            low, high = self.offset_range
            checks.append(("offset_range", self.offset_range,
                           math.isfinite(low) and math.isfinite(high) and low < high, "low < high, in s"))
        for name, value, ok, expected in checks:
            if not ok:
                raise ConfigurationError(f"{name} = {value!r} is invalid: expected {expected}")


@dataclass(frozen=True)
class AxesRecord:
    """The two Y drives' encoder readings on the axes' clock.

    Attributes
    ----------
    stamps_ns : tuple of two int64 arrays, shapes (n1,), (n2,)
        Stamps of x1 (y1) and x2 (y2), ns, increasing.
    positions : tuple of two float arrays, shapes (n1,), (n2,)
        The readings, m.
    """

    stamps_ns: tuple[NDArray[np.int64], NDArray[np.int64]]
    positions: tuple[NDArray[np.float64], NDArray[np.float64]]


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
        The model's coefficients at the estimate: ``(p1 rad/m, p0 rad)``.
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

    @property
    def offset(self) -> float:
        """The estimate, s."""
        return self.offset_ns / NS_PER_S


Interpolant = Callable[[NDArray[np.float64]], NDArray[np.float64]]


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

    def shift(self) -> float:
        """offset − delta, s."""
        return (self.axes_origin - self.laser_origin) / NS_PER_S

    def _valid(self, u: NDArray[np.float64]) -> NDArray[np.bool_]:
        ok = (u >= self.start) & (u <= self.end)
        for t in self.axes_t:
            i = np.clip(np.searchsorted(t, u), 1, len(t) - 1)
            ok &= (t[i] - t[i - 1]) <= self.options.max_encoder_gap
        return ok

    def design(self, delta: float, interp: tuple[Interpolant, Interpolant]
               ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """The readings used at ``delta`` and the model's design matrix for them, shape (n, p)."""
        u = self.t + delta
        ok = self._valid(u)
        x1, x2 = (f(u[ok]) for f in interp)
        return ok, np.column_stack([x1 - x2, np.ones(len(x1))])

    def fit(self, delta: float, interp: tuple[Interpolant, Interpolant], weights: NDArray[np.float64] | None = None
            ) -> tuple[float, int, NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        """Mean squared residual (rad²), readings, coefficients, readings used and design matrix at ``delta``;
        ``weights`` (shape (n_readings,)) count each reading so many times (a bootstrap's resample)."""
        ok, a = self.design(delta, interp)
        n, p = int(a.shape[0]), int(a.shape[1])
        if n <= p + 1:
            return math.inf, n, np.zeros(p), ok, a
        y = self.yaw[ok]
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
        out = np.empty(len(deltas))
        # Candidates in chunks, each with only the readings that can fall in the axes' record for one of them: an
        # export much longer than the axes' record costs its length once, not once per candidate.
        per_chunk = int(np.searchsorted(self.t, self.t[0] + (self.end - self.start), side="right"))
        chunk = max(1, 2_000_000 // max(per_chunk, 1))
        for k in range(0, len(deltas), chunk):
            d = deltas[k:k + chunk, None]
            i0 = int(np.searchsorted(self.t, self.start - float(d[-1, 0]), side="left"))
            i1 = int(np.searchsorted(self.t, self.end - float(d[0, 0]), side="right"))
            u = self.t[None, i0:i1] + d
            ok = self._valid(u.ravel()).reshape(u.shape)
            x = np.where(ok, np.interp(u, self.axes_t[0], self.axes_x[0]) - np.interp(u, self.axes_t[1],
                                                                                        self.axes_x[1]), 0.0)
            y = np.where(ok, self.yaw[None, i0:i1], 0.0)
            n = ok.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                mx, my = x.sum(axis=1) / n, y.sum(axis=1) / n
                sxx = (np.where(ok, x - mx[:, None], 0.0) ** 2).sum(axis=1)
                syy = (np.where(ok, y - my[:, None], 0.0) ** 2).sum(axis=1)
                sxy = (np.where(ok, (x - mx[:, None]) * (y - my[:, None]), 0.0)).sum(axis=1)
                rss = np.where(sxx > 0.0, syy - sxy ** 2 / sxx, syy)
                out[k:k + chunk] = np.where((n > 3) & (syy > 0.0), np.maximum(rss, 0.0) / syy, np.inf)
        return out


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
    t_ns = np.asarray(laser_ns, dtype=np.int64)
    phi = np.asarray(yaw, dtype=np.float64)
    if t_ns.shape != phi.shape or t_ns.ndim != 1:
        raise ValueError(f"laser_ns and yaw must be of one shape (n,), got {t_ns.shape} and {phi.shape}")
    if len(t_ns) < MIN_READINGS:
        raise OffsetUndetermined(f"{len(t_ns)} laser readings; at least {MIN_READINGS} are needed")
    for stamps, x in zip(axes.stamps_ns, axes.positions, strict=True):
        if len(stamps) < 2 or len(stamps) != len(x):
            raise OffsetUndetermined(f"{len(stamps)} encoder samples of an axis; at least 2 are needed")
    if np.any(np.diff(t_ns) <= 0) or any(np.any(np.diff(s) <= 0) for s in axes.stamps_ns):
        raise ValueError("stamps must be increasing")
    problem = _Problem(t_ns, phi, axes, options)
    period = float(np.median(np.diff(problem.t)))
    max_uncertainty = options.max_uncertainty if options.max_uncertainty is not None else period / 2

    # Every delta with any overlap, then those with enough of it (and in the range asked for).
    lo = problem.start - float(problem.t[-1])
    hi = problem.end - float(problem.t[0])
    if options.offset_range is not None:
        lo = max(lo, options.offset_range[0] - problem.shift())
        hi = min(hi, options.offset_range[1] - problem.shift())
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

    def refine(center: float, interp: tuple[Interpolant, Interpolant]) -> tuple[float, float]:
        """The offset of least mean squared residual within a coarse step of ``center``, and that residual."""
        found = minimize_scalar(lambda d: problem.fit(float(d), interp)[0], bounds=(center - step, center + step),
                                method="bounded", options={"xatol": 1e-7})
        return float(found.x), float(found.fun)

    delta, _ = refine(float(deltas[best]), problem.linear)
    least = problem.unexplained(delta)
    delta_pchip, _ = refine(float(deltas[best]), problem.pchip)
    variance, n, coef, ok, a = problem.fit(delta, problem.linear)
    y = phi[ok]
    residual = y - a @ coef
    explained = 1.0 - float(residual @ residual) / float(((y - y.mean()) ** 2).sum()) if n > 1 else 0.0
    if n < MIN_READINGS:
        raise OffsetUndetermined(f"only {n} readings fall on encoder data at the best offset; at least "
                                 f"{MIN_READINGS} are needed")
    if not explained >= options.min_explained:
        raise OffsetUndetermined(
            f"the yaw does not follow p1·x_rel + p0 at any offset searched ({searched_range[0]:.4f} to "
            f"{searched_range[1]:.4f} s): the best fit explains {max(explained, 0.0):.1%} of its variance "
            f"(min_explained {options.min_explained:.0%}); x_rel must change during the record (a step profile; a "
            "sweep holds it): give the offset")

    if best in (0, len(msr) - 1):
        raise OffsetUndetermined(
            f"the best fit lies at the end of the offsets searched ({searched_range[0]:.4f} to "
            f"{searched_range[1]:.4f} s): the offset is outside them, or not determined")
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
    for end in (delta - step, delta + step):
        sides.append(abs(brentq(excess, delta, end, xtol=1e-7) - delta) if excess(end) > 0.0 else math.inf)
    statistical = max(sides)
    # And a moving-block bootstrap: resampled blocks of BOOTSTRAP_BLOCK consecutive readings keep what the readings
    # of one move share (the move's own timing, the laser PC's jitter is not). The larger of the two is taken.
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    count = len(phi)
    starts = np.arange(0, max(count - BOOTSTRAP_BLOCK, 0) + 1)
    replicates = []
    for _ in range(BOOTSTRAP_REPLICATES):
        picked = rng.choice(starts, size=-(-count // BOOTSTRAP_BLOCK))
        weights = np.bincount((picked[:, None] + np.arange(BOOTSTRAP_BLOCK)).ravel().clip(0, count - 1),
                              minlength=count).astype(float)
        found = minimize_scalar(lambda d, w=weights: problem.fit(float(d), problem.linear, w)[0],
                                bounds=(delta - step, delta + step), method="bounded", options={"xatol": 1e-7})
        replicates.append(float(found.x))
    statistical = max(statistical, float(np.std(replicates, ddof=1)))
    interpolation = abs(delta_pchip - delta)
    uncertainty = math.hypot(statistical, interpolation)
    offset_ns = problem.axes_origin - problem.laser_origin + int(round(delta * NS_PER_S))
    if not uncertainty <= max_uncertainty:
        raise OffsetUndetermined(
            f"the data determine the offset ({offset_ns / NS_PER_S:.4f} s) only to ±{uncertainty:.4f} s, more than "
            f"max_uncertainty {max_uncertainty:.4f} s: the yaw's steps are too few or too noisy")
    return ClockOffset(
        offset_ns=offset_ns, uncertainty=uncertainty, statistical=statistical, interpolation=interpolation,
        coefficients=tuple(float(c) for c in coef), residual_rms=math.sqrt(float(residual @ residual) / n),
        explained=explained, readings=n, overlap=problem.overlap(delta), sample_period=period,
        searched=searched_range, runner_up=runner_up, runner_up_ratio=runner_up_ratio)
