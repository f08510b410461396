"""The calibration run: one driver of the pivot-distance (Section 5.1) and angular (Section 5.2) calibrations.

Paper: "Compliant joints with remote centre of compliance for the improvement of the motion accuracy of a gantry
stage", Section 5.1 (Eq. 16-17: φ = p1·x_rel + p0, d_G = 1/p1) and Section 5.2 (the angular correction table from
the ISO 230-2 yaw of a Y sweep).

A `CalibrationRun` takes what the calibration receives, without messages: the trajectory generator's phase events
(their key/value fields), the Y drives' encoder readings and the laser's yaw readings, each with an integer-ns stamp
and, optionally, the receiver's clock when it arrived. It feeds the sample selection
(`~flexgantry_ros.core.calibration.pivot.PivotSampleSelector`) and, when the phase events announce a sweep, a
`~flexgantry_ros.core.calibration.angular.SweepSession` beside it, and decides:

- `process`: every sample that can be decided now; once the first sweep pass is decided, the correction table
  (`TableDecision`); once the experiment is over, its result (`CalibrationResult`: status complete, partial or
  error, with what is missing; the d_G a controller may take, only from a complete result);
- `fit`: the result now, from the samples so far; `result_now`: what the node's ``~/fit`` gives (`fit`, or with
  dwells from positions `conclude`); `reset`: forget the experiment;
- `end_of_input`: decide what is left once no stream can deliver any more (the end of a bag or of a simulation).

With ``dwells.source: positions`` the phase events are not read: a
`~flexgantry_ros.core.calibration.dwell_detection.DwellDetector` makes them from the Y encoder positions the run
receives, and they take the same path (their decisions come later: a dwell once its end is seen; the experiment's
``done`` at `end_of_input` or `conclude`, before which `fit` gives the result of the dwells decided so far). Data
that end before the experiment does (the drives moving, a sweep pass not whole, fewer than ``dwells.expected``
dwells) give a partial result that says so. After a sweep whose table was decided, the experiment after `reset`
continues its pass numbering: it is the pass measured with that table, and no table is built from it.

p1 for the table is chosen when a sweep starts: the ``p1`` parameter when > 0, else the Section 5.1 result file
``pivot_result_file``, else the run's own last Section 5.1 fit; a result file or fit is taken only when complete,
or partial with ``allow_partial_pivot_result`` (the Section 5.2 result is then partial and says why). With
``write_files``, results and tables are written to ``output_dir`` (new files, never over old ones) before they are
handed out, so whoever reacts to a published result finds its file complete.

The calibration node (`flexgantry_ros.nodes.calibration`) feeds one from its subscriptions, the bag calibration
(`flexgantry_ros.core.io.bag_calibration`) from a bag's messages, the ROS-free simulations
(`flexgantry_ros.core.simulation`) from what the emulated drives and laser published: the same data give the same
result, to the last digit, in all three.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexgantry_ros.core.calibration.angular import (
    PivotReference,
    SweepPass,
    SweepSession,
    pivot_reference,
    read_pivot_result,
)
from flexgantry_ros.core.calibration.dwell_detection import DwellDetector
from flexgantry_ros.core.calibration.exports import Provenance, directed_tables, export_table
from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot import (
    Completeness,
    PivotSamples,
    PivotSampleSelector,
    pivot_result,
)
from flexgantry_ros.core.calibration.pivot_fit import PivotFit
from flexgantry_ros.core.calibration.plausibility import pivot_distance_problem
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.files import ResultFileError, write_new_yaml
from flexgantry_ros.core.interfaces import ENCODER_TOPICS, GANTRY_JOINTS
from flexgantry_ros.core.machine.correction import Correction, DirectionalCorrection, write_correction_files
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import seconds_to_ns

#: The two calibrations, and their results' ``experiment``: the Section 5.1 pivot distance of a step experiment,
#: the Section 5.2 angular correction of a Y sweep.
PIVOT_EXPERIMENT = "pivot_distance"
ANGULAR_EXPERIMENT = "angular_correction"

_SUCCESS = {PIVOT_EXPERIMENT: "pivot distance identified", ANGULAR_EXPERIMENT: "angular correction evaluated"}


def result_stem(experiment: str, configuration: str) -> str:
    """Stem of a result file's name: ``<experiment>_<configuration or 'run'>``."""
    return f"{experiment}_{configuration or 'run'}"


