"""The Section 5.2 angular calibration: ISO 230-2 statistics of the yaw per pass and the correction table.

The calibration run (`flexgantry_ros.core.calibration.run.CalibrationRun`, which the calibration node, the ROS-free
simulation and the offline calibration of a bag drive) uses this with the samples the pivot calibration's selector
keeps (`flexgantry_ros.core.calibration.pivot.PivotSampleSelector`: laser samples in a dwell, at least
``settling_time`` after its start, with encoder readings around them), so a sweep is evaluated from the same
samples wherever it comes from. Each kept sample's dwell names, through its phase event, the pass, the target, the
direction of approach and the run (`flexgantry_ros.core.protocols.schedule.PhaseEvent`).

Per pass: `evaluate_iso230` of the samples (raw laser samples, averaged per dwell). The correction table is
computed from the first pass: the mean bidirectional yaw with the curve's mean removed, converted with the
identified p1 into x_rel and split half and half with opposite signs for y1 and y2
(`flexgantry_ros.core.machine.correction.build_correction_table`). Beyond the paper, `directional_correction`
builds a table per approach direction from the same pass's mean unidirectional deviations; a `SweepSession` with
``directional=True`` (the calibration's ``correction_mode: directional``) builds that one instead.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import yaml
from numpy.typing import ArrayLike

from flexgantry_ros.core.calibration.iso230 import Iso230Result, evaluate_iso230
from flexgantry_ros.core.calibration.pivot import PivotSampleSelector, mark_status
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.files import MAX_RESULT_FILE_BYTES, load_yaml_bounded
from flexgantry_ros.core.machine.correction import (
    Correction,
    CorrectionTable,
    DirectionalCorrection,
    build_correction_table,
    build_directional_correction,
)
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN
from flexgantry_ros.core.protocols.schedule import PhaseEvent


@dataclass(frozen=True)
class SweepPass:
    """The evaluation of one pass of a sweep.

    Attributes
    ----------
    pass_index : int
    statistics : Iso230Result
        ISO 230-2 parameters of the yaw, rad.
    n_samples : int
        Laser samples evaluated.
    """

    pass_index: int
    statistics: Iso230Result
    n_samples: int


class SweepCalibration:
    """Collects a sweep's phases and kept samples; evaluates passes and builds the correction table.

    Parameters
    ----------
    min_runs : int
        Fewest runs per target and direction (ISO 230-2 asks for 5, the paper measured 3), >= 2.
    """

    def __init__(self, min_runs: int = 2) -> None:
        self.min_runs = min_runs
        self._dwells: dict[int, PhaseEvent] = {}
        self._stamps: list[int] = []
        self._phi: list[float] = []
        self._dwell_index: list[int] = []

    def add_events(self, events: Iterable[PhaseEvent]) -> None:
        """Learn the sweep dwells among ``events`` (others are ignored)."""
        for event in events:
            if event.kind == "dwell" and event.profile == "sweep" and event.target_index >= 0:
                self._dwells[event.dwell_index] = event

    def cut(self, at_ns: int) -> int:
        """Forget the dwells starting at or after ``at_ns`` (ns) and the samples from then on, as the selector
        forgets them at a stop (`PivotSampleSelector`): they never happened. Returns the samples kept."""
        self._dwells = {k: e for k, e in self._dwells.items() if e.start_ns < at_ns}
        keep = int(np.searchsorted(np.asarray(self._stamps, dtype=np.int64), at_ns))
        del self._stamps[keep:], self._phi[keep:], self._dwell_index[keep:]
        return keep

    def add_samples(self, stamps_ns: ArrayLike, phi: ArrayLike, dwell_index: ArrayLike) -> None:
        """Add kept laser samples: stamps (ns), yaw (rad) and their dwells, each shape (n,)."""
        self._stamps += np.asarray(stamps_ns, dtype=np.int64).tolist()
        self._phi += np.asarray(phi, dtype=float).tolist()
        self._dwell_index += np.asarray(dwell_index, dtype=np.int64).tolist()

    @property
    def passes(self) -> list[int]:
        """Passes with sweep dwells, ascending."""
        return sorted({event.pass_index for event in self._dwells.values()})

    def targets(self, pass_index: int) -> np.ndarray:
        """Target positions x_lin of a pass, m, by target index."""
        found: dict[int, float] = {}
        for event in self._dwells.values():
            if event.pass_index == pass_index:
                found[event.target_index] = event.x_lin_target
        if not found:
            raise CalibrationError(f"pass {pass_index} has no sweep dwells")
        missing = sorted(set(range(max(found) + 1)) - set(found))
        if missing:
            raise CalibrationError(f"pass {pass_index}: no dwell announced at target(s) {missing}")
        return np.array([found[i] for i in range(len(found))])

    def evaluate(self, pass_index: int, exclude: Collection[int] = ()) -> SweepPass:
        """ISO 230-2 statistics of pass ``pass_index``, without the dwells ``exclude`` (dwell indices).

        Raises
        ------
        IncompleteSweepError
            Some target lacks a direction or runs (the message lists which).
        CalibrationError
            The pass has no dwells.
        """
        positions = self.targets(pass_index)
        events = [self._dwells.get(d) for d in self._dwell_index]
        keep = [e is not None and e.pass_index == pass_index and d not in exclude
                for e, d in zip(events, self._dwell_index, strict=True)]
        dwells = [e for e, k in zip(events, keep, strict=True) if k and e is not None]
        statistics = evaluate_iso230(
            positions,
            np.array([e.target_index for e in dwells], dtype=np.int64),
            np.array([e.direction for e in dwells], dtype=np.int64),
            np.array([e.repetition for e in dwells], dtype=np.int64),
            np.array(self._phi, dtype=float)[np.array(keep, dtype=bool)],
            self.min_runs,
        )
        return SweepPass(pass_index, statistics, len(dwells))


def correction_table(result: SweepPass, p1: float, travel_min: float = TRAVEL_MIN,
                     travel_max: float = TRAVEL_MAX) -> CorrectionTable:
    """The correction table of a measured pass with the identified slope ``p1`` (rad/m)."""
    return build_correction_table(result.statistics.positions, result.statistics.mean, p1, travel_min, travel_max)


def directional_correction(result: SweepPass, p1: float, travel_min: float = TRAVEL_MIN,
                           travel_max: float = TRAVEL_MAX) -> DirectionalCorrection:
    """The direction-dependent correction of a measured pass (beyond the paper): a table per approach direction from
    ISO 230-2's mean unidirectional deviations (`build_directional_correction`), p1 in rad/m."""
    stats = result.statistics
    return build_directional_correction(stats.positions, stats.mean_up, stats.mean_down, p1, travel_min, travel_max)


