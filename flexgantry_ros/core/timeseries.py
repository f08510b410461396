"""Stamped sample series and the interpolation the nodes use to read them by time.

Every stream in the suite is read *by stamp*, never by arrival: a node computes its output at time ``t`` only
from input samples whose stamps bracket ``t``. That makes a run's result independent of message latency and of
how loaded the machine is. Stamps are integer nanoseconds (``builtin_interfaces/Time`` as one int), so grid
comparisons are exact.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000

#: How far a message's stamp may lie ahead of the receiver's clock, ns. Under sim time a receiver's clock trails
#: the sim_clock's by at most the clock's ``lag`` (every participant's progress is within ``lag`` of the clock,
#: and progress never passes a node's own clock), so a stamp further ahead than this is no honest sample; on
#: wall time the clocks are the same machine's. The sim_clock's ``lag`` is bounded below this (at most 50 s; as
#: fast as possible the runner gives 40 s, `flexgantry_ros.core.testbench.FAST_PACING`): a unit or epoch error of a
#: stamp (ms for s, another clock's epoch) is refused; a bad stamp less ahead blocks its stream for at most that long.
MAX_STAMP_LEAD_NS = 60 * NS_PER_S


class InvalidStamp(ValueError):
    """A stamp is not a valid time (builtin_interfaces/Time with nanosec outside [0, 1e9), negative seconds)."""


def stamp_from_parts(sec: int, nanosec: int) -> int:
    """builtin_interfaces/Time (``sec``, ``nanosec``) as integer ns.

    Raises
    ------
    InvalidStamp
        ``nanosec`` is outside [0, 1e9) (it would be read as seconds later) or ``sec`` is negative.
    """
    sec, nanosec = int(sec), int(nanosec)
    if not 0 <= nanosec < NS_PER_S:
        raise InvalidStamp(f"invalid stamp: nanosec {nanosec} is outside [0, 1e9)")
    if sec < 0:
        raise InvalidStamp(f"invalid stamp: negative sec {sec}")
    return sec * NS_PER_S + nanosec


def stamp_lead_problem(stamp_ns: int, received_ns: int) -> str | None:
    """Why ``stamp_ns`` is no honest sample's stamp, received when the receiver's clock read ``received_ns`` (both
    ns), or None: it lies further ahead than `MAX_STAMP_LEAD_NS`.

    The one lead check of every received stamp, from a topic or from a PLC (the TwinCAT bridge): such a sample, once
    taken, would be the newest of its stream, and every honest sample after it older.
    """
    if stamp_ns > received_ns + MAX_STAMP_LEAD_NS:
        return (f"stamp {stamp_ns} ns lies {(stamp_ns - received_ns) / 1e9:.3f} s after the receiver's clock "
                f"({received_ns} ns); at most {MAX_STAMP_LEAD_NS / 1e9:g} s are allowed")
    return None


def stamp_to_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time (anything with ``sec`` and ``nanosec``) as integer ns (see `stamp_from_parts`)."""
    return stamp_from_parts(stamp.sec, stamp.nanosec)