def correction_table_stem(configuration: str, table: Correction | None = None) -> str:
    """Stem of the correction table's file names: ``correction_table_<configuration or 'run'>``, with
    ``_directional`` after it for a direction-dependent correction."""
    suffix = "_directional" if isinstance(table, DirectionalCorrection) else ""
    return f"correction_table_{configuration or 'run'}{suffix}"


@dataclass(frozen=True)
class CalibrationResult:
    """The result of one experiment.

    Attributes
    ----------
    experiment : str
        `PIVOT_EXPERIMENT` or `ANGULAR_EXPERIMENT`.
    document : dict
        The result file's content (plain values, unit-suffixed keys); ``status`` is complete, partial or error,
        ``missing`` lists what the data lack. Once filed, ``result_file`` names the file (or is empty, with
        ``result_file_error``, when it could not be written: the status is then error).
    error : str or None
        Why there is no result (no fit, no table, no file), None when there is one.
    fit : PivotFit or None
        The Section 5.1 fit.
    passes : tuple of SweepPass
        The Section 5.2 passes evaluated, by pass index.
    table : CorrectionTable or DirectionalCorrection or None
        The Section 5.2 correction (positions and corrections in m; one table per direction with
        ``correction_mode: directional``).
    path : Path or None
        The result file, once written.
    """

    experiment: str
    document: dict[str, Any]
    error: str | None
    fit: PivotFit | None = None
    passes: tuple[SweepPass, ...] = ()
    table: Correction | None = None
    path: Path | None = None

    @property
    def status(self) -> str:
        """complete, partial or error (`flexgantry_ros.core.calibration.pivot.STATUSES`)."""
        return str(self.document["status"])

    @property
    def pivot_distance(self) -> float | None:
        """The d_G to publish where a controller may take it, m: only from a complete Section 5.1 result."""
        if self.experiment != PIVOT_EXPERIMENT or self.status != "complete":
            return None
        return float(self.document["pivot_distance_m"])

    @property
    def stem(self) -> str:
        """Stem of the result file's name."""
        return result_stem(self.experiment, str(self.document["configuration"]))

    @property
    def summary(self) -> str:
        """One line: the error, what is missing from partial data, or what was found."""
        if self.error is not None:
            return self.error
        if self.status == "partial":
            return f"{_SUCCESS[self.experiment]} from partial data: {'; '.join(self.document['missing'])}"
        return _SUCCESS[self.experiment]

    @property
    def _where(self) -> str:
        return "no file" if self.path is None else str(self.path)

    @property
    def reply(self) -> str:
        """The answer to a request for the result (the node's ``~/fit``)."""
        if self.error is not None:
            return f"calibration failed: {self.error}"
        message = (f"PARTIAL: {self.summary}; result in {self._where}" if self.status == "partial"
                   else f"{self.summary}; result in {self._where}")
        if self.experiment == PIVOT_EXPERIMENT:
            return f"d_G = {self.document['pivot_distance_m']!r} m; {message}"
        return message

    @property
    def log(self) -> tuple[tuple[str, str], ...]:
        """What the user is told of the result: (severity ``info``, ``warning`` or ``error``, text) lines."""
        lines: list[tuple[str, str]] = []
        if self.error is not None:
            lines.append(("error", f"calibration failed: {self.error} (written to {self._where})"))
        elif self.status == "partial":
            lines.append(("warning", f"{self.summary} (written to {self._where})"))
        if self.error is None and self.experiment == PIVOT_EXPERIMENT:
            lines.append(("info", f"identified d_G = {self.document['pivot_distance_m'] * 1e3:.3f} mm from "
                                  f"{self.document['n_samples']} samples (written to {self._where})"))
        return tuple(lines)


