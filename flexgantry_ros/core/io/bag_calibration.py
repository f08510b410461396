"""Calibrations of a recorded bag: the online calibration's code path, fed from the bag instead of DDS.

`calibrate_bag` reads a bag once and hands every message to each calibration that wants its topic, in the order
they were recorded. A calibration is a `BagCalibration`: it names the topics it reads, takes messages, and gives
its results at the end. Both calibrations of the calibration node are offered (`CALIBRATIONS`, what the offline
command ``python -m flexgantry_ros.cli.calibrate_bag`` runs), each feeding its own
`~flexgantry_ros.core.calibration.run.CalibrationRun`, the object the node feeds from its subscriptions, and
keeping the results of its kind:

- `PivotDistanceFromBag`, the Section 5.1 pivot distance of every step experiment;
- `AngularCorrectionFromBag`, the Section 5.2 ISO 230-2 statistics and correction table of every Y sweep.

So the offline result of a recorded run equals the online one to the last digit. While the bag is being read,
every stream counts as live (the node waits for data the same way while its publishers are up); at the end of the
bag none is. A bag holding experiments of one kind only gives the other calibration no result, and no error.

A bag that cannot be read to its end (recorder killed, file cut short or corrupt) raises `BagError` from the
indexed reader; for MCAP bags `calibrate_bag` then starts over on what `read_messages(..., salvage=True)` can
recover, and says so in each result's warnings. A bag whose recorder stopped writing early (a full disk: the bag
is complete but ends there, `flexgantry_ros.core.io.bags.write_failure`) is calibrated as it is, and each result's
warnings say so too; `BagReport.partial` is true in both cases.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

from flexgantry_ros.core.calibration.params import CalibrationParams, calibration_params
from flexgantry_ros.core.calibration.pivot import SampleRejected
from flexgantry_ros.core.calibration.run import (
    ANGULAR_EXPERIMENT,
    PIVOT_EXPERIMENT,
    CalibrationResult,
    CalibrationRun,
)
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import (
    CORRECTION_TABLE_TOPIC,
    ENCODER_TOPICS,
    PHASE_TOPIC,
    RESULT_TOPIC,
    YAW_TOPIC,
)
from flexgantry_ros.core.io.bags import BagError, BagMessage, bag_topics, read_messages, write_failure
from flexgantry_ros.core.machine.correction import Correction, correction_from_flat
from flexgantry_ros.core.timeseries import NS_PER_S, InvalidStamp, stamp_to_ns


@dataclass(frozen=True)
class BagResult:
    """One result of a calibration run on a bag.

    Attributes
    ----------
    calibration : str
        Name of the calibration (a key of `CALIBRATIONS`).
    stem : str
        Stem of the result file name (as the online node names its files).
    document : dict
        The result document (the online node's result file content).
    error : str or None
        Why the calibration failed, None when it succeeded.
    warnings : list of str
        What the user should know about the data (a damaged bag, an experiment cut short).
    online : dict of str to str, or None
        The result the online calibration published during the recording, when the bag holds it.
    table : CorrectionTable or DirectionalCorrection or None
        The Section 5.2 correction table (positions and corrections in m), when the calibration built one.
    online_table : CorrectionTable or DirectionalCorrection or None
        The table the online calibration published during the recording (p1 unknown: NaN), when the bag holds it.
    """

    calibration: str
    stem: str
    document: dict[str, Any]
    error: str | None
    warnings: list[str] = field(default_factory=list)
    online: dict[str, str] | None = None
    table: Correction | None = None
    online_table: Correction | None = None


class BagCalibration(Protocol):
    """A calibration that can run on a bag: the topics it reads, a message sink, and its results at the end."""

    name: str
    topics: frozenset[str]

    def feed(self, message: BagMessage) -> None:
        """Take one decoded message of one of `topics`."""

    def finish(self) -> list[BagResult]:
        """The results, once the bag is read to its end (or as far as it can be read)."""


_Run = TypeVar("_Run", bound="_RunFromBag")


class _RunFromBag:
    """Feeds one `CalibrationRun` with a bag's messages as the calibration node feeds its own.

    Parameters
    ----------
    params : CalibrationParams
        The calibration node's parameters (from the design params file).

    The node's callbacks, one message at a time: a sample that cannot be used is dropped and counted by topic (over
    the whole bag, as the node counts over its life), and after every message the run decides what it can, every
    stream counting as live; at the end of the bag none is. With ``dwells.source: positions`` the phase events are
    not among the topics read (`CalibrationRun.reads_phases`): the run detects the dwells in the encoder
    positions. Subclasses say which of the run's results (`experiment`) they give and read the online results
    they compare with (`_on_online`).
    """

    name: str
    experiment: str
    """The results of the run this calibration gives (`PIVOT_EXPERIMENT` or `ANGULAR_EXPERIMENT`)."""
    online_topics: frozenset[str]
    """The online calibration's outputs this calibration compares with."""

    def __init__(self, params: CalibrationParams) -> None:
        self.params = params
        self._dropped: collections.Counter[str] = collections.Counter()
        self._run = CalibrationRun(params, dropped=lambda: self._dropped)
        self.inputs = frozenset({YAW_TOPIC, *ENCODER_TOPICS.values(), *([PHASE_TOPIC] if self._run.reads_phases
                                                                        else [])})
        """The topics the run reads (the phase events only if it takes them)."""
        self.topics = self.inputs | self.online_topics
        self._axis = {topic: axis for axis, topic in ENCODER_TOPICS.items()}
        self._seen: set[str] = set()
        self._results: list[BagResult] = []
        self._warnings: list[str] = []

    @classmethod
    def from_sections(cls: type[_Run], sections: Mapping[str, Mapping[str, Any]]) -> _Run:
        """Built from params-file sections (`load_params_files`), reading the calibration node's (and the dwells
        the design file's protocol has: `calibration_params`)."""
        return cls(calibration_params(sections))

    def feed(self, message: BagMessage) -> None:
        topic, msg = message.topic, message.message
        self._seen.add(topic)
        if topic not in self.inputs:
            self._on_online(topic, msg)
            return
        # The recorder's receive time is the clock a stamp may not lead by more than MAX_STAMP_LEAD_NS.
        received = message.t_ns
        try:
            if topic == YAW_TOPIC:
                self._run.add_yaw(stamp_to_ns(msg.header.stamp), float(msg.vector.z), received)
            elif topic in self._axis:
                self._run.add_joint_state(self._axis[topic], stamp_to_ns(msg.header.stamp), list(msg.name),
                                          msg.position, msg.velocity, msg.effort, received)
            else:
                for status in msg.status:
                    try:
                        news = self._run.add_phase_fields({kv.key: kv.value for kv in status.values}, received)
                    except SampleRejected as exc:
                        self._refused(topic, exc)
                        continue
                    if news.p1_problem is not None and self.experiment == ANGULAR_EXPERIMENT:
                        self._warnings.append(news.p1_problem)
        except (SampleRejected, InvalidStamp) as exc:
            self._refused(topic, exc)
        result = self._run.process(phases=True, encoders=True, yaw=True).result
        if result is not None:
            self._close(result, [])

    def _refused(self, topic: str, exc: Exception) -> None:
        self._dropped[topic] += 1
        if self._dropped[topic] == 1:
            self._warnings.append(f"dropped message(s) on {topic}, the first because: {exc}")

    def _on_online(self, topic: str, msg: Any) -> None:
        """Take a message of the online calibration (one of `topics` the run does not read)."""

    def _close(self, result: CalibrationResult, warnings: list[str]) -> None:
        """Keep the result of an experiment that is over if it is this calibration's; ``warnings`` are its."""
        if result.experiment == self.experiment:
            self._results.append(BagResult(self.name, result.stem, result.document, result.error,
                                           [*self._warnings, *warnings], table=result.table))
        self._warnings = []

    def _end(self) -> None:
        """At the end of the bag: close the experiment when its ``done`` event is in, else when `_open_at_end`
        (calibrated from the samples recorded, with a warning)."""
        if self._run.finished:
            return
        result = self._run.end_of_input().result
        if result is not None:
            self._close(result, [])
        elif self._open_at_end():
            self._close(self._run.finish(), [f"the bag ends before the experiment's 'done' event on {PHASE_TOPIC}: "
                                         f"calibrated from the samples of the "
                                         f"{len(set(self._run.selector.samples.dwell_index.tolist()))} dwells "
                                         "recorded"])

    def _open_at_end(self) -> bool:
        """Whether an experiment without its ``done`` event is calibrated at the end of the bag."""
        raise NotImplementedError

    def finish(self) -> list[BagResult]:
        """The results, once the bag is read to its end (or as far as it can be read)."""
        raise NotImplementedError

    def _missing(self) -> list[str]:
        """The run's input topics the bag has had no message on."""
        return sorted(self.inputs - self._seen)


