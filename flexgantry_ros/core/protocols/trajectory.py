"""Setpoint trajectories for the three drives (y1, y2, x3): a point-to-point planner and the Section 5.1 step profile.

The planner turns a start position and a list of waypoints (a target for all three axes and a dwell after it) into
alternating move and dwell phases. Moves are time-synchronised: all axes start and arrive together and follow one
shared, scaled trapezoidal (or triangular) velocity profile, so the path between two targets is a straight line in
drive space and, for example, ``x_rel`` changes in proportion to ``x_lin``. Each move's duration is rounded up to a
whole number of setpoint periods (``grid``); a slower move stays within every limit, and all phase boundaries then
lie exactly on the grid. Boundaries are kept as integer nanoseconds from the plan start, which a ROS clock also
uses, so no float comparison decides which phase a boundary belongs to. A phase covers ``[start_ns, end_ns)``.

The step profile (paper Section 5.1, Fig. 8a) steps ``x_rel = x1 - x2`` by 0.05 mm up to 0.8 mm and back, holds each
step for 4 s, and repeats three times.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.interfaces import GANTRY_JOINTS
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN
from flexgantry_ros.core.machine.kinematics import drive_positions
from flexgantry_ros.core.timeseries import NS_PER_S

FloatArray = NDArray[np.float64]
MetadataValue = int | float | str
PhaseKind = Literal["move", "dwell"]

"""Order of the axes in every position vector: Y drive 1, Y drive 2, X drive."""


#: Most x_rel levels of a step profile above zero (``x_rel_max / x_rel_step``); the paper's profile has 16.
MAX_LEVELS = 10_000

#: Most waypoints (dwells) a plan may have: one up-and-down run of a step profile at `MAX_LEVELS`. Planning costs
#: about 0.16 ms and 1.2 kB per phase (measured: 200,001 phases in 33 s and 250 MB), so 20,001 waypoints (at most
#: 40,002 phases) plan in about 7 s; the paper's step profile has 97, its sweep 204.
MAX_WAYPOINTS = 2 * MAX_LEVELS + 1

#: Most setpoint periods (``grid``) a plan may last: with the paper's 0.1 s grid 11.6 days of machine time, each
#: period a setpoint every node downstream takes and may keep (the paper's step profile has about 4,000).
MAX_SETPOINTS = 10_000_000

# Relative tolerance for "a whole multiple of": parameters typed in decimal (0.05 s, 0.05e-3 m) are not exact
# binary fractions, and their ratios miss integers by a few ulp.
_MULTIPLE_RTOL = 1e-9


def _whole_multiple(value: float, quantum: float, name: str, quantum_name: str) -> int:
    """Return ``value / quantum`` as an int, or raise ConfigurationError naming `name` if it is not whole."""
    ratio = value / quantum
    count = round(ratio)
    if abs(ratio - count) > _MULTIPLE_RTOL * max(abs(ratio), 1.0):
        raise ConfigurationError(
            f"{name} must be a whole multiple of {quantum_name} = {quantum!r}, got {value!r} ({ratio:.9g} times it)"
        )
    return count


def _require_finite(name: str, value: float, unit: str) -> None:
    require(math.isfinite(value), name, value, f"a finite value in {unit}")


def _require_positive(name: str, value: float, unit: str) -> None:
    require(math.isfinite(value) and value > 0.0, name, value, f"a finite value > 0 {unit}")


def _grid_ns(grid: float, name: str) -> int:
    """Setpoint period in whole nanoseconds."""
    _require_positive(name, grid, "s")
    return _whole_multiple(grid * NS_PER_S, 1.0, f"{name} in ns", "1 ns")


def _position(value: ArrayLike, name: str) -> FloatArray:
    """A read-only copy of a finite (3,) position vector (m)."""
    position = np.array(value, dtype=float)
    if position.shape != (len(GANTRY_JOINTS),) or not np.all(np.isfinite(position)):
        raise ConfigurationError(f"{name} must be 3 finite positions (y1, y2, x3) in m, got {value!r}")
    position.setflags(write=False)
    return position


def _axis_limits(value: ArrayLike, name: str, unit: str) -> FloatArray:
    """Per-axis limits broadcast to shape (3,), each finite and > 0."""
    limits = np.broadcast_to(np.asarray(value, dtype=float), (len(GANTRY_JOINTS),)).copy()
    if not np.all(np.isfinite(limits) & (limits > 0.0)):
        raise ConfigurationError(f"{name} must be finite and > 0 {unit} for each axis (y1, y2, x3), got {value!r}")
    return limits


def _frozen_metadata(metadata: Mapping[str, MetadataValue]) -> Mapping[str, MetadataValue]:
    return MappingProxyType(dict(metadata))


# Arrays make dataclass field-wise == ambiguous (an elementwise result), so these compare by identity (eq=False).
@dataclass(frozen=True, eq=False)
class Waypoint:
    """A target for all axes and the time to hold it once reached.

    Parameters
    ----------
    target : ndarray, shape (3,)
        Positions of (y1, y2, x3) (m); any (3,) array_like is accepted and stored as a read-only array.
    dwell : float
        Hold time at the target (s), > 0 and a whole multiple of the plan's grid.
    label : str
        Short human-readable name, copied to the dwell phase and the move that leads to it.
    metadata : Mapping[str, int | float | str]
        Free-form facts about the target (e.g. repetition number), copied read-only to both phases.
    """

    target: FloatArray
    dwell: float
    label: str = ""
    metadata: Mapping[str, MetadataValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _position(self.target, "Waypoint.target"))
        _require_positive("Waypoint.dwell", self.dwell, "s")
        object.__setattr__(self, "metadata", _frozen_metadata(self.metadata))


@dataclass(frozen=True, eq=False)
class Phase:
    """One move or dwell of a plan, covering ``[start_ns, end_ns)`` from the plan start.

    Parameters
    ----------
    index : int
        Position of the phase in `Trajectory.phases`.
    kind : {"move", "dwell"}
        A synchronised move from `origin` to `target`, or a hold at `target`.
    start_ns, end_ns : int
        Phase boundaries (ns from the plan start), ``0 <= start_ns < end_ns``.
    origin : ndarray, shape (3,)
        Positions (y1, y2, x3) at the phase start (m); equal to `target` for a dwell.
    target : ndarray, shape (3,)
        Positions at the phase end (m).
    ramp_fraction : float
        Fraction of a move's duration spent accelerating, and again decelerating, in (0, 0.5]; 0.5 is a
        triangular profile. 0.0 for a dwell.
    label : str
        Label of the waypoint this phase reaches or holds.
    metadata : Mapping[str, int | float | str]
        Metadata of that waypoint (read-only).
    """

    index: int
    kind: PhaseKind
    start_ns: int
    end_ns: int
    origin: FloatArray
    target: FloatArray
    ramp_fraction: float
    label: str = ""
    metadata: Mapping[str, MetadataValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", _position(self.origin, "Phase.origin"))
        object.__setattr__(self, "target", _position(self.target, "Phase.target"))
        object.__setattr__(self, "metadata", _frozen_metadata(self.metadata))
        if not 0 <= self.start_ns < self.end_ns:
            raise ConfigurationError(
                f"Phase {self.index} needs 0 <= start_ns < end_ns, got start_ns={self.start_ns}, end_ns={self.end_ns}"
            )
        if self.kind == "dwell":
            if not np.array_equal(self.origin, self.target) or self.ramp_fraction != 0.0:
                raise ConfigurationError(
                    f"dwell phase {self.index} must have origin == target and ramp_fraction 0.0, "
                    f"got origin {self.origin}, target {self.target}, ramp_fraction {self.ramp_fraction!r}"
                )
        elif self.kind == "move":
            if not 0.0 < self.ramp_fraction <= 0.5:
                raise ConfigurationError(
                    f"move phase {self.index} needs ramp_fraction in (0, 0.5], got {self.ramp_fraction!r}"
                )
        else:
            raise ConfigurationError(f"Phase.kind must be 'move' or 'dwell', got {self.kind!r}")

    @property
    def start_time(self) -> float:
        """Phase start (s from the plan start)."""
        return self.start_ns / NS_PER_S

    @property
    def end_time(self) -> float:
        """Phase end (s from the plan start)."""
        return self.end_ns / NS_PER_S

    @property
    def duration(self) -> float:
        """Phase duration (s)."""
        return (self.end_ns - self.start_ns) / NS_PER_S


def _ramp(u: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Normalised trapezoidal profile: path ``s(u)`` in [0, 1] and ``ds/du`` for normalised time ``u`` in [0, 1].

    ``r`` is the ramp fraction; acceleration ``1 / (r (1 - r))`` for ``u < r``, constant speed ``1 / (1 - r)``
    up to ``1 - r``, then the mirror image.
    """
    peak = 1.0 / (1.0 - r)
    accel = peak / r
    rest = 1.0 - u
    cruising = u <= 1.0 - r
    s = np.where(u < r, 0.5 * accel * u**2, np.where(cruising, peak * (u - 0.5 * r), 1.0 - 0.5 * accel * rest**2))
    ds_du = np.where(u < r, accel * u, np.where(cruising, peak, accel * rest))
    return s, ds_du


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A plan: a hold at `start_position` until the first phase, contiguous phases, then a hold at the end.

    Parameters
    ----------
    start_position : ndarray, shape (3,)
        Positions (y1, y2, x3) held before the first phase (m).
    phases : tuple of Phase
        Contiguous phases; phase ``i`` has index ``i``, starts where phase ``i - 1`` ends and begins at the
        position where it ended (the first at `start_position`).
    """

    start_position: FloatArray
    phases: tuple[Phase, ...]
    _starts_ns: NDArray[np.int64] = field(init=False, repr=False)
    _start_s: FloatArray = field(init=False, repr=False)
    _duration_s: FloatArray = field(init=False, repr=False)
    _origins: FloatArray = field(init=False, repr=False)
    _deltas: FloatArray = field(init=False, repr=False)
    _ramps: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_position", _position(self.start_position, "Trajectory.start_position"))
        object.__setattr__(self, "phases", tuple(self.phases))
        if not self.phases:
            raise ConfigurationError("Trajectory.phases must hold at least one phase, got none")
        reached = self.start_position
        end_ns = self.phases[0].start_ns
        for i, phase in enumerate(self.phases):
            if phase.index != i or phase.start_ns != end_ns or not np.array_equal(phase.origin, reached):
                raise ConfigurationError(
                    f"Trajectory.phases[{i}] must have index {i}, start at {end_ns} ns and begin at {reached}, "
                    f"got index {phase.index}, start {phase.start_ns} ns, origin {phase.origin}"
                )
            reached, end_ns = phase.target, phase.end_ns
        is_move = np.array([p.kind == "move" for p in self.phases])
        origins = np.array([p.origin for p in self.phases])
        starts_ns = np.array([p.start_ns for p in self.phases], dtype=np.int64)
        durations_ns = np.array([p.end_ns - p.start_ns for p in self.phases], dtype=np.int64)
        object.__setattr__(self, "_starts_ns", starts_ns)
        object.__setattr__(self, "_start_s", starts_ns / NS_PER_S)
        object.__setattr__(self, "_duration_s", durations_ns / NS_PER_S)
        object.__setattr__(self, "_origins", origins)
        object.__setattr__(self, "_deltas", np.array([p.target for p in self.phases]) - origins)
        # A dwell has zero displacement, so any valid ramp fraction gives its exact position; 0.5 avoids 1/0.
        object.__setattr__(self, "_ramps", np.where(is_move, [p.ramp_fraction for p in self.phases], 0.5))

    @property
    def start_ns(self) -> int:
        """Start of the first phase, i.e. the length of the initial hold (ns)."""
        return self.phases[0].start_ns

    @property
    def end_ns(self) -> int:
        """End of the last phase (ns from the plan start)."""
        return self.phases[-1].end_ns

    @property
    def duration(self) -> float:
        """Time from the plan start to the end of the last phase (s)."""
        return self.end_ns / NS_PER_S

    @property
    def final_position(self) -> FloatArray:
        """Positions (y1, y2, x3) held after the end (m), shape (3,)."""
        return self.phases[-1].target

    @property
    def dwells(self) -> tuple[Phase, ...]:
        """The dwell phases, in order."""
        return tuple(p for p in self.phases if p.kind == "dwell")

    def _locate(self, t: FloatArray) -> NDArray[np.intp]:
        """Phase index for each time: -1 before the first phase, ``len(phases)`` at or after the end."""
        # Rounding to whole ns puts a float time within 0.5 ns of a boundary exactly on it (t = k * grid).
        t_ns = np.rint(t * NS_PER_S)
        index = np.searchsorted(self._starts_ns, t_ns, side="right") - 1
        return np.where(t_ns >= self.end_ns, len(self.phases), index)

    def phase_indices(self, t: ArrayLike) -> NDArray[np.intp]:
        """Index into `phases` for each time, -1 outside all phases (initial hold, final hold, or t < 0).

        Parameters
        ----------
        t : array_like, shape S
            Times from the plan start (s).

        Returns
        -------
        ndarray of int, shape S
        """
        index = self._locate(np.asarray(t, dtype=float))
        return np.where(index >= len(self.phases), -1, index)

    def phase_at(self, t: float) -> Phase | None:
        """The phase that covers time `t` (s from the plan start), or None in the initial or final hold."""
        index = int(self.phase_indices(t))
        return None if index < 0 else self.phases[index]

    def evaluate(self, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Setpoints at the given times.

        Parameters
        ----------
        t : array_like, shape S
            Times from the plan start (s). Before the first phase the start position is held, after the end the
            final position.

        Returns
        -------
        positions : ndarray, shape (3, *S)
            Setpoints of (y1, y2, x3) (m).
        velocities : ndarray, shape (3, *S)
            Their time derivatives (m/s).
        """
        t_arr = np.asarray(t, dtype=float)
        # The holds are the first phase at u = 0 and the last at u = 1: a move is at rest there, a dwell anyway.
        index = np.clip(self._locate(t_arr), 0, len(self.phases) - 1)
        duration = self._duration_s[index]
        u = np.clip((t_arr - self._start_s[index]) / duration, 0.0, 1.0)
        s, ds_du = _ramp(u, self._ramps[index])
        delta = np.moveaxis(self._deltas[index], -1, 0)
        positions = np.moveaxis(self._origins[index], -1, 0) + s * delta
        velocities = ds_du / duration * delta
        return positions, velocities