@dataclass(frozen=True)
class TableDecision:
    """The correction table of a sweep's first pass, once that pass is decided (or why there is none).

    Attributes
    ----------
    table : CorrectionTable or DirectionalCorrection or None
        The correction (``correction_mode``); None when it could not be built (`error` says why).
    error : str or None
    p1_source : str
        Where the p1 the table was computed with came from.
    files : tuple of Path
        The CSV and YAML files written, then the controller exports of ``export_formats`` (empty without
        ``write_files``, or when they could not be written).
    files_error : str or None
        Why the files could not be written.
    """

    table: Correction | None
    error: str | None
    p1_source: str
    files: tuple[Path, ...] = ()
    files_error: str | None = None

    @property
    def message(self) -> str:
        """One line saying what was built from what, and where it was written."""
        if self.table is None:
            return f"no correction table: {self.error}"
        written = (f"files not written: {self.files_error}" if self.files_error is not None
                   else ", ".join(str(p) for p in self.files) or "no files written")
        kind = ("direction-dependent correction (a table per approach direction)"
                if isinstance(self.table, DirectionalCorrection) else "correction table")
        return (f"{kind} of {self.table.count} positions from p1 = {self.table.p1:.6g} rad/m "
                f"({self.p1_source}): {written}")


@dataclass(frozen=True)
class PhaseNews:
    """What a phase event changed.

    Attributes
    ----------
    restarted : bool
        The event opened a new experiment: the earlier one's samples were discarded.
    p1_problem : str or None
        The event started a sweep and the p1 it should take cannot be used (an unreadable result file).
    """

    restarted: bool
    p1_problem: str | None = None


@dataclass(frozen=True)
class Progress:
    """What `CalibrationRun.process` decided.

    Attributes
    ----------
    blocked_ns : int or None
        Stamp of the first yaw sample that waits for data (ns), None when every sample received is decided: the
        calibration's outputs are complete up to just before it. Always None with dwells from positions (samples
        wait for the drives to move on, which only later data show).
    encoder_gap_warning : str or None
        Set when more laser samples than before had no encoder samples around them.
    table : TableDecision or None
        The correction table, when this call decided the sweep's first pass.
    result : CalibrationResult or None
        The experiment's result, when this call found the experiment over.
    """

    blocked_ns: int | None = None
    encoder_gap_warning: str | None = None
    table: TableDecision | None = None
    result: CalibrationResult | None = None


def _none() -> Mapping[str, Any]:
    return {}