class PivotDistanceFromBag(_RunFromBag):
    """The Section 5.1 pivot-distance calibration of the calibration node, on a bag's messages.

    Parameters
    ----------
    params : CalibrationParams
        The calibration node's parameters (from the design params file).

    One result per step experiment in the bag (the trajectory generator's opening hold starts one), as the node
    publishes one per experiment. An experiment whose ``done`` event is missing from the bag is fitted with the
    samples recorded, with a warning. A Y sweep (Section 5.2, phase events of profile "sweep") is not fitted: its
    x_rel is constant; `AngularCorrectionFromBag` evaluates it.
    """

    name = PIVOT_EXPERIMENT
    experiment = PIVOT_EXPERIMENT
    online_topics = frozenset({RESULT_TOPIC})

    def __init__(self, params: CalibrationParams) -> None:
        super().__init__(params)
        self._online: list[dict[str, str]] = []

    def _on_online(self, topic: str, msg: Any) -> None:
        if msg.status:
            values = {kv.key: kv.value for kv in msg.status[0].values}
            if values.get("experiment") != ANGULAR_EXPERIMENT:
                self._online.append(values)

    def _open_at_end(self) -> bool:
        return not self._missing()

    def finish(self) -> list[BagResult]:
        unfinished = not self._run.finished and not self._run.done and self._missing()
        self._end()
        if unfinished and not self._results:
            raise BagError(f"the bag has no messages on {self._missing()}: the pivot-distance calibration needs "
                           f"{sorted(self.inputs)}")
        # Pair each offline result with the online one of the same experiment, in order.
        return [dataclasses.replace(r, online=self._online[i] if i < len(self._online) else None)
                for i, r in enumerate(self._results)]


