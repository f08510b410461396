"""Linear scale with a seeded, smooth accuracy error and a quantised reading.

An exposed linear scale (Heidenhain LIC4117 on the Y axis, Numeric Jena LAK11 on X) reads
``quantise(x + error(x))``: the graduation's long-wave error ``error(x)`` is bounded by the accuracy grade, and the
interpolation electronics round to the resolution. Short-period interpolation errors and noise are not modelled;
they average out over the 0.1 s samples of the calibration.

The error is a low-order series over the travel ``[travel_min, travel_max]`` of length ``L``::

    error(x) = s * (g * (2 u - 1) + sum_k a_k cos(k pi u) + b_k sin(k pi u)),   u = (x - travel_min) / L

with ``g, a_k, b_k`` drawn from the generator passed in and one scale factor ``s`` chosen so that both
``|error| <= accuracy`` and ``|d error / dx| <= max_error_slope`` hold at every point of the travel, not only on a
grid (see `LinearEncoder`). Outside the travel the error holds its end value.

Why the slope bound: the pivot-distance calibration divides measured relative positions of the two Y drives, so a
local scale error ``epsilon`` (m/m) biases the identified pivot distance by ``epsilon`` relative. The bound caps that
bias at ``max_error_slope``: 5e-6 with the default, half of the 1e-5 the calibration has to resolve (lower it for
more margin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN
from flexgantry_ros.core.parameters import TRUTH, fixed, param

# The scaling bound is evaluated on this grid and widened by half a grid step times the next derivative's bound,
# which makes it rigorous between the grid points while staying within a fraction of a percent of the true extremum.
_BOUND_GRID_POINTS = 4097


@dataclass(frozen=True)
class EncoderParams:
    """Parameters of one linear scale and its read head (the drive emulator's ``encoder.*`` and ``truth.encoder_*``).

    Attributes
    ----------
    resolution : float
        Measuring step in m; every reading is an integer multiple of it. 1e-9 for the Y scales (Heidenhain
        LIC4117), 10e-9 for X (Numeric Jena LAK11). Must be finite and > 0.
    travel_min, travel_max : float
        Ends of the travel in m, over which the error varies; outside it holds its end values. Finite, with
        ``travel_max > travel_min``.
    accuracy : float
        Bound in m on ``|error(x)|`` over the travel (the accuracy grade ``±accuracy``): 5e-6 for Y, 3e-6 for X.
        0 gives an ideal scale. Must be finite and >= 0.
    max_error_slope : float
        Bound in m/m on ``|d error / dx|``: a graduation's long-wave error is smooth. Must be finite and >= 0.
    harmonics : int
        Number of long-wave harmonics of the error, wavelengths ``2 L / k`` for ``k = 1 .. harmonics`` with ``L``
        the travel length; 0 leaves only the linear part. Must be in [0, 16]. Not a node parameter.
    """

    resolution: float = param(1.0e-9, "encoder resolution", "m", 1.0e-12, 1.0e-3)
    travel_min: float = param(TRAVEL_MIN, "start of the scale", "m", -10.0, 10.0)
    travel_max: float = param(TRAVEL_MAX, "end of the scale", "m", -10.0, 10.0)
    accuracy: float = param(5.0e-6, TRUTH + "bound of the scale's error", "m", 0.0, 1.0e-3,
                            name="truth.encoder_accuracy")
    max_error_slope: float = param(5.0e-6, TRUTH + "bound of the error's slope", "m/m", 0.0, 1.0e-2,
                                   name="truth.encoder_max_error_slope")
    harmonics: int = fixed(3)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0.0):
            raise ConfigurationError(f"resolution = {self.resolution!r} m is invalid: allowed is a finite value > 0")
        if not (math.isfinite(self.accuracy) and self.accuracy >= 0.0):
            raise ConfigurationError(f"accuracy = {self.accuracy!r} m is invalid: allowed is a finite value >= 0")
        if not (math.isfinite(self.max_error_slope) and self.max_error_slope >= 0.0):
            raise ConfigurationError(
                f"max_error_slope = {self.max_error_slope!r} m/m is invalid: allowed is a finite value >= 0"
            )
        for name in ("travel_min", "travel_max"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ConfigurationError(f"{name} = {value!r} m is invalid: allowed is a finite value")
        if not self.travel_max > self.travel_min:
            raise ConfigurationError(
                f"travel_max = {self.travel_max!r} m is invalid: allowed is a value > travel_min = "
                f"{self.travel_min!r} m"
            )
        if isinstance(self.harmonics, bool) or not isinstance(self.harmonics, int) or not 0 <= self.harmonics <= 16:
            raise ConfigurationError(f"harmonics = {self.harmonics!r} is invalid: allowed is an integer in [0, 16]")

    @property
    def travel_length(self) -> float:
        """Length of the travel in m."""
        return self.travel_max - self.travel_min


class LinearEncoder:
    """A linear scale whose accuracy error is one seeded smooth curve over the travel.

    Parameters
    ----------
    params : EncoderParams
        The scale's resolution, accuracy grade, travel and slope bound.
    rng : numpy.random.Generator
        Source of the error curve's coefficients; the same seed gives the same curve. It is drawn from only
        here, ``2 * params.harmonics + 1`` standard normal numbers.

    Notes
    -----
    Scaling: for the unscaled series ``f`` (value ``f``, derivatives ``f'``, ``f''`` in 1/m and 1/m²), let
    ``B1 = |g| 2/L + sum_k w_k (|a_k| + |b_k|)`` and ``B2 = sum_k w_k**2 (|a_k| + |b_k|)`` with ``w_k = k pi / L``
    bound ``|f'|`` and ``|f''|`` everywhere. Every point of the travel lies within ``h / 2`` of a grid point (grid
    step ``h``), so ``max|f| <= max_grid|f| + B1 h / 2`` and ``max|f'| <= max_grid|f'| + B2 h / 2``. The scale factor
    ``s = min(accuracy / max|f|, max_error_slope / max|f'|)`` then satisfies both bounds rigorously; the binding one
    is met with equality up to the small grid margin, the other with room to spare. On travels well below
    ``accuracy / max_error_slope`` (1 m for the Y scale) the slope bound binds: on a 0.7 m Y travel the peak error
    is typically 0.5 to 1.1 µm (5 % to 95 % over seeds), not the 5 µm of the accuracy grade.
    """

    def __init__(self, params: EncoderParams, rng: np.random.Generator) -> None:
        self.params = params
        length = params.travel_length
        wavenumbers = np.arange(1, params.harmonics + 1) * (np.pi / length)
        draws = rng.standard_normal(2 * params.harmonics + 1)
        # Amplitudes fall off as 1/k: the graduation error of a scale is dominated by its longest waves.
        decay = np.arange(1, params.harmonics + 1, dtype=float)
        slope = draws[0] * 2.0 / length
        cos_coeffs = draws[1 : params.harmonics + 1] / decay
        sin_coeffs = draws[params.harmonics + 1 :] / decay

        grid = np.linspace(params.travel_min, params.travel_max, _BOUND_GRID_POINTS)
        half_step = 0.5 * length / (_BOUND_GRID_POINTS - 1)
        phase = np.multiply.outer(grid - params.travel_min, wavenumbers)
        value = slope * (grid - 0.5 * (params.travel_min + params.travel_max))
        value = value + np.cos(phase) @ cos_coeffs + np.sin(phase) @ sin_coeffs
        derivative = slope + np.cos(phase) @ (wavenumbers * sin_coeffs) - np.sin(phase) @ (wavenumbers * cos_coeffs)
        amplitudes = np.abs(cos_coeffs) + np.abs(sin_coeffs)
        bound_derivative = abs(slope) + float(wavenumbers @ amplitudes)
        bound_curvature = float(wavenumbers**2 @ amplitudes)
        max_value = float(np.max(np.abs(value))) + half_step * bound_derivative
        max_derivative = float(np.max(np.abs(derivative))) + half_step * bound_curvature
        scale = min(params.accuracy / max_value, params.max_error_slope / max_derivative)

        self._centre = 0.5 * (params.travel_min + params.travel_max)
        self._wavenumbers = wavenumbers
        self._slope = scale * slope
        self._cos_coeffs = scale * cos_coeffs
        self._sin_coeffs = scale * sin_coeffs

    def error(self, x: ArrayLike) -> NDArray[np.float64]:
        """Accuracy error of the scale at true position(s) ``x``.

        Parameters
        ----------
        x : array_like
            True position(s) in m, any shape.

        Returns
        -------
        numpy.ndarray
            Error in m, same shape as ``x``: what the scale indicates minus the true position, before
            quantisation. Constant at the end values outside the travel.
        """
        clipped = np.minimum(np.maximum(np.asarray(x, dtype=float), self.params.travel_min), self.params.travel_max)
        phase = (clipped - self.params.travel_min)[..., None] * self._wavenumbers
        result: NDArray[np.float64] = (
            self._slope * (clipped - self._centre) + np.cos(phase) @ self._cos_coeffs + np.sin(phase) @ self._sin_coeffs
        )
        return result

    def quantise(self, indicated: ArrayLike) -> NDArray[np.float64]:
        """Round indicated position(s) to the nearest multiple of the resolution.

        Parameters
        ----------
        indicated : array_like
            Unquantised indicated position(s) ``x + error(x)`` in m, any shape.

        Returns
        -------
        numpy.ndarray
            Reading(s) in m, same shape, integer multiples of ``params.resolution``.
        """
        resolution = self.params.resolution
        result: NDArray[np.float64] = np.rint(np.asarray(indicated, dtype=float) / resolution) * resolution
        return result

    def read(self, x: ArrayLike) -> NDArray[np.float64]:
        """Reading of the scale at true position(s) ``x``: ``quantise(x + error(x))``.

        Parameters
        ----------
        x : array_like
            True position(s) in m, any shape.

        Returns
        -------
        numpy.ndarray
            Reading(s) in m, same shape as ``x``, integer multiples of ``params.resolution``.
        """
        position = np.asarray(x, dtype=float)
        return self.quantise(position + self.error(position))