@dataclass(frozen=True)
class PivotReference:
    """The p1 a Section 5.2 table is computed with, taken from a Section 5.1 result (`pivot_reference`).

    Attributes
    ----------
    p1 : float
        rad/m, finite and > 0.
    source : str
        Where it came from (a file, this calibration's own fit).
    problems : tuple of str
        Why the Section 5.1 result is not whole, when a partial one was allowed (its ``missing``): a Section 5.2
        result built on it is partial and says so. Empty for a complete result.
    """

    p1: float
    source: str
    problems: tuple[str, ...] = ()


#: How a user allows a partial Section 5.1 result to be built on, named in the refusal.
ALLOW_PARTIAL = "parameter allow_partial_pivot_result, option --allow-partial-pivot-result"


def pivot_reference(document: Mapping[str, object], source: str, allow_partial: bool = False) -> PivotReference:
    """The p1 (rad/m) of a Section 5.1 result document (the calibration's YAML file, or its own result), which must
    be complete, or partial when ``allow_partial``.

    Raises
    ------
    CalibrationError
        The document is not a Section 5.1 result, holds no finite positive ``p1_rad_per_m`` (a failed fit), or its
        ``status`` is not complete (partial without ``allow_partial``, error, or none): the message says which.
    """
    if document.get("experiment", "pivot_distance") != "pivot_distance":
        raise CalibrationError(f"{source}: a result of experiment {document.get('experiment')!r}, expected a Section "
                               "5.1 (pivot_distance) result")
    status = document.get("status")
    error = document.get("error")
    if status == "error" or error:
        raise CalibrationError(f"{source}: a Section 5.1 result with status {status!r}: expected a complete one"
                               + (f"; its error: {error}" if error else ""))
    value = document.get("p1_rad_per_m")
    if not isinstance(value, int | float) or isinstance(value, bool) or not np.isfinite(value) or value <= 0:
        raise CalibrationError(f"{source}: no identified p1 (key p1_rad_per_m = {value!r})")
    missing = document.get("missing")
    lacks = tuple(str(m) for m in missing) if isinstance(missing, list) and missing else ("its status says partial",)
    if status == "partial" and allow_partial:
        return PivotReference(float(value), source, tuple(f"p1 from a partial Section 5.1 result ({source}): {m}"
                                                          for m in lacks))
    if status == "partial":
        raise CalibrationError(f"{source}: the Section 5.1 result is partial ({'; '.join(lacks)}): expected a "
                               f"complete one, or allow a partial one by name ({ALLOW_PARTIAL})")
    if status != "complete":
        raise CalibrationError(f"{source}: status {status!r}: expected a Section 5.1 result with status complete")
    return PivotReference(float(value), source)