class AngularCorrectionFromBag(_RunFromBag):
    """The Section 5.2 angular calibration of the calibration node, on a bag's messages.

    Parameters
    ----------
    params : CalibrationParams
        The calibration node's parameters (from the design params file), its Section 5.2 ones among them.

    As the node: its `CalibrationRun` builds the correction table once a sweep's first pass is decided and
    evaluates every pass at the end. p1 comes from ``params.p1`` (> 0), else ``params.pivot_result_file``, else the
    bag's own last Section 5.1 experiment before the sweep (named as the node names its own fit, "this node's
    Section 5.1 fit"), else the result says how to give it. One result per sweep experiment, with its
    `CorrectionTable`; a step experiment gives none. The online result (``/calibration/result``) and the table
    published with it (``/calibration/correction_table``) of each sweep are paired with the offline result, in
    order.
    """

    name = ANGULAR_EXPERIMENT
    experiment = ANGULAR_EXPERIMENT
    online_topics = frozenset({RESULT_TOPIC, CORRECTION_TABLE_TOPIC})

    def __init__(self, params: CalibrationParams) -> None:
        super().__init__(params)
        self._online: list[tuple[dict[str, str], Correction | None]] = []
        self._online_table: Correction | None = None

    def _on_online(self, topic: str, msg: Any) -> None:
        if topic == CORRECTION_TABLE_TOPIC:
            try:
                self._online_table = correction_from_flat(list(msg.data), msg.layout.dim,
                                                          data_offset=int(msg.layout.data_offset))
            except ConfigurationError as exc:
                self._warnings.append(f"the online table on {topic} cannot be read: {exc}")
                self._online_table = None
        elif msg.status:
            values = {kv.key: kv.value for kv in msg.status[0].values}
            if values.get("experiment") == ANGULAR_EXPERIMENT:
                # The node publishes a sweep's table between its passes, before the sweep's result.
                self._online.append((values, self._online_table))
                self._online_table = None

    def _open_at_end(self) -> bool:
        return self._run.experiment == ANGULAR_EXPERIMENT

    def finish(self) -> list[BagResult]:
        unfinished = not self._run.finished and self._run.experiment != ANGULAR_EXPERIMENT and self._missing()
        self._end()
        if unfinished and not self._results:
            raise BagError(f"the bag has no messages on {self._missing()}: the angular-correction "
                           f"calibration needs {sorted(self.inputs)}")
        # Pair each offline result with the online one of the same sweep, in order.
        return [dataclasses.replace(r, online=self._online[i][0], online_table=self._online[i][1])
                if i < len(self._online) else r for i, r in enumerate(self._results)]


