"""Guideway errors of the emulated gantry: the bridge yaw that the Y scales do not see (paper Section 5.2).

With ``x_rel = 0`` the real machine still yaws as it travels in Y: the two rails are neither perfectly parallel nor
perfectly straight, and the carriages, joints and drives react differently to positive and negative motion. This
module is the *truth* of the emulated machine, known to the emulator and never to the calibration; the Section 5.2
correction has to find it from laser readings.

The guideway yaw at the Y position ``y = x_lin = (x1 + x2) / 2`` (m) is ::

    phi_g(y) = phi_par(y) + phi_str(y)                                        (position-dependent, smooth)
    phi_par(y) = sigma * parallelism_yaw * (2 u - 1),   u = (y - travel_min) / L
    phi_str(y) = s * sum_k (a_k cos(k pi u) + b_k sin(k pi u)) / k,   k = 1 .. harmonics

with the sign ``sigma`` and the coefficients ``a_k, b_k`` drawn from the generator passed in and ``s`` chosen so
that ``max|phi_str| = straightness_yaw`` over the travel (on a 4097-point grid; between its points the true
maximum is larger by a fraction of a percent at most). Outside the travel both parts hold their end values.

The direction-dependent part is a reversal ``B(y) = phi_up(y) - phi_down(y)`` (rad) split symmetrically about
``phi_g``::

    phi_rev(y, state) = f(state) * B(y) / 2,   B(y) = reversal_yaw * (1 + reversal_variation * c(y))

with ``c`` a seeded smooth curve of peak 1. ``f`` comes from the motion history, tracked by `ReversalTracker`, a
play (backlash) operator of width ``switch_distance`` on ``y``: after motion in one direction ``f = +-1``; after a
reversal it changes only once the motion in the new direction has covered ``switch_distance``; at rest it keeps its
value. Compliant configurations (1a, 1b) go from one side to the other gradually over that distance
(``f = engagement`` in [-1, 1]); bistable ones (2a, 2b) snap at its end (``f = direction`` in {-1, +1}).

The mean of both directions, ``phi_g(y)``, is what a perfect bidirectional calibration recovers
(`GuidewayModel.true_curve`); the unidirectional curves are ``phi_g +- B/2`` (`GuidewayModel.true_unidirectional`).

Composition with `flexgantry_ros.core.machine.laser`
--------------------------------------------
The laser sees ``bridge_yaw(x1, x2, truth) + phi_g(y) + phi_rev(y, state)`` with ``y = (x1 + x2) / 2`` from the
*true* drive positions, taken sample by sample in time order::

    emulator = GuidewayEmulator(guideway_params("1a"), rng, initial_position=y0)
    yaw = bridge_yaw(x1, x2, truth) + emulator.yaw(0.5 * (x1 + x2))

`GuidewayEmulator.yaw` carries the direction state from call to call, so splitting the samples into batches gives
the same values (as `LaserInterferometer.measure` does for its draws). The scales' own error (`LinearEncoder`)
enters separately, through the drive controllers acting on wrong readings.

Defaults (assumptions; the paper gives no numbers for Section 5.2)
------------------------------------------------------------------
`guideway_params` states each part as a difference of the two pivots' Y displacements (m), which the bridge
turns into yaw over the pivot distance: ``phi = delta / d_G`` with the design ``d_G`` of Table 1.

- Parallelism, ``PARALLELISM_DISPLACEMENT = 8 µm`` at each end of the travel: rails 770 mm apart whose distance
  changes by some 10 µm over the travel load the joints laterally; mounting and joint asymmetries turn a share of
  that into a Y offset between the pivots that grows along the travel. 11 to 14 µrad at the ends, so 21 to
  29 µrad over the travel.
- Straightness, ``STRAIGHTNESS_DISPLACEMENT = 6 µm`` peak: carriages yaw and pitch with the local slope of their
  rails (tens of µrad for precision profile rails); the offsets between a scale's read head and its pivot
  (30 to 110 mm in X, see `flexgantry_ros.core.machine.joints.configuration_joints`, plus the height of the bridge) turn
  that into Y displacements of a few µm. Four harmonics, amplitudes falling as 1/k. 8 to 11 µrad peak.
  Together of the order of the up to 14 µrad of the scales' ±5 µm accuracy over the pivot distance, somewhat
  larger: the paper's first measurement shows an error well above the laser's accuracy for every configuration.
- Reversal, compliant (1a, 1b): ``REVERSAL_DISPLACEMENT_COMPLIANT = 1.5 µm`` over ``SWITCH_DISTANCE_COMPLIANT
  = 20 µm``: the rolling carriages' friction force reverses with the motion; the drives' integral action
  removes it at the scales, but not between scale and pivot, where carriage and joint deflect elastically. The
  presliding range of rolling guides is µm to tens of µm. 2.1 µrad (1a), 2.5 µrad (1b).
- Reversal, bistable (2a, 2b): ``REVERSAL_DISPLACEMENT_BISTABLE = 5 µm`` over ``SWITCH_DISTANCE_BISTABLE =
  50 µm``: the B links of the two joints lie on one axis, so the rail distance's inaccuracy loads them axially
  against each other and the bridge settles in one of two states depending on the last direction (Section 5.2);
  it snaps over once the motion in the new direction has built up enough force. 6.6 µrad (2a), 9.0 µrad (2b),
  three to four times the compliant ones, as Fig. 9b shows the reversal dominating after correction for 2a/2b.
- ``reversal_variation = 0.3``: the reversal varies along the travel with the local rail condition.

One seed gives the same rails for every configuration: the curves' shapes are drawn from the generator the same
way, only their amplitudes differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.machine.joints import CONFIGURATIONS
from flexgantry_ros.core.parameters import TRUTH, fixed, param

FloatArray = NDArray[np.float64]

_GRID_POINTS = 4097
# The reversal's variation along the travel is a slower curve than the straightness: two harmonics.
_REVERSAL_HARMONICS = 2

PARALLELISM_DISPLACEMENT = 8e-6
"""Pivot Y displacement difference at each end of the travel from the rails' parallelism (m). Assumption."""

