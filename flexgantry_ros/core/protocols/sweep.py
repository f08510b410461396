"""The Section 5.2 Y sweep: targets over the travel, approached in both directions, with an overrun at each reversal.

The paper measures the yaw with ``x_rel = 0`` over 640 mm every 20 mm, three times in both directions. The plan
follows ISO 230-2's linear cycle: from ``targets[0] - overrun`` the drives stop at every target going up (+y),
run on to ``targets[-1] + overrun``, stop at every target going down (-y), run on to ``targets[0] - overrun``, and
repeat. The overrun makes every target of a leg approached in that leg's direction, after a motion longer than
any reversal of the machine (`flexgantry_ros.core.machine.guideway.ReversalTracker`). The X drive and ``x_rel`` are held
(``y1 = y + x_rel / 2``, ``y2 = y - x_rel / 2``).

Targets. Uniform by default (``start + i * interval``). ISO 230-2 asks for targets that are not a multiple of a
periodic error's pitch (the scale's, a ball screw's): with ``irregularity > 0`` each inner target moves by an
offset in ``[-irregularity, +irregularity]``, the two ends stay, so the range is kept. The offsets are
deterministic (a golden-ratio sequence) unless a generator is passed.

Phases. The plan is built with `flexgantry_ros.core.protocols.trajectory.plan_point_to_point`; every phase's metadata
holds

- ``role``: "target" for a measurement dwell and the move that leads to it, "overrun" for a reversal point;
- ``target_index``: index into `SweepPlan.targets`, -1 for an overrun;
- ``direction``: +1 going up, -1 going down (for an overrun, the direction of the leg it ends);
- ``run``: 0-based repetition;
- ``target_m``: the target's Y position (m);
- ``dwell_index``: 0-based over the target dwells of the whole plan.

`SweepPlan.sample_keys` gives these per sample time for a calibration that groups samples by target, direction
and run (`flexgantry_ros.core.calibration.iso230.evaluate_iso230`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN
from flexgantry_ros.core.machine.kinematics import drive_positions
from flexgantry_ros.core.protocols.trajectory import MAX_WAYPOINTS, Trajectory, Waypoint, plan_point_to_point
from flexgantry_ros.core.timeseries import NS_PER_S

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

#: Most targets of a sweep (the paper's has 33).
MAX_TARGETS = 10_000

ROLE_TARGET = "target"
"""Metadata ``role`` of a measurement dwell (and the move that reaches it)."""

ROLE_OVERRUN = "overrun"
"""Metadata ``role`` of a reversal point beyond the end targets."""


#: `flexgantry_ros.core.errors.require` for the fields of `SweepParams`.
_require = functools.partial(require, owner="SweepParams.")


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class SweepParams:
    """The Y sweep of Section 5.2; defaults are the paper's values where it gives them.

    Attributes
    ----------
    start : float
        First (lowest) target, m; paper: 640 mm range centred on the travel, so -0.32 m.
    interval : float
        Nominal distance between neighbouring targets, m (> 0); paper: 20 mm.
    count : int
        Number of targets, >= 2; paper: 33 (640 mm / 20 mm + 1).
    irregularity : float
        Largest offset of an inner target from its nominal position, m, in [0, interval / 2); 0 gives uniform
        targets.
    repetitions : int
        Number of up-and-down runs, >= 1; paper: 3 (ISO 230-2: 5).
    dwell : float
        Hold at each target, s (> 0, a whole multiple of `grid`). Assumption: 4 s as in Section 5.1.
    overrun : float
        Distance beyond the end targets before each reversal, m (> 0). Assumption: 5 mm.
    overrun_dwell : float
        Hold at each overrun point, s (> 0, a whole multiple of `grid`).
    x_rel : float
        Relative position ``x1 - x2`` held during the sweep, m; paper: 0.
    x3 : float
        X drive position held during the sweep, m.
    start_delay : float
        Hold at the start point before the first move, s (>= 0, a whole multiple of `grid`).
    max_velocity : float
        Velocity limit of every drive, m/s (> 0). Not given in the paper.
    max_acceleration : float
        Acceleration limit of every drive, m/s^2 (> 0). Not given in the paper.
    grid : float
        Setpoint period, s (> 0).
    travel_min, travel_max : float
        Ends of the permitted Y travel, m; every point of the plan, overruns included, must lie within.
    """

    start: float = -0.32
    interval: float = 0.02
    count: int = 33
    irregularity: float = 0.0
    repetitions: int = 3
    dwell: float = 4.0
    overrun: float = 5e-3
    overrun_dwell: float = 0.5
    x_rel: float = 0.0
    x3: float = 0.0
    start_delay: float = 1.0
    max_velocity: float = 0.02
    max_acceleration: float = 0.2
    grid: float = 0.05
    travel_min: float = TRAVEL_MIN
    travel_max: float = TRAVEL_MAX

    def __post_init__(self) -> None:
        for name in ("start", "x_rel", "x3", "travel_min", "travel_max"):
            _require(_finite(getattr(self, name)), name, getattr(self, name), "a finite value in m")
        for name, unit in (
            ("interval", "m"),
            ("overrun", "m"),
            ("dwell", "s"),
            ("overrun_dwell", "s"),
            ("max_velocity", "m/s"),
            ("max_acceleration", "m/s^2"),
            ("grid", "s"),
        ):
            value = getattr(self, name)
            _require(_finite(value) and value > 0.0, name, value, f"a finite value > 0 {unit}")
        _require(
            _finite(self.start_delay) and self.start_delay >= 0.0,
            "start_delay",
            self.start_delay,
            "a finite value >= 0 s",
        )
        for name, minimum in (("count", 2), ("repetitions", 1)):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
                name,
                value,
                f"an integer >= {minimum}",
            )
        _require(self.count <= MAX_TARGETS, "count", self.count, f"at most {MAX_TARGETS} targets")
        waypoints = 2 * (self.count + 1) * self.repetitions
        _require(
            waypoints <= MAX_WAYPOINTS,
            "repetitions",
            self.repetitions,
            f"at most {MAX_WAYPOINTS} dwells in all (count {self.count} targets and an overrun, both directions, "
            f"every repetition: {waypoints})",
        )
        _require(
            _finite(self.irregularity) and 0.0 <= self.irregularity < 0.5 * self.interval,
            "irregularity",
            self.irregularity,
            f"a value in [0, interval / 2 = {0.5 * self.interval!r}) m",
        )
        for name in ("dwell", "overrun_dwell", "start_delay"):
            ratio = getattr(self, name) / self.grid
            # Decimal inputs (0.05 s) are not exact binary fractions: their ratios miss integers by a few ulp.
            _require(
                abs(ratio - round(ratio)) <= 1e-9 * max(ratio, 1.0),
                name,
                getattr(self, name),
                f"a whole multiple of grid = {self.grid!r} s",
            )
        _require(
            self.travel_max > self.travel_min,
            "travel_max",
            self.travel_max,
            f"a position > travel_min = {self.travel_min!r} m",
        )
        low, high = self.start - self.overrun, self.end + self.overrun
        half_rel = 0.5 * abs(self.x_rel)
        _require(
            low - half_rel >= self.travel_min and high + half_rel <= self.travel_max,
            "start",
            self.start,
            f"a sweep whose drives stay within [{self.travel_min!r}, {self.travel_max!r}] m; with interval "
            f"{self.interval!r} m, count {self.count}, overrun {self.overrun!r} m and x_rel {self.x_rel!r} m "
            f"they span [{low - half_rel!r}, {high + half_rel!r}] m",
        )

    @property
    def end(self) -> float:
        """Last (highest) target, m: ``start + (count - 1) * interval``."""
        return self.start + (self.count - 1) * self.interval


def sweep_targets(params: SweepParams, rng: np.random.Generator | None = None) -> FloatArray:
    """Target positions of the sweep, m, shape (count,), strictly increasing.

    Parameters
    ----------
    params : SweepParams
    rng : numpy.random.Generator, optional
        With ``params.irregularity > 0``: the source of the inner targets' offsets (uniform in
        ``[-irregularity, irregularity]``, ``count - 2`` draws). Without it the offsets are
        ``irregularity * (2 frac(i * g) - 1)`` with the golden ratio ``g``: irregular, and the same every time.
        Not drawn from when ``irregularity == 0``.
    """
    # Index times interval, not a running sum, so targets carry no accumulated rounding.
    targets: FloatArray = params.start + np.arange(params.count, dtype=float) * params.interval
    if params.irregularity > 0.0 and params.count > 2:
        if rng is None:
            offsets = 2.0 * np.modf(np.arange(1, params.count - 1) * _GOLDEN)[0] - 1.0
        else:
            offsets = rng.uniform(-1.0, 1.0, params.count - 2)
        targets[1:-1] += params.irregularity * offsets
    return targets


@dataclass(frozen=True, eq=False)
class SweepKeys:
    """Which target dwell each sample belongs to.

    Attributes
    ----------
    target_index : ndarray of int, shape (n,)
        Index into `SweepPlan.targets`; -1 for a sample outside a target dwell (moving, at an overrun, before
        the plan, after it, or within the settling time).
    direction : ndarray of int, shape (n,)
        +1 or -1 for the approach direction; 0 where `target_index` is -1.
    run : ndarray of int, shape (n,)
        0-based repetition; -1 where `target_index` is -1.
    """

    target_index: IntArray
    direction: IntArray
    run: IntArray

    @property
    def valid(self) -> NDArray[np.bool_]:
        """True for samples in a target dwell, shape (n,)."""
        result: NDArray[np.bool_] = self.target_index >= 0
        return result


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """The planned sweep: the trajectory for the drives and the targets it stops at.

    Attributes
    ----------
    params : SweepParams
    targets : ndarray, shape (count,)
        Target Y positions ``x_lin``, m, strictly increasing (read-only).
    trajectory : Trajectory
        Setpoints of (y1, y2, x3); phase metadata as in the module docstring.
    """

    params: SweepParams
    targets: FloatArray
    trajectory: Trajectory

    def sample_keys(self, t: ArrayLike, settling_time: float = 0.0) -> SweepKeys:
        """Target, direction and run of each sample time, for grouping samples by target.

        Parameters
        ----------
        t : array_like, shape (n,)
            Sample times from the plan start, s.
        settling_time : float
            Samples taken less than this after a target dwell began are left out, s (>= 0).

        Returns
        -------
        SweepKeys
        """
        if not (_finite(settling_time) and settling_time >= 0.0):
            raise ConfigurationError(f"settling_time = {settling_time!r} is invalid: expected a finite value >= 0 s")
        times = np.asarray(t, dtype=float).reshape(-1)
        phases = self.trajectory.phases
        # Per-phase lookup tables; a phase that is not a target dwell maps to target -1.
        is_target_dwell = np.array([p.kind == "dwell" and p.metadata["role"] == ROLE_TARGET for p in phases])
        target = np.where(is_target_dwell, [int(p.metadata["target_index"]) for p in phases], -1)
        direction = np.array([int(p.metadata["direction"]) for p in phases])
        run = np.array([int(p.metadata["run"]) for p in phases])
        start_ns = np.array([p.start_ns for p in phases], dtype=np.int64)
        index = self.trajectory.phase_indices(times)
        inside = index >= 0
        safe = np.where(inside, index, 0)
        settled = np.rint(times * NS_PER_S) - start_ns[safe] >= round(settling_time * NS_PER_S)
        keep = inside & (target[safe] >= 0) & settled
        return SweepKeys(
            target_index=np.where(keep, target[safe], -1).astype(np.int64),
            direction=np.where(keep, direction[safe], 0).astype(np.int64),
            run=np.where(keep, run[safe], -1).astype(np.int64),
        )


def plan_sweep(params: SweepParams, rng: np.random.Generator | None = None) -> SweepPlan:
    """Plan the Section 5.2 sweep with `plan_point_to_point`.

    Parameters
    ----------
    params : SweepParams
    rng : numpy.random.Generator, optional
        Passed to `sweep_targets` for seeded irregular targets.

    Returns
    -------
    SweepPlan
        The trajectory starts at rest at ``targets[0] - overrun``, holds ``start_delay``, and ends there after
        the last run. ``2 * count * repetitions`` target dwells and ``2 * repetitions`` overruns.
    """
    targets = sweep_targets(params, rng)
    targets.setflags(write=False)
    low, high = targets[0] - params.overrun, targets[-1] + params.overrun

    def waypoint(y: float, role: str, index: int, direction: int, run: int, dwell_index: int) -> Waypoint:
        y1, y2 = drive_positions(y, params.x_rel)
        is_target = role == ROLE_TARGET
        arrow = "up" if direction > 0 else "down"
        label = f"run {run} {arrow} target {index} y {y * 1e3:.3f} mm" if is_target else f"run {run} {arrow} overrun"
        return Waypoint(
            target=np.array([float(y1), float(y2), params.x3]),
            dwell=params.dwell if is_target else params.overrun_dwell,
            label=label,
            metadata={
                "role": role,
                "target_index": index,
                "direction": direction,
                "run": run,
                "target_m": float(y),
                "dwell_index": dwell_index,
            },
        )

    waypoints: list[Waypoint] = []
    dwell_index = 0
    for run in range(params.repetitions):
        for direction, order, overrun_at in (
            (1, range(params.count), high),
            (-1, range(params.count - 1, -1, -1), low),
        ):
            for i in order:
                waypoints.append(waypoint(float(targets[i]), ROLE_TARGET, i, direction, run, dwell_index))
                dwell_index += 1
            waypoints.append(waypoint(float(overrun_at), ROLE_OVERRUN, -1, direction, run, -1))
    start_y1, start_y2 = drive_positions(low, params.x_rel)
    trajectory = plan_point_to_point(
        np.array([float(start_y1), float(start_y2), params.x3]),
        waypoints,
        params.max_velocity,
        params.max_acceleration,
        params.grid,
        params.start_delay,
    )
    return SweepPlan(params=params, targets=targets, trajectory=trajectory)