def sweep_document(configuration: str, passes: list[SweepPass], table: Correction | None, p1_source: str,
                   error: str | None = None) -> dict[str, object]:
    """The Section 5.2 result file's content: the ISO 230-2 statistics of every pass and the table's summary.

    Parameters
    ----------
    configuration : str
    passes : list of SweepPass
        The passes evaluated so far (the first uncorrected, a second with the table).
    table : CorrectionTable or DirectionalCorrection or None
        The correction computed from the first pass.
    p1_source : str
        Where p1 came from (a parameter, a result file, this node's own Section 5.1 fit).
    error : str, optional
        Why the calibration failed.
    """
    document: dict[str, object] = {"configuration": configuration, "experiment": "angular_correction",
                                   "p1_source": p1_source}
    if table is not None:
        tables = table.tables() if isinstance(table, DirectionalCorrection) else (table,)
        document["p1_rad_per_m"] = float(table.p1)
        document["table_direction_mode"] = table.header()["direction_mode"]
        document["table_count"] = table.count
        document["table_start_m"] = tables[0].start
        document["table_step_m"] = tables[0].uniform_spacing
        document["table_max_correction_m"] = max(float(max(abs(t.y1).max(), abs(t.y2).max())) for t in tables)
    for result in passes:
        stats = result.statistics
        document[f"pass_{result.pass_index}"] = {"n_samples": result.n_samples, **stats.to_dict()}
    if len(passes) > 1:
        before, after = passes[0].statistics, passes[-1].statistics
        document["range_M_after_over_before"] = after.range_mean / before.range_mean
        document["reversal_B_after_rad"] = after.axis_reversal
    if error is not None:
        document["error"] = error
    return document