STRAIGHTNESS_DISPLACEMENT = 6e-6
"""Peak pivot Y displacement difference from the rails' straightness (m). Assumption."""

REVERSAL_DISPLACEMENT_COMPLIANT = 1.5e-6
"""Pivot Y displacement difference between the motion directions, configurations 1a and 1b (m). Assumption."""

REVERSAL_DISPLACEMENT_BISTABLE = 5e-6
"""Pivot Y displacement difference between the two states of the bistable configurations 2a and 2b (m).
Assumption."""

SWITCH_DISTANCE_COMPLIANT = 20e-6
"""Motion after a reversal over which 1a and 1b change to the other side (m). Assumption."""

SWITCH_DISTANCE_BISTABLE = 50e-6
"""Motion after a reversal after which 2a and 2b snap to the other state (m). Assumption."""

TRAVEL_MIN = -0.35
"""Default lower end of the Y travel over which the guideway error varies (m); the Y scales' default travel."""

TRAVEL_MAX = 0.35
"""Default upper end of the Y travel (m)."""


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class GuidewayParams:
    """Magnitudes of the guideway yaw of one configuration (see the module docstring for the model); the defaults,
    all magnitudes zero, are perfect rails.

    Attributes
    ----------
    parallelism_yaw : float
        Magnitude of the linear part at the ends of the travel, rad (finite, >= 0); its sign is drawn.
    straightness_yaw : float
        Peak of ``|phi_str|`` over the travel, rad (finite, >= 0).
    reversal_yaw : float
        Mean reversal ``B = phi_up - phi_down`` over the travel, rad (finite, >= 0).
    reversal_variation : float
        Relative variation of ``B`` along the travel, in [0, 1): ``B`` stays > 0 when ``reversal_yaw > 0``.
    switch_distance : float
        Motion in the new direction after which the reversal is complete, m (finite, > 0).
    bistable : bool
        True: the reversal part snaps at the end of `switch_distance`; False: it changes linearly over it.
    harmonics : int
        Number of straightness harmonics, wavelengths ``2 L / k``; in [1, 16].
    travel_min, travel_max : float
        Ends of the travel, m (finite, ``travel_max > travel_min``); outside it the curves hold their end values.
    """

    parallelism_yaw: float = param(0.0, TRUTH + "yaw at the travel's ends from the rails' limited parallelism "
                                   "(sign drawn)", "rad", 0.0, 1.0e-2)
    straightness_yaw: float = param(0.0, TRUTH + "peak yaw from the rails' straightness", "rad", 0.0, 1.0e-2)
    reversal_yaw: float = param(0.0, TRUTH + "mean reversal between positive and negative motion", "rad", 0.0,
                                1.0e-2)
    reversal_variation: float = param(0.3, TRUTH + "relative variation of the reversal along the travel", "1", 0.0,
                                      0.99)
    switch_distance: float = param(SWITCH_DISTANCE_COMPLIANT, TRUTH + "motion in the new direction after which the "
                                   "reversal is complete", "m", 1.0e-9, 0.1)
    bistable: bool = param(False, TRUTH + "the reversal snaps at the end of the switch distance (links on one axis, "
                           "2a/2b) instead of changing gradually")
    harmonics: int = param(4, TRUTH + "harmonics of the straightness curve", "", 1, 16)
    travel_min: float = fixed(TRAVEL_MIN)
    travel_max: float = fixed(TRAVEL_MAX)

    def __post_init__(self) -> None:
        for name in ("parallelism_yaw", "straightness_yaw", "reversal_yaw"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0.0, f"GuidewayParams.{name}", value, "a finite angle >= 0 rad")
        require(
            math.isfinite(self.reversal_variation) and 0.0 <= self.reversal_variation < 1.0,
            "GuidewayParams.reversal_variation",
            self.reversal_variation,
            "a fraction in [0, 1)",
        )
        require(
            math.isfinite(self.switch_distance) and self.switch_distance > 0.0,
            "GuidewayParams.switch_distance",
            self.switch_distance,
            "a finite distance > 0 m",
        )
        require(isinstance(self.bistable, bool), "GuidewayParams.bistable", self.bistable, "True or False")
        require(
            _is_int(self.harmonics) and 1 <= self.harmonics <= 16,
            "GuidewayParams.harmonics",
            self.harmonics,
            "an integer in [1, 16]",
        )
        for name in ("travel_min", "travel_max"):
            value = getattr(self, name)
            require(math.isfinite(value), f"GuidewayParams.{name}", value, "a finite position in m")
        require(
            self.travel_max > self.travel_min,
            "GuidewayParams.travel_max",
            self.travel_max,
            f"a position > travel_min = {self.travel_min!r} m",
        )

    @property
    def travel_length(self) -> float:
        """Length of the travel, m."""
        return self.travel_max - self.travel_min


