"""Checks of incoming samples, so that bad input is dropped with a reason instead of corrupting a model."""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence


def joint_state_problem(
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float],
    effort: Sequence[float],
    known_names: Collection[str],
) -> str | None:
    """Why a JointState sample must be dropped, or None when it is usable.

    Parameters
    ----------
    names : sequence of str
        Joint names of the sample.
    position, velocity, effort : sequence of float
        Per-joint values (m, m/s, N); velocity and effort may be empty (not reported), otherwise they must have
        one value per name, as sensor_msgs/JointState specifies.
    known_names : collection of str
        Joint names the receiver understands.
    """
    if not names:
        return "no joint names"
    if len(position) != len(names):
        return f"{len(names)} names but {len(position)} positions"
    for label, values in (("velocities", velocity), ("efforts", effort)):
        if len(values) not in (0, len(names)):
            return f"{len(names)} names but {len(values)} {label}"
    unknown = [n for n in names if n not in known_names]
    if unknown:
        return f"unknown joint name(s) {unknown}; expected some of {sorted(known_names)}"
    if len(set(names)) != len(names):
        return f"repeated joint names {list(names)}"
    for label, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        if any(not math.isfinite(v) for v in values):
            return f"non-finite {label} {list(values)}"
    return None


#: Relative deviation of the emulated machine's pivot distance from the design beyond which a person would want a
#: warning: Table 2's identified d_G lie within a few percent of the design, so 10 % is a mistyped truth.
PIVOT_DISTANCE_WARN_FRACTION = 0.10


def pivot_distance_warning(truth: float, design: float) -> str | None:
    """A warning when the truth pivot distance (m) lies more than `PIVOT_DISTANCE_WARN_FRACTION` from the design
    (m), else None."""
    deviation = truth / design - 1.0
    if abs(deviation) <= PIVOT_DISTANCE_WARN_FRACTION:
        return None
    return (f"the emulated machine's truth.pivot_distance {truth!r} m is {deviation:+.0%} from the design "
            f"{design!r} m (more than {PIVOT_DISTANCE_WARN_FRACTION:.0%}): is it mistyped?")