def _min_move_time(delta: FloatArray, max_velocity: FloatArray, max_acceleration: FloatArray) -> tuple[float, float]:
    """Shortest synchronised trapezoidal move and its ramp fraction.

    The axes share one path coordinate ``s`` from 0 to 1, axis ``i`` moving ``delta[i] * s``; the path limits are
    the tightest of the axes' limits divided by their distances.

    Returns
    -------
    t_min : float
        Minimum duration (s).
    ramp_fraction : float
        Acceleration time over `t_min`, in (0, 0.5].
    """
    moving = delta != 0.0
    distance = np.abs(delta[moving])
    v_path = float(np.min(max_velocity[moving] / distance))
    a_path = float(np.min(max_acceleration[moving] / distance))
    if v_path**2 >= a_path:
        # The speed limit is never reached: triangular profile.
        return 2.0 / math.sqrt(a_path), 0.5
    t_ramp = v_path / a_path
    t_min = 1.0 / v_path + t_ramp
    return t_min, t_ramp / t_min


def plan_point_to_point(
    start: ArrayLike,
    waypoints: Sequence[Waypoint],
    max_velocity: ArrayLike,
    max_acceleration: ArrayLike,
    grid: float,
    start_delay: float = 0.0,
) -> Trajectory:
    """Plan synchronised moves through `waypoints`, dwelling at each.

    A move's minimum-time profile is stretched in time to the next whole number of grid periods: its shape is
    kept, its peak velocity falls by the stretch factor and its acceleration by its square. A waypoint equal to
    the position already reached gets no move, only its dwell.

    Parameters
    ----------
    start : array_like, shape (3,)
        Positions (y1, y2, x3) at the plan start (m).
    waypoints : sequence of Waypoint
        At least one; each dwell a whole multiple of `grid`.
    max_velocity : float or array_like, shape (3,)
        Velocity limit of each axis (m/s), > 0.
    max_acceleration : float or array_like, shape (3,)
        Acceleration limit of each axis (m/s^2), > 0.
    grid : float
        Setpoint period (s), > 0 and a whole number of ns; every phase boundary is a multiple of it.
    start_delay : float
        Hold at `start` before the first phase (s), >= 0 and a whole multiple of `grid`.

    Returns
    -------
    Trajectory
    """
    start_position = _position(start, "start")
    v_max = _axis_limits(max_velocity, "max_velocity", "m/s")
    a_max = _axis_limits(max_acceleration, "max_acceleration", "m/s^2")
    grid_ns = _grid_ns(grid, "grid")
    _require_finite("start_delay", start_delay, "s")
    if start_delay < 0.0:
        raise ConfigurationError(f"start_delay must be >= 0 s, got {start_delay!r}")
    if not waypoints:
        raise ConfigurationError("waypoints must hold at least one Waypoint, got none")
    if len(waypoints) > MAX_WAYPOINTS:
        raise ConfigurationError(f"a plan may have at most {MAX_WAYPOINTS} waypoints (dwells), got {len(waypoints)}")

    clock_ns = _whole_multiple(start_delay, grid, "start_delay", "grid") * grid_ns
    origin = start_position
    phases: list[Phase] = []
    for i, waypoint in enumerate(waypoints):
        dwell_ns = _whole_multiple(waypoint.dwell, grid, f"waypoints[{i}].dwell", "grid") * grid_ns
        delta = waypoint.target - origin
        if np.any(delta != 0.0):
            t_min, ramp_fraction = _min_move_time(delta, v_max, a_max)
            move_ns = math.ceil(t_min * NS_PER_S / grid_ns) * grid_ns
            phases.append(
                Phase(
                    index=len(phases),
                    kind="move",
                    start_ns=clock_ns,
                    end_ns=clock_ns + move_ns,
                    origin=origin,
                    target=waypoint.target,
                    ramp_fraction=ramp_fraction,
                    label=waypoint.label,
                    metadata=waypoint.metadata,
                )
            )
            clock_ns += move_ns
        phases.append(
            Phase(
                index=len(phases),
                kind="dwell",
                start_ns=clock_ns,
                end_ns=clock_ns + dwell_ns,
                origin=waypoint.target,
                target=waypoint.target,
                ramp_fraction=0.0,
                label=waypoint.label,
                metadata=waypoint.metadata,
            )
        )
        clock_ns += dwell_ns
        origin = waypoint.target
        if clock_ns > MAX_SETPOINTS * grid_ns:
            raise ConfigurationError(
                f"a plan may last at most {MAX_SETPOINTS} setpoint periods ({MAX_SETPOINTS * grid!r} s with grid "
                f"{grid!r} s); it reaches {clock_ns / NS_PER_S!r} s at waypoint {i} of {len(waypoints)}"
            )
    return Trajectory(start_position, tuple(phases))


