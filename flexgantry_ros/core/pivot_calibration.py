"""The pivot-distance calibration's sample selection and result, one code path for every way it runs.

The calibration node (`flexgantry_ros.nodes.calibration`), the ROS-free simulation of the experiment
(`flexgantry_ros.core.experiment`) and the offline calibration of a bag (`flexgantry_ros.core.bag_calibration`)
all feed a `PivotSampleSelector` with what they receive (phase events, laser yaw samples, encoder samples, each
stream in stamp order, the streams interleaved in any order) and fit its samples with `pivot_result`, so the same
data give the same numbers to the last digit wherever they come from.

Selection (README "The calibration"): a laser sample at stamp t is kept when the phase in force at t is a dwell
that admits it (`PhaseEvent.admits`: at least ``settling_time`` after the dwell's start, before its end) and
encoder samples of both Y drives at most ``max_encoder_gap`` apart bracket t; x_rel = x1 − x2 of the encoder
positions linearly interpolated at t. A sample in a dwell without such encoder samples is counted, not used.
While a stream can still deliver (its publisher is alive, the bag is not read to its end) a sample is decided
only once the data it needs have arrived, so the decision does not depend on arrival order.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.calibration import PivotFit, fit_pivot_distance
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import StampedSeries, seconds_to_ns
from flexgantry_ros.core.validation import joint_state_problem

#: The calibration's input topics (what the online node subscribes to, and what the offline command reads).
PHASE_TOPIC = "/trajectory_generator/phase"
YAW_TOPIC = "/laser_interferometer/yaw"
ENCODER_TOPICS: Mapping[str, str] = {"y1": "/y1/joint_states", "y2": "/y2/joint_states"}
#: Joint names of the gantry, as every JointState of the suite names them.
JOINT_NAMES = ("y1", "y2", "x3")
#: The calibration node's result topics.
PIVOT_DISTANCE_TOPIC = "/calibration/pivot_distance"
RESULT_TOPIC = "/calibration/result"


class SampleRejected(ValueError):
    """An input sample cannot be used (malformed, non-finite or out of stamp order); the message says why."""


@dataclass(frozen=True)
class PivotCalibrationParams:
    """The calibration's parameters (the calibration node's, under the node's names in `PARAMETER_NAMES`).

    Attributes
    ----------
    configuration : str
        Label of the machine configuration, copied into the result.
    design_pivot_distance : float
        Design pivot distance d_G, m (Table 1).
    design_pivot_offset : float
        Design pivot offset l_G, m (Table 1), copied into the result.
    settling_time : float
        Samples earlier than this after the start of a dwell are excluded, s.
    confidence : float
        Confidence level of the interval for d_G, in (0, 1).
    min_distinct_levels : int
        Fewest distinct x_rel levels a fit needs.
    distinct_tolerance : float
        x_rel values closer than this count as one level, m.
    max_encoder_gap : float
        Encoder samples bracketing a laser sample may be at most this far apart, s.
    """

    configuration: str = ""
    design_pivot_distance: float = 0.7096
    design_pivot_offset: float = 0.0
    settling_time: float = 0.5
    confidence: float = 0.95
    min_distinct_levels: int = 3
    distinct_tolerance: float = 1.0e-6
    max_encoder_gap: float = 0.1

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], where: str = "/calibration") -> PivotCalibrationParams:
        """The parameters from the node's parameter values (missing ones take the defaults).

        Raises
        ------
        ConfigurationError
            A value is of another type than its default (rclpy would refuse it too); ``where`` names the source.
        """
        out: dict[str, Any] = {}
        for field in fields(cls):
            name = PARAMETER_NAMES[field.name]
            value = values.get(name, field.default)
            if type(value) is not type(field.default):
                raise ConfigurationError(
                    f"parameter '{name}' of {where} = {value!r} is invalid: expected a {type(field.default).__name__} "
                    f"like its default {field.default!r} (write 4.0, not 4, for a floating-point parameter)")
            out[field.name] = value
        return cls(**out)


#: Node parameter name of every `PivotCalibrationParams` field.
PARAMETER_NAMES: Mapping[str, str] = {
    "configuration": "configuration",
    "design_pivot_distance": "design.pivot_distance",
    "design_pivot_offset": "design.pivot_offset",
    "settling_time": "settling_time",
    "confidence": "confidence",
    "min_distinct_levels": "min_distinct_levels",
    "distinct_tolerance": "distinct_tolerance",
    "max_encoder_gap": "max_encoder_gap",
}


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


class PivotSampleSelector:
    """Selects the calibration's samples from phase events, yaw and encoder samples fed as they arrive.

    Parameters
    ----------
    params : PivotCalibrationParams
    known_joints : collection of str
        Joint names an encoder JointState may carry (the gantry's); samples naming others are rejected.

    Feed with `add_phase_fields`, `add_yaw` and `add_joint_state` (each stream in stamp order), then call
    `process`; `samples` and `samples_without_encoder_data` give the selection so far. Memory: the kept samples,
    the phase events, and of the yaw and encoder streams only the samples not decided yet (and one before).
    """

    def __init__(self, params: PivotCalibrationParams, known_joints: Collection[str]) -> None:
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
        self._stamps: list[int] = []
        self._x_rel: list[float] = []
        self._phi: list[float] = []
        self._dwells: list[int] = []
        self.samples_without_encoder_data = 0
        """Yaw samples in a calibration window that had no usable encoder samples."""

    # -- inputs ------------------------------------------------------------------------------------------------
    def add_phase_fields(self, values: Mapping[str, str]) -> bool:
        """Add a phase event given as its key/value strings (`PhaseEvent.to_fields`).

        Returns
        -------
        bool
            True when the event starts a new experiment (the opening hold while phases are held): the earlier
            experiment was discarded by `reset`.

        Raises
        ------
        SampleRejected
            The fields do not parse, or the event starts before the previous one.
        """
        try:
            event = PhaseEvent.from_fields(values)
        except ValueError as exc:
            raise SampleRejected(str(exc)) from None
        restarted = event.kind == "hold" and event.index == 0 and bool(self._phases)
        if restarted:
            self.reset()
        if self._starts and event.start_ns < self._starts[-1]:
            raise SampleRejected(f"phase {event.index} starts before the previous one")
        if event.kind == "done":
            self.done = event
        self._phases.append(event)
        self._starts.append(event.start_ns)
        return restarted

    def add_yaw(self, stamp_ns: int, yaw: float) -> None:
        """Add a laser reading: yaw (rad) at ``stamp_ns`` (ns).

        Raises
        ------
        SampleRejected
            The yaw is not finite or the stamp is not newer than the previous reading's.
        """
        if not math.isfinite(yaw):
            raise SampleRejected(f"non-finite yaw {yaw}")
        if not self._yaw.append(stamp_ns, (yaw,)):
            raise SampleRejected(f"stamp not newer than {self._yaw.horizon_ns} ns")

    def add_joint_state(self, axis: str, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                        velocity: Sequence[float], effort: Sequence[float]) -> None:
        """Add an encoder JointState of Y drive ``axis`` stamped ``stamp_ns`` (ns; positions m, velocities m/s,
        efforts N). Joints other than ``axis`` in the sample are ignored.

        Raises
        ------
        SampleRejected
            The sample is malformed (`joint_state_problem`) or its stamp is not newer than the axis's previous.
        """
        problem = joint_state_problem(names, position, velocity, effort, self.known_joints)
        if problem is not None:
            raise SampleRejected(problem)
        if axis in names:
            self.add_encoder(axis, stamp_ns, position[list(names).index(axis)])

    def add_encoder(self, axis: str, stamp_ns: int, position: float) -> None:
        """Add the encoder position (m) of Y drive ``axis`` at ``stamp_ns`` (ns).

        Raises
        ------
        SampleRejected
            The stamp is not newer than the axis's previous sample.
        """
        series = self._encoders[axis]
        if not series.append(stamp_ns, (position,)):
            raise SampleRejected(f"stamp {stamp_ns} ns of joint {axis} is not newer than {series.horizon_ns}")

    # -- selection ---------------------------------------------------------------------------------------------
    def _phase_at(self, stamp_ns: int) -> PhaseEvent | None:
        i = bisect.bisect_right(self._starts, stamp_ns) - 1
        return self._phases[i] if i >= 0 else None

    def _waiting_for_phase(self, stamp_ns: int) -> bool:
        last = self._phases[-1] if self._phases else None
        return last is None or (last.kind != "done" and stamp_ns >= last.end_ns)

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

    @property
    def samples(self) -> PivotSamples:
        """The samples kept so far."""
        return PivotSamples(
            stamps_ns=np.array(self._stamps, dtype=np.int64),
            x_rel=np.array(self._x_rel, dtype=np.float64),
            phi=np.array(self._phi, dtype=np.float64),
            dwell_index=np.array(self._dwells, dtype=np.int64),
        )


def fit_samples(params: PivotCalibrationParams, samples: PivotSamples) -> PivotFit:
    """Fit φ = p1·x_rel + p0 to the samples with the calibration's parameters (`fit_pivot_distance`).

    Raises
    ------
    CalibrationError
        The samples do not allow a fit.
    """
    return fit_pivot_distance(samples.x_rel, samples.phi, params.design_pivot_distance,
                              confidence=params.confidence, min_distinct=params.min_distinct_levels,
                              distinct_tolerance=params.distinct_tolerance)


@dataclass(frozen=True)
class PivotResult:
    """One calibration result.

    Attributes
    ----------
    document : dict
        The result file's content (README "Files"): unit-suffixed keys, plain Python values.
    fit : PivotFit or None
        The fit, None when it failed.
    error : str or None
        Why the fit failed, None when it succeeded.
    """

    document: dict[str, Any]
    fit: PivotFit | None
    error: str | None


def pivot_result(selector: PivotSampleSelector, dropped: Mapping[str, int]) -> PivotResult:
    """Fit the selector's samples and build the result document.

    Parameters
    ----------
    selector : PivotSampleSelector
    dropped : mapping of str to int
        Input messages dropped, by topic.
    """
    params, samples = selector.params, selector.samples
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
        return PivotResult(document, None, str(exc))
    document.update(fit.to_dict())
    return PivotResult(document, fit, None)
