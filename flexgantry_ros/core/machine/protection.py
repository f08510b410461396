"""The gantry's protections, as gantry controllers (Beckhoff, Siemens, Aerotech) have them: each drive's
following-error monitoring and the skew limit of the two Y drives that protects the compliant joints.

A drive checks at the end of every frame (the drive emulator's publishing period):

- **following error**: its own error, position setpoint minus encoder reading, against ``following_error_limit``;
- **skew** (Y drives): its encoder reading minus the other Y drive's *setpoint*, x1 − x2 from y1's side, against
  ``skew_limit`` (the joints' limit, `flexgantry_ros.core.machine.joints.max_x_rel`). A drive cannot see the other's
  encoder in time; the other's setpoint differs from its position by that drive's following error, itself
  bounded by its limit, so the check errs by at most that much.

A trip is latched: the drive stops where it is and holds that position (emulated as a standstill at the encoder
reading of the tripping frame; the controller's quick stop) until the run ends, and reports it. The other Y drive
trips with it when it learns of the trip (gantry axes are coupled: one never runs on alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.parameters import param

#: Kinds of `Trip`.
TRIP_KINDS = ("following_error", "skew", "partner", "stop")


@dataclass(frozen=True)
class ProtectionParams:
    """Limits of one drive's protections (the drive emulator's parameters of the same names).

    Attributes
    ----------
    following_error_limit : float
        Largest |setpoint − encoder reading|, m (> 0), or 0: not monitored.
    skew_limit : float
        Largest |x1 − x2| of the Y drives, m (> 0), or 0: not monitored (the X drive, or no joints known). As a
        node parameter 0 asks for the joints' limit, which the drive emulator puts here before monitoring
        (`flexgantry_ros.core.machine.drive_emulator.DriveEmulatorParams.effective_skew_limit`).
    """

    following_error_limit: float = param(1.0e-3, "protection: largest |setpoint - encoder reading| before the "
                                                 "drive trips (stops and holds, reported on /diagnostics); 0: not "
                                                 "monitored", "m", 0.0, 1.0)
    skew_limit: float = param(0.0, "Y axes, protection: largest |x1 - x2| (this drive's reading against the "
                                   "other's setpoint) before the Y drives trip; 0: the joints' limit (of "
                                   "configuration or joints.file, with joints.allowable_stress and "
                                   "truth.pivot_distance), not monitored without joints", "m", 0.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("following_error_limit", "skew_limit"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigurationError(f"{name} = {value!r} is invalid: expected a limit >= 0 m (0: off)")


@dataclass(frozen=True)
class Trip:
    """Why and when a drive stopped.

    Attributes
    ----------
    axis : str
        The drive that tripped.
    stamp_ns : int
        End of the frame in which the limit was exceeded (or the stop took effect), ns.
    kind : str
        One of `TRIP_KINDS`.
    reason : str
        What was exceeded, by how much, for a person.
    value : float
        The quantity that exceeded its limit, m (nan for a partner trip or a stop).
    """

    axis: str
    stamp_ns: int
    kind: str
    reason: str
    value: float = float("nan")

    @property
    def stop_reason(self) -> str:
        """Why the testbench stops when this trip reaches it, for a person: ``<axis> tripped: <reason>``."""
        return f"{self.axis} tripped: {self.reason or 'no reason given'}"

    def to_fields(self) -> dict[str, str]:
        """The trip as key/value strings (for diagnostic_msgs/KeyValue)."""
        return {"tripped": self.kind, "tripped_axis": self.axis, "tripped_at_ns": str(self.stamp_ns),
                "trip_reason": self.reason, "trip_value_m": repr(self.value)}


class DriveProtection:
    """One drive's following-error and skew monitoring (see module docstring).

    Parameters
    ----------
    axis : str
        The drive's axis (y1, y2, x3); the skew's sign is taken from y1's side.
    params : ProtectionParams
    """

    def __init__(self, axis: str, params: ProtectionParams) -> None:
        self.axis = axis
        self.params = params
        self.tripped: Trip | None = None
        """The trip, once there is one (latched)."""

    def check(self, stamp_ns: int, setpoint: float, position: float,
              other_setpoint: float | None = None) -> Trip | None:
        """Check a frame's end; return the trip it causes (None when within the limits or tripped before).

        Parameters
        ----------
        stamp_ns : int
            End of the frame, ns.
        setpoint, position : float
            The drive's position setpoint and encoder reading at the frame's end, m.
        other_setpoint : float, optional
            The other Y drive's position setpoint at the frame's end, m (Y drives with a skew limit).
        """
        if self.tripped is not None:
            return None
        limit = self.params.following_error_limit
        error = setpoint - position
        if limit > 0.0 and abs(error) > limit:
            return self._trip(Trip(self.axis, stamp_ns, "following_error", f"following error {error * 1e3:.3f} mm "
                                   f"beyond the limit {limit * 1e3:.3f} mm", error))
        limit = self.params.skew_limit
        if limit > 0.0 and other_setpoint is not None:
            skew = (position - other_setpoint) if self.axis == "y1" else (other_setpoint - position)
            if abs(skew) > limit:
                return self._trip(Trip(self.axis, stamp_ns, "skew", f"skew x1 - x2 = {skew * 1e3:.3f} mm beyond the "
                                       f"joints' limit {limit * 1e3:.3f} mm", skew))
        return None

    def trip_with(self, other: Trip, stamp_ns: int) -> Trip | None:
        """Trip because another drive of the gantry did, or the testbench was stopped; None when tripped before.

        Parameters
        ----------
        other : Trip
            The other drive's trip (or a stop).
        stamp_ns : int
            End of this drive's first frame after it learnt of it, ns.
        """
        if self.tripped is not None:
            return None
        kind = "stop" if other.kind == "stop" else "partner"
        reason = other.reason if kind == "stop" else other.stop_reason
        return self._trip(Trip(self.axis, stamp_ns, kind, reason))

    def _trip(self, trip: Trip) -> Trip:
        self.tripped = trip
        return trip