def guideway_params(configuration: str, **overrides: float | bool | int) -> GuidewayParams:
    """Default guideway parameters of a configuration of Table 1 (see the module docstring for the reasoning).

    Parameters
    ----------
    configuration : str
        "1a", "1b", "2a" or "2b". Configurations whose first link is B (2a, 2b) have the B links of both joints on
        one axis and are bistable.
    **overrides
        Fields of `GuidewayParams` to replace.

    Returns
    -------
    GuidewayParams
        Displacement assumptions divided by the design pivot distance of Table 1.

    Raises
    ------
    ConfigurationError
        For an unknown configuration (the message lists the valid ones) or an invalid override.
    """
    if configuration not in CONFIGURATIONS:
        raise ConfigurationError(
            f"configuration = {configuration!r} is invalid: expected one of {', '.join(sorted(CONFIGURATIONS))}"
        )
    config = CONFIGURATIONS[configuration]
    coaxial = config.links[0] == "B"
    d_g = config.pivot_distance
    values: dict[str, float | bool | int] = {
        "parallelism_yaw": PARALLELISM_DISPLACEMENT / d_g,
        "straightness_yaw": STRAIGHTNESS_DISPLACEMENT / d_g,
        "reversal_yaw": (REVERSAL_DISPLACEMENT_BISTABLE if coaxial else REVERSAL_DISPLACEMENT_COMPLIANT) / d_g,
        "switch_distance": SWITCH_DISTANCE_BISTABLE if coaxial else SWITCH_DISTANCE_COMPLIANT,
        "bistable": coaxial,
    }
    unknown = sorted(set(overrides) - set(GuidewayParams.__dataclass_fields__))
    if unknown:
        raise ConfigurationError(f"overrides {unknown} are invalid: expected fields of GuidewayParams")
    values.update(overrides)
    return GuidewayParams(**values)  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class ReversalState:
    """Direction state of the reversal, per sample.

    Attributes
    ----------
    engagement : ndarray, shape (n,)
        ``(y - p) / (switch_distance / 2)`` in [-1, 1] with ``p`` the play operator's output: +1 after motion in
        +y, -1 after motion in -y, in between during the first `switch_distance` after a reversal.
    direction : ndarray of int8, shape (n,)
        +1 or -1: the direction of the last motion that moved the play operator, i.e. the last direction held
        for more than `switch_distance`.
    """

    engagement: FloatArray
    direction: NDArray[np.int8]


