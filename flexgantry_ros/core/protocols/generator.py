"""What the trajectory generator publishes: a plan's setpoints on the grid, corrected pass by pass, and its phases.

`TrajectoryGenerator` is what the trajectory_generator node computes, message-free: its parameters
(`TrajectoryGeneratorParams`), the plan, the setpoints on the absolute grid caught up to a stamp, the phase events
in the order they are announced, the wait for a table between passes and the stops. The node and the ROS-free
simulations of the experiments (`flexgantry_ros.core.simulation.pivot_experiment`,
`flexgantry_ros.core.simulation.sweep_experiment`) all drive it, so they publish the same setpoints; it runs a
`SetpointGenerator`, the setpoints of the passes with their tables.

Passes. A plan (the Section 5.1 step profile or the Section 5.2 sweep, both starting and ending at rest at one
point) runs ``passes`` times back to back; pass ``k`` covers the stamps ``(b_k, b_{k+1}]`` with the boundaries
``b_k = t0 + k * plan.end_ns``. The Section 5.2 verification is a sweep of two passes: the first measures the yaw,
the calibration computes the correction table from it, the second runs with that table applied.

Correction. A pass runs with a `~flexgantry_ros.core.machine.correction.CorrectionTable` when it has one: pass 0
with the table the generator was given (a file), a later pass with the first table received after its boundary was
published (`accept_table`; one received earlier, such as a transient-local table of an earlier run, is not the
calibration of this pass and is refused). While a later pass has no table and ``wait_for_table`` is set, the
generator publishes nothing after the pass's boundary (`publishable_until`): the drives and everything downstream
wait, so the table takes effect at the same stamp however long the calibration takes, and the run stays
deterministic. Without ``wait_for_table`` a pass without a table of its own keeps the previous pass's table.
The correction is applied to the Y setpoints as the controllers take such tables: each drive's column linearly
interpolated at the commanded x_lin, clamped outside the table
(`~flexgantry_ros.core.machine.correction.apply_correction`). A table the machine must not get (beyond the axis's
travel, or the bound ``max_x_rel``, the joints' skew limit; `~flexgantry_ros.core.machine.table_check`) is refused.

Direction-dependent correction (beyond the paper). A pass may run with a
`~flexgantry_ros.core.machine.correction.DirectionalCorrection` instead: the positive table while the commanded
x_lin moves towards +y and at rest after such a move, the negative table likewise (`DirectionBlend`). At a reversal
the generator changes tables where the commanded velocity changes sign, while the plan stands at rest between the
move that ends one direction and the one that starts the other (in the sweep: the overrun dwell beyond the end
targets, `flexgantry_ros.core.protocols.sweep`), with a cosine blend over that whole rest: the setpoint changes by
the tables' difference ``Delta`` (`DirectionalCorrection.reversal_step`, a few µm) with continuous velocity, peak
``pi/2 * Delta / T_rest`` (some 20 µm/s for 6 µm over the sweep's 0.5 s overrun dwell, against the drives'
velocity limit of 2 m/s and the 20 mm/s of the sweep), and x_lin stays where it stands (the halves are opposite),
so the guideway's direction state is not touched. Only a plan without a rest between opposite moves switches in
one step, at the instant both moves are at rest; the step is then ``Delta``, which the position loop follows at
``K_v * Delta`` (0.7 mm/s for 6 µm at K_v = 120 1/s), far from the velocity limit and the following-error limit
(1 mm). A plain table is applied as before, in both directions.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import (
    Correction,
    DirectionalCorrection,
    apply_correction,
    apply_correction_rate,
    read_correction_file,
)
from flexgantry_ros.core.machine.joints import SPRING_STEEL_ALLOWABLE_STRESS
from flexgantry_ros.core.machine.table_check import check_correction, joint_skew_limit
from flexgantry_ros.core.parameters import param
from flexgantry_ros.core.protocols.schedule import PROFILES, PhaseEvent, phase_events
from flexgantry_ros.core.protocols.sweep import SweepParams, plan_sweep
from flexgantry_ros.core.protocols.trajectory import StepProfileParams, Trajectory, plan_step_profile
from flexgantry_ros.core.timeseries import grid_points_ns, seconds_to_ns

FloatArray = NDArray[np.float64]


class DirectionBlend:
    """Share of the positive table of a `DirectionalCorrection` over one pass of a plan (see module docstring).

    The direction of a move is the sign of its x_lin change ``((y1 + y2) / 2)``; moves without one (the step
    profile's, X alone) keep the direction before them. Each reversal blends, with ``w = (1 - cos(pi s)) / 2``,
    over the rest between the last move of the old direction (or the pass start) and the first of the new; a plan
    of several passes is cyclic, so a pass starts in the direction the plan ends in.

    Parameters
    ----------
    plan : Trajectory
    """

    def __init__(self, plan: Trajectory) -> None:
        moves = [(p.start_time, p.end_time, float(np.sign(np.mean(p.target[:2] - p.origin[:2]))))
                 for p in plan.phases if p.kind == "move"]
        directed = [m for m in moves if m[2] != 0.0]
        level = 1.0 if not directed or directed[-1][2] > 0 else 0.0
        self.initial = level
        """Share of the positive table at the pass start (the plan's last direction)."""
        windows: list[tuple[float, float, float, float]] = []
        rest_from = 0.0
        for start, end, sign in moves:
            if sign != 0.0:
                new = 1.0 if sign > 0 else 0.0
                if new != level:
                    windows.append((rest_from, start, level, new))
                    level = new
            rest_from = end
        self.windows = tuple(windows)
        """The blends: (start s, end s, share before, share after), from the pass start."""

    def weight(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Share ``w`` of the positive table at pass-local times ``t`` (s), and ``dw/dt`` (1/s); shape of `t`."""
        times = np.asarray(t, dtype=float)
        w = np.full(times.shape, self.initial)
        rate = np.zeros(times.shape)
        for start, end, before, after in self.windows:
            w = np.where(times >= end, after, w)
            inside = (times >= start) & (times < end)
            if np.any(inside):
                width = end - start
                s = (times[inside] - start) / width
                w[inside] = before + (after - before) * 0.5 * (1.0 - np.cos(np.pi * s))
                rate[inside] = (after - before) * 0.5 * np.pi * np.sin(np.pi * s) / width
        return w, rate


class SetpointGenerator:
    """Setpoints of (y1, y2, x3) for ``passes`` runs of ``plan`` from ``t0_ns``, each pass with its table.

    Parameters
    ----------
    plan : Trajectory
        The plan of one pass; it must end where it starts, at rest.
    t0_ns : int
        Absolute start, ns of the node clock.
    profile : str
        "step" or "sweep" (`flexgantry_ros.core.protocols.schedule.PROFILES`), for the phase events.
    passes : int
        Runs of the plan, >= 1.
    table : CorrectionTable or DirectionalCorrection, optional
        Correction of the first pass (and of later ones that get no table of their own).
    wait_for_table : bool
        Hold every pass after the first until a table for it has been accepted.
    max_x_rel : float, optional
        Largest relative correction ``|y1 - y2|`` a table may hold, m: the joints' skew limit
        (`flexgantry_ros.core.machine.joints.max_x_rel`); default the fallback bound of `check_correction`.

    Raises
    ------
    ValueError
        ``passes`` < 1, or several passes of a plan that does not end where it starts.
    ConfigurationError
        ``table`` is beyond the travel or the bound (`check_correction`; a ValueError).
    """

    def __init__(self, plan: Trajectory, t0_ns: int, profile: str = "step", passes: int = 1,
                 table: Correction | None = None, wait_for_table: bool = False,
                 max_x_rel: float | None = None) -> None:
        if passes < 1:
            raise ValueError(f"passes = {passes} must be >= 1")
        if passes > 1:
            start, end = plan.evaluate(np.array([0.0, plan.duration]))[0].T
            if not np.allclose(start, end, rtol=0.0, atol=1e-12):
                raise ValueError(f"a plan run in {passes} passes must end where it starts: {start} m vs {end} m")
        if table is not None:
            check_correction(table, max_x_rel)
        self.max_x_rel = max_x_rel
        self.plan = plan
        self.t0_ns = int(t0_ns)
        self.passes = passes
        self.wait_for_table = wait_for_table
        self.events: list[PhaseEvent] = phase_events(plan, self.t0_ns, profile, passes)
        self._tables: list[Correction | None] = [table] + [None] * (passes - 1)
        self._blend: DirectionBlend | None = None
        self._published_ns = self.t0_ns - 1
        self._hold_from_ns: int | None = None
        self.stopped: PhaseEvent | None = None
        """The ``stopped`` event once the experiment was stopped (`stop`)."""

    def stop(self, at_ns: int, announced: int, reason: str) -> PhaseEvent | None:
        """Stop the experiment at ``at_ns`` (a drive tripped then, or a stop was asked for).

        The events not announced yet give way to one ``stopped`` event (index after the last announced one,
        start ``at_ns``, which may lie before phases already announced: what follows it never happened), and
        every setpoint after the last one published holds that one at rest. The plan's end decides, not what was
        announced: the setpoints, and with them the ``done`` event, are published ahead of the drives (a sim
        clock's step at a time), so a stop before the end may come after ``done``; its ``stopped`` event then
        follows ``done`` and the calibration takes the stop.

        Parameters
        ----------
        at_ns : int
            The instant the testbench stopped, ns.
        announced : int
            How many of `events` were announced.
        reason : str
            Why, for a person.

        Returns
        -------
        PhaseEvent or None
            The ``stopped`` event, or None when the experiment had stopped before or ``at_ns`` is not before the
            end of the last pass (nothing of the plan is left to stop).
        """
        if self.stopped is not None or at_ns >= self.end_ns:
            return None
        last = self.events[announced - 1] if announced else None
        index = last.index + 1 if last is not None else 0
        count = self.events[0].count
        self.stopped = PhaseEvent("stopped", int(at_ns), int(at_ns), index, count=count,
                                  profile=self.events[0].profile, reason=reason)
        self.events = [*self.events[:announced], self.stopped]
        self._hold_from_ns = self._published_ns
        return self.stopped

    @property
    def boundaries_ns(self) -> list[int]:
        """Start stamp of every pass, ns."""
        return [self.t0_ns + k * self.plan.end_ns for k in range(self.passes)]

    @property
    def end_ns(self) -> int:
        """Stamp of the end of the last pass, ns."""
        return self.t0_ns + self.passes * self.plan.end_ns

    def table(self, pass_index: int) -> Correction | None:
        """The table pass ``pass_index`` runs with, if any."""
        return self._tables[pass_index]

    def _pass_of(self, stamps_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        k = -(-(stamps_ns - self.t0_ns) // self.plan.end_ns) - 1
        return np.clip(k, 0, self.passes - 1).astype(np.int64)

    def publishable_until(self) -> int | None:
        """Last stamp that can be published now, ns (None: no limit): a pass waiting for its table holds there."""
        if not self.wait_for_table:
            return None
        for k in range(1, self.passes):
            if self._tables[k] is None:
                return self.boundaries_ns[k]
        return None

    def mark_published(self, stamp_ns: int) -> None:
        """Record that setpoints up to ``stamp_ns`` (ns) are published (a table is accepted only after a boundary)."""
        self._published_ns = max(self._published_ns, int(stamp_ns))

    def accept_table(self, table: Correction) -> int | None:
        """Take ``table`` (one table, or one per direction) for the first pass after the first one whose boundary is
        published and has no table.

        Returns
        -------
        int or None
            The pass it applies to, or None when no pass can take it (it arrived before any such boundary).

        Raises
        ------
        ConfigurationError
            The table is beyond the travel or the bound (`check_correction`); no pass takes it.
        """
        check_correction(table, self.max_x_rel)
        for k in range(1, self.passes):
            if self._tables[k] is None and self.boundaries_ns[k] <= self._published_ns:
                self._tables[k] = table
                return k
        return None

    def setpoints(self, stamps_ns: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """Positions (m) and velocities (m/s) of (y1, y2, x3) at ``stamps_ns`` (ns), shape (3, n) each.

        A stamp of a pass that waits for its table gets the previous pass's (or no) correction: call only up to
        `publishable_until`.
        """
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        if self._hold_from_ns is not None:
            # Stopped: everything after the last setpoint published holds it, at rest.
            stamps = np.minimum(stamps, self._hold_from_ns)
            positions, velocities = self._setpoints(stamps)
            velocities[:, stamps == self._hold_from_ns] = 0.0
            return positions, velocities
        return self._setpoints(stamps)

    def _setpoints(self, stamps: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        passes = self._pass_of(stamps)
        local = (stamps - self.t0_ns - passes * self.plan.end_ns) / 1e9
        positions, velocities = self.plan.evaluate(local)
        for k in np.unique(passes).tolist():
            table = next((t for t in reversed(self._tables[: k + 1]) if t is not None), None)
            if table is None:
                continue
            at = passes == k
            y1, y2 = positions[0, at], positions[1, at]
            if isinstance(table, DirectionalCorrection):
                c1, c2, v1, v2 = self._directional(table, y1, y2, velocities[0, at], velocities[1, at], local[at])
            else:
                v1, v2 = apply_correction_rate(table, y1, y2, velocities[0, at], velocities[1, at])
                c1, c2 = apply_correction(table, y1, y2)
            positions[0, at], positions[1, at] = c1, c2
            velocities[0, at], velocities[1, at] = v1, v2
        return positions, velocities

    def _directional(self, correction: DirectionalCorrection, y1: FloatArray, y2: FloatArray, v1: FloatArray,
                     v2: FloatArray, local: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Setpoints with the tables blended by `DirectionBlend`: ``c = w c+ + (1 - w) c-``, and the velocity
        ``w v+ + (1 - w) v- + (c+ - c-) dw/dt``."""
        if self._blend is None:
            self._blend = DirectionBlend(self.plan)
        w, rate = self._blend.weight(local)
        (up1, up2), (down1, down2) = (apply_correction(t, y1, y2) for t in correction.tables())
        (uv1, uv2), (dv1, dv2) = (apply_correction_rate(t, y1, y2, v1, v2) for t in correction.tables())
        return (w * up1 + (1.0 - w) * down1, w * up2 + (1.0 - w) * down2,
                w * uv1 + (1.0 - w) * dv1 + (up1 - down1) * rate, w * uv2 + (1.0 - w) * dv2 + (up2 - down2) * rate)


@dataclass(frozen=True)
class TrajectoryGeneratorParams:
    """The trajectory_generator node's parameters (`flexgantry_ros.core.parameters`).

    ``profile`` chooses the experiment: "step", the Section 5.1 step profile (`step_profile`), or "sweep", the
    Section 5.2 Y sweep (`sweep`). The defaults are `StepProfileParams`' (the ones both profiles share too) and
    `SweepParams`' (the ``sweep.*`` ones).
    """

    profile: str = param("step", "the experiment: the Section 5.1 step profile or the Section 5.2 Y sweep",
                         choices=PROFILES)
    x_lin: float = param(StepProfileParams.x_lin, "step: mean Y position of the two Y drives during the profile", "m",
                         -1.0, 1.0)
    x3: float = param(StepProfileParams.x3, "X slide position during the profile", "m", -1.0, 1.0)
    x_rel_step: float = param(StepProfileParams.x_rel_step, "step: increment of x_rel = x1 - x2 between dwells", "m",
                              1.0e-9, 0.01)
    x_rel_max: float = param(StepProfileParams.x_rel_max, "step: largest x_rel, a whole multiple of x_rel_step", "m",
                             1.0e-9, 0.05)
    dwell: float = param(StepProfileParams.dwell, "hold at each step or target, a whole multiple of grid", "s",
                         1.0e-3, 3600.0)
    repetitions: int = param(StepProfileParams.repetitions, "number of runs of the profile (up and down)", "", 1,
                             1000)
    start_delay: float = param(StepProfileParams.start_delay, "hold before the first move, a whole multiple of grid",
                               "s", 0.0, 3600.0)
    max_velocity: float = param(StepProfileParams.max_velocity, "velocity limit of every drive", "m/s", 1.0e-6, 10.0)
    max_acceleration: float = param(StepProfileParams.max_acceleration, "acceleration limit of every drive",
                                    "m/s^2", 1.0e-6, 100.0)
    grid: float = param(StepProfileParams.grid, "setpoint period; every phase boundary lies on this grid", "s",
                        1.0e-3, 1.0)
    sweep_start: float = param(SweepParams.start, "sweep: first (lowest) target x_lin", "m", -1.0, 1.0,
                               name="sweep.start")
    sweep_interval: float = param(SweepParams.interval, "sweep: nominal distance between targets", "m", 1.0e-6, 1.0,
                                  name="sweep.interval")
    sweep_count: int = param(SweepParams.count, "sweep: number of targets", "", 2, 10000, name="sweep.count")
    sweep_irregularity: float = param(SweepParams.irregularity, "sweep: largest offset of an inner target from the "
                                      "uniform spacing (ISO 230-2: targets not a multiple of a periodic error's "
                                      "pitch); below interval/2", "m", 0.0, 0.5, name="sweep.irregularity")
    sweep_overrun: float = param(SweepParams.overrun, "sweep: distance beyond the end targets before each reversal",
                                 "m", 1.0e-6, 0.1, name="sweep.overrun")
    sweep_overrun_dwell: float = param(SweepParams.overrun_dwell, "sweep: hold at each overrun point, a whole "
                                       "multiple of grid", "s", 1.0e-3, 3600.0, name="sweep.overrun_dwell")
    sweep_x_rel: float = param(SweepParams.x_rel, "sweep: x_rel = x1 - x2 held during the sweep", "m", -0.01, 0.01,
                               name="sweep.x_rel")
    sweep_passes: int = param(1, "sweep: 2 re-measures with the correction table the calibration publishes after "
                              "the first pass", "", 1, 2, name="sweep.passes")
    correction_file: str = param("", "a correction (CSV or YAML, as the calibration writes it: one table, or a "
                                 "table per direction) applied from the start; empty: none")
    configuration: str = param("", "machine configuration (1a, 1b, 2a, 2b) whose joints' skew limit bounds a "
                               "correction table's |y1 - y2|; other values: a 1 mm bound")
    allowable_stress: float = param(SPRING_STEEL_ALLOWABLE_STRESS, "allowable stress of the joints' spring-steel "
                                    "sheets, for the skew limit", "Pa", 1.0e6, 1.0e10,
                                    name="joints.allowable_stress")

    def step_profile(self) -> StepProfileParams:
        """The Section 5.1 step profile these parameters give (ConfigurationError: an invalid combination)."""
        return StepProfileParams(self.x_lin, self.x3, self.x_rel_step, self.x_rel_max, self.dwell, self.repetitions,
                                 self.start_delay, self.max_velocity, self.max_acceleration, self.grid)

    def sweep(self) -> SweepParams:
        """The Section 5.2 sweep these parameters give (ConfigurationError: an invalid combination)."""
        return SweepParams(start=self.sweep_start, interval=self.sweep_interval, count=self.sweep_count,
                           irregularity=self.sweep_irregularity, repetitions=self.repetitions, dwell=self.dwell,
                           overrun=self.sweep_overrun, overrun_dwell=self.sweep_overrun_dwell, x_rel=self.sweep_x_rel,
                           x3=self.x3, start_delay=self.start_delay, max_velocity=self.max_velocity,
                           max_acceleration=self.max_acceleration, grid=self.grid)

    def plan(self) -> Trajectory:
        """The plan of one pass of ``profile`` (ConfigurationError: an invalid combination)."""
        return plan_step_profile(self.step_profile()) if self.profile == "step" else plan_sweep(self.sweep()).trajectory

    @property
    def passes(self) -> int:
        """Passes of the plan: ``sweep.passes`` for a sweep, 1 for the step profile."""
        return self.sweep_passes if self.profile == "sweep" else 1

    @property
    def x_rel(self) -> float:
        """Largest ``|x1 - x2|`` the profile commands, m."""
        return self.x_rel_max if self.profile == "step" else abs(self.sweep_x_rel)


@dataclass(frozen=True)
class SetpointBatch:
    """What one `TrajectoryGenerator.catch_up` gives to publish.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (n,)
        Setpoint stamps, ns, on the grid, increasing.
    positions, velocities : ndarray, shape (3, n)
        Setpoints of (y1, y2, x3), m and m/s.
    events : tuple of PhaseEvent
        Phase events to announce, in order.
    announce_before : tuple of int
        For each event, the index of the setpoint it is announced before (``n``: after the last one).
    waiting_for_table : bool
        True the first time the generator holds at a pass boundary for a correction table.
    """

    stamps_ns: NDArray[np.int64]
    positions: FloatArray
    velocities: FloatArray
    events: tuple[PhaseEvent, ...] = ()
    announce_before: tuple[int, ...] = ()
    waiting_for_table: bool = False

    def in_order(self) -> Iterator[PhaseEvent | int]:
        """The events and the setpoints' indices in the order to publish them: an event before the first setpoint
        at or after its start."""
        e = 0
        for k in range(len(self.stamps_ns)):
            while e < len(self.events) and self.announce_before[e] <= k:
                yield self.events[e]
                e += 1
            yield k
        yield from self.events[e:]


@dataclass(frozen=True)
class Stop:
    """The outcome of `TrajectoryGenerator.stop`: the ``stopped`` event, and whether to announce it at once (it lies
    at or before setpoints already published) or with the next setpoints (`TrajectoryGenerator.catch_up`)."""

    event: PhaseEvent
    announce_now: bool


class TrajectoryGenerator:
    """The trajectory_generator node's behaviour, message-free (see module docstring).

    Setpoints lie on the absolute grid ``k * grid`` of the clock; the experiment starts at the first grid point at
    or after ``now_ns`` (0 under the suite's sim clock). `catch_up` gives the setpoints up to a stamp and the phase
    events that begin by then (those that end a pass once the Y drives have run there, when they are followed);
    `stop` ends the experiment at a trip before the plan's end; a sweep of two passes holds at the first pass's end
    until `accept_table` took the calibration's table. The profile's x_rel must lie within the joints' skew limit
    (`joint_skew_limit`); a ``correction_file`` that cannot be read or is beyond the bound is refused
    (`table_problem` says why) and the experiment runs uncorrected.

    Parameters
    ----------
    params : TrajectoryGeneratorParams
    now_ns : int
        The clock at the start, ns.

    Raises
    ------
    ConfigurationError
        The parameters give no valid plan, or the profile's x_rel exceeds the skew limit.
    """

    def __init__(self, params: TrajectoryGeneratorParams, now_ns: int) -> None:
        plan = params.plan()
        self.params = params
        self.skew_limit, self.bound_note = joint_skew_limit(params.configuration, params.allowable_stress)
        if self.skew_limit is not None and params.x_rel > self.skew_limit:
            raise ConfigurationError(
                f"the profile's x_rel = {params.x_rel * 1e3:.3f} mm exceeds the skew limit of the joints of "
                f"configuration {params.configuration}, {self.skew_limit * 1e3:.3f} mm: the sheets would be "
                "overstressed (see joints.allowable_stress)")
        table = None
        self.table_problem: str | None = None
        """Why ``correction_file`` was refused (the experiment then runs uncorrected), or None."""
        if params.correction_file:
            try:
                table = read_correction_file(params.correction_file)
                check_correction(table, self.skew_limit)
            except (OSError, ValueError) as exc:
                table = None
                self.table_problem = f"parameter 'correction_file': {exc}"
        self.grid_ns = seconds_to_ns(params.grid)
        t0 = -(-int(now_ns) // self.grid_ns) * self.grid_ns
        self.setpoints = SetpointGenerator(plan, t0, params.profile, params.passes, table,
                                           wait_for_table=params.passes > 1, max_x_rel=self.skew_limit)
        self.last_ns = t0 - self.grid_ns
        """Stamp of the last setpoint given, ns."""
        self.announced = 0
        """How many of the phase events were given."""
        self._waiting_reported = False

    @property
    def t0_ns(self) -> int:
        """Stamp of the first setpoint, ns."""
        return self.setpoints.t0_ns

    @property
    def end_ns(self) -> int:
        """Stamp of the end of the last pass, ns."""
        return self.setpoints.end_ns

    @property
    def events(self) -> list[PhaseEvent]:
        """The phase events of the whole experiment as planned so far (a stop replaces those not announced)."""
        return self.setpoints.events

    @property
    def table(self) -> Correction | None:
        """The table of the first pass (from ``correction_file``), if any."""
        return self.setpoints.table(0)

    def catch_up(self, now_ns: int, drives_ns: int | None = None) -> SetpointBatch:
        """The setpoints after the last one given up to ``now_ns`` (ns), or up to a pass boundary that waits for its
        table, with the phase events that begin by then.

        ``drives_ns`` is the stamp up to which the Y drives are known to have run (their newest encoder reading,
        ns), None when they are not followed (the simulations: the generator learns of a trip before it publishes
        past it). The events that end a pass, ``done`` and the opening hold of the next pass (after which the
        calibration decides the first pass's table), wait until the drives have run to their start: the setpoints
        go out ahead of the drives (a sim clock's step at a time), and a drive reports a trip before the readings
        after it, so a trip before the end of a pass stops the experiment before that event is out (`stop`). The
        other events may be announced ahead: a stop cuts them off.
        """
        until = int(now_ns)
        limit = self.setpoints.publishable_until()
        waiting = False
        if limit is not None:
            until = min(until, limit)
            if self.last_ns >= limit and not self._waiting_reported:
                self._waiting_reported = waiting = True
        stamps = grid_points_ns(self.last_ns, until, self.grid_ns)
        if len(stamps):
            positions, velocities = self.setpoints.setpoints(stamps)
            self.last_ns = int(stamps[-1])
            self.setpoints.mark_published(self.last_ns)
        else:
            positions, velocities = np.empty((3, 0)), np.empty((3, 0))
        events: list[PhaseEvent] = []
        before: list[int] = []
        all_events = self.setpoints.events
        while self.announced < len(all_events) and all_events[self.announced].start_ns <= self.last_ns:
            event = all_events[self.announced]
            ends_pass = event.kind == "done" or (event.kind == "hold" and event.pass_index > 0)
            if ends_pass and drives_ns is not None and drives_ns < event.start_ns:
                break
            # Events are in order of start, but a stop may begin before phases announced already: at once then.
            before.append(max(int(np.searchsorted(stamps, event.start_ns)), before[-1] if before else 0))
            events.append(event)
            self.announced += 1
        return SetpointBatch(stamps, positions, velocities, tuple(events), tuple(before), waiting)

    def accept_table(self, table: Correction) -> int | None:
        """Take the calibration's ``table`` (one, or a `DirectionalCorrection`) for the pass waiting for one
        (`SetpointGenerator.accept_table`): the pass it applies to, or None when it arrived before a pass that can
        take it.

        Raises
        ------
        ConfigurationError
            The table is beyond the bound.
        """
        applied = self.setpoints.accept_table(table)
        if applied is not None:
            self._waiting_reported = False
        return applied

    def stop(self, at_ns: int | None, reason: str) -> Stop | None:
        """Stop the experiment at ``at_ns`` (a drive tripped then), or, with None (a stop asked for), at the last
        setpoint given (the start before any): `SetpointGenerator.stop`, also after ``done`` was announced.

        Returns
        -------
        Stop or None
            The ``stopped`` event, or None when the experiment had stopped before or the stop is not before the
            plan's end.
        """
        at = max(self.last_ns, self.t0_ns) if at_ns is None else int(at_ns)
        event = self.setpoints.stop(at, self.announced, reason)
        if event is None:
            return None
        now = event.start_ns <= self.last_ns
        if now:
            self.announced += 1
        return Stop(event, now)