class CalibrationRun:
    """The calibration of the experiments one receiver sees (see module docstring).

    Parameters
    ----------
    params : CalibrationParams
    write_files : bool
        Write every result and correction table to new files in ``params.output_dir``.
    dropped : callable, optional
        The receiver's count of input messages it dropped, by topic (its own conversion and refusals), copied into
        the results; none by default.
    publishers : callable, optional
        The nodes publishing on each input topic now (``{topic: node names}``), looked at by `note_publishers` and
        before every result: a topic that more than one node has published on makes the result partial (data of
        another source may be mixed in). None by default.

    Streams are named ``phase``, ``yaw`` and the Y axes (``y1``, ``y2``); each is fed in stamp order, the streams
    interleaved in any order. A stream has delivered once a sample of it reached the run (used or refused).
    """

    def __init__(self, params: CalibrationParams, *, write_files: bool = False,
                 dropped: Callable[[], Mapping[str, int]] = _none,
                 publishers: Callable[[], Mapping[str, Iterable[str]]] = _none) -> None:
        self.params = params
        self._write_files = write_files
        self._dropped = dropped
        self._publishers = publishers
        self._selector = PivotSampleSelector(params, GANTRY_JOINTS)
        self._own_pivot: dict[str, Any] | None = None
        """The document of the run's last Section 5.1 result with a fit (a later sweep's p1, if complete)."""
        self._delivered: set[str] = set()
        self._sources: dict[str, set[str]] = {}
        self._detector = (None if params.dwell_source != "positions" else DwellDetector(
            params.dwell_profile, params.dwell_min_time, params.dwell_position_tolerance,
            params.dwell_level_tolerance, seconds_to_ns(params.max_encoder_gap), params.dwell_sweep_runs,
            params.dwell_expected))
        self._session: SweepSession | None = None
        self._next_pass = 0
        """The pass the next experiment detected from positions begins with (> 0: a sweep's corrected pass)."""
        self.reset()

    @property
    def reads_phases(self) -> bool:
        """Whether the run takes the trajectory generator's phase events (not with dwells from positions, which it
        detects itself): whoever feeds it need not subscribe to them or read them."""
        return self._detector is None

    def reset(self) -> str:
        """Forget the experiment (phases, kept samples, counts); measurements not yet decided and the own Section
        5.1 fit (a later sweep's p1) are kept; with dwells from positions, the next detected event opens a new
        experiment, which continues a sweep whose table was decided (its passes numbered on: the pass measured with
        the table, from which none is built). Returns what was done, in one line."""
        self._selector.reset()
        message = "samples discarded"
        if self._detector is not None:
            session = self._session
            if session is not None and session.measured:
                # Only an experiment that measured sweep dwells says which pass comes next (a second reset, or a
                # result asked for before the machine moved, keeps the number).
                self._next_pass = session.last_pass + 1 if session.table is not None else 0
            next_pass = self._next_pass
            self._detector.restart(next_pass)
            if next_pass:
                message += (f"; the next experiment is pass {next_pass} of the sweep, measured with its correction "
                            "table (no table is built from it; restart the calibration to measure a first pass "
                            "anew)")
        self._forget()
        return message

    def _forget(self) -> None:
        self._session = None
        self._finished = False
        self._missing_warned = 0

    # -- state -------------------------------------------------------------------------------------------------
    @property
    def selector(self) -> PivotSampleSelector:
        """The sample selection (to read: its kept samples, its account of the data)."""
        return self._selector

    @property
    def experiment(self) -> str:
        """The calibration the current experiment gets: `ANGULAR_EXPERIMENT` once it announced a sweep."""
        return PIVOT_EXPERIMENT if self._session is None else ANGULAR_EXPERIMENT

    @property
    def finished(self) -> bool:
        """The current experiment is over and its result given; nothing more is decided until the next starts."""
        return self._finished

    @property
    def done(self) -> bool:
        """The experiment's ``done`` (or ``stopped``) event has arrived."""
        return self._selector.done is not None

    @property
    def samples(self) -> PivotSamples:
        """The samples of whole dwells, the ones a Section 5.1 fit uses."""
        return self._selector.samples.without_dwells(self.completeness().short_dwells)

    def completeness(self) -> Completeness:
        """What the phase events promised and what the selection holds."""
        return self._selector.completeness()

    # -- inputs ------------------------------------------------------------------------------------------------
    def add_phase_fields(self, fields: Mapping[str, str], received_ns: int | None = None) -> PhaseNews:
        """Take one phase event given as its key/value strings (`PhaseEvent.to_fields`).

        With dwells from positions (``dwells.source``) phase events are not used: ignored.

        Raises
        ------
        SampleRejected
            As `PivotSampleSelector.add_phase_fields`.
        """
        if self._detector is not None:
            return PhaseNews(False)
        return self._add_event(fields, received_ns)

    def _add_event(self, fields: Mapping[str, str], received_ns: int | None) -> PhaseNews:
        self._delivered.add("phase")
        restarted = self._selector.add_phase_fields(fields, received_ns)
        if restarted:
            self._forget()
        event = PhaseEvent.from_fields(fields)
        problem = None
        if event.profile == "sweep":
            if self._session is None:
                self._session, problem = self._new_session()
            self._session.add_event(event)
        return PhaseNews(restarted, problem)

    def add_yaw(self, stamp_ns: int, yaw: float, received_ns: int | None = None) -> None:
        """Take a laser reading (rad); raises `SampleRejected` as `PivotSampleSelector.add_yaw`."""
        self._delivered.add("yaw")
        self._selector.add_yaw(stamp_ns, yaw, received_ns)

    def add_joint_state(self, axis: str, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                        velocity: Sequence[float], effort: Sequence[float], received_ns: int | None = None) -> None:
        """Take an encoder JointState's fields of Y drive ``axis`` (m, m/s, N); raises `SampleRejected` as
        `PivotSampleSelector.add_joint_state`."""
        self._delivered.add(axis)
        self._selector.add_joint_state(axis, stamp_ns, names, position, velocity, effort, received_ns)
        if self._detector is not None and axis in names:
            self._detector.add(axis, stamp_ns, position[list(names).index(axis)])

    def add_encoder(self, axis: str, stamp_ns: int, position: float, received_ns: int | None = None) -> None:
        """Take an encoder position (m) of Y drive ``axis``; raises `SampleRejected` as
        `PivotSampleSelector.add_encoder`."""
        self._delivered.add(axis)
        self._selector.add_encoder(axis, stamp_ns, position, received_ns)
        if self._detector is not None:
            self._detector.add(axis, stamp_ns, position)

    def note_publishers(self) -> None:
        """Remember the nodes publishing on the input topics now (the ``publishers`` callable); the sources are
        remembered over the run's life, since a source may come and go."""
        for topic, nodes in self._publishers().items():
            self._sources.setdefault(topic, set()).update(nodes)

    def source_problems(self) -> list[str]:
        """Input topics that more than one node has published on (as seen by `note_publishers` so far)."""
        return [f"{len(nodes)} nodes published on {topic} ({', '.join(sorted(nodes))}): data of another source "
                "may be mixed in" for topic, nodes in sorted(self._sources.items()) if len(nodes) > 1]

    # -- deciding ----------------------------------------------------------------------------------------------
    def process(self, *, phases: bool, encoders: bool, yaw: bool) -> Progress:
        """Decide what can be decided now.

        Parameters
        ----------
        phases, encoders, yaw : bool
            A publisher of the stream (of either Y drive's encoder) is there now. A stream that has delivered
            counts as live even without one: its source may be stopped for a while (a frozen process drops out of
            discovery after its lease and comes back), so its data are waited for, never decided as missing; the
            phase events stop being waited for once the experiment's ``done`` event is in.
        """
        if self._finished:
            return Progress()
        # Detected phases are decided from the encoder data: they can come until the end of the input.
        live_phases = (phases or ("phase" in self._delivered and self._selector.done is None)
                       or self._detector is not None)
        live_encoders = encoders or not self._delivered.isdisjoint(ENCODER_TOPICS)
        return self._decide(live_phases, live_encoders, yaw or "yaw" in self._delivered)

    def end_of_input(self) -> Progress:
        """Decide everything received, no stream being able to deliver any more (the end of a bag or a
        simulation); the result comes when the experiment's ``done`` event is in (else `finish` gives it)."""
        if self._finished:
            return Progress()
        if self._detector is not None:
            self._detector.flush()
        return self._decide(False, False, False)

    def conclude(self) -> Progress:
        """End the experiment now: with dwells from positions the data cannot show the end, so whoever runs the
        experiment says it is over (the node's ``~/fit``). Everything received is decided as by `end_of_input`
        (the standstill going on, which the data end in, is no dwell; data that show the experiment was not over
        give a partial result); later samples wait for `reset`.

        Returns
        -------
        Progress
            Its ``result`` always set; its ``table`` when this decided a sweep's first pass (the last dwell of a
            pass after which the machine stands still, waiting for the table, is decided only here).
        """
        if self._finished:
            return Progress(result=self.fit())
        progress = self.end_of_input()
        return progress if progress.result is not None else dataclasses.replace(progress, result=self.finish())

    def result_now(self) -> Progress:
        """The result asked for now (the node's ``~/fit``): with phase events the result from the samples so far,
        the experiment going on (`fit`); with dwells from positions the experiment ends (`conclude`: the data cannot
        show its end). Its ``result`` always set, its ``table`` when this decided a sweep's first pass."""
        return Progress(result=self.fit()) if self._detector is None else self.conclude()

    def _decide(self, phases_live: bool, encoders_live: bool, yaw_live: bool) -> Progress:
        if self._detector is not None:
            for event in self._detector.events():
                self._add_event(event.to_fields(), None)
        blocked = self._selector.process(phases_live=phases_live, encoders_live=encoders_live)
        if self._detector is not None:
            # Detected dwells wait for the machine to move on, not for data in flight: a sim clock held back for
            # them would never bring the data that decide them.
            blocked = None
        warning = None
        missing = self._selector.samples_without_encoder_data
        if missing > self._missing_warned:
            self._missing_warned = missing
            warning = (f"laser samples in a dwell without encoder samples of both Y drives within "
                       f"{self.params.max_encoder_gap} s around them are not used ({missing} so far)")
        complete = self._selector.complete(yaw_live=yaw_live)
        table = None
        if self._session is not None and self._session.update(self._selector, complete, self._unfinished()):
            table = self._table_decision(self._session)
        return Progress(blocked, warning, table, self.finish() if complete else None)

    def finish(self) -> CalibrationResult:
        """The current experiment's result from the samples so far; the experiment is over."""
        self._finished = True
        return self.fit()

    def fit(self) -> CalibrationResult:
        """The result from the samples so far (filed with ``write_files``); the experiment goes on."""
        self.note_publishers()
        problems = self.source_problems() + self._detection_problems()
        dropped = dict(self._dropped())
        if self._session is not None:
            document, error = self._session.finish(self._selector, problems, over=self._finished,
                                                   unfinished=self._unfinished())
            result = CalibrationResult(ANGULAR_EXPERIMENT, {**document, "dropped_messages": dropped}, error,
                                       passes=tuple(self._session.evaluated.values()), table=self._session.table)
        else:
            pivot = pivot_result(self._selector, dropped, problems)
            if pivot.fit is not None:
                self._own_pivot = pivot.document
            result = CalibrationResult(PIVOT_EXPERIMENT, pivot.document, pivot.error, fit=pivot.fit)
        result = self._with_detection(result)
        return self._filed(result) if self._write_files else result

    def _unfinished(self) -> list[str]:
        """Why the data show the experiment was not over where they end, putting the pass they end in in doubt: no
        done event, or (dwells from positions) the detector's account of the end (`DwellDetector.pass_cut`)."""
        if self._detector is not None:
            return list(self._detector.pass_cut)
        return [] if self._selector.done is not None else ["the experiment has not finished (no done event)"]

    # -- dwells from positions -----------------------------------------------------------------------------------
    def _detection_problems(self) -> list[str]:
        """Why dwells detected from positions are not whole (none from phases): standstills at a gap not used, data
        that end before the experiment does."""
        if self._detector is None:
            return []
        excluded = self._detector.excluded
        where = ", ".join(f"{e.start_ns / 1e9:.3f} to {e.end_ns / 1e9:.3f} s" for e in excluded[:6])
        gaps = [f"{len(excluded)} standstills of the Y drives bordered on a gap in the encoder data (more than "
                f"max_encoder_gap = {self.params.max_encoder_gap} s between samples) and were not used as dwells "
                f"({where}{', …' if len(excluded) > 6 else ''})"] if excluded else []
        return gaps + self._detector.incomplete

    def _with_detection(self, result: CalibrationResult) -> CalibrationResult:
        """A result from detected dwells says so; without any dwell it is an error that says what was looked for."""
        detector = self._detector
        if detector is None:
            return result
        p = self.params
        document = {**result.document, "dwell_source": p.dwell_source, "dwells_detected": detector.dwells}
        if detector.dwells:
            return dataclasses.replace(result, document=document)
        error = (f"no dwell found in the Y drives' encoder positions: no standstill of both drives within "
                 f"dwells.position_tolerance = {p.dwell_position_tolerance} m for at least dwells.min_time = "
                 f"{p.dwell_min_time} s between two motions (the standstills the data begin with and end in are "
                 "none)" + (f"; {len(detector.excluded)} more bordered on a gap in the encoder data"
                            if detector.excluded else ""))
        return dataclasses.replace(result, document={**document, "error": error, "status": "error"}, error=error)

    # -- p1, files ---------------------------------------------------------------------------------------------
    def _new_session(self) -> tuple[SweepSession, str | None]:
        """A sweep session with p1 as the calibration chooses it (module docstring); and why the given result file
        could not be used, if it could not (the session then has no p1 and says so)."""
        p = self.params
        problem = None
        reference: PivotReference | None = None
        source = "none"
        try:
            if p.p1 > 0.0:
                reference = PivotReference(p.p1, "parameter p1")
            elif p.pivot_result_file:
                source = f"file {p.pivot_result_file}"
                reference = read_pivot_result(p.pivot_result_file, p.allow_partial_pivot_result)
            elif self._own_pivot is not None:
                source = "this node's Section 5.1 fit"
                reference = pivot_reference(self._own_pivot, source, p.allow_partial_pivot_result)
        except CalibrationError as exc:
            source = f"{source} (unusable: {exc})"
            if p.pivot_result_file:
                problem = f"parameter 'pivot_result_file': {exc}"
        if reference is not None:
            # A p1 no machine of the design can have (1/p1 far from its d_G) would give a table of that scale.
            implausible = pivot_distance_problem(1.0 / reference.p1, p, f"d_G = 1/p1 of p1 = {reference.p1!r} rad/m")
            if implausible is not None:
                source, reference = f"{reference.source} (unusable: {implausible})", None
        session = SweepSession(None if reference is None else reference.p1,
                               source if reference is None else reference.source, p.configuration, p.min_runs,
                               p.correction_mode == "directional",
                               () if reference is None else reference.problems)
        return session, problem

    def _table_decision(self, session: SweepSession) -> TableDecision:
        decision = TableDecision(session.table, session.error, session.p1_source)
        if session.table is None or not self._write_files:
            return decision
        stem = correction_table_stem(self.params.configuration, session.table)
        try:
            files: tuple[Path, ...] = write_correction_files(self.params.output_dir, stem, session.table)
        except ResultFileError as exc:
            # The table is still handed out (to the trajectory generator); the decision says where it is not.
            return dataclasses.replace(decision, files_error=str(exc))
        provenance = Provenance(self.params.configuration, str(files[0]))
        try:
            for fmt in self.params.exports:
                files += export_table(self.params.output_dir, stem, fmt, directed_tables(session.table),
                                      provenance=provenance).paths
        except (ConfigurationError, ResultFileError) as exc:
            # The CSV and YAML files stand; an export the controller would not take is said, not half written.
            return dataclasses.replace(decision, files=files, files_error=str(exc))
        return dataclasses.replace(decision, files=files)

    def _filed(self, result: CalibrationResult) -> CalibrationResult:
        try:
            path = write_new_yaml(self.params.output_dir, result.stem, result.document)
        except ResultFileError as exc:
            # A result that could not be filed is an error, so that its status, its level, the d_G topic and the
            # main job's exit code agree; it is still handed out, saying where it could not be written.
            error = (f"{result.error}; result file not written: {exc}" if result.error
                     else f"result file not written: {exc}")
            document = {**result.document, "status": "error", "result_file": "", "result_file_error": str(exc)}
            return dataclasses.replace(result, document=document, error=error)
        return dataclasses.replace(result, document={**result.document, "result_file": str(path)}, path=path)
