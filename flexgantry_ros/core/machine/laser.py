"""The bridge's true yaw and the laser interferometer that measures it.

The emulated machine has a true *effective* pivot distance that differs from the design value (compliance of
other parts, mounting): the calibration does not know it and must find it. The laser (API XD, angular accuracy
about ±15 µrad) sees the true yaw plus a mounting offset, short-term noise and a structural yaw fluctuation
that the linear encoders do not see, quantised to its resolution. With a guideway model
(`flexgantry_ros.core.machine.guideway.GuidewayEmulator`) the true yaw also holds the rails' errors along the Y travel
and the direction-dependent reversal (Section 5.2).

`LaserEmulator` is what the laser_interferometer node does, message-free (the Y drives' ground truth in, readings
by stamp out); the node and the ROS-free simulations both drive it, with the node's parameters
`LaserInterferometerParams`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.interfaces import Y_AXES
from flexgantry_ros.core.machine.guideway import GuidewayEmulator, GuidewayParams
from flexgantry_ros.core.paper import TABLE1
from flexgantry_ros.core.parameters import TRUTH, group, param
from flexgantry_ros.core.seeds import FROM_TESTBENCH, node_seed
from flexgantry_ros.core.timeseries import StampedSeries, grid_points_ns, seconds_to_ns


@dataclass(frozen=True)
class BridgeTruth:
    """What the emulated machine really is (known to the emulator, never to the calibration).

    Attributes
    ----------
    pivot_distance : float
        Effective distance between the two joint pivots, m (> 0); by default Table 1's of 1a.
    yaw_jitter_std : float
        Standard deviation of the structural yaw fluctuation at rest that the encoders do not see, rad (≥ 0):
        micro-motion of the joints and the bridge under the drives' force ripple. Independent per sample at the
        laser's sample interval.
    mounting_offset : float
        Laser mounting offset added to every reading, rad (the regression's p0).
    """

    pivot_distance: float = param(TABLE1["1a"].pivot_distance, TRUTH + "effective pivot distance d_G", "m", 0.01,
                                  10.0)
    yaw_jitter_std: float = param(0.0, TRUTH + "structural yaw fluctuation the encoders do not see", "rad", 0.0,
                                  1.0e-3)
    mounting_offset: float = param(0.0, TRUTH + "laser mounting offset", "rad", -0.1, 0.1)

    def __post_init__(self) -> None:
        require(np.isfinite(self.pivot_distance) and self.pivot_distance > 0, "truth.pivot_distance",
                 self.pivot_distance, "a distance > 0 m")
        require(np.isfinite(self.yaw_jitter_std) and self.yaw_jitter_std >= 0, "truth.yaw_jitter_std",
                 self.yaw_jitter_std, "a standard deviation >= 0 rad")
        require(bool(np.isfinite(self.mounting_offset)), "truth.mounting_offset", self.mounting_offset,
                 "a finite angle in rad")


def bridge_yaw(x1: ArrayLike, x2: ArrayLike, truth: BridgeTruth) -> np.ndarray:
    """True yaw of the bridge (and of the X slide on it), rad: φ = (x1 − x2)/d_G,eff (small angles, Eq. 1).

    Parameters
    ----------
    x1, x2 : array_like, shape (n,)
        True positions of the two Y drives, m.
    """
    yaw: np.ndarray = (np.asarray(x1, dtype=float) - np.asarray(x2, dtype=float)) / truth.pivot_distance
    return yaw


@dataclass(frozen=True)
class LaserParams:
    """The interferometer as an instrument.

    Attributes
    ----------
    noise_std : float
        Short-term noise of one angular reading, rad (≥ 0). The instrument's ±15 µrad accuracy is a bound on
        its systematic error over its range, which the regression absorbs in p0; the short-term noise is far
        smaller, as the paper's sub-µrad regression residuals show. Default 0.25 µrad (assumption).
    resolution : float
        Angular resolution, rad (> 0); readings are multiples of it. Default 0.01 µrad (assumption).
    """

    noise_std: float = param(0.25e-6, "short-term noise of one reading", "rad", 0.0, 1.0e-3)
    resolution: float = param(0.01e-6, "angular resolution", "rad", 1.0e-12, 1.0e-3)

    def __post_init__(self) -> None:
        require(np.isfinite(self.noise_std) and self.noise_std >= 0, "noise_std", self.noise_std,
                 "a standard deviation >= 0 rad")
        require(np.isfinite(self.resolution) and self.resolution > 0, "resolution", self.resolution,
                 "a resolution > 0 rad")


#: Length of the blocks of machine time in which random beam interruptions are drawn, ns: each block has its own
#: generator, so whether a stamp is interrupted does not depend on which stamps were asked about before.
_BLOCK_NS = 100 * 1_000_000_000


@dataclass(frozen=True)
class BeamInterruptions:
    """When the laser's beam is interrupted (someone walks through it, a chip on the optics): no readings then.

    Attributes
    ----------
    interruptions : str
        Scheduled interruptions written ``"12.0-13.5, 40-41"``: windows [start, end) in s of machine time (empty:
        none); `windows` holds them as numbers.
    rate : float
        Random interruptions per second of machine time (≥ 0), starting at uniformly drawn instants.
    duration : float
        Length of each random interruption, s (0 ≤ duration ≤ 100).
    seed : int
        Seed of the random interruptions (the machine's, apart from the noise's).

    Raises
    ------
    ConfigurationError
        ``interruptions`` is not a comma-separated list of ``start-end`` pairs of numbers, or a value is invalid.
    """

    interruptions: str = param("", TRUTH + "scheduled beam interruptions, no readings in them: windows 'start-end' "
                               "in s of machine time, separated by commas (e.g. '12.0-13.5, 40-41')")
    rate: float = param(0.0, TRUTH + "random beam interruptions per second of machine time", "1/s", 0.0, 10.0,
                        name="truth.beam.interruption_rate")
    duration: float = param(0.0, TRUTH + "length of each random beam interruption", "s", 0.0, 100.0,
                            name="truth.beam.interruption_duration")
    seed: int = param(0, TRUTH + "seed of the random beam interruptions", "", 0, 2**31 - 1)

    def __post_init__(self) -> None:
        for start, end in self.windows:
            require(bool(np.isfinite(start) and np.isfinite(end) and 0 <= start < end), "truth.beam.interruptions",
                     (start, end), "windows 'start-end' in s with 0 <= start < end")
        require(bool(np.isfinite(self.rate) and self.rate >= 0), "truth.beam.interruption_rate", self.rate,
                 "a rate >= 0 per s")
        require(bool(np.isfinite(self.duration) and 0 <= self.duration <= _BLOCK_NS / 1e9),
                 "truth.beam.interruption_duration", self.duration, "a duration in [0, 100] s")

    @cached_property
    def windows(self) -> tuple[tuple[float, float], ...]:
        """The scheduled interruptions as [start, end) in s of machine time."""
        windows = []
        for item in (part.strip() for part in self.interruptions.split(",")):
            if not item:
                continue
            start, sep, end = item.partition("-")
            try:
                if not sep:
                    raise ValueError(item)
                windows.append((float(start), float(end)))
            except ValueError:
                raise ConfigurationError(f"truth.beam.interruptions = {self.interruptions!r} is invalid: expected "
                                         f"windows 'start-end' in s separated by commas, e.g. '12.0-13.5, 40-41'; "
                                         f"got {item!r}") from None
        return tuple(windows)

    @property
    def none(self) -> bool:
        """True when the beam is never interrupted."""
        return not self.windows and (self.rate == 0.0 or self.duration == 0.0)

    def _random_windows(self, block: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, block + 1])  # blocks from -1 on
        n = rng.poisson(self.rate * _BLOCK_NS / 1e9)
        starts = block * _BLOCK_NS + np.sort(rng.integers(0, _BLOCK_NS, size=n))
        return np.stack([starts, starts + int(round(self.duration * 1e9))], axis=-1)

    def blocked(self, stamps_ns: ArrayLike) -> np.ndarray:
        """True where a reading at ``stamps_ns`` (int ns, shape (n,)) falls in an interruption."""
        t = np.asarray(stamps_ns, dtype=np.int64)
        out = np.zeros(t.shape, dtype=bool)
        for start, end in self.windows:
            out |= (t >= int(round(start * 1e9))) & (t < int(round(end * 1e9)))
        if self.rate > 0.0 and self.duration > 0.0 and t.size:
            # A window drawn in the block before may reach into the next (duration <= one block).
            for block in range(int(t.min()) // _BLOCK_NS - 1, int(t.max()) // _BLOCK_NS + 1):
                for start, end in self._random_windows(block):
                    out |= (t >= start) & (t < end)
        return out


class LaserInterferometer:
    """Seeded measurement model: reading = quantise(φ_true + jitter + offset + noise).

    Parameters
    ----------
    params : LaserParams
    truth : BridgeTruth
    rng : numpy.random.Generator
        Source of the noise; the same seed and the same sample sequence give the same readings.
    guideway : GuidewayParams, optional
        The rails' errors: φ_true gains ``GuidewayEmulator.yaw`` of the mean Y position (x1 + x2)/2.
    guideway_rng : numpy.random.Generator, optional
        Source of the rails' shape (drawn once, at the first sample); required with ``guideway``. Apart from the
        noise's so that rails and noise can be chosen independently.
    beam : BeamInterruptions, optional
        When the beam is interrupted (`readings` gives nothing then); default never.
    """

    def __init__(self, params: LaserParams, truth: BridgeTruth, rng: np.random.Generator,
                 guideway: GuidewayParams | None = None, guideway_rng: np.random.Generator | None = None,
                 beam: BeamInterruptions | None = None) -> None:
        if guideway is not None and guideway_rng is None:
            raise ValueError("a guideway model needs its generator (guideway_rng)")
        self.params = params
        self.truth = truth
        self._rng = rng
        self._guideway_params = guideway
        self._guideway_rng = guideway_rng
        self.guideway: GuidewayEmulator | None = None
        """The rails' model with its direction state, built at the first sample (None without one)."""
        self.beam = beam if beam is not None else BeamInterruptions()

    def readings(self, stamps_ns: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The readings the instrument gives at ``stamps_ns`` (int ns, shape (n,)): none while the beam is
        interrupted.

        Every sample is measured (the noise drawn, the rails' direction state followed) whether it is
        interrupted or not, so the readings outside an interruption equal those of an uninterrupted run.

        Returns
        -------
        (numpy.ndarray of int64, numpy.ndarray)
            Stamps (ns) and yaw readings (rad) of the samples not interrupted.
        """
        t = np.asarray(stamps_ns, dtype=np.int64)
        yaw = self.measure(x1, x2)
        if self.beam.none:
            return t, yaw
        keep = ~self.beam.blocked(t)
        return t[keep], yaw[keep]

    def measure(self, x1: ArrayLike, x2: ArrayLike) -> np.ndarray:
        """Readings for samples taken with the Y drives at true positions x1, x2.

        Parameters
        ----------
        x1, x2 : array_like, shape (n,)
            True drive positions at the sample instants, m.

        Returns
        -------
        numpy.ndarray, shape (n,)
            Measured yaw, rad, multiples of ``params.resolution``.
        """
        true_yaw = bridge_yaw(x1, x2, self.truth)
        if self._guideway_params is not None and np.size(true_yaw):
            y = 0.5 * (np.asarray(x1, dtype=float) + np.asarray(x2, dtype=float))
            if self.guideway is None:
                assert self._guideway_rng is not None
                # The machine came to its first position moving up: the reversal state starts there.
                self.guideway = GuidewayEmulator(self._guideway_params, self._guideway_rng, float(y.flat[0]))
            true_yaw = true_yaw + self.guideway.yaw(y).reshape(true_yaw.shape)
        # Two draws per sample, sample after sample: the readings do not depend on how samples are batched.
        disturbance = self._rng.standard_normal(size=true_yaw.shape + (2,))
        raw = (true_yaw + self.truth.mounting_offset + self.truth.yaw_jitter_std * disturbance[..., 0]
               + self.params.noise_std * disturbance[..., 1])
        return np.round(raw / self.params.resolution) * self.params.resolution


@dataclass(frozen=True)
class LaserInterferometerParams:
    """The laser_interferometer node's parameters (`flexgantry_ros.core.parameters`): the instrument
    (`LaserParams`), the machine truth it measures (`BridgeTruth`, ``truth.*``), the rails' errors
    (`GuidewayParams` over the default travel, ``truth.guideway.*``) and the beam's interruptions
    (`BeamInterruptions`, ``truth.beam.*``).

    Raises
    ------
    ConfigurationError
        A value the core objects refuse (the message names the parameter).
    """

    sample_period: float = param(0.1, "interval between readings", "s", 1.0e-3, 10.0)
    instrument: LaserParams = group(LaserParams)
    frame_id: str = param("laser", "frame_id of the published readings")
    seed: int = param(FROM_TESTBENCH, "seed of the noise; -1: the laser's seed of testbench_seed, as "
                                      "flexgantry-experiment gives it", "", FROM_TESTBENCH, 2**31 - 1)
    testbench_seed: int = param(0, "run seed (flexgantry-experiment --seed) that a seed of -1 is derived from", "",
                                0, 2**31 - 1)
    truth: BridgeTruth = group(BridgeTruth, "truth")
    guideway: GuidewayParams = group(GuidewayParams, "truth.guideway")
    guideway_seed: int = param(0, TRUTH + "seed of the rails' shape (the machine's, not the run's)", "", 0,
                               2**31 - 1, name="truth.guideway.seed")
    beam: BeamInterruptions = group(BeamInterruptions, "truth.beam")

    @property
    def noise_seed(self) -> int:
        """The seed of the noise (`flexgantry_ros.core.seeds.node_seed` of ``seed``)."""
        return node_seed(self.seed, self.testbench_seed, "laser")

    def __post_init__(self) -> None:
        require(bool(np.isfinite(self.sample_period) and self.sample_period > 0), "sample_period",
                 self.sample_period, "an interval > 0 s")


def laser_from_parameters(params: LaserInterferometerParams) -> LaserInterferometer:
    """The laser_interferometer node's measurement model: noise from ``params.noise_seed``, the rails' shape from
    ``params.guideway_seed``."""
    return LaserInterferometer(params.instrument, params.truth, np.random.default_rng(params.noise_seed),
                               params.guideway, np.random.default_rng(params.guideway_seed), params.beam)




@dataclass(frozen=True)
class LaserOutput:
    """What one `LaserEmulator.catch_up` produced.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (n,)
        The sample stamps measured, ns (on the grid, increasing); empty when the truth did not reach a new one.
    true_positions : ndarray, shape (2, n)
        The Y drives' true positions x1, x2 at those stamps, m (linear interpolation of their ground truth).
    kept_ns : ndarray of int64, shape (m,)
        The stamps of the readings given, ns: ``stamps_ns`` without those in a beam interruption.
    yaw : ndarray, shape (m,)
        The readings, rad.
    no_truth : bool
        Samples were due but a Y drive has given no ground truth yet: they are skipped, without readings.
    """

    stamps_ns: NDArray[np.int64]
    true_positions: NDArray[np.float64]
    kept_ns: NDArray[np.int64]
    yaw: NDArray[np.float64]
    no_truth: bool = False

    @property
    def beam_interrupted(self) -> bool:
        """True when the newest sample measured fell in a beam interruption (False without samples)."""
        if not len(self.stamps_ns):
            return False
        return not len(self.kept_ns) or bool(self.kept_ns[-1] != self.stamps_ns[-1])


class LaserEmulator:
    """The laser_interferometer as a message-free object: the Y drives' ground truth in, readings out by stamp.

    Readings lie on the absolute grid ``k * sample_period`` of the clock; the reading at stamp t uses the drives'
    true positions at t, linearly interpolated between their ground-truth samples (doc/design.md "Time": outputs by
    stamp,
    never by arrival), so it is given only once both drives' ground truth reaches t. A drive is waited for while it
    is connected or once it has delivered a sample: a drive whose process is frozen drops out of discovery and comes
    back, and its last position held meanwhile would be a wrong reading. The true yaw is Eq. 1 of the paper plus the
    rails' errors (`LaserInterferometer`); no readings while the beam is interrupted.

    Parameters
    ----------
    params : LaserInterferometerParams
    start_ns : int
        The clock at the start, ns: the first reading is the first grid point after it.
    truth : mapping of str to StampedSeries, optional
        The ground-truth history of each of `Y_AXES` (position in channel 0, m), shared with whoever fills it;
        default empty series of one channel, filled by `add_truth`.

    Raises
    ------
    ConfigurationError
        Invalid parameters.
    """

    def __init__(self, params: LaserInterferometerParams, start_ns: int,
                 truth: Mapping[str, StampedSeries] | None = None) -> None:
        self.params = params
        self.instrument = laser_from_parameters(params)
        self.period_ns = seconds_to_ns(params.sample_period)
        self.last_ns = (int(start_ns) // self.period_ns) * self.period_ns
        """Stamp up to which the readings are complete, ns."""
        self.truth = {axis: StampedSeries(1) for axis in Y_AXES} if truth is None else {a: truth[a] for a in Y_AXES}
        self.interrupted_readings = 0
        """Samples without a reading because the beam was interrupted, since the start."""

    def add_truth(self, axis: str, stamp_ns: int, position: float) -> str:
        """Add a ground-truth sample of ``axis`` (m at ``stamp_ns``); the outcome of `StampedSeries.append`."""
        return self.truth[axis].append(stamp_ns, (position,))

    def catch_up(self, now_ns: int, connected: Mapping[str, bool] | None = None) -> LaserOutput:
        """The readings due up to ``now_ns`` (ns) that the ground truth allows.

        Parameters
        ----------
        now_ns : int
            The clock, ns.
        connected : mapping of str to bool, optional
            Whether each Y drive's ground truth has a publisher; a drive neither connected nor ever delivered is
            not waited for (its samples are skipped). Default: both connected.
        """
        until = int(now_ns)
        for axis, series in self.truth.items():
            horizon = series.horizon_ns
            if horizon is not None or (connected is None or connected.get(axis, True)):
                until = min(until, self.last_ns if horizon is None else horizon)
        stamps = grid_points_ns(self.last_ns, until, self.period_ns)
        self.last_ns = max(self.last_ns, until)
        if not len(stamps) or any(series.horizon_ns is None for series in self.truth.values()):
            empty = np.empty(0, dtype=np.int64)
            return LaserOutput(empty, np.empty((2, 0)), empty, np.empty(0), no_truth=bool(len(stamps)))
        x = np.stack([self.truth[axis].interpolate(stamps)[:, 0] for axis in Y_AXES])
        kept, yaw = self.instrument.readings(stamps, x[0], x[1])
        self.interrupted_readings += len(stamps) - len(kept)
        for series in self.truth.values():
            series.discard_before(int(stamps[-1]))
        return LaserOutput(stamps, x, kept, yaw)
