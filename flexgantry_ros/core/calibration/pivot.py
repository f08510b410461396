"""The pivot-distance calibration's sample selection and result (paper Section 5.1, Eq. 16-17).

The calibration run (`flexgantry_ros.core.calibration.run.CalibrationRun`), which the calibration node, the
ROS-free simulations and the offline calibration of a bag all drive, feeds a `PivotSampleSelector` with what it
receives (phase events, laser yaw samples, encoder samples, each stream in stamp order, the streams interleaved in
any order) and fits its samples with `pivot_result`, so the same data give the same numbers to the last digit
wherever they come from.

Selection (doc/design.md "The calibration"): a laser sample at stamp t is kept when the phase in force at t is a dwell
that admits it (`PhaseEvent.admits`: at least ``settling_time`` after the dwell's start, before its end) and
encoder samples of both Y drives at most ``max_encoder_gap`` apart bracket t; x_rel = x1 − x2 of the encoder
positions linearly interpolated at t. A sample in a dwell without such encoder samples is counted, not used.
While a stream can still deliver (its publisher is alive, the bag is not read to its end) a sample is decided
only once the data it needs have arrived, so the decision does not depend on arrival order.
"""

from __future__ import annotations

import array
import bisect
import collections
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot_fit import PivotFit, fit_pivot_distance
from flexgantry_ros.core.calibration.plausibility import pivot_fit_problem
from flexgantry_ros.core.errors import CalibrationError
from flexgantry_ros.core.interfaces import ENCODER_TOPICS
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import (
    ADDED,
    CONFLICT,
    DUPLICATE,
    StampedSeries,
    seconds_to_ns,
    stamp_lead_problem,
)
from flexgantry_ros.core.validation import joint_state_problem

#: Why an input sample is refused (`SampleRejected.kind`). A ``conflict`` (two sources disagree about one stamp,
#: or a phase event out of sequence) makes a result partial; the others are counted and reported.
REFUSAL_KINDS = ("malformed", "invalid_stamp", "future", "late", "conflict")


class SampleRejected(ValueError):
    """An input sample cannot be used (malformed, non-finite or out of stamp order); the message says why.

    ``kind`` is one of `REFUSAL_KINDS`.
    """

    def __init__(self, message: str, kind: str = "malformed") -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class PivotSamples:
    """The laser samples the calibration kept, in stamp order.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (n,)
        Sample stamps, ns.
    x_rel : ndarray, shape (n,)
        ``x1 - x2`` of the encoder readings at the stamps, m.
    phi : ndarray, shape (n,)
        Laser yaw readings, rad.
    dwell_index : ndarray of int, shape (n,)
        Dwell each sample belongs to.
    """

    stamps_ns: NDArray[np.int64]
    x_rel: NDArray[np.float64]
    phi: NDArray[np.float64]
    dwell_index: NDArray[np.int64]

    def without_dwells(self, dwells: Collection[int]) -> PivotSamples:
        """The samples of every dwell but ``dwells``."""
        keep = ~np.isin(self.dwell_index, np.fromiter(dwells, dtype=np.int64, count=len(dwells)))
        return PivotSamples(self.stamps_ns[keep], self.x_rel[keep], self.phi[keep], self.dwell_index[keep])