#: The calibrations the offline command offers, by name: each is built from the params-file sections.
CALIBRATIONS: Mapping[str, Callable[[Mapping[str, Mapping[str, Any]]], BagCalibration]] = {
    PivotDistanceFromBag.name: PivotDistanceFromBag.from_sections,
    AngularCorrectionFromBag.name: AngularCorrectionFromBag.from_sections,
}


@dataclass(frozen=True)
class BagReport:
    """What `calibrate_bag` found.

    Attributes
    ----------
    results : list of BagResult
        Every calibration's results, in the order the calibrations were given.
    messages : int
        Messages read from the bag (on the topics the calibrations read).
    salvaged : bool
        The bag could not be read to its end and the results come from what could be recovered.
    write_failure : str or None
        Why the recorder stopped writing the bag early (a full disk), as the bag's metadata says; None for a
        complete recording.
    """

    results: list[BagResult]
    messages: int
    salvaged: bool
    write_failure: str | None = None

    @property
    def partial(self) -> bool:
        """The results come from part of the recording only (salvaged, or a recording that stopped early)."""
        return self.salvaged or self.write_failure is not None


def has_phase_events(path: str | Path) -> bool | None:
    """Whether a closed bag holds messages on the trajectory generator's phase topic (None: its index cannot tell,
    e.g. a bag the recorder did not close)."""
    try:
        return any(t.topic == PHASE_TOPIC and t.message_count > 0 for t in bag_topics(path))
    except BagError:
        return None


def calibrate_bag(path: str | Path, factories: Iterable[Callable[[], BagCalibration]]) -> BagReport:
    """Run calibrations on a bag (see module docstring).

    Parameters
    ----------
    path : str or Path
        The bag directory.
    factories : iterable of callables
        Each builds one fresh calibration (the bag is read a second time, with fresh calibrations, when it has
        to be salvaged).

    Raises
    ------
    BagError
        The bag cannot be read at all, or holds none of the data a calibration needs; the message says why.
    """
    makers = list(factories)
    try:
        return _run(path, [make() for make in makers], salvage=False)
    except BagError as damage:
        if not sorted(Path(path).glob("*.mcap")):
            raise
        try:
            return _run(path, [make() for make in makers], salvage=True, damage=str(damage))
        except BagError as salvaged:
            raise BagError(f"{damage}; what can be salvaged from it is not enough: {salvaged}") from damage


def _run(path: str | Path, calibrations: Sequence[BagCalibration], *, salvage: bool,
         damage: str | None = None) -> BagReport:
    wanted: dict[str, list[BagCalibration]] = collections.defaultdict(list)
    for calibration in calibrations:
        for topic in calibration.topics:
            wanted[topic].append(calibration)
    count = 0
    last_ns: int | None = None
    stopped: str | None = None
    messages = read_messages(path, wanted, salvage=salvage)
    try:
        for message in messages:
            count += 1
            last_ns = message.t_ns
            for calibration in wanted[message.topic]:
                calibration.feed(message)
    except BagError as exc:
        if not salvage:
            raise
        stopped = str(exc)
        if not count:
            raise
    try:
        results = [r for calibration in calibrations for r in calibration.finish()]
    except BagError as exc:  # the data a calibration needs is not in the bag
        raise BagError(f"{path}: {exc}") from exc
    if salvage:
        end = "no message" if last_ns is None else f"{count} messages, the last received at {last_ns / NS_PER_S:.3f} s"
        warning = (f"{damage}: calibrated from what could be salvaged ({end})"
                   + (f"; reading stopped at: {stopped}" if stopped else ""))
        for r in results:
            r.warnings.insert(0, warning)
    stopped_early = write_failure(path)
    if stopped_early is not None:
        for r in results:
            r.warnings.insert(0, f"the recording stopped early, the bag holds only what was written before: "
                                 f"{stopped_early}")
    return BagReport(results, count, salvage, stopped_early)