class ReversalTracker:
    """Play operator on the Y position: the machine's memory of its last direction of motion.

    The operator's output ``p`` stays within ``w = switch_distance / 2`` of ``y``: it is dragged along while ``y``
    pushes against either edge of the band and stays where it is otherwise (at rest, or during the first
    ``switch_distance`` after a reversal). It follows the position rather than the sign of the velocity so that
    a standstill, a slow creep or a tiny servo dither leaves the state as it was.

    Parameters
    ----------
    switch_distance : float
        Width of the play, m (finite, > 0).
    initial_position : float
        Y position before the first sample, m.
    initial_direction : int
        Direction of the motion that brought the machine there, +1 or -1 (state fully engaged).
    """

    def __init__(self, switch_distance: float, initial_position: float = 0.0, initial_direction: int = 1) -> None:
        require(
            math.isfinite(switch_distance) and switch_distance > 0.0,
            "switch_distance",
            switch_distance,
            "a finite distance > 0 m",
        )
        require(math.isfinite(initial_position), "initial_position", initial_position, "a finite position in m")
        require(
            _is_int(initial_direction) and initial_direction in (-1, 1),
            "initial_direction",
            initial_direction,
            "+1 or -1",
        )
        self._half_width = 0.5 * switch_distance
        self._play = float(initial_position) - initial_direction * self._half_width
        self._direction = int(initial_direction)

    @property
    def direction(self) -> int:
        """Direction state after the last sample, +1 or -1."""
        return self._direction

    def update(self, y: ArrayLike) -> ReversalState:
        """Advance the state through consecutive samples.

        Parameters
        ----------
        y : array_like, shape (n,)
            True Y positions ``x_lin`` in time order, m. Calls must follow each other in time; batching the same
            sequence differently gives the same result.

        Returns
        -------
        ReversalState
            The state at each sample, shape (n,).
        """
        position = np.asarray(y, dtype=float).reshape(-1)
        if not np.all(np.isfinite(position)):
            raise ConfigurationError(
                f"y must be finite positions in m, got {int(np.sum(~np.isfinite(position)))} NaN or inf value(s)"
            )
        w = self._half_width
        play = np.empty_like(position)
        direction = np.empty(position.shape, dtype=np.int8)
        start, n = 0, position.size
        # One vectorised pass per reversal, not per sample: between reversals p is the running max (or min) of
        # the band's trailing edge, and the next reversal is the first sample beyond the band's other edge.
        while start < n:
            segment = position[start:]
            if self._direction > 0:
                candidate = np.maximum(self._play, np.maximum.accumulate(segment - w))
                leaves = segment < candidate - w
            else:
                candidate = np.minimum(self._play, np.minimum.accumulate(segment + w))
                leaves = segment > candidate + w
            stop = int(np.argmax(leaves)) if leaves.any() else segment.size
            play[start : start + stop] = candidate[:stop]
            direction[start : start + stop] = self._direction
            if stop > 0:
                self._play = float(candidate[stop - 1])
            if stop == segment.size:
                break
            # The sample that leaves the band is handled again in the new direction, where it drags p along.
            self._direction = -self._direction
            start += stop
        engagement = np.clip((position - play) / w, -1.0, 1.0)
        return ReversalState(engagement=engagement, direction=direction)


def _smooth_series(draws: FloatArray, u: FloatArray) -> FloatArray:
    """``sum_k (a_k cos(k pi u) + b_k sin(k pi u)) / k`` for ``draws = (a_1..a_h, b_1..b_h)``, shape of `u`."""
    harmonics = draws.size // 2
    k = np.arange(1, harmonics + 1, dtype=float)
    phase = u[..., None] * (np.pi * k)
    result: FloatArray = np.cos(phase) @ (draws[:harmonics] / k) + np.sin(phase) @ (draws[harmonics:] / k)
    return result


