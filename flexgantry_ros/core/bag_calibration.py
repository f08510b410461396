"""Calibrations of a recorded bag: the online calibration's code path, fed from the bag instead of DDS.

`calibrate_bag` reads a bag once and hands every message to each calibration that wants its topic, in the order
they were recorded. A calibration is a `BagCalibration`: it names the topics it reads, takes messages, and gives
its results at the end. `PivotDistanceFromBag` is the Section 5.1 pivot-distance calibration: it feeds the same
`~flexgantry_ros.core.pivot_calibration.PivotSampleSelector` the calibration node feeds, and fits with the same
`~flexgantry_ros.core.pivot_calibration.pivot_result`, so the offline result of a recorded run equals the online
one to the last digit. While the bag is being read, every stream counts as live (the node waits for data the same
way while its publishers are up); at the end of the bag none is. `CALIBRATIONS` lists what the offline command
(``python -m flexgantry_ros.cli.calibrate_bag``) offers; a further calibration (the Section 5.2 correction table)
is one more entry.

A bag that cannot be read to its end (recorder killed, file cut short or corrupt) raises `BagError` from the
indexed reader; for MCAP bags `calibrate_bag` then starts over on what `read_messages(..., salvage=True)` can
recover, and says so in each result's warnings.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from flexgantry_ros.core.bags import BagError, BagMessage, read_messages
from flexgantry_ros.core.experiment import CALIBRATION_NODE, node_parameters
from flexgantry_ros.core.pivot_calibration import (
    ENCODER_TOPICS,
    JOINT_NAMES,
    PHASE_TOPIC,
    RESULT_TOPIC,
    YAW_TOPIC,
    PivotCalibrationParams,
    PivotSampleSelector,
    SampleRejected,
    pivot_result,
)

NS_PER_S = 1_000_000_000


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
    """

    calibration: str
    stem: str
    document: dict[str, Any]
    error: str | None
    warnings: list[str] = field(default_factory=list)
    online: dict[str, str] | None = None


class BagCalibration(Protocol):
    """A calibration that can run on a bag: the topics it reads, a message sink, and its results at the end."""

    name: str
    topics: frozenset[str]

    def feed(self, message: BagMessage) -> None:
        """Take one decoded message of one of `topics`."""

    def finish(self) -> list[BagResult]:
        """The results, once the bag is read to its end (or as far as it can be read)."""


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


class PivotDistanceFromBag:
    """The Section 5.1 pivot-distance calibration of the calibration node, on a bag's messages.

    Parameters
    ----------
    params : PivotCalibrationParams
        The calibration node's parameters (from the design params file).

    One result per experiment in the bag (the trajectory generator's opening hold starts one), as the node
    publishes one per experiment. An experiment whose ``done`` event is missing from the bag is fitted with the
    samples recorded, with a warning.
    """

    name = "pivot_distance"
    topics = frozenset({PHASE_TOPIC, YAW_TOPIC, *ENCODER_TOPICS.values(), RESULT_TOPIC})

    def __init__(self, params: PivotCalibrationParams) -> None:
        self.params = params
        self._selector = PivotSampleSelector(params, JOINT_NAMES)
        self._axis = {topic: axis for axis, topic in ENCODER_TOPICS.items()}
        self._dropped: collections.Counter[str] = collections.Counter()
        self._seen: set[str] = set()
        self._finished = False
        self._results: list[BagResult] = []
        self._online: list[dict[str, str]] = []
        self._warnings: list[str] = []

    @classmethod
    def from_sections(cls, sections: Mapping[str, Mapping[str, Any]]) -> PivotDistanceFromBag:
        """Built from params-file sections (`load_params_files`), reading the calibration node's."""
        return cls(PivotCalibrationParams.from_parameters(node_parameters(sections, CALIBRATION_NODE),
                                                          CALIBRATION_NODE))

    def feed(self, message: BagMessage) -> None:
        topic, msg = message.topic, message.message
        self._seen.add(topic)
        try:
            if topic == YAW_TOPIC:
                self._selector.add_yaw(_stamp_ns(msg.header.stamp), float(msg.vector.z))
            elif topic in self._axis:
                self._selector.add_joint_state(self._axis[topic], _stamp_ns(msg.header.stamp), list(msg.name),
                                               msg.position, msg.velocity, msg.effort)
            elif topic == PHASE_TOPIC:
                for status in msg.status:
                    try:
                        restarted = self._selector.add_phase_fields({kv.key: kv.value for kv in status.values})
                    except SampleRejected as exc:
                        self._dropped[topic] += 1
                        self._warn_rejected(topic, exc)
                        continue
                    if restarted:
                        self._finished = False
            elif topic == RESULT_TOPIC and msg.status:
                self._online.append({kv.key: kv.value for kv in msg.status[0].values})
                return
        except SampleRejected as exc:
            self._dropped[topic] += 1
            self._warn_rejected(topic, exc)
        if not self._finished:
            self._selector.process(phases_live=True, encoders_live=True)
            if self._selector.complete(yaw_live=True):
                self._close_experiment([])

    def _warn_rejected(self, topic: str, exc: Exception) -> None:
        if self._dropped[topic] == 1:
            self._warnings.append(f"dropped message(s) on {topic}, the first because: {exc}")

    def _close_experiment(self, warnings: list[str]) -> None:
        result = pivot_result(self._selector, self._dropped)
        stem = f"pivot_distance_{self.params.configuration or 'run'}"
        self._results.append(BagResult(self.name, stem, result.document, result.error,
                                       [*self._warnings, *warnings]))
        self._warnings = []
        self._finished = True

    def finish(self) -> list[BagResult]:
        if not self._finished:
            self._selector.process(phases_live=False, encoders_live=False)
            missing = sorted(self.topics - {RESULT_TOPIC} - self._seen)
            if self._selector.done is None and not missing:
                self._close_experiment([
                    f"the bag ends before the experiment's 'done' event on {PHASE_TOPIC}: fitted the samples of "
                    f"the {len(set(self._selector.samples.dwell_index.tolist()))} dwells recorded"])
            elif self._selector.done is not None:
                self._close_experiment([])
            elif not self._results:
                raise BagError(f"the bag has no messages on {missing}: the pivot-distance calibration needs "
                               f"{sorted(self.topics - {RESULT_TOPIC})}")
        # Pair each offline result with the online one of the same experiment, in order.
        return [BagResult(r.calibration, r.stem, r.document, r.error, r.warnings,
                          self._online[i] if i < len(self._online) else None)
                for i, r in enumerate(self._results)]


#: The calibrations the offline command offers, by name: each is built from the params-file sections.
CALIBRATIONS: Mapping[str, Callable[[Mapping[str, Mapping[str, Any]]], BagCalibration]] = {
    PivotDistanceFromBag.name: PivotDistanceFromBag.from_sections,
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
    """

    results: list[BagResult]
    messages: int
    salvaged: bool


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
    results = [r for calibration in calibrations for r in calibration.finish()]
    if salvage:
        end = "no message" if last_ns is None else f"{count} messages, the last received at {last_ns / NS_PER_S:.3f} s"
        warning = (f"{damage}: calibrated from what could be salvaged ({end})"
                   + (f"; reading stopped at: {stopped}" if stopped else ""))
        for r in results:
            r.warnings.insert(0, warning)
    return BagReport(results, count, salvage)