@dataclass(frozen=True)
class StepProfileParams:
    """The x_rel step profile of Section 5.1; defaults are the paper's values.

    Parameters
    ----------
    x_lin : float
        Mean Y position of the two drives during the profile (m).
    x3 : float
        X drive position during the profile (m).
    x_rel_step : float
        Increment of ``x_rel`` between dwells (m), > 0; paper: 0.05 mm.
    x_rel_max : float
        Largest ``x_rel`` (m), a whole multiple of `x_rel_step` (within 1e-9 relative); paper: 0.8 mm.
    dwell : float
        Hold at each step (s), > 0 and a whole multiple of `grid`; paper: 4 s.
    repetitions : int
        Number of up-and-down runs, >= 1; paper: 3.
    start_delay : float
        Hold at the first target before the first dwell begins (s), >= 0 and a whole multiple of `grid`.
    max_velocity : float
        Velocity limit of every drive (m/s), > 0. Not given in the paper.
    max_acceleration : float
        Acceleration limit of every drive (m/s^2), > 0. Not given in the paper.
    grid : float
        Setpoint period (s), > 0.

    Notes
    -----
    Both drives, ``x_lin -+ x_rel_max / 2``, must stay within the Y travel ``[TRAVEL_MIN, TRAVEL_MAX]`` of
    `flexgantry_ros.core.machine.guideway`, as for the sweep (`flexgantry_ros.core.protocols.sweep.SweepParams`): beyond
    it a drive would run into its end stop, and the encoders and the rails are modelled over the travel only. The
    profile has at most `MAX_LEVELS` levels and `MAX_WAYPOINTS` dwells (``2 * levels * repetitions + 1``), and lasts at
    most `MAX_SETPOINTS` grid periods (`plan_point_to_point`).
    """

    x_lin: float = 0.0
    x3: float = 0.0
    x_rel_step: float = 0.05e-3
    x_rel_max: float = 0.8e-3
    dwell: float = 4.0
    repetitions: int = 3
    start_delay: float = 1.0
    max_velocity: float = 5e-3
    max_acceleration: float = 0.05
    grid: float = 0.05
    def __post_init__(self) -> None:
        _require_finite("StepProfileParams.x_lin", self.x_lin, "m")
        _require_finite("StepProfileParams.x3", self.x3, "m")
        for name, unit in (
            ("x_rel_step", "m"),
            ("x_rel_max", "m"),
            ("dwell", "s"),
            ("max_velocity", "m/s"),
            ("max_acceleration", "m/s^2"),
        ):
            _require_positive(f"StepProfileParams.{name}", getattr(self, name), unit)
        _grid_ns(self.grid, "StepProfileParams.grid")
        _require_finite("StepProfileParams.start_delay", self.start_delay, "s")
        if self.start_delay < 0.0:
            raise ConfigurationError(f"StepProfileParams.start_delay must be >= 0 s, got {self.start_delay!r}")
        levels = _whole_multiple(self.x_rel_max, self.x_rel_step, "StepProfileParams.x_rel_max", "x_rel_step")
        if levels < 1:
            raise ConfigurationError(
                f"StepProfileParams.x_rel_max must be at least one x_rel_step ({self.x_rel_step!r} m), got "
                f"{self.x_rel_max!r}"
            )
        if levels > MAX_LEVELS:
            raise ConfigurationError(
                f"StepProfileParams.x_rel_max / x_rel_step = {self.x_rel_max!r} m / {self.x_rel_step!r} m gives "
                f"{levels} levels: "
                f"at most {MAX_LEVELS} (a larger x_rel_step or a smaller x_rel_max)"
            )
        low, high = self.x_lin - 0.5 * self.x_rel_max, self.x_lin + 0.5 * self.x_rel_max
        # 1 pm: decimal inputs at the very end of the travel must not fail on rounding (0.3496 + 0.0004 m).
        if low < TRAVEL_MIN - 1e-12 or high > TRAVEL_MAX + 1e-12:
            raise ConfigurationError(
                f"StepProfileParams.x_lin = {self.x_lin!r} m is invalid: with x_rel_max {self.x_rel_max!r} m the "
                f"drives span [{low!r}, {high!r}] m, beyond the travel [{TRAVEL_MIN!r}, {TRAVEL_MAX!r}] m"
            )
        _whole_multiple(self.dwell, self.grid, "StepProfileParams.dwell", "grid")
        _whole_multiple(self.start_delay, self.grid, "StepProfileParams.start_delay", "grid")
        if isinstance(self.repetitions, bool) or not isinstance(self.repetitions, int) or self.repetitions < 1:
            raise ConfigurationError(f"StepProfileParams.repetitions must be an int >= 1, got {self.repetitions!r}")
        dwells = 2 * levels * self.repetitions + 1
        if dwells > MAX_WAYPOINTS:
            raise ConfigurationError(
                f"StepProfileParams: {levels} levels and {self.repetitions} repetitions give {dwells} dwells: at most "
                f"{MAX_WAYPOINTS} (2 * levels * repetitions + 1)"
            )

    @property
    def n_steps(self) -> int:
        """Number of steps from 0 to `x_rel_max`."""
        return round(self.x_rel_max / self.x_rel_step)