def set_stamp(stamp: Any, t_ns: int) -> None:
    """Write integer ns into a builtin_interfaces/Time (anything with ``sec`` and ``nanosec``)."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), NS_PER_S)


#: Outcomes of `StampedSeries.append`.
ADDED = "added"
"""The sample is newer than every sample so far and was appended."""
DUPLICATE = "duplicate"
"""A sample with this stamp and the same values is kept already (a writer handing its history again)."""
CONFLICT = "conflict"
"""A sample with this stamp but other values is kept already: two sources disagree."""
LATE = "late"
"""The stamp is older than the newest sample and not one of the kept samples: out of order, or too old to check."""


def seconds_to_ns(t: float) -> int:
    """Convert seconds to integer nanoseconds, rounding to the nearest nanosecond."""
    return int(round(t * NS_PER_S))


def grid_points_ns(after_ns: int, until_ns: int, period_ns: int) -> np.ndarray:
    """Multiples of ``period_ns`` in the half-open interval ``(after_ns, until_ns]``.

    Parameters
    ----------
    after_ns, until_ns : int
        Interval bounds, ns.
    period_ns : int
        Grid period, ns (> 0). The grid is absolute: its points are ``k * period_ns``.

    Returns
    -------
    numpy.ndarray of int64, shape (n,)
        The grid points, ns, increasing.
    """
    first = after_ns // period_ns + 1
    last = until_ns // period_ns
    if last < first:
        return np.empty(0, dtype=np.int64)
    return np.arange(first, last + 1, dtype=np.int64) * period_ns


class StampedSeries:
    """Samples of a fixed number of channels, appended in strictly increasing stamp order.

    Parameters
    ----------
    width : int
        Number of channels per sample (e.g. position, velocity, effort).
    """

    def __init__(self, width: int) -> None:
        self.width = width
        self._stamps: list[int] = []
        self._values: list[Sequence[float]] = []
        # The samples as arrays, built when first read after a change (the interpolations read them in blocks).
        self._cache: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_arrays(cls, stamps_ns: np.ndarray, values: np.ndarray) -> StampedSeries:
        """The series of the samples ``values`` (n, width) at ``stamps_ns`` (n,, ns): what appending them one by one
        gives, built at once.

        Raises
        ------
        ValueError
            The shapes do not match, or the stamps do not increase strictly.
        """
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        samples = np.asarray(values, dtype=float)
        if samples.ndim != 2 or stamps.shape != samples.shape[:1]:
            raise ValueError(f"samples of shape {samples.shape} do not fit stamps of shape {stamps.shape}")
        if np.any(stamps[1:] <= stamps[:-1]):
            raise ValueError("stamps must increase strictly")
        series = cls(samples.shape[1])
        series._stamps = stamps.tolist()
        series._values = [tuple(sample) for sample in samples.tolist()]
        return series

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def horizon_ns(self) -> int | None:
        """Stamp of the newest sample, ns, or None while empty."""
        return self._stamps[-1] if self._stamps else None

    @property
    def first_ns(self) -> int | None:
        """Stamp of the oldest sample kept, ns, or None while empty."""
        return self._stamps[0] if self._stamps else None

    def append(self, stamp_ns: int, values: Sequence[float]) -> str:
        """Add a sample newer than the newest; say what became of it.

        Returns
        -------
        str
            `ADDED`; or, for a stamp not newer than the newest, `DUPLICATE` (same stamp and values as a kept
            sample: nothing changes), `CONFLICT` (same stamp as a kept sample, other values) or `LATE` (any other
            older stamp). Only `ADDED` changes the series: a refused sample never becomes the reference that later
            samples are compared with.
        """
        if len(values) != self.width:
            raise ValueError(f"sample has {len(values)} channels, this series has {self.width}")
        sample = tuple(map(float, values))
        if self._stamps and stamp_ns <= self._stamps[-1]:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                return DUPLICATE if self._values[i] == sample else CONFLICT
            return LATE
        self._stamps.append(int(stamp_ns))
        self._values.append(sample)
        self._cache = None
        return ADDED

    def latest(self) -> tuple[int, np.ndarray] | None:
        """The newest sample as (stamp ns, values (width,)), or None while empty."""
        if not self._stamps:
            return None
        return self._stamps[-1], np.asarray(self._values[-1])

    def next_after(self, stamp_ns: int) -> tuple[int, np.ndarray] | None:
        """The oldest sample newer than ``stamp_ns`` as (stamp ns, values (width,)), or None."""
        i = bisect.bisect_right(self._stamps, stamp_ns)
        if i == len(self._stamps):
            return None
        return self._stamps[i], np.asarray(self._values[i])

    def discard_before(self, stamp_ns: int) -> None:
        """Drop samples older than ``stamp_ns``, keeping the newest one at or before it for bracketing."""
        keep_from = max(bisect.bisect_right(self._stamps, stamp_ns) - 1, 0)
        if keep_from:
            del self._stamps[:keep_from]
            del self._values[:keep_from]
            self._cache = None

    def covers(self, stamp_ns: int) -> bool:
        """True when a sample at or after ``stamp_ns`` has arrived, so interpolation at it is possible."""
        return bool(self._stamps) and self._stamps[-1] >= stamp_ns

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (n,), ns, and values (n, width), read-only."""
        return self._arrays()

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (n,) and values (n, width), read-only."""
        if self._cache is None:
            stamps, values = np.asarray(self._stamps, dtype=np.int64), np.asarray(self._values, dtype=float)
            stamps.flags.writeable = values.flags.writeable = False
            self._cache = stamps, values
        return self._cache

    def interpolate(self, stamps_ns: np.ndarray, max_gap_ns: int | None = None) -> np.ndarray:
        """Linear interpolation of all channels at ``stamps_ns``.

        Stamps before the oldest sample take the oldest sample's values; stamps after the newest take the
        newest's (hold). Callers check :meth:`covers` first where holding would be wrong.

        Parameters
        ----------
        stamps_ns : numpy.ndarray of int, shape (n,)
        max_gap_ns : int, optional
            When given, a stamp whose bracketing samples lie more than this apart (or that lies outside the
            samples, unless it hits one exactly) gets NaN: a lost sample must not be bridged silently.

        Returns
        -------
        numpy.ndarray, shape (n, width)
        """
        if not self._stamps:
            raise ValueError("cannot interpolate an empty series")
        t, v = self._arrays()
        q = np.asarray(stamps_ns, dtype=np.int64)
        if len(t) == 1:
            held: np.ndarray = np.repeat(v[:1], len(q), axis=0)
            if max_gap_ns is not None:
                held[q != t[0]] = np.nan
            return held
        i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
        span = (t[i + 1] - t[i]).astype(float)
        s = np.clip((q - t[i]).astype(float) / span, 0.0, 1.0)[:, None]
        out: np.ndarray = v[i] * (1.0 - s) + v[i + 1] * s
        if max_gap_ns is not None:
            exact = (q == t[i]) | (q == t[i + 1])
            bridged = (q > t[i]) & (q < t[i + 1]) & (t[i + 1] - t[i] <= max_gap_ns)
            out[~(exact | bridged)] = np.nan
        return out

    def hermite(self, stamps_ns: np.ndarray, position: int = 0, velocity: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Cubic Hermite interpolation of a position channel using its velocity channel as the slopes.

        Exact for motion that is cubic between samples, so a setpoint stream sampled at a coarse period still
        reproduces the planned moves closely. Outside the samples the position is held with zero velocity.

        Parameters
        ----------
        stamps_ns : numpy.ndarray of int, shape (n,)
        position, velocity : int
            Channel indices of the position (m) and velocity (m/s).

        Returns
        -------
        (numpy.ndarray, numpy.ndarray), each shape (n,)
            Position (m) and velocity (m/s) at the stamps.
        """
        return self._hermite(stamps_ns, position, velocity, True)

    def hermite_position(self, stamps_ns: np.ndarray, position: int = 0, velocity: int = 1) -> np.ndarray:
        """The position of `hermite` alone, shape (n,), m (the same numbers, without computing the velocity)."""
        return self._hermite(stamps_ns, position, velocity, False)[0]

    def _hermite(self, stamps_ns: np.ndarray, position: int, velocity: int, with_velocity: bool
                 ) -> tuple[np.ndarray, np.ndarray]:
        if not self._stamps:
            raise ValueError("cannot interpolate an empty series")
        t, v = self._arrays()
        q = np.asarray(stamps_ns, dtype=np.int64)
        p_out = np.empty(len(q))
        v_out = np.zeros(len(q))
        if not len(q):
            return p_out, v_out
        channels = np.ascontiguousarray(v[:, position]), np.ascontiguousarray(v[:, velocity])
        if len(q) == 1 or bool(np.all(q[1:] >= q[:-1])):
            # Increasing stamps (a drive's ticks): held before the first sample and after the last, the cubic
            # between.
            low = int(np.searchsorted(q, t[0], side="right"))
            high = int(np.searchsorted(q, t[-1], side="left"))
            p_out[:low] = v[0, position]
            p_out[high:] = v[-1, position]
            if high > low:
                _hermite_between(t, *channels, q[low:high], p_out[low:high],
                                 v_out[low:high] if with_velocity else None, increasing=True)
            return p_out, v_out
        before = q <= t[0]
        after = q >= t[-1]
        p_out[before] = v[0, position]
        p_out[after] = v[-1, position]
        inside = ~(before | after)
        if np.any(inside):
            p_inside, v_inside = np.empty(int(inside.sum())), np.empty(int(inside.sum()))
            _hermite_between(t, *channels, q[inside], p_inside, v_inside if with_velocity else None,
                             increasing=False)
            p_out[inside] = p_inside
            v_out[inside] = v_inside if with_velocity else 0.0
        return p_out, v_out