class GuidewayModel:
    """Seeded, position-dependent guideway yaw and reversal amplitude of one machine.

    Parameters
    ----------
    params : GuidewayParams
    rng : numpy.random.Generator
        Source of the curves' shapes, drawn from only here: ``1 + 2 * params.harmonics + 4`` standard normal
        numbers (the parallelism's sign, the straightness series, the reversal's variation).
    """

    def __init__(self, params: GuidewayParams, rng: np.random.Generator) -> None:
        self.params = params
        h = params.harmonics
        draws = rng.standard_normal(1 + 2 * h + 2 * _REVERSAL_HARMONICS)
        self._parallelism = params.parallelism_yaw * (1.0 if draws[0] >= 0.0 else -1.0)
        self._straightness_draws = draws[1 : 1 + 2 * h]
        self._reversal_draws = draws[1 + 2 * h :]
        grid = np.linspace(0.0, 1.0, _GRID_POINTS)
        # Scaled by their grid maxima so the documented magnitudes are the curves' peaks.
        self._straightness_scale = params.straightness_yaw / float(
            np.max(np.abs(_smooth_series(self._straightness_draws, grid)))
        )
        self._reversal_scale = params.reversal_variation / float(
            np.max(np.abs(_smooth_series(self._reversal_draws, grid)))
        )

    def _u(self, y: ArrayLike) -> FloatArray:
        p = self.params
        u: FloatArray = (np.clip(np.asarray(y, dtype=float), p.travel_min, p.travel_max) - p.travel_min) / (
            p.travel_length
        )
        return u

    def parallelism(self, y: ArrayLike) -> FloatArray:
        """Linear part ``phi_par``, rad, same shape as `y` (m)."""
        result: FloatArray = self._parallelism * (2.0 * self._u(y) - 1.0)
        return result

    def straightness(self, y: ArrayLike) -> FloatArray:
        """Straightness part ``phi_str``, rad, same shape as `y` (m)."""
        return self._straightness_scale * _smooth_series(self._straightness_draws, self._u(y))

    def yaw(self, y: ArrayLike) -> FloatArray:
        """Position-dependent guideway yaw ``phi_g = phi_par + phi_str``, rad, same shape as `y` (m)."""
        return self.parallelism(y) + self.straightness(y)

    def reversal_amplitude(self, y: ArrayLike) -> FloatArray:
        """Reversal ``B(y) = phi_up - phi_down`` once fully engaged, rad (>= 0), same shape as `y` (m)."""
        variation = self._reversal_scale * _smooth_series(self._reversal_draws, self._u(y))
        result: FloatArray = self.params.reversal_yaw * (1.0 + variation)
        return result

    def reversal_yaw(self, state: ReversalState, y: ArrayLike) -> FloatArray:
        """Direction-dependent part ``f(state) * B(y) / 2``, rad, shape (n,).

        Parameters
        ----------
        state : ReversalState
            From `ReversalTracker.update` for the same samples.
        y : array_like, shape (n,)
            True Y positions, m.
        """
        side = state.direction.astype(float) if self.params.bistable else state.engagement
        result: FloatArray = side * 0.5 * self.reversal_amplitude(np.asarray(y, dtype=float).reshape(-1))
        return result

    def true_curve(self, y: ArrayLike) -> FloatArray:
        """Mean bidirectional yaw at rest, what a perfect bidirectional calibration recovers: ``phi_g(y)``, rad."""
        return self.yaw(y)

    def true_unidirectional(self, y: ArrayLike, direction: int) -> FloatArray:
        """Yaw at rest after approaching `y` (m) in `direction` (+1 or -1) by more than the switch distance, rad."""
        require(_is_int(direction) and direction in (-1, 1), "direction", direction, "+1 or -1")
        return self.yaw(y) + 0.5 * direction * self.reversal_amplitude(y)


class GuidewayEmulator:
    """Guideway model and direction state together: the yaw the laser sees on top of ``(x1 - x2) / d_G``.

    Parameters
    ----------
    params : GuidewayParams
    rng : numpy.random.Generator
        Passed to `GuidewayModel` (drawn from only at construction).
    initial_position : float
        True Y position before the first sample, m.
    initial_direction : int
        Direction of the motion that brought the machine to `initial_position`, +1 or -1.
    """

    def __init__(
        self,
        params: GuidewayParams,
        rng: np.random.Generator,
        initial_position: float = 0.0,
        initial_direction: int = 1,
    ) -> None:
        self.model = GuidewayModel(params, rng)
        self.tracker = ReversalTracker(params.switch_distance, initial_position, initial_direction)

    def yaw(self, y: ArrayLike) -> FloatArray:
        """Guideway yaw ``phi_g(y) + phi_rev(y, state)`` of consecutive samples, rad, shape (n,).

        Parameters
        ----------
        y : array_like, shape (n,)
            True Y positions ``x_lin`` in time order, m; successive calls continue the sequence.
        """
        position = np.asarray(y, dtype=float).reshape(-1)
        state = self.tracker.update(position)
        return self.model.yaw(position) + self.model.reversal_yaw(state, position)
