"""Dwells found in the measured Y positions, for data recorded without the trajectory generator's phase events.

Data of another controller (a bag of the real machine, the TwinCAT bridge) has no ``/trajectory_generator/phase``.
`DwellDetector` turns the Y drives' encoder positions (y1, y2; integer-ns stamps, m) into the `PhaseEvent` s the
generator would have announced, so everything downstream (the sample selection of
`~flexgantry_ros.core.calibration.pivot.PivotSampleSelector`, the Section 5.1 fit, the Section 5.2 grouping by
target, direction and run, ISO 230-2, the correction table) is the one implementation fed with phase events. The
calibration run (`flexgantry_ros.core.calibration.run.CalibrationRun`) drives it when ``dwells.source`` is
``positions``; the node and the bag calibration get it through the run.

Standstill. Per drive, a *still run* is a maximal run of consecutive encoder samples whose positions all lie within
``dwells.position_tolerance`` of each other (max − min; the spread bounds a slow creep too, which a velocity
threshold between neighbouring samples would not), built greedily in stamp order: a sample that would widen the
spread beyond the tolerance starts the next run. A *dwell* is the overlap of a still run of y1 and one of y2 that
lasts at least ``dwells.min_time`` (from the first to the last still sample of both). Its event covers
``[first still sample, last still sample)``: the first sample is the first one seen at rest, and the last one may
already be the instant the next move begins (on the generator's grid it is), so, as the generator's planned end, it
belongs to the move. The calibration window is then ``[start + settling_time, end)`` as for any dwell
(`PhaseEvent.admits`). Everything between two dwells (motion, standstills shorter than ``min_time``, standstills
spoilt by a gap) is one ``move`` event; before the first dwell an opening ``hold``; at the end of the data ``done``.

Gaps. Consecutive samples of one drive more than ``max_encoder_gap`` apart end its still run and start the next; a
still run that ends at a gap or begins after one has an unknown end or start (the machine may have moved in the
gap), so a dwell bounded by such a run's gap side is not used and is counted in `excluded` (the result is then
partial). The standstill the data begin with (the machine stood before the recording, e.g. the generator's opening hold
with the first dwell) and the one they end in (the machine at rest after the experiment, for as long as the
recording went on) are not dwells: their length, and so their weight in the fit, would be the recording's, not
the experiment's.

Step profile (``dwells.profile: step``, Section 5.1): every dwell is numbered (``dwell_index``); its ``x_rel_target``
is the x_rel = x1 − x2 level it belongs to, dwells within ``dwells.level_tolerance`` of a level's first dwell being
one level (a label: the fit uses the measured x_rel of every sample).

Sweep (``dwells.profile: sweep``, Section 5.2): a dwell whose approach and departure have the same direction in
x_lin = (x1 + x2)/2 is a target dwell, direction = that of the approach; one where the motion reverses is an overrun
(as the generator's, ``target_index`` −1), as is one without an approach or a departure (none seen). The approach
(departure) is the sign of the difference to the nearest earlier (later) still run (a single sample while moving) of
the drive whose first sample lies farther than ``level_tolerance`` from the first sample of the dwell's, so an
overshoot smaller than that does not turn it. Targets are the x_lin of target dwells within ``level_tolerance`` of
each other, numbered in the order first reached (ascending for ISO 230-2's linear cycle, which starts at the lowest
target going up, as the generator's). The run of a dwell counts the earlier dwells at its target and direction; with
``dwells.sweep_runs`` > 0, a pass has that many runs and the next run begins the next pass (the first dwell whose
target and direction has that many runs already; the runs count anew from there; its opening event is a ``hold``
with the pass index, as the generator's), else every run is in pass 0.

Events are decided with a delay: a dwell once its end is seen (and, in a sweep, its departure), the move before it
with it; `flush` decides the rest at the end of the data. Stamps of the two drives need not coincide.

The end. The data cannot show that the experiment is over, only that it is not: `flush` records in `incomplete`
why the data end before the experiment does (the result is then partial and says so): a sweep pass not whole (a
target without both directions, or, with ``sweep_runs``, without that many runs in each; without it, runs of
unequal number), another number of dwells than ``expected`` (``dwells.expected``, when the experiment's count is
known: the one way to see data cut more than ``min_time`` into a step profile's dwell, which looks like the rest
after the experiment), or, unless the count shows every dwell there, the drives still moving (they came to rest,
within ``level_tolerance``, less than ``min_time`` before the end). After a whole sweep pass (``sweep_runs``;
without it, whole runs) the data may end as soon as the drives have arrived (an experiment ends in a short
overrun), but not while they move or at rest at a target: the next pass (run) had begun. Without ``sweep_runs``
or ``expected`` a cut in the overrun between two runs looks like the end: set one for data of another controller.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from flexgantry_ros.core.interfaces import ENCODER_TOPICS
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.generator import TrajectoryGeneratorParams
from flexgantry_ros.core.protocols.schedule import PROFILES, PhaseEvent, phase_events

#: Where the calibration takes its dwells from: the trajectory generator's phase events, or the measured positions.
DWELL_SOURCES = ("phases", "positions")

#: Fully qualified name of the trajectory generator, whose params-file section describes the protocol.
TRAJECTORY_GENERATOR_NODE = "/trajectory_generator"


def detectable_dwells(events: Sequence[PhaseEvent]) -> int:
    """How many dwells a `DwellDetector` finds in the positions of an experiment with these phase events.

    Dwells with no move between them are one standstill, so one dwell; the standstill before the first move (the
    opening hold with any dwell at its position) and the one after the last move (the machine at rest after the
    experiment) are none (module docstring).
    """
    moves = [i for i, event in enumerate(events) if event.kind == "move"]
    if not moves:
        return 0
    found, standing = 0, False
    for event in events[moves[0]:moves[-1]]:
        if event.kind == "dwell" and event.dwell_index >= 0 and not standing:
            found += 1
        standing = event.kind == "dwell" if event.kind in ("dwell", "move") else standing
    return found


def protocol_dwells(sections: Mapping[str, Mapping[str, Any]]) -> int:
    """Dwells the step profile of a design file's protocol has, as detected from positions (`detectable_dwells` of
    the plan its trajectory generator section gives); 0 when the file describes no step profile (no such section,
    or a sweep).

    Raises
    ------
    ConfigurationError
        The trajectory generator's section is invalid, or its step profile cannot be planned.
    """
    values = node_parameters(sections, TRAJECTORY_GENERATOR_NODE)
    if not any(name in values for name in ("x_rel_step", "x_rel_max", "dwell", "repetitions")):
        return 0  # the file does not describe the protocol: the trajectory generator's defaults are not the machine's
    params = from_values(TrajectoryGeneratorParams, values, TRAJECTORY_GENERATOR_NODE)
    if params.profile != "step":
        return 0
    return detectable_dwells(phase_events(params.plan(), 0, "step"))

#: Still runs of a drive kept to look back for the approach of a new one, and waiting for their departure (runs
#: beyond this many, all within ``level_tolerance``, have none: a dwell among them is taken for an overrun).
_HISTORY = 4096


@dataclass
class _Run:
    """A still run of one drive: samples within the tolerance of each other (positions m, stamps ns)."""

    start_ns: int
    last_ns: int
    low: float
    high: float
    first: float
    total: float
    count: int
    after_gap: bool
    approach: int = 0
    """Sign of the motion into the run: against the nearest earlier run farther than the reach (0: none)."""
    closed: bool = False
    before_gap: bool = False
    at_end: bool = False
    """The run lasted to the end of the data."""
    departure: int | None = None
    """Sign of the motion out of it: towards the nearest later run farther than the reach (None: none yet)."""

    @property
    def mean(self) -> float:
        return self.total / self.count


@dataclass(frozen=True)
class ExcludedStandstill:
    """A standstill of both drives long enough for a dwell but not used: it begins after or ends at a gap.

    Attributes
    ----------
    start_ns, end_ns : int
        First and last still sample, ns.
    reason : str
    """

    start_ns: int
    end_ns: int
    reason: str


@dataclass
class _Axis:
    """The still runs of one drive; ``reach``: the least excursion that is an approach or a departure, m."""

    tolerance: float
    reach: float
    max_gap_ns: int
    runs: collections.deque[_Run] = field(default_factory=collections.deque)
    """Runs not paired with the other drive's yet (the last one may be open)."""
    history: collections.deque[_Run] = field(default_factory=lambda: collections.deque(maxlen=_HISTORY))
    """The last `_HISTORY` runs, to look back for the approach of a new one."""
    leaving: list[_Run] = field(default_factory=list)
    """Runs whose departure is not seen yet."""
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, stamp_ns: int, position: float) -> None:
        if self.last_ns is not None and stamp_ns <= self.last_ns:
            return  # a sample received again (the selector counts duplicates)
        gap = self.last_ns is not None and stamp_ns - self.last_ns > self.max_gap_ns
        if self.first_ns is None:
            self.first_ns = stamp_ns
        self.last_ns = stamp_ns
        run = self.runs[-1] if self.runs and not self.runs[-1].closed else None
        if run is not None and not gap and max(run.high, position) - min(run.low, position) <= self.tolerance:
            run.last_ns, run.count, run.total = stamp_ns, run.count + 1, run.total + position
            run.low, run.high = min(run.low, position), max(run.high, position)
            return
        if run is not None:
            run.closed, run.before_gap = True, gap
        far = next((r.first for r in reversed(self.history) if abs(r.first - position) > self.reach), position)
        new = _Run(stamp_ns, stamp_ns, position, position, position, position, 1, after_gap=gap,
                   approach=(position > far) - (position < far))
        still = []
        for earlier in self.leaving:
            if abs(position - earlier.first) > self.reach:
                earlier.departure = 1 if position > earlier.first else -1
            else:
                still.append(earlier)
        for forgotten in still[:-_HISTORY]:
            forgotten.departure = 0  # bounded memory: more than _HISTORY runs within reach, taken as not left
        self.leaving = [*still[-_HISTORY:], new]
        self.runs.append(new)
        self.history.append(new)

    def rest(self) -> tuple[int, int] | None:
        """(Arrival, last sample) of the rest the data end in, ns: from the first of the last runs whose positions
        all lie within ``reach`` of the last run's (the earliest remembered, at most); None without data."""
        if not self.history or self.last_ns is None:
            return None
        end = self.history[-1].mean
        arrival = self.history[-1].start_ns
        for run in reversed(self.history):
            if max(abs(run.low - end), abs(run.high - end)) > self.reach:
                break
            arrival = run.start_ns
        return arrival, self.last_ns

    def close(self) -> None:
        """The data end: the open run is closed (it lasted to the end)."""
        if self.runs and not self.runs[-1].closed:
            self.runs[-1].closed = self.runs[-1].at_end = True