class SweepSession:
    """The Section 5.2 calibration of one experiment, beside the pivot calibration's sample selector.

    The calibration run (`flexgantry_ros.core.calibration.run.CalibrationRun`) feeds it the experiment's phase
    events and, after every `PivotSampleSelector.process`, lets it look at the selector: once the selector has
    decided every sample up to the start of the second pass (a hold event with ``pass_index`` 1), or the experiment
    is complete, the first pass is evaluated and the correction table built (`table`); `finish` evaluates every
    pass. An experiment that begins with a later pass (a sweep's corrected pass measured as an experiment of its
    own, after the one whose table it applies) builds no table: its passes are measured with one.

    Parameters
    ----------
    p1 : float or None
        Identified slope of the Section 5.1 experiment, rad/m; None when unknown (no table can be built: the
        session reports why).
    p1_source : str
        Where p1 came from, for the result.
    p1_problems : sequence of str
        Why the Section 5.1 result p1 came from is not whole (`PivotReference.problems`): the result is partial.
    configuration : str
        Configuration label, for the result.
    min_runs : int
        Fewest runs per target and direction.
    directional : bool
        Build a table per approach direction (`directional_correction`) instead of the paper's one.
    """

    def __init__(self, p1: float | None, p1_source: str, configuration: str = "", min_runs: int = 2,
                 directional: bool = False, p1_problems: Sequence[str] = ()) -> None:
        self.p1 = p1
        self.p1_problems = tuple(p1_problems)
        self.directional = directional
        self.p1_source = p1_source
        self.configuration = configuration
        self._calibration = SweepCalibration(min_runs)
        self._second_pass_ns: int | None = None
        self._first_pass: int | None = None
        self._taken = 0
        self.table: Correction | None = None
        """The correction once the first pass is evaluated (None before, or when it failed)."""
        self.error: str | None = None
        """Why the table could not be built, once that is known."""
        self.evaluated: dict[int, SweepPass] = {}
        """The passes `finish` evaluated, by index."""

    @property
    def first_pass(self) -> int:
        """The pass the experiment's opening event (index 0) belongs to (0 before any event, or without it)."""
        return self._first_pass or 0

    @property
    def measured(self) -> bool:
        """Whether the experiment holds sweep dwells (a pass of its own)."""
        return bool(self._calibration.passes)

    @property
    def last_pass(self) -> int:
        """The last pass with sweep dwells (the first pass before any)."""
        return max(self._calibration.passes, default=self.first_pass)

    def add_event(self, event: PhaseEvent) -> None:
        """Take one phase event of the experiment."""
        if self._first_pass is None:
            # Only an opening event says which pass the experiment begins with; events missing before it are not a
            # later pass (the first pass's table is then still due, and its absence said).
            self._first_pass = event.pass_index if event.index == 0 else 0
        if event.kind == "stopped":
            # Phases announced ahead of the stop (the generator publishes ahead of the drives) never came to be.
            self._taken = self._calibration.cut(event.start_ns)
            if self._second_pass_ns is not None and self._second_pass_ns >= event.start_ns:
                self._second_pass_ns = None
        self._calibration.add_events([event])
        if event.kind == "hold" and event.pass_index == 1 and self._second_pass_ns is None:
            self._second_pass_ns = event.start_ns

    def _take_samples(self, selector: PivotSampleSelector) -> None:
        samples = selector.samples
        if len(samples.stamps_ns) > self._taken:
            new = slice(self._taken, None)
            self._calibration.add_samples(samples.stamps_ns[new], samples.phi[new], samples.dwell_index[new])
            self._taken = len(samples.stamps_ns)

    def update(self, selector: PivotSampleSelector, complete: bool, unfinished: Sequence[str] = ()) -> bool:
        """Build the table when the first pass is decided; True when this call built it (or found it cannot).

        Parameters
        ----------
        selector : PivotSampleSelector
            The selector fed with the experiment's samples.
        complete : bool
            The experiment is over (`PivotSampleSelector.complete`, or the data end).
        unfinished : sequence of str
            Why the data show the experiment was not over where they end (no done event, data cut mid-pass): a
            first pass that ends there may not be whole, and no table is built from it (the error says why).
        """
        if self.table is not None or self.error is not None or self.first_pass > 0:
            return False
        first_pass_done = self._second_pass_ns is not None and selector.processed_ns >= self._second_pass_ns
        if not (first_pass_done or complete):
            return False
        if not first_pass_done and unfinished:
            self.error = f"no correction table: the first pass may not be whole ({'; '.join(unfinished)})"
            return True
        self._take_samples(selector)
        try:
            if self.p1 is None:
                refused = f" ({self.p1_source})" if self.p1_source != "none" else ""
                raise CalibrationError(f"no p1 to convert the yaw into a correction{refused}: give the calibration "
                                       "the p1 parameter or a pivot_result_file, or run the Section 5.1 experiment "
                                       "first")
            first = self._evaluate(0, selector)
            build = directional_correction if self.directional else correction_table
            self.table = build(first, self.p1)
        except (CalibrationError, ConfigurationError) as exc:  # e.g. a pass cut short by a stop: one target
            self.error = str(exc)
        return True

    def _evaluate(self, pass_index: int, selector: PivotSampleSelector) -> SweepPass:
        """`SweepCalibration.evaluate` of a pass without the selector's short dwells; a pass that cannot be
        evaluated after a stop says where and why the testbench stopped (what it lacks is what the stop cut off).

        Raises
        ------
        CalibrationError
            As `SweepCalibration.evaluate`.
        """
        try:
            return self._calibration.evaluate(pass_index, _short(selector))
        except CalibrationError as exc:
            stop = selector.completeness().stop_problem
            if stop is None:
                raise
            raise CalibrationError(f"{exc}; {stop}") from None

    def finish(self, selector: PivotSampleSelector, problems: Sequence[str] = (), *, over: bool = True,
               unfinished: Sequence[str] = ()) -> tuple[dict[str, object], str | None]:
        """Evaluate every pass; the result document and the error, if any.

        The document is marked complete, partial or error (`mark_status`) from the selector's account of the data
        and further ``problems``. When the experiment is ``over`` the table is decided first (`update` with
        complete=True and ``unfinished``); a result asked for while it goes on decides nothing: the table comes
        from the whole first pass.
        """
        self._take_samples(selector)
        if over:
            self.update(selector, complete=True, unfinished=unfinished)
        passes: list[SweepPass] = []
        error = self.error
        for k in self._calibration.passes:
            try:
                passes.append(self._evaluate(k, selector))
            except (CalibrationError, ConfigurationError) as exc:
                error = error or f"pass {k}: {exc}"
        self.evaluated = {p.pass_index: p for p in passes}
        document = sweep_document(self.configuration, passes, self.table, self.p1_source, error)
        mark_status(document, selector.completeness(), error, [*self.p1_problems, *problems])
        return document, error


def _short(selector: PivotSampleSelector) -> set[int]:
    """Dwells with fewer samples than their window implies: left out, as in the pivot fit."""
    return set(selector.completeness().short_dwells)


def read_pivot_result(path: str | os.PathLike[str], allow_partial: bool = False) -> PivotReference:
    """The p1 of a Section 5.1 result file of the calibration (`pivot_reference` of its YAML document).

    Raises
    ------
    CalibrationError
        The file cannot be read, is not a result document, holds no identified p1, or is not complete (partial
        without ``allow_partial``): the message says which.
    """
    source = os.fspath(path)
    try:
        document = load_yaml_bounded(os.path.expanduser(source), MAX_RESULT_FILE_BYTES, "result file")
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{source}: cannot be read as a result file: {' '.join(str(exc).split())}") from None
    if not isinstance(document, dict):
        raise CalibrationError(f"{source}: not a result document")
    return dataclasses.replace(pivot_reference(document, source, allow_partial), source=f"file {source}")
