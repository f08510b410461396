"""Phase events of an experiment: which phase (hold, move, dwell, done) runs from when to when.

The trajectory generator announces each phase when it begins, with its planned end, so a reader (the
calibration node, or anyone reading a bag) knows the dwell windows without a continuous stream. On the wire the
event is a list of key/value strings (diagnostic_msgs/KeyValue); this module is the one place that defines them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from flexgantry_ros.core.trajectory import Trajectory

KINDS = ("hold", "move", "dwell", "done")


@dataclass(frozen=True)
class PhaseEvent:
    """One phase of the experiment, with absolute stamps.

    Attributes
    ----------
    kind : str
        One of ``KINDS``.
    start_ns, end_ns : int
        Absolute start and planned end, ns of the node clock (``end_ns`` ≥ ``start_ns``).
    index : int
        Running number of the phase in the experiment.
    dwell_index : int
        Running number of the dwell (−1 outside dwells).
    repetition : int
        Repetition of the profile the phase belongs to (−1 when not applicable).
    x_rel_target : float
        Relative position x1 − x2 the phase holds or moves to, m (nan when not applicable).
    count : int
        Number of phases in the whole experiment, this one included (−1 when unknown).
    """

    kind: str
    start_ns: int
    end_ns: int
    index: int
    dwell_index: int = -1
    repetition: int = -1
    x_rel_target: float = float("nan")
    count: int = -1

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"phase kind {self.kind!r} is not one of {KINDS}")
        if self.end_ns < self.start_ns:
            raise ValueError(f"phase ends ({self.end_ns} ns) before it starts ({self.start_ns} ns)")

    def admits(self, stamp_ns: int, settling_ns: int) -> bool:
        """True when a sample at ``stamp_ns`` belongs to this dwell's calibration window.

        The window is ``[start + settling, end)``: the first ``settling_ns`` of a dwell are excluded, and a sample
        at the planned end already belongs to the next move.
        """
        return self.kind == "dwell" and self.start_ns + settling_ns <= stamp_ns < self.end_ns

    def to_fields(self) -> dict[str, str]:
        """The event as key/value strings (stamps exact as integer ns, positions in m)."""
        return {
            "kind": self.kind,
            "index": str(self.index),
            "start_ns": str(self.start_ns),
            "end_ns": str(self.end_ns),
            "dwell_index": str(self.dwell_index),
            "repetition": str(self.repetition),
            "x_rel_target_m": repr(self.x_rel_target),
            "count": str(self.count),
        }

    @classmethod
    def from_fields(cls, fields: Mapping[str, str]) -> PhaseEvent:
        """Parse :meth:`to_fields` output; raises ValueError naming a missing or malformed field."""
        try:
            return cls(
                kind=fields["kind"],
                start_ns=int(fields["start_ns"]),
                end_ns=int(fields["end_ns"]),
                index=int(fields["index"]),
                dwell_index=int(fields.get("dwell_index", "-1")),
                repetition=int(fields.get("repetition", "-1")),
                x_rel_target=float(fields.get("x_rel_target_m", "nan")),
                count=int(fields.get("count", "-1")),
            )
        except KeyError as exc:
            raise ValueError(f"phase event lacks field {exc.args[0]!r}") from None


def phase_events(plan: Trajectory, t0_ns: int) -> list[PhaseEvent]:
    """The experiment's phases as the trajectory_generator announces them: an opening hold, the plan's phases, done.

    Parameters
    ----------
    plan : Trajectory
        The step profile.
    t0_ns : int
        Absolute start of the plan, ns of the node clock.
    """
    first = plan.phases[0].start_ns if plan.phases else 0
    count = len(plan.phases) + 2
    events = [PhaseEvent("hold", t0_ns, t0_ns + first, 0, count=count)]
    for i, phase in enumerate(plan.phases, start=1):
        meta = phase.metadata
        events.append(
            PhaseEvent(
                kind=phase.kind,
                start_ns=t0_ns + phase.start_ns,
                end_ns=t0_ns + phase.end_ns,
                index=i,
                dwell_index=int(meta.get("dwell_index", -1)) if phase.kind == "dwell" else -1,
                repetition=int(meta.get("repetition", -1)),
                x_rel_target=float(meta.get("x_rel_m", float("nan"))),
                count=count,
            )
        )
    end = t0_ns + plan.end_ns
    events.append(PhaseEvent("done", end, end, count - 1, count=count))
    return events