@dataclass
class _Dwell:
    start_ns: int
    end_ns: int
    runs: tuple[_Run, _Run]


class DwellDetector:
    """Phase events from the Y drives' encoder positions (see module docstring).

    Parameters
    ----------
    profile : str
        One of `PROFILES`: the Section 5.1 step profile or the Section 5.2 sweep.
    min_time : float
        Shortest standstill that is a dwell, s (> 0).
    position_tolerance : float
        Largest spread of one drive's positions in a standstill, m (> 0).
    level_tolerance : float
        x_rel levels (step) or x_lin targets (sweep) closer than this are one, m (> 0); also the least excursion
        that gives a sweep dwell its approach and departure.
    max_gap_ns : int
        Consecutive samples of a drive farther apart than this are a gap in the encoder data, ns (> 0).
    sweep_runs : int
        Runs per pass of a sweep (0: a single pass).
    expected : int
        Dwells the experiment has, as detected (without the standstills the data begin and end in; a sweep's target
        dwells of all its passes); 0: not known.

    Feed each drive's samples in stamp order with `add` (either drive first), take the decided events with
    `events` (as they are decided), and at the end of the data `flush`. `excluded` lists the standstills not used,
    `incomplete` (after `flush`) why the data end before the experiment does.
    """

    def __init__(self, profile: str, min_time: float, position_tolerance: float, level_tolerance: float,
                 max_gap_ns: int, sweep_runs: int = 0, expected: int = 0) -> None:
        if profile not in PROFILES:
            raise ValueError(f"profile {profile!r} is not one of {PROFILES}")
        for name, value in (("min_time", min_time), ("position_tolerance", position_tolerance),
                            ("level_tolerance", level_tolerance), ("max_gap_ns", max_gap_ns)):
            if not value > 0:
                raise ValueError(f"{name} = {value!r} must be > 0")
        for name, count in (("sweep_runs", sweep_runs), ("expected", expected)):
            if count < 0:
                raise ValueError(f"{name} = {count} must be >= 0")
        self.profile = profile
        self.min_time_ns = round(min_time * 1e9)
        self.level_tolerance = level_tolerance
        self.sweep_runs = sweep_runs
        self.expected = expected
        self._axes = {axis: _Axis(position_tolerance, level_tolerance, max_gap_ns) for axis in ENCODER_TOPICS}
        self.excluded: list[ExcludedStandstill] = []
        """Standstills of the experiment long enough for a dwell that bordered on a gap in the encoder data, not
        used."""
        self.incomplete: list[str] = []
        """Why the data end before the experiment does (set by `flush`; empty: nothing shows it)."""
        self.pass_cut: list[str] = []
        """Those of `incomplete` that put the pass the data end in in doubt (not after a whole sweep pass)."""
        self._pending: list[_Dwell] = []
        self._decided: collections.deque[PhaseEvent] = collections.deque()
        self._flushed = False
        self.restart()

    def restart(self, pass_index: int = 0) -> None:
        """Number anew from the next event (a new experiment: an opening hold, dwells, levels and targets from 0,
        passes from ``pass_index``: > 0 when it continues a sweep whose earlier passes were another experiment);
        the still runs seen so far are kept, unless the detector was flushed: then it starts afresh on the next
        sample. What the earlier experiment left out (`excluded`) is its own: forgotten."""
        if self._flushed:
            self._axes = {axis: _Axis(a.tolerance, a.reach, a.max_gap_ns) for axis, a in self._axes.items()}
            self._pending.clear()
            self._flushed = False
        self.excluded.clear()
        self.incomplete.clear()
        self.pass_cut.clear()
        self._index = 0
        self._dwells = 0
        self._end_ns: int | None = None
        self._pass = pass_index
        self._clusters: list[float] = []
        """The step profile's x_rel levels or the sweep's targets (x_lin), m, in the order first reached."""
        self._runs_at: collections.Counter[tuple[int, int]] = collections.Counter()
        self._decided.clear()

    @property
    def dwells(self) -> int:
        """Dwells announced (with a ``dwell_index``) since the start or the last `restart`."""
        return self._dwells

    # -- input -------------------------------------------------------------------------------------------------
    def add(self, axis: str, stamp_ns: int, position: float) -> None:
        """Take an encoder position (m) of Y drive ``axis`` at ``stamp_ns`` (ns); older stamps are ignored."""
        if self._flushed:
            return
        self._axes[axis].add(stamp_ns, float(position))
        self._pair()

    def flush(self) -> None:
        """The data end: decide every standstill, the last move and ``done`` (at the last sample)."""
        if self._flushed:
            return
        for axis in self._axes.values():
            axis.close()
        self._pair()
        self._announce(final=True)
        pattern, count = self._pass_incomplete(), self._count_mismatch()
        if self.expected > 0 and not count:
            ending: list[str] = []  # every dwell of the experiment is there: the machine may move on after it
            self.pass_cut = []
        elif self.profile == "sweep" and self._runs_at and not pattern:
            # A whole pass (or, without sweep_runs, whole runs): the data may end as soon as the machine has
            # arrived (the generator's last phase, a sweep's 0.5 s overrun), but not on the way to, or at, a target.
            ending = self._next_pass_begun()
            self.pass_cut = []
        else:
            ending = self._moving_at_end()
            self.pass_cut = ending + pattern + count
        self.incomplete = ending + pattern + count
        last = [a.last_ns for a in self._axes.values() if a.last_ns is not None]
        end = max(last) if last else 0
        first = [a.first_ns for a in self._axes.values() if a.first_ns is not None]
        start = self._end_ns if self._end_ns is not None else min(first, default=end)
        if self._index == 0:
            self._emit("hold", start, max(start, end))
        elif end > start:
            self._emit("move", start, end)
        self._emit("done", max(start, end), max(start, end))
        self._flushed = True

    def events(self) -> Iterator[PhaseEvent]:
        """The events decided since the last call, in sequence."""
        while self._decided:
            yield self._decided.popleft()

    # -- the end ----------------------------------------------------------------------------------------------
    def _still_at_end(self) -> tuple[int, float] | None:
        """How long both drives have been at rest where the data end (within ``level_tolerance`` of where they end,
        the least excursion that is a motion; <= 0: they move), ns, and their x_lin there, m; None with data of one
        drive only (no dwell either way)."""
        rests = [a.rest() for a in self._axes.values()]
        if any(rest is None for rest in rests):
            return None
        still_ns = min(r[1] for r in rests if r is not None) - max(r[0] for r in rests if r is not None)
        return still_ns, sum(a.history[-1].mean for a in self._axes.values()) / len(self._axes)

    def _moving_at_end(self) -> list[str]:
        """The drives move where the data end: at rest for less than ``min_time`` (a standstill shorter is no dwell)
        before the end."""
        still = self._still_at_end()
        if still is None or still[0] >= self.min_time_ns:
            return []
        return [f"the encoder data end while the Y drives move (at rest, within dwells.level_tolerance = "
                f"{self.level_tolerance} m, for the last {max(still[0], 0) / 1e9:.3f} s, less than dwells.min_time = "
                f"{self.min_time_ns / 1e9} s): the experiment was not over"]

    def _next_pass_begun(self) -> list[str]:
        """After a whole sweep pass the data end on the way to a target (the drives move) or at one: the next pass
        had begun (an experiment ends in an overrun, beyond the targets)."""
        still = self._still_at_end()
        if still is None:
            return []
        whole = (f"after pass {self._pass} of the sweep was whole" if self.sweep_runs else
                 f"after {max(self._runs_at.values())} whole runs of the sweep")
        following = "pass" if self.sweep_runs else "run"
        if still[0] <= 0:
            return [f"the encoder data end while the Y drives move {whole}: the next {following} may have begun (set "
                    "dwells.expected if the machine moves on after the experiment)"]
        target = next((i for i, x in enumerate(self._clusters) if abs(still[1] - x) <= self.level_tolerance), None)
        if target is None:
            return []
        return [f"the encoder data end with the Y drives at rest at target {target} (x_lin = "
                f"{self._clusters[target]:.6f} m) {whole}: the next {following} had begun"]

    def _pass_incomplete(self) -> list[str]:
        """The last pass of a sweep is not whole: a target without both directions, or runs missing."""
        if not self._runs_at:
            return []
        runs = self._runs_at
        lacking = [f"target {t} {'up' if d > 0 else 'down'}: {runs[(t, d)]}"
                   for t in range(len(self._clusters)) for d in (1, -1)
                   if runs[(t, d)] < (self.sweep_runs or max(runs.values()))]
        if not lacking:
            return []
        expected = (f"dwells.sweep_runs = {self.sweep_runs}" if self.sweep_runs
                    else f"{max(runs.values())}, as at other targets")
        return [f"pass {self._pass} of the sweep is not whole: runs per target and direction ({expected} "
                f"expected) {', '.join(lacking[:6])}{', …' if len(lacking) > 6 else ''}: the data end before the "
                "pass does"]

    def _count_mismatch(self) -> list[str]:
        """Another number of dwells than the experiment has (``expected``; standstills left out at gaps count)."""
        found = self._dwells + len(self.excluded)
        if not self.expected or found == self.expected:
            return []
        why = ("the data end before the experiment's last dwell" if found < self.expected else
               "more than the experiment has: standstills of another experiment, or dwells.expected is wrong")
        return [f"{self._dwells} dwells found (and {len(self.excluded)} standstills left out at gaps) where "
                f"dwells.expected = {self.expected}: {why}"]

    # -- deciding ----------------------------------------------------------------------------------------------
    def _pair(self) -> None:
        """Overlap the closed still runs of both drives, in stamp order, into dwells."""
        a, b = (self._axes[axis].runs for axis in ENCODER_TOPICS)
        while a and b and a[0].closed and b[0].closed:
            ra, rb = a[0], b[0]
            start, end = max(ra.start_ns, rb.start_ns), min(ra.last_ns, rb.last_ns)
            # The standstill the data begin with or end in is no dwell: its length, and so its weight in the fit,
            # would be the recording's, not the experiment's.
            unbounded = any(r.start_ns == self._axes[axis].first_ns == start or (r.at_end and r.last_ns == end)
                            for axis, r in zip(ENCODER_TOPICS, (ra, rb), strict=True))
            if end - start >= self.min_time_ns and not unbounded:
                spoilt = any((r.after_gap and r.start_ns == start) or (r.before_gap and r.last_ns == end)
                             for r in (ra, rb))
                if spoilt:
                    self.excluded.append(ExcludedStandstill(start, end, "a gap in the encoder data borders it: the "
                                                            "machine may have moved in the gap"))
                else:
                    self._pending.append(_Dwell(start, end, (ra, rb)))
            (a if ra.last_ns <= rb.last_ns else b).popleft()
        self._announce(final=False)

    def _announce(self, final: bool) -> None:
        while self._pending:
            dwell = self._pending[0]
            keys = self._classify(dwell, final)
            if keys is None:
                return  # the departure is not seen yet
            self._pending.pop(0)
            target, direction, x_lin = keys
            new_pass = False
            repetition = -1
            if target >= 0:
                # A pass ends when a target and direction has its runs: counting anew from there, a dwell lost in
                # one pass (a gap) does not shift the next pass's runs.
                if self.sweep_runs and self._runs_at[(target, direction)] >= self.sweep_runs:
                    self._pass, new_pass = self._pass + 1, True
                    self._runs_at.clear()
                repetition = self._runs_at[(target, direction)]
                self._runs_at[(target, direction)] += 1
            if self._end_ns is None:
                first = [a.first_ns for a in self._axes.values() if a.first_ns is not None]
                self._emit("hold", min(*first, dwell.start_ns), dwell.start_ns)
            else:
                self._emit("hold" if new_pass else "move", self._end_ns, dwell.start_ns)
            numbered = self.profile == "step" or target >= 0
            self._emit("dwell", dwell.start_ns, dwell.end_ns, dwell_index=self._dwells if numbered else -1,
                       repetition=repetition, x_rel=self._level(dwell) if self.profile == "step" else float("nan"),
                       target=target, direction=direction, x_lin=x_lin)
            if numbered:
                self._dwells += 1

    def _level(self, dwell: _Dwell) -> float:
        x_rel = dwell.runs[0].mean - dwell.runs[1].mean
        for level in self._clusters:
            if abs(x_rel - level) <= self.level_tolerance:
                return level
        self._clusters.append(x_rel)
        return x_rel

    def _classify(self, dwell: _Dwell, final: bool) -> tuple[int, int, float] | None:
        """(target index, direction, x_lin target) of a dwell ((-1, 0, nan) for the step profile; target -1 for an
        overrun); None while its departure is not seen yet."""
        if self.profile == "step":
            return -1, 0, float("nan")
        x_lin = (dwell.runs[0].mean + dwell.runs[1].mean) / 2.0
        into = [run.approach for run in dwell.runs]
        out = [run.departure for run in dwell.runs]
        if None in out and not final:
            return None
        approach = into[0]
        if approach == 0 or into[1] != approach or any((d or 0) != approach for d in out):
            return -1, approach or 0, float("nan")
        for index, target in enumerate(self._clusters):
            if abs(x_lin - target) <= self.level_tolerance:
                return index, approach, target
        self._clusters.append(x_lin)
        return len(self._clusters) - 1, approach, x_lin

    def _emit(self, kind: str, start_ns: int, end_ns: int, *, dwell_index: int = -1, repetition: int = -1,
              x_rel: float = float("nan"), target: int = -1, direction: int = 0, x_lin: float = float("nan")
              ) -> None:
        event = PhaseEvent(kind, start_ns, end_ns, self._index, dwell_index=dwell_index, repetition=repetition,
                           x_rel_target=x_rel, profile=self.profile, pass_index=self._pass, target_index=target,
                           direction=direction, x_lin_target=x_lin)
        self._index += 1
        self._end_ns = end_ns
        self._decided.append(event)
