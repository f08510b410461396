"""The bridge's true yaw and the laser interferometer that measures it.

The emulated machine has a true *effective* pivot distance that differs from the design value (compliance of
other parts, mounting): the calibration does not know it and must find it. The laser (API XD, angular accuracy
about ±15 µrad) sees the true yaw plus a mounting offset, short-term noise and a structural yaw fluctuation
that the linear encoders do not see, quantised to its resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from flexgantry_ros.core.errors import ConfigurationError


def _require(condition: bool, name: str, value: float, expected: str) -> None:
    if not condition:
        raise ConfigurationError(f"{name} = {value!r} is invalid: expected {expected}")


@dataclass(frozen=True)
class BridgeTruth:
    """What the emulated machine really is (known to the emulator, never to the calibration).

    Attributes
    ----------
    pivot_distance : float
        Effective distance between the two joint pivots, m (> 0).
    yaw_jitter_std : float
        Standard deviation of the structural yaw fluctuation at rest that the encoders do not see, rad (≥ 0):
        micro-motion of the joints and the bridge under the drives' force ripple. Independent per sample at the
        laser's sample interval.
    mounting_offset : float
        Laser mounting offset added to every reading, rad (the regression's p0).
    """

    pivot_distance: float
    yaw_jitter_std: float = 0.0
    mounting_offset: float = 0.0

    def __post_init__(self) -> None:
        _require(np.isfinite(self.pivot_distance) and self.pivot_distance > 0, "truth.pivot_distance",
                 self.pivot_distance, "a distance > 0 m")
        _require(np.isfinite(self.yaw_jitter_std) and self.yaw_jitter_std >= 0, "truth.yaw_jitter_std",
                 self.yaw_jitter_std, "a standard deviation >= 0 rad")
        _require(bool(np.isfinite(self.mounting_offset)), "truth.mounting_offset", self.mounting_offset,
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

    noise_std: float = 0.25e-6
    resolution: float = 0.01e-6

    def __post_init__(self) -> None:
        _require(np.isfinite(self.noise_std) and self.noise_std >= 0, "noise_std", self.noise_std,
                 "a standard deviation >= 0 rad")
        _require(np.isfinite(self.resolution) and self.resolution > 0, "resolution", self.resolution,
                 "a resolution > 0 rad")


class LaserInterferometer:
    """Seeded measurement model: reading = quantise(φ_true + jitter + offset + noise).

    Parameters
    ----------
    params : LaserParams
    truth : BridgeTruth
    rng : numpy.random.Generator
        Source of all randomness; the same seed and the same sample sequence give the same readings.
    """

    def __init__(self, params: LaserParams, truth: BridgeTruth, rng: np.random.Generator) -> None:
        self.params = params
        self.truth = truth
        self._rng = rng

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
        # Two draws per sample, sample after sample: the readings do not depend on how samples are batched.
        disturbance = self._rng.standard_normal(size=true_yaw.shape + (2,))
        raw = (true_yaw + self.truth.mounting_offset + self.truth.yaw_jitter_std * disturbance[..., 0]
               + self.params.noise_std * disturbance[..., 1])
        return np.round(raw / self.params.resolution) * self.params.resolution