# Stamps evaluated at once by `_hermite_between`: its scratch arrays stay in the processor's cache.
_HERMITE_CHUNK = 16384
# Fewer increasing stamps than this are searched (`_following_sample`): counting has a larger fixed cost.
_COUNTED_FROM = 2048


def _following_sample(t: np.ndarray, q: np.ndarray, increasing: bool) -> np.ndarray:
    """``numpy.searchsorted(t, q, side="right")``: for each stamp of ``q`` the index of the first sample after it.

    For ``increasing`` stamps (a drive's ticks) counted from the few samples they span: the binary search of every
    stamp costs more than the interpolation.
    """
    if not increasing or len(q) < _COUNTED_FROM:
        return np.searchsorted(t, q, side="right")
    low, high = np.searchsorted(t, q[[0, -1]], side="right").tolist()
    # Samples k < low lie at or before every stamp, samples k >= high after every one; sample k in between lies at
    # or before the stamps from searchsorted(q, t[k]) on.
    counts = np.bincount(np.searchsorted(q, t[low:high], side="left"), minlength=len(q))
    following: np.ndarray = np.cumsum(counts)
    following += low
    return following


def _hermite_between(t: np.ndarray, p: np.ndarray, m: np.ndarray, q: np.ndarray, p_out: np.ndarray,
                     v_out: np.ndarray | None, increasing: bool) -> None:
    """Cubic Hermite interpolation at stamps ``q`` that lie strictly between the first and the last sample.

    The cubic of `StampedSeries.hermite` between the bracketing samples ``i``, ``i + 1`` (stamps ``t`` ns,
    positions ``p`` m, velocities ``m`` m/s, each shape (n,)), with ``h`` the interval in s and ``s`` the
    normalised time::

        x = (2 s³ - 3 s² + 1) p_i + (s³ - 2 s² + s) h m_i + (-2 s³ + 3 s²) p_{i+1} + (s³ - s²) h m_{i+1}
        v = ((6 s² - 6 s) p_i + (3 s² - 4 s + 1) h m_i + (-6 s² + 6 s) p_{i+1} + (3 s² - 2 s) h m_{i+1}) / h

    written to ``p_out`` and ``v_out`` (shape of ``q``; the velocity only with ``v_out``); ``increasing``: whether
    the stamps never decrease (then the bracketing samples are counted, not searched). Every number is
    computed by the same operations in the same order as these expressions, in chunks of `_HERMITE_CHUNK` stamps
    into scratch arrays: large temporaries cost more to allocate than the arithmetic.
    """
    size = min(len(q), _HERMITE_CHUNK)
    ticks, delta = np.empty(size, dtype=np.int64), np.empty(size, dtype=np.int64)
    h, s, s2, s3, p0, p1, m0, m1, a, b = np.empty((10, size))
    for first in range(0, len(q), size):
        qc = q[first: first + size]
        n = len(qc)
        if n < size:
            ticks, delta = ticks[:n], delta[:n]
            h, s, s2, s3, p0, p1, m0, m1, a, b = (x[:n] for x in (h, s, s2, s3, p0, p1, m0, m1, a, b))
        i = _following_sample(t, qc, increasing)
        np.take(t, i, out=ticks, mode="clip")
        np.take(p, i, out=p1, mode="clip")
        np.take(m, i, out=m1, mode="clip")
        i -= 1
        np.take(t, i, out=delta, mode="clip")
        np.take(p, i, out=p0, mode="clip")
        np.take(m, i, out=m0, mode="clip")
        np.subtract(ticks, delta, out=ticks)
        np.subtract(qc, delta, out=delta)
        # h = (t[i + 1] - t[i]) / 1e9, s = (q - t[i]) / 1e9 / h; m0, m1 = m[i] h, m[i + 1] h.
        h[...] = ticks
        h /= NS_PER_S
        s[...] = delta
        s /= NS_PER_S
        s /= h
        m0 *= h
        m1 *= h
        np.multiply(s, s, out=s2)
        np.multiply(s2, s, out=s3)
        x = p_out[first: first + n]
        # x = (2 s³ - 3 s² + 1) p0 + (s³ - 2 s² + s) m0 + (-2 s³ + 3 s²) p1 + (s³ - s²) m1
        np.multiply(s3, 2, out=x)
        np.multiply(s2, 3, out=a)
        x -= a
        x += 1
        x *= p0
        np.multiply(s2, 2, out=b)
        np.subtract(s3, b, out=b)
        b += s
        b *= m0
        x += b
        np.multiply(s3, -2, out=b)
        b += a
        b *= p1
        x += b
        np.subtract(s3, s2, out=b)
        b *= m1
        x += b
        if v_out is None:
            continue
        v = v_out[first: first + n]
        # v = ((6 s² - 6 s) p0 + (3 s² - 4 s + 1) m0 + (-6 s² + 6 s) p1 + (3 s² - 2 s) m1) / h; a holds 3 s².
        np.multiply(s2, 6, out=v)
        np.multiply(s, 6, out=s3)
        v -= s3
        v *= p0
        np.multiply(s, 4, out=b)
        np.subtract(a, b, out=b)
        b += 1
        b *= m0
        v += b
        np.multiply(s2, -6, out=b)
        b += s3
        b *= p1
        v += b
        np.multiply(s, 2, out=b)
        np.subtract(a, b, out=b)
        b *= m1
        v += b
        v /= h
