"""The drive emulator: one linear-motor axis (y1, y2 or x3) frame by frame, as the ``drive_emulator`` node runs it.

`DriveEmulatorParams` is the node's parameter schema; `DriveEmulator` is what the node does, without ROS: it reads
stamped setpoint samples (`~flexgantry_ros.core.timeseries.StampedSeries`, one per joint, integer-ns stamps), steps
its `~flexgantry_ros.core.machine.drive.DriveModel` in frames of ``publish_period`` on the absolute grid of the
clock and returns, for every frame it could compute, what the node publishes: the encoder reading, the velocity
estimate and the motor force at the frame's end (``joint_states``), every ``ground_truth_period`` the true state
(``ground_truth``), and the trips of its protections (`~flexgantry_ros.core.machine.protection`). The node
converts messages to and from these calls, and the ROS-free simulations of Sections 5.1 and 5.2 of "Compliant
joints with remote centre of compliance for the improvement of the motion accuracy of a gantry stage" run the same
object, so their results equal the node suite's by construction.

Per frame (positions m, stamps ns):

- the setpoint at the frame's position-loop ticks is the cubic Hermite interpolation of the axis's setpoint
  samples (`StampedSeries.hermite`); before the first sample the drive holds ``initial_position``, after a trip
  the position where it stopped;
- a Y drive carries its own mass, half of the bridge and the share ``1/2 ± x3/d_G`` of the X slide (+ for y1,
  Eq. 6), with ``x3`` the X setpoint at the frame's start rounded to `MASS_SHARE_QUANTUM`;
- the compliant joints pull a Y drive towards the other Y drive's *setpoint* at the ticks with the spring
  ``k_rot / d_G^2`` (`DriveEmulatorParams.coupling_stiffness`); without a setpoint of the other drive the bridge
  is taken as unyawed (anchor ``initial_position``);
- at the frame's end the protections check the following error and the skew against the other drive's setpoint
  at the last tick; a partner's trip stops this drive at its next frame.

A frame is computed once the setpoints reach its last position tick, so the result does not depend on when
samples arrive: the drive waits for its setpoints while their publisher is alive or once any has been delivered;
only a drive that never had a setpoint, with no publisher, runs on (holding its initial position).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexgantry_ros.core.errors import ConfigurationError, JointModelError
from flexgantry_ros.core.interfaces import GANTRY_JOINTS, Y_AXES
from flexgantry_ros.core.machine.drive import DriveModel, DriveParams, ServoParams, other_y_axis
from flexgantry_ros.core.machine.encoder import EncoderParams, LinearEncoder
from flexgantry_ros.core.machine.joints import SPRING_STEEL_ALLOWABLE_STRESS, bridge_yaw_stiffness, max_x_rel
from flexgantry_ros.core.machine.protection import DriveProtection, ProtectionParams, Trip
from flexgantry_ros.core.paper import TABLE1
from flexgantry_ros.core.parameters import TRUTH, group, param
from flexgantry_ros.core.seeds import FROM_TESTBENCH, node_seed
from flexgantry_ros.core.timeseries import StampedSeries, grid_points_ns, seconds_to_ns

#: Granularity of the X-slide position used for the Y drives' mass share (m): each value is one discretisation.
MASS_SHARE_QUANTUM = 1.0e-3

# Relative tolerance of "a whole multiple of publish_period" (periods are typed as decimal fractions).
_RATIO_TOLERANCE = 1e-9
# Frames whose setpoints are interpolated at once: one interpolation per call for the node's few frames, and
# bounded memory when a simulation computes a whole run in one call (a 0.1 s frame has 400 position ticks).
_FRAME_BLOCK = 1000


@dataclass(frozen=True)
class DriveEmulatorParams:
    """Parameters of one drive_emulator node (SI units): the axis, its masses and joints, and the parameters of
    its drive (`ServoParams`, by their own names), encoder (`EncoderParams`, ``encoder.*``, ``truth.encoder_*``)
    and protections (`ProtectionParams`; ``skew_limit`` 0 asks for the joints' limit, see `effective_skew_limit`).

    Raises
    ------
    ConfigurationError
        ``ground_truth_period`` is not a whole multiple of ``publish_period``.
    """

    axis: str = param("", "which axis this drive is", choices=GANTRY_JOINTS)
    configuration: str = param("", "Y axes: machine configuration (1a, 1b, 2a, 2b) whose joints couple the Y "
                                   "drives; empty: no joints modelled")
    joints_file: str = param("", "Y axes: a joint file (schema: joint_stiffness --help) used for both joints "
                                 "instead of the configuration's", name="joints.file")
    joints_monolithic: bool = param(False, "Y axes: monolithic links in place of the sheet packages",
                                    name="joints.monolithic")
    publish_period: float = param(0.05, "frame length: period of joint_states", "s", 1.0e-3, 1.0)
    ground_truth_period: float = param(0.1, "period of ground_truth, a whole multiple of publish_period", "s",
                                       1.0e-3, 10.0)
    initial_position: float = param(0.0, "true position at start", "m", -2.0, 2.0)
    seed: int = param(FROM_TESTBENCH, "seed of the encoder's error curve; -1: the axis's seed of testbench_seed, "
                                      "as flexgantry-experiment gives it", "", FROM_TESTBENCH, 2**31 - 1)
    testbench_seed: int = param(0, "run seed (flexgantry-experiment --seed) that a seed of -1 is derived from", "",
                                0, 2**31 - 1)
    mass: float = param(10.0, "the axis's own moving mass (Y: carriage and motor; X: slide)", "kg", 0.01, 1000.0)
    bridge_mass: float = param(0.0, "Y axes: mass of the bridge plate, half carried by each Y drive", "kg", 0.0,
                               1000.0)
    slide_mass: float = param(0.0, "Y axes: mass of the X slide, shared by the Y drives by its position", "kg",
                              0.0, 1000.0)
    servo: ServoParams = group(ServoParams)
    encoder: EncoderParams = group(EncoderParams, "encoder")
    pivot_distance: float = param(TABLE1["1a"].pivot_distance, TRUTH + "effective pivot distance "
                                  "d_G (mass share, joint spring)", "m", 0.01, 10.0, name="truth.pivot_distance")
    protection: ProtectionParams = group(ProtectionParams)
    joints_allowable_stress: float = param(SPRING_STEEL_ALLOWABLE_STRESS, "Y axes: allowable stress of the "
                                           "joints' spring-steel sheets, for the skew limit", "Pa", 1.0e6, 1.0e10,
                                           name="joints.allowable_stress")

    def __post_init__(self) -> None:
        ratio = self.ground_truth_period / self.publish_period
        if round(ratio) < 1 or abs(ratio - round(ratio)) > _RATIO_TOLERANCE * ratio:
            raise ConfigurationError(
                f"parameter 'ground_truth_period' = {self.ground_truth_period!r} s must be a whole multiple of "
                f"'publish_period' = {self.publish_period!r} s")

    @property
    def is_y_axis(self) -> bool:
        """Whether this is one of the two Y drives (coupled through the bridge)."""
        return self.axis in Y_AXES

    @property
    def partner_axis(self) -> str | None:
        """The other Y drive (the anchor of the joints and the skew's reference), None for the X drive."""
        return other_y_axis(self.axis) if self.is_y_axis else None

    @property
    def shares_slide_mass(self) -> bool:
        """Whether the moving mass depends on the X slide's position (a Y drive with ``slide_mass`` > 0)."""
        return self.is_y_axis and self.slide_mass > 0.0

    @property
    def ground_truth_every(self) -> int:
        """Frames per ``ground_truth`` sample: ``ground_truth_period / publish_period``."""
        return round(self.ground_truth_period / self.publish_period)

    @property
    def setpoint_joints(self) -> tuple[str, ...]:
        """The joints whose setpoints the drive reads: its own, x3 for the mass share, the other Y drive's."""
        partner = self.partner_axis
        return (self.axis, *(("x3",) if self.shares_slide_mass else ()), *((partner,) if partner else ()))

    def moving_mass(self, x3: float) -> float:
        """Moving mass with the X slide at ``x3`` (m), kg.

        The X drive moves its own ``mass``. A Y drive carries its own mass, half the bridge and the share
        ``1/2 ± x3 / d_G`` of the slide, + for y1: the slide's inertial force passes to the drives through the two
        pivots, ``d_G = pivot_distance`` apart (Eq. 6, second row of ``J^T``).
        """
        if not self.is_y_axis:
            return float(self.mass)
        side = 1.0 if self.axis == "y1" else -1.0
        share = 0.5 + side * x3 / self.pivot_distance
        return float(self.mass + 0.5 * self.bridge_mass + share * self.slide_mass)

    def coupling_stiffness(self) -> float:
        """Stiffness of the spring between the two Y drives that the joints' resistance to yaw makes, N/m.

        ``bridge_yaw_stiffness / d_G^2`` (`flexgantry_ros.core.machine.joints.bridge_yaw_stiffness`) of the joints
        of ``configuration`` or ``joints_file`` (monolithic links with ``joints_monolithic``) and
        ``d_G = pivot_distance``; 0.0 for the X axis and without joints.

        Raises
        ------
        ConfigurationError
            The joints cannot be built (unknown configuration, bad or unreadable joint file).
        """
        if not self.is_y_axis:
            return 0.0
        try:
            yaw = bridge_yaw_stiffness(self.configuration, joint_file=self.joints_file,
                                       monolithic=self.joints_monolithic)
        except (JointModelError, OSError) as exc:
            raise ConfigurationError(f"the joints cannot be modelled: {exc}") from exc
        return float(yaw / self.pivot_distance**2)

    def effective_skew_limit(self) -> float:
        """The skew limit the drive monitors, m; 0: not monitored (see the ``skew_limit`` parameter).

        A Y drive uses ``skew_limit`` when it is > 0, else the joints' limit
        (`flexgantry_ros.core.machine.joints.max_x_rel` with ``joints_allowable_stress`` and ``pivot_distance``);
        without joints, and on the X axis, the skew is not monitored.

        Raises
        ------
        ConfigurationError
            The joints' limit cannot be computed.
        """
        if not self.is_y_axis:
            return 0.0
        if self.protection.skew_limit > 0.0:
            return float(self.protection.skew_limit)
        if not (self.configuration or self.joints_file):
            return 0.0
        try:
            return max_x_rel(self.configuration, joint_file=self.joints_file, monolithic=self.joints_monolithic,
                             pivot_distance=self.pivot_distance, allowable_stress=self.joints_allowable_stress)
        except (JointModelError, OSError) as exc:
            raise ConfigurationError(f"the joints' skew limit cannot be computed: {exc}") from exc

    @property
    def encoder_seed(self) -> int:
        """The seed of the encoder's error curve (`flexgantry_ros.core.seeds.node_seed` of ``seed``)."""
        return node_seed(self.seed, self.testbench_seed, self.axis)

    def drive_params(self) -> DriveParams:
        """The drive (`DriveParams`): ``servo``, tuned for the mass with the slide at x3 = 0, with the joints'
        `coupling_stiffness` (raises ConfigurationError)."""
        return DriveParams.of(self.servo, self.moving_mass(0.0), self.coupling_stiffness())

    def protection_params(self) -> ProtectionParams:
        """The limits the drive's protections monitor: ``protection`` with the `effective_skew_limit` (raises
        ConfigurationError)."""
        return dataclasses.replace(self.protection, skew_limit=self.effective_skew_limit())


@dataclass(frozen=True)
class DriveFrames:
    """What a `DriveEmulator` computed in one `DriveEmulator.advance`: n frames, in stamp order.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (n,)
        Frame ends, ns: the stamps of ``joint_states`` (and of ``ground_truth`` where `ground_truth` is set).
    measured_position : ndarray, shape (n,)
        Encoder readings, m (``joint_states`` position).
    measured_velocity : ndarray, shape (n,)
        The drive's velocity estimates, m/s (``joint_states`` velocity).
    force : ndarray, shape (n,)
        Motor force, N (the effort of both topics).
    position, velocity : ndarray, shape (n,)
        True position (m) and velocity (m/s) (``ground_truth``).
    saturated : ndarray of bool, shape (n,)
        Frames in which a velocity or force limit was active.
    ground_truth : ndarray of bool, shape (n,)
        Frames whose end is a ``ground_truth`` stamp (a multiple of ``ground_truth_period``).
    trips : tuple of Trip
        Trips of the protections in these frames (at most one per drive and run: a trip is latched).
    progress_ns : int
        Stamp up to which the drive's outputs are complete, ns (the last frame end computed so far).
    """

    stamps_ns: NDArray[np.int64]
    measured_position: NDArray[np.float64]
    measured_velocity: NDArray[np.float64]
    force: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    ground_truth: NDArray[np.bool_]
    trips: tuple[Trip, ...]
    progress_ns: int


class DriveEmulator:
    """One emulated axis frame by frame (see module docstring).

    Parameters
    ----------
    params : DriveEmulatorParams
    start_ns : int
        The clock at start, ns; the first frame ends at the first multiple of ``publish_period`` after the grid
        point at or before it.
    setpoints : mapping of str to StampedSeries
        Setpoint samples (channels position m, velocity m/s, effort) by joint, for at least every joint of
        ``params.setpoint_joints``, appended in stamp order by the caller (the node's subscription, a
        simulation). The emulator only reads them; the caller may drop samples older than `needed_from_ns`.

    Raises
    ------
    ConfigurationError
        The parameters give no valid encoder, drive or protection (the message names the parameter), or the
        joints cannot be modelled.
    ValueError
        ``setpoints`` lacks a joint the drive reads.
    """

    def __init__(self, params: DriveEmulatorParams, start_ns: int, setpoints: Mapping[str, StampedSeries]) -> None:
        missing = [joint for joint in params.setpoint_joints if joint not in setpoints]
        if missing:
            raise ValueError(f"drive {params.axis} reads the setpoints of {list(params.setpoint_joints)}; "
                             f"missing: {missing}")
        self.params = params
        encoder = LinearEncoder(params.encoder, np.random.default_rng(params.encoder_seed))
        drive = params.drive_params()
        self._model = DriveModel(drive, encoder, params.publish_period, params.initial_position)
        self._protection = DriveProtection(params.axis, params.protection_params())
        self._own = setpoints[params.axis]
        self._series = [setpoints[joint] for joint in params.setpoint_joints]
        self._x3 = setpoints["x3"] if params.shares_slide_mass else None
        partner = params.partner_axis
        # The other drive's setpoint: the joints' anchor, and the skew check's reference.
        self._coupled = self.coupling_stiffness > 0.0
        needs_partner = partner is not None and (self._coupled or self._protection.params.skew_limit > 0.0)
        self._partner = setpoints[partner] if needs_partner and partner is not None else None
        self._frame_ns = seconds_to_ns(params.publish_period)
        self._truth_ns = self._frame_ns * params.ground_truth_every
        self._tick_offsets = (np.arange(self._model.ticks_per_frame, dtype=np.int64)
                              * seconds_to_ns(params.servo.position_period))
        self._last_ns = (int(start_ns) // self._frame_ns) * self._frame_ns
        self._x3_now = 0.0
        self._hold: float | None = None
        self._partner_trip: Trip | None = None
        self._delivered = False

    @property
    def coupling_stiffness(self) -> float:
        """The joints' spring towards the other Y drive's setpoint, N/m (0: no joints, or the X drive)."""
        return self._model.params.coupling_stiffness

    @property
    def limits(self) -> ProtectionParams:
        """The limits the protections monitor (the skew limit resolved from the joints)."""
        return self._protection.params

    @property
    def tripped(self) -> Trip | None:
        """The drive's trip, once there is one."""
        return self._protection.tripped

    @property
    def hold_position(self) -> float | None:
        """Where a tripped drive stopped and holds, m (its encoder reading at the trip), None before a trip."""
        return self._hold

    @property
    def progress_ns(self) -> int:
        """Last frame end computed, ns: the outputs are complete up to it."""
        return self._last_ns

    @property
    def needed_from_ns(self) -> int:
        """Setpoint samples older than this stamp (ns), but the newest one before it, are no longer read."""
        return self._last_ns - self._frame_ns

    def add_partner_trip(self, trip: Trip) -> bool:
        """Learn that the other Y drive tripped (its own trip, not one it took over); it stops this drive at its
        next frame. Returns whether the trip was taken (not from the partner, or one known already: False)."""
        if trip.axis != self.params.partner_axis or trip.kind == "partner" or self._partner_trip is not None:
            return False
        self._partner_trip = trip
        return True

    def frame_ends(self, clock_ns: int, publisher_alive: bool) -> NDArray[np.int64]:
        """Frame ends (ns) that can be computed now: up to the clock, and up to the setpoints while they come.

        Parameters
        ----------
        clock_ns : int
            The clock, ns.
        publisher_alive : bool
            Whether the setpoints' publisher is there. The drive waits for setpoints while it is, and once any
            has been delivered (a frozen generator drops out of discovery and comes back); only a drive that never
            had a setpoint runs on without, holding its initial position.
        """
        until = int(clock_ns)
        self._delivered = self._delivered or any(map(len, self._series))
        if publisher_alive or self._delivered:
            horizon = self._own.horizon_ns
            # A frame's last position tick needs a setpoint at or after it.
            last_tick = int(self._tick_offsets[-1])
            until = min(until, self._last_ns if horizon is None else horizon + self._frame_ns - last_tick)
        return grid_points_ns(self._last_ns, until, self._frame_ns)

    def advance(self, clock_ns: int, publisher_alive: bool = False) -> DriveFrames:
        """Compute every frame that can be computed up to ``clock_ns`` (see `frame_ends`); return them."""
        ends = self.frame_ends(clock_ns, publisher_alive)
        n = len(ends)
        measured_position, measured_velocity, force, position, velocity = np.empty((5, n))
        saturated = np.zeros(n, dtype=bool)
        trips: list[Trip] = []
        ticks_per_frame = self._model.ticks_per_frame
        for first in range(0, n, _FRAME_BLOCK):
            block = ends[first: first + _FRAME_BLOCK]
            starts = block - self._frame_ns
            ticks = (starts[:, None] + self._tick_offsets).ravel()
            shape = (len(block), ticks_per_frame)
            if len(self._own):
                sp_position, sp_velocity = (values.reshape(shape) for values in self._own.hermite(ticks))
            else:
                # No setpoint yet: hold the initial position.
                sp_position = np.full(shape, self.params.initial_position)
                sp_velocity = np.zeros(shape)
            partner = None
            if self._partner is not None and len(self._partner):
                partner = self._partner.hermite_position(ticks).reshape(shape)
            x3_at_start = (self._x3.interpolate(starts)[:, 0].tolist() if self._x3 is not None and len(self._x3)
                           else None)
            # No setpoint for the other drive yet: the bridge is taken as unyawed.
            anchors = (partner if partner is not None else self.params.initial_position) if self._coupled else None
            inputs = self._model.frame_inputs(sp_position, sp_velocity, anchor=anchors)
            for j, end in enumerate(block.tolist()):
                k = first + j
                if x3_at_start is not None:
                    self._share_mass(x3_at_start[j])
                if self._hold is not None:
                    # Tripped: the quick stop holds the position where the drive was.
                    frame_position = np.full(ticks_per_frame, self._hold)
                    anchor = None
                    if self._coupled:
                        anchor = partner[j] if partner is not None else self.params.initial_position
                    state = self._model.step(frame_position, np.zeros(ticks_per_frame), anchor=anchor)
                else:
                    frame_position = sp_position[j]
                    state = self._model.step_frame(inputs, j)
                reading = state.measured_position
                other_end = float(partner[j, -1]) if partner is not None else None
                self._note(trips, self._protection.check(end, float(frame_position[-1]), reading, other_end),
                           reading)
                if self._partner_trip is not None:
                    self._note(trips, self._protection.trip_with(self._partner_trip, end), reading)
                measured_position[k] = reading
                measured_velocity[k] = state.measured_velocity
                force[k] = state.force
                position[k] = state.position
                velocity[k] = state.velocity
                saturated[k] = state.saturated
        if n:
            self._last_ns = int(ends[-1])
        ground_truth = ends % self._truth_ns == 0
        return DriveFrames(ends, measured_position, measured_velocity, force, position, velocity, saturated,
                           ground_truth, tuple(trips), self._last_ns)

    def _share_mass(self, x3: float) -> None:
        """Give the plant the mass with the X slide at ``x3`` (m), rounded to `MASS_SHARE_QUANTUM`."""
        x3 = round(x3 / MASS_SHARE_QUANTUM) * MASS_SHARE_QUANTUM
        if x3 != self._x3_now:
            self._x3_now = x3
            self._model.set_mass(self.params.moving_mass(x3))

    def _note(self, trips: list[Trip], trip: Trip | None, reading: float) -> None:
        """Keep a trip (no-op for None) and stop where the drive is."""
        if trip is not None:
            self._hold = reading
            trips.append(trip)