@dataclass(frozen=True)
class Completeness:
    """What a calibration expected from the experiment's phase events against what it got.

    A result is complete when the experiment's ``done`` event arrived, every phase event of the schedule is in,
    every dwell's window gave at least the samples its length, the laser's period and its stamps' uncertainty imply
    (`readings_expected`), and no two sources disagreed about a stamp (conflicts). Anything else makes it partial,
    and `problems` says what is missing.

    Attributes
    ----------
    finished : bool
        The ``done`` (or ``stopped``) event arrived.
    stopped : (int, str) or None
        When (ns) and why the testbench stopped early, if it did.
    dwells_expected : int
        Dwells announced.
    samples_expected, samples_used : int
        Laser samples the dwells' windows must give (`readings_expected` each: floor(window / yaw_period) for
        stamps without uncertainty) and samples of whole dwells, the ones a fit uses.
    short_dwells : dict of int to (int, int)
        Dwells with fewer samples than expected, left out of the fit (a beam interruption or a gap in the
        encoder data may have spoilt the rest of the dwell too): dwell index -> (kept, expected).
    missing_phases : list of int
        Indices of phase events of the schedule (0 … count − 1) that never arrived.
    samples_without_encoder_data : int
        Laser samples in a window without encoder samples of both Y drives around them.
    conflicts : dict of str to int
        Conflicting samples by stream (same stamp, other values; phase events out of sequence).
    refused : dict of str to int
        Every refused input sample, by "stream: kind".
    duplicates : dict of str to int
        Samples received again unchanged (ignored), by stream.
    """

    finished: bool
    stopped: tuple[int, str] | None
    dwells_expected: int
    samples_expected: int
    samples_used: int
    short_dwells: dict[int, tuple[int, int]] = field(default_factory=dict)
    missing_phases: list[int] = field(default_factory=list)
    samples_without_encoder_data: int = 0
    conflicts: dict[str, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)
    duplicates: dict[str, int] = field(default_factory=dict)

    @property
    def stop_problem(self) -> str | None:
        """Where and why the testbench stopped early, one sentence; None when it did not stop."""
        if self.stopped is None:
            return None
        when, why = self.stopped
        return f"the testbench stopped at {when / 1e9:.3f} s: {why or 'no reason given'}"

    @property
    def problems(self) -> list[str]:
        """What is missing or wrong, one sentence each; empty when the data are complete."""
        out = []
        if not self.finished:
            out.append("the experiment has not finished (no done event)")
        if self.stop_problem is not None:
            out.append(self.stop_problem)
        if self.missing_phases:
            out.append(f"{len(self.missing_phases)} phase events never arrived (indices "
                       f"{_abbreviate(self.missing_phases)})")
        if self.short_dwells:
            lacking = sum(e - u for u, e in self.short_dwells.values())
            out.append(f"{len(self.short_dwells)} of {self.dwells_expected} dwells lack samples ({lacking} of "
                       f"{self.samples_expected} expected samples missing; dwells "
                       f"{_abbreviate(sorted(self.short_dwells))}, left out of the fit)")
        if self.samples_without_encoder_data:
            out.append(f"{self.samples_without_encoder_data} laser samples had no encoder samples of both Y drives "
                       "around them")
        if self.conflicts:
            out.append(f"conflicting samples (two sources disagree): {self.conflicts}")
        return out

    @property
    def complete(self) -> bool:
        """True when nothing is missing or in conflict."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """Plain values for the result document."""
        return {
            "samples_expected": self.samples_expected,
            "samples_used": self.samples_used,
            "dwells_expected": self.dwells_expected,
            "dwells_short": {int(k): [int(u), int(e)] for k, (u, e) in sorted(self.short_dwells.items())},
            "dwells_excluded": sorted(int(k) for k in self.short_dwells),
            "missing_phase_events": list(self.missing_phases),
            "refused_samples": dict(self.refused),
            "duplicate_samples": dict(self.duplicates),
            "missing": self.problems,
        }


def readings_expected(window_ns: int, period_ns: int, uncertainty_ns: int = 0) -> int:
    """The fewest readings a dwell's window must hold: ``floor((W - 2 u) / T)``, at least 0.

    Readings taken every ``T`` and stamped within ``±u`` of their instants (less an offset common to all, which
    moves every stamp alike) land in a half-open window ``[a, a + W)`` at least when taken in ``[a + u, a + W - u)``:
    an interval of length ``W - 2 u`` holds at least ``floor((W - 2 u) / T)`` instants of the grid. Fewer readings
    than that, and some were lost (a beam interruption, a dropped message). ``u = 0`` (stamps on the axes' clock):
    ``floor(W / T)``. (It may hold up to ``ceil((W + 2 u) / T)``; more is no loss.)

    Parameters
    ----------
    window_ns : int
        The window's length W, ns.
    period_ns : int
        The readings' interval T, ns (> 0).
    uncertainty_ns : int
        How far a stamp may lie from its reading's instant, u, ns (>= 0).
    """
    return max((window_ns - 2 * uncertainty_ns) // period_ns, 0)


def _abbreviate(values: Sequence[int], most: int = 12) -> str:
    shown = ", ".join(str(v) for v in values[:most])
    return shown + (f", … ({len(values)} in all)" if len(values) > most else "")


class PivotSampleSelector:
    """Selects the calibration's samples from phase events, yaw and encoder samples fed as they arrive.

    Parameters
    ----------
    params : CalibrationParams
    known_joints : collection of str
        Joint names an encoder JointState may carry (the gantry's); samples naming others are rejected.

    Feed with `add_phase_fields`, `add_yaw` and `add_joint_state` (each stream in stamp order), then call
    `process`; `samples` and `samples_without_encoder_data` give the selection so far. Memory: the kept samples,
    the phase events, and of the yaw and encoder streams only the samples not decided yet (and one before).
    """

    def __init__(self, params: CalibrationParams, known_joints: Collection[str]) -> None:
        self.params = params
        self.known_joints = frozenset(known_joints)
        self._settling_ns = seconds_to_ns(params.settling_time)
        self._max_gap_ns = seconds_to_ns(params.max_encoder_gap)
        self._yaw = StampedSeries(1)
        self._encoders = {axis: StampedSeries(1) for axis in ENCODER_TOPICS}
        self.reset()

    def reset(self) -> None:
        """Forget the experiment (phases, kept samples, counts); measurements not yet decided are kept."""
        self._phases: list[PhaseEvent] = []
        self._starts: list[int] = []
        self.done: PhaseEvent | None = None
        """The experiment's ``done`` event once it has arrived."""
        self.processed_ns = -1
        """Stamp of the newest yaw sample decided, ns (−1 before the first)."""
        # The kept samples, as machine numbers (8 bytes each, against about 35 for a list's Python number): a
        # ten-hour experiment keeps 300,000 of them (doc/speed.md "Speed": memory over ten hours).
        self._stamps = array.array("q")
        self._x_rel = array.array("d")
        self._phi = array.array("d")
        self._dwells = array.array("q")
        self.samples_without_encoder_data = 0
        """Yaw samples in a calibration window that had no usable encoder samples."""
        self.refused: collections.Counter[tuple[str, str]] = collections.Counter()
        """Refused input samples by (stream, `SampleRejected.kind`); streams: phase, yaw, y1, y2."""
        self.duplicates: collections.Counter[str] = collections.Counter()
        """Samples received again with the same stamp and values (ignored), by stream."""

    def _refuse(self, stream: str, message: str, kind: str) -> SampleRejected:
        self.refused[(stream, kind)] += 1
        return SampleRejected(message, kind)

    def _check_lead(self, stream: str, stamp_ns: int, received_ns: int | None) -> None:
        problem = None if received_ns is None else stamp_lead_problem(stamp_ns, received_ns)
        if problem is not None:
            raise self._refuse(stream, problem, "future")

    def _append(self, stream: str, series: StampedSeries, stamp_ns: int, values: tuple[float, ...]) -> None:
        outcome = series.append(stamp_ns, values)
        if outcome == ADDED:
            return
        if outcome == DUPLICATE:
            self.duplicates[stream] += 1
            return
        if outcome == CONFLICT:
            raise self._refuse(stream, f"stamp {stamp_ns} ns was received before with other values: two sources "
                               "disagree", "conflict")
        raise self._refuse(stream, f"stamp {stamp_ns} ns is older than the newest ({series.horizon_ns} ns) and not "
                           "one kept", "late")

    # -- inputs ------------------------------------------------------------------------------------------------
    def add_phase_fields(self, values: Mapping[str, str], received_ns: int | None = None) -> bool:
        """Add a phase event given as its key/value strings (`PhaseEvent.to_fields`).

        Events come in sequence (index 0, 1, …, ``count`` − 1) from the trajectory generator. An event received
        again unchanged (a writer handing its history to a reader it matched anew) is ignored; an opening hold
        (index 0) with another start begins a new experiment; any other event out of sequence, or one whose
        ``count`` differs from the experiment's, is a conflict (a second source of phase events).

        Parameters
        ----------
        values : mapping of str to str
        received_ns : int, optional
            The receiver's clock when the event arrived, ns: an event starting more than `MAX_STAMP_LEAD_NS`
            after it is refused.

        Returns
        -------
        bool
            True when the event starts a new experiment: the earlier experiment was discarded by `reset`.

        Raises
        ------
        SampleRejected
            The fields do not parse, the start is too far ahead, or the event is out of sequence.
        """
        try:
            event = PhaseEvent.from_fields(values)
        except ValueError as exc:
            raise self._refuse("phase", str(exc), "malformed") from None
        self._check_lead("phase", event.start_ns, received_ns)
        if self._phases:
            last = self._phases[-1]
            kept = self._phase_with_index(event.index) if event.index <= last.index else None
            # Compared as fields: NaN positions are equal there, not in the dataclass.
            if kept is not None and kept.to_fields() == event.to_fields():
                self.duplicates["phase"] += 1
                return False
            restarted = event.kind == "hold" and event.index == 0
            if restarted:
                self.reset()
            elif event.kind == "stopped" and event.index > last.index and event.count == last.count:
                self._stop(event)
                return False
            # A gap (a lost event, e.g. in a bag) is allowed and reported as missing; going back is not.
            elif event.index <= last.index or event.count != last.count or event.start_ns < last.start_ns:
                raise self._refuse("phase", f"phase event {event.index} ({event.kind}, count {event.count}) does "
                                   f"not follow event {last.index} (count {last.count}): a second source of phase "
                                   "events?", "conflict")
        else:
            restarted = False
        if event.kind == "done" and event.count >= 0 and event.index != event.count - 1:
            raise self._refuse("phase", f"done event has index {event.index} of {event.count}", "conflict")
        if event.kind == "done":
            self.done = event
        self._phases.append(event)
        self._starts.append(event.start_ns)
        return restarted

    def _stop(self, event: PhaseEvent) -> None:
        """End the experiment at ``event.start_ns``: phases and kept samples from then on never happened."""
        cut = bisect.bisect_left(self._starts, event.start_ns)
        del self._phases[cut:], self._starts[cut:]
        keep = bisect.bisect_left(self._stamps, event.start_ns)
        del self._stamps[keep:], self._x_rel[keep:], self._phi[keep:], self._dwells[keep:]
        self.done = event
        self._phases.append(event)
        self._starts.append(event.start_ns)

    def _phase_with_index(self, index: int) -> PhaseEvent | None:
        # The phases are kept in index order (a stop cuts the end off).
        i = bisect.bisect_left(self._phases, index, key=lambda e: e.index)
        return self._phases[i] if i < len(self._phases) and self._phases[i].index == index else None

    def add_yaw(self, stamp_ns: int, yaw: float, received_ns: int | None = None) -> None:
        """Add a laser reading: yaw (rad) at ``stamp_ns`` (ns), received when the receiver's clock read
        ``received_ns`` (ns; optional: the stamp may lie at most `MAX_STAMP_LEAD_NS` after it).

        A reading received again unchanged is ignored (counted in `duplicates`).

        Raises
        ------
        SampleRejected
            The yaw is not finite, the stamp lies too far ahead, a reading with this stamp and another value was
            received (``conflict``), or the stamp is older than the newest otherwise (``late``).
        """
        if not math.isfinite(yaw):
            raise self._refuse("yaw", f"non-finite yaw {yaw}", "malformed")
        self._check_lead("yaw", stamp_ns, received_ns)
        if stamp_ns <= self.processed_ns:
            # Decided already: compare with the kept sample of that stamp, if it was kept.
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                if self._phi[i] == float(yaw):
                    self.duplicates["yaw"] += 1
                    return
                raise self._refuse("yaw", f"stamp {stamp_ns} ns was received before with another yaw: two sources "
                                   "disagree", "conflict")
        self._append("yaw", self._yaw, stamp_ns, (float(yaw),))

    def add_joint_state(self, axis: str, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                        velocity: Sequence[float], effort: Sequence[float], received_ns: int | None = None) -> None:
        """Add an encoder JointState of Y drive ``axis`` stamped ``stamp_ns`` (ns; positions m, velocities m/s,
        efforts N). Joints other than ``axis`` in the sample are ignored. ``received_ns`` as for `add_yaw`.

        Raises
        ------
        SampleRejected
            The sample is malformed (`joint_state_problem`), or refused as by `add_encoder`.
        """
        problem = joint_state_problem(names, position, velocity, effort, self.known_joints)
        if problem is not None:
            raise self._refuse(axis, problem, "malformed")
        if axis in names:
            self.add_encoder(axis, stamp_ns, position[list(names).index(axis)], received_ns)

    def add_encoder(self, axis: str, stamp_ns: int, position: float, received_ns: int | None = None) -> None:
        """Add the encoder position (m) of Y drive ``axis`` at ``stamp_ns`` (ns); ``received_ns`` as for `add_yaw`.

        Raises
        ------
        SampleRejected
            The stamp lies too far ahead, conflicts with a kept sample, or is older than the newest otherwise.
        """
        self._check_lead(axis, stamp_ns, received_ns)
        self._append(axis, self._encoders[axis], stamp_ns, (float(position),))

    # -- selection ---------------------------------------------------------------------------------------------
    def _phase_at(self, stamp_ns: int) -> PhaseEvent | None:
        i = bisect.bisect_right(self._starts, stamp_ns) - 1
        return self._phases[i] if i >= 0 else None

    def _waiting_for_phase(self, stamp_ns: int) -> bool:
        last = self._phases[-1] if self._phases else None
        return last is None or (last.kind not in ("done", "stopped") and stamp_ns >= last.end_ns)

    def process(self, *, phases_live: bool, encoders_live: bool) -> int | None:
        """Decide every yaw sample that can be decided now, in stamp order.

        Parameters
        ----------
        phases_live : bool
            Phase events may still arrive: a sample past the planned end of the last phase waits for the next.
        encoders_live : bool
            Encoder samples may still arrive: a sample in a dwell that they do not reach yet waits for them.

        Returns
        -------
        int or None
            The stamp (ns) of the first yaw sample that waits, or None when every sample received is decided.
        """
        blocked: int | None = None
        pending: list[tuple[int, float, int]] = []
        while (sample := self._yaw.next_after(self.processed_ns)) is not None:
            stamp, (yaw,) = sample
            if phases_live and self._waiting_for_phase(stamp):
                blocked = stamp
                break
            phase = self._phase_at(stamp)
            if phase is not None and phase.admits(stamp, self._settling_ns):
                if all(s.covers(stamp) for s in self._encoders.values()):
                    pending.append((stamp, float(yaw), phase.dwell_index))
                elif encoders_live:
                    blocked = stamp
                    break
                else:
                    self.samples_without_encoder_data += 1
            self.processed_ns = stamp
            self._yaw.discard_before(stamp)
        if pending:
            # One interpolation for the whole batch: the samples bracketing each stamp are the same as when
            # interpolating one stamp at a time, so are the numbers.
            at = np.array([p[0] for p in pending], dtype=np.int64)
            x1, x2 = (s.interpolate(at, self._max_gap_ns)[:, 0] for s in self._encoders.values())
            for (stamp, yaw, dwell), a, b in zip(pending, x1.tolist(), x2.tolist(), strict=True):
                if math.isfinite(a) and math.isfinite(b):
                    self._stamps.append(stamp)
                    self._x_rel.append(a - b)
                    self._phi.append(yaw)
                    self._dwells.append(dwell)
                else:
                    self.samples_without_encoder_data += 1
        for s in self._encoders.values():
            s.discard_before(self.processed_ns)
        return blocked

    def complete(self, *, yaw_live: bool) -> bool:
        """True when the experiment is over and every yaw sample up to its end (or, once no more yaw samples can
        arrive, every one received) is decided."""
        return self.done is not None and (self.processed_ns >= self.done.start_ns or not yaw_live)

    def completeness(self) -> Completeness:
        """What the experiment's phase events promised and what the selection holds (see `Completeness`)."""
        settling, period = self._settling_ns, seconds_to_ns(self.params.yaw_period)
        uncertainty = seconds_to_ns(self.params.yaw_stamp_uncertainty)
        used = collections.Counter(self._dwells)
        short: dict[int, tuple[int, int]] = {}
        expected_total = 0
        dwells = [e for e in self._phases if e.kind == "dwell" and e.dwell_index >= 0]
        for event in dwells:
            window = event.end_ns - event.start_ns - settling
            expected = readings_expected(window, period, uncertainty) if period > 0 else 1
            expected_total += expected
            if used[event.dwell_index] < expected:
                short[event.dwell_index] = (used[event.dwell_index], expected)
        count = self._phases[-1].count if self._phases else -1
        present = {e.index for e in self._phases}
        stopped = self.done if self.done is not None and self.done.kind == "stopped" else None
        # A stopped experiment's schedule was cut: its later phases are not missing, they never came to be.
        missing_phases = sorted(set(range(count)) - present) if count >= 0 and stopped is None else []
        conflicts = {stream: n for (stream, kind), n in self.refused.items() if kind == "conflict"}
        return Completeness(
            finished=self.done is not None,
            stopped=None if stopped is None else (stopped.start_ns, stopped.reason),
            dwells_expected=len(dwells),
            samples_expected=expected_total,
            samples_used=len(self._stamps) - sum(u for u, _ in short.values()),
            short_dwells=short,
            missing_phases=missing_phases,
            samples_without_encoder_data=self.samples_without_encoder_data,
            conflicts=conflicts,
            refused={f"{stream}: {kind}": n for (stream, kind), n in sorted(self.refused.items())},
            duplicates=dict(self.duplicates),
        )

    @property
    def samples(self) -> PivotSamples:
        """The samples kept so far."""
        return PivotSamples(
            stamps_ns=np.array(self._stamps, dtype=np.int64),
            x_rel=np.array(self._x_rel, dtype=np.float64),
            phi=np.array(self._phi, dtype=np.float64),
            dwell_index=np.array(self._dwells, dtype=np.int64),
        )


def fit_samples(params: CalibrationParams, samples: PivotSamples) -> PivotFit:
    """Fit φ = p1·x_rel + p0 to the samples with the calibration's parameters (`fit_pivot_distance`).

    Raises
    ------
    CalibrationError
        The samples do not allow a fit.
    """
    return fit_pivot_distance(samples.x_rel, samples.phi, params.design_pivot_distance,
                              confidence=params.confidence, min_distinct=params.min_distinct_levels,
                              distinct_tolerance=params.distinct_tolerance)


#: A result's ``status``: every expected sample used; a fit from data with something missing (``missing`` says
#: what); no fit (``error`` says why).
STATUSES = ("complete", "partial", "error")


def mark_status(document: dict[str, Any], completeness: Completeness, error: str | None,
                problems: Sequence[str] = ()) -> str:
    """Write ``status`` and what was expected and missing into a result ``document``; return the status.

    Parameters
    ----------
    document : dict
        The result document, changed in place.
    completeness : Completeness
        The selector's account of the data.
    error : str or None
        Why the calibration gave no result, if it did not.
    problems : sequence of str
        Further reasons the data cannot be trusted whole, found outside the selector (e.g. a publisher on an
        input topic that is not the suite's).
    """
    document.update(completeness.to_dict())
    missing = [*completeness.problems, *problems]
    document["missing"] = missing
    status = "error" if error is not None else ("partial" if missing else "complete")
    document["status"] = status
    return status


@dataclass(frozen=True)
class PivotResult:
    """One calibration result.

    Attributes
    ----------
    document : dict
        The result file's content (doc/reference.md "Files"): unit-suffixed keys, plain Python values; ``status`` is
        one of
        `STATUSES` and ``missing`` lists what the data lack.
    fit : PivotFit or None
        The fit, None when it failed.
    error : str or None
        Why the fit failed, None when it succeeded.
    """

    document: dict[str, Any]
    fit: PivotFit | None
    error: str | None

    @property
    def status(self) -> str:
        """One of `STATUSES`."""
        return str(self.document["status"])


def pivot_result(selector: PivotSampleSelector, dropped: Mapping[str, int],
                 problems: Sequence[str] = ()) -> PivotResult:
    """Fit the selector's samples and build the result document, marked complete, partial or error (also when
    the fit gives a d_G no machine of the design can have: `pivot_fit_problem`).

    Parameters
    ----------
    selector : PivotSampleSelector
    dropped : mapping of str to int
        Input messages dropped, by topic.
    problems : sequence of str
        Further reasons the data are not whole (`mark_status`).
    """
    completeness = selector.completeness()
    params, samples = selector.params, selector.samples.without_dwells(completeness.short_dwells)
    document: dict[str, Any] = {
        "configuration": params.configuration,
        "design_pivot_distance_m": params.design_pivot_distance,
        "design_pivot_offset_m": params.design_pivot_offset,
        "settling_time_s": params.settling_time,
        "n_dwells": len(set(samples.dwell_index.tolist())),
        "samples_without_encoder_data": selector.samples_without_encoder_data,
        "dropped_messages": dict(dropped),
    }
    try:
        fit = fit_samples(params, samples)
    except CalibrationError as exc:
        document["error"] = str(exc)
        mark_status(document, completeness, str(exc), problems)
        return PivotResult(document, None, str(exc))
    document.update(fit.to_dict())
    # A d_G no machine of the design can have is an error whatever the data's completeness: its numbers stay in
    # the document for a person to see, but no fit is handed on (no d_G published, no p1 for a sweep).
    implausible = pivot_fit_problem(fit, params)
    if implausible is not None:
        document["error"] = implausible
        mark_status(document, completeness, implausible, problems)
        return PivotResult(document, None, implausible)
    mark_status(document, completeness, None, problems)
    return PivotResult(document, fit, None)