def step_profile_levels(params: StepProfileParams) -> list[tuple[int, int]]:
    """The dwells of the step profile as ``(repetition, level)`` pairs, ``x_rel = level * x_rel_step``.

    One repetition climbs levels 0, 1, ..., n and descends n - 1, ..., 1; the profile ends with a dwell at level 0,
    counted in the last repetition. With the defaults: 32 dwells per repetition, 97 in all.
    """
    n = params.n_steps
    one_run = [*range(n + 1), *range(n - 1, 0, -1)]
    levels = [(rep, level) for rep in range(params.repetitions) for level in one_run]
    return [*levels, (params.repetitions - 1, 0)]


def plan_step_profile(params: StepProfileParams) -> Trajectory:
    """Plan the Section 5.1 step profile with `plan_point_to_point`.

    The drives start at the first target (``x_rel = 0``), hold it for ``start_delay`` and then dwell there, so the
    plan opens with a dwell. Drive positions are ``x1 = x_lin + x_rel / 2``, ``x2 = x_lin - x_rel / 2``.

    Parameters
    ----------
    params : StepProfileParams
        Levels, dwell, centre position, limits and grid of the profile.

    Returns
    -------
    Trajectory
        Each phase's metadata holds ``dwell_index`` (0-based, over the whole plan), ``repetition`` (0-based) and
        ``x_rel_m``, the target ``x_rel`` (m).
    """
    levels = step_profile_levels(params)
    # Levels times x_rel_step, not running sums, so x_rel carries no accumulated rounding.
    x_rel = np.array([level for _, level in levels]) * params.x_rel_step
    y1, y2 = drive_positions(params.x_lin, x_rel)
    waypoints = [
        Waypoint(
            target=np.array([y1[i], y2[i], params.x3]),
            dwell=params.dwell,
            label=f"repetition {rep} x_rel {x_rel[i] * 1e3:.3f} mm",
            metadata={"dwell_index": i, "repetition": rep, "x_rel_m": float(x_rel[i])},
        )
        for i, (rep, _) in enumerate(levels)
    ]
    return plan_point_to_point(
        waypoints[0].target,
        waypoints,
        params.max_velocity,
        params.max_acceleration,
        params.grid,
        params.start_delay,
    )
