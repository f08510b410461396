"""One linear-motor axis with its servo drive: plant, P-PI-PI cascade, and exact frame-wise stepping.

Plant (state ``x`` m, ``v`` m/s, ``i`` A)::

    m dv/dt = K_f i - b v - k_j (x - x_anchor) + F_ext - F_c tanh(v_set / v_s),    dx/dt = v,
    L di/dt = u - R i - K_e v

Controller, as in a Beckhoff AX5000 servo drive, each loop running at its own cycle and holding its output between
updates: position P every 250 µs, velocity PI every 125 µs, current PI every 62.5 µs (a loop's output takes effect
at the instant it is computed; the drive's computation delay is not modelled). At each position tick ``k``::

    v_cmd = clip(K_p (x_set[k] - x_meas) + v_set[k], ±velocity_limit)       x_meas = x + error(x_frame_start)

at each velocity tick the backward difference of the measured position over one velocity period is the velocity
estimate, and ``F_cmd = clip(K_v (v_cmd - v_est) + q_v, ±force_limit)`` with integral state ``q_v``; at each current
tick ``u = K_i (F_cmd / K_f - i) + q_i``. The velocity integrator stops integrating while the force limit is active
and the error drives it further into the limit (conditional-integration anti-windup).

Modelling choices, each keeping the frame map exactly linear:

- Encoder error: evaluated at the frame's start position and held over the frame. It changes by at most
  ``max_error_slope * distance`` per frame (5e-6 m/m times 5 mm = 25 nm at 0.1 m/s over 50 ms), far below what the
  loop resolves in that time. Being constant over the frame it cancels in the velocity estimate; the neglected
  effect is a relative velocity error of at most ``max_error_slope``. Quantisation is applied only to the published
  reading; the 1 nm / 10 nm steps would only add noise to the loop.
- Coulomb friction: its direction is taken from the *commanded* velocity, ``F_c tanh(v_set / v_s)``, held over each
  position tick, so it is a known input sequence instead of a state nonlinearity. While moving, the drive tracks its
  setpoint and both velocities have the same sign; at standstill the force is 0 and the integrators hold whatever
  static force the axis needs (stiction is not modelled).
- Viscous friction is part of the linear plant, and so is the coupling spring ``k_j`` (``coupling_stiffness``):
  the compliant joints resist the bridge's yaw, which pulls each Y drive towards the other one's position with
  ``k_rot / d_G^2`` (doc/results.md "Compliant joints"). Its anchor ``x_anchor`` (the other drive's position, m) and an
  external force ``F_ext`` (N, positive towards +x: reaction loads of the mechanism, test disturbances) are input
  sequences, one value per position tick, held over the tick.

Stepping: the setpoints enter only as ``K_p x_set[k] + v_set[k]`` and every force as their sum
``F[k] = F_ext[k] + k_j x_anchor[k] - F_c tanh(v_set[k] / v_s)``, so the cascade over one position tick is linear
in ``(state, setpoint[k], F[k], encoder error)`` whenever no limit is active. That one-tick map is obtained by
evaluating the control law (the same code that the tick-by-tick simulation runs) on unit vectors, and is lifted once
to a whole frame: ``state_end = Phi @ start + Gamma @ inputs``. Each frame, the unclipped velocity and force
commands at every tick are predicted: free response plus FFT convolutions of the two input sequences with the
precomputed impulse responses. Only if one of them can reach its limit is the frame simulated tick by tick with
clipping. Most frames need no prediction: a bound of every command (the free response's largest coefficients
times the start vector's magnitudes, plus the impulse responses' sums of magnitudes times the inputs' peaks) far
below the limits clears them, with the same decision as the prediction. Positions are handled relative to the
frame's start position, which keeps the large absolute positions out of the products (the anchor too:
``k_j (x_anchor - origin)`` enters ``F``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import ConfigurationError, require
from flexgantry_ros.core.machine.encoder import LinearEncoder
from flexgantry_ros.core.parameters import fixed, param

# Relative tolerance for "integer multiple" checks of cycle times given as decimal fractions (62.5e-6, 0.05, ...).
_RATIO_TOLERANCE = 1e-9
# Predicted commands within this relative distance of a limit take the exact tick-by-tick path: the prediction
# carries rounding errors of order 1e-12 relative, so the lifted result is used only where it is certainly exact.
_LIMIT_MARGIN = 1e-9
# The cheap bound of `_FrameMaps.within_limits` must stay this far below 1 (scaled commands) to decide a frame
# without the convolutions: far above the convolutions' rounding errors (about 1e-12), so both decide alike.
_BOUND_MARGIN = 1e-6
# Frame maps are kept for this many distinct masses (least recently used are dropped).
_MASS_CACHE_SIZE = 64
# The state vector: x, v, i, velocity integral, current integral, position at the last velocity tick, velocity
# estimate. Extended by the held encoder error (constant over a frame), it is the frame's start vector; extended
# further by the two per-tick inputs (setpoint, force) it spans one position tick.
_STATES = 7
_EXTENDED = _STATES + 1
_POSITION, _VELOCITY, _CURRENT, _PREVIOUS_POSITION, _VELOCITY_ESTIMATE = 0, 1, 2, 5, 6


def _check_positive(name: str, value: float, unit: str, *, allow_zero: bool = False) -> None:
    """Raise a ConfigurationError naming ``name`` unless ``value`` is finite and > 0 (>= 0 with ``allow_zero``)."""
    require(math.isfinite(value) and (value >= 0.0 if allow_zero else value > 0.0), name, value,
            f"a finite value {'>= 0' if allow_zero else '> 0'} {unit}".rstrip())


def _integer_ratio(name: str, value: float, base_name: str, base: float) -> int:
    """Return ``value / base`` if it is an integer >= 1, else raise a ConfigurationError naming ``name``."""
    ratio = value / base
    count = round(ratio)
    if count < 1 or abs(ratio - count) > _RATIO_TOLERANCE * ratio:
        raise ConfigurationError(
            f"{name} = {value!r} s is invalid: allowed is a positive integer multiple of {base_name} = {base!r} s"
        )
    return int(count)


@dataclass(frozen=True)
class ServoParams:
    """Motor, friction, limits, tuning and cycle times of one drive axis (all SI): the drive's node parameters.

    Motor defaults are assumptions for a Tecnotion UXX/UM-class ironless linear motor with its "N" winding, not
    datasheet values; they are reduced to one equivalent phase (``force = K_f i``, power-invariant so that
    ``K_e = K_f``). Their effect on the closed loop is small because the gains are derived from bandwidths.

    Attributes
    ----------
    force_limit : float
        Current limit of the drive expressed as motor force, N: ``|F_cmd| <= force_limit``. > 0.
    velocity_limit : float
        Velocity limit of the drive, m/s: ``|v_cmd| <= velocity_limit``. > 0.
    force_constant : float
        Motor force constant ``K_f`` in N/A (assumed).
    back_emf_constant : float
        Back-EMF constant ``K_e`` in V s/m (assumed, equal to ``K_f``).
    resistance : float
        Winding resistance ``R`` in ohm (assumed).
    inductance : float
        Winding inductance ``L`` in H (assumed; electrical time constant L/R = 0.5 ms, typical of ironless coils).
    viscous_friction : float
        Viscous friction ``b`` of guide carriages, cables and eddy currents in N s/m (assumed). >= 0.
    coulomb_friction : float
        Coulomb friction ``F_c`` of the profile-rail carriages in N (assumed). >= 0.
    coulomb_smoothing_velocity : float
        Velocity ``v_s`` in m/s of the ``tanh`` transition of the Coulomb friction's direction.
    current_bandwidth : float
        Target bandwidth ``f_c`` of the current loop in Hz.
    velocity_bandwidth : float
        Target crossover ``f_v`` of the velocity loop in Hz.
    velocity_integral_factor : float
        Ratio ``alpha`` of velocity crossover to PI zero: integral time ``T_n,v = alpha / (2 pi f_v)``.
    position_gain : float
        Position-loop gain ``K_p`` in 1/s ((m/s) of velocity command per m of following error).
    current_period, velocity_period, position_period : float
        Cycle times of the three loops in s (those of the AX5000). Each must be an integer multiple of the
        previous one.

    Notes
    -----
    Derivation of the gains (`DriveModel` checks the resulting discrete closed loop's eigenvalues and refuses an
    unstable one):

    - Current PI, designed in discrete time because ``2 pi f_c`` times the current period ``T`` is not small
      (0.59). Over one period with the voltage held (back EMF being a slow disturbance that the integrator rejects)
      the winding is ``i+ = a i + (1 - a) u / R``, ``a = exp(-R T / L)``. The PI ``u = K_i e + q``,
      ``q+ = q + (K_i T / T_n,i) e`` has its zero at ``1 - T / T_n,i``; ``T_n,i = T / (1 - a)`` puts it on the
      plant's pole and leaves the loop ``K_i (1 - a) / (R (z - 1))``, and ``K_i = R (1 - exp(-2 pi f_c T)) / (1 - a)``
      places the closed-loop pole at ``exp(-2 pi f_c T)``: a first-order current response of bandwidth ``f_c``
      without overshoot. Defaults: 30.3 V/A and 0.53 ms (the continuous-time rules ``L 2 pi f_c`` and ``L / R``
      would give 37.7 V/A and 0.5 ms, and overshoot at this sampling rate).
    - Velocity PI ``C_v(s) = K_v (1 + 1 / (s T_n,v))`` on ``1 / (m s)`` (viscous friction ``b << m 2 pi f_v``).
      ``K_v = m 2 pi f_v`` gives the crossover ``omega_v = 2 pi f_v``; ``T_n,v = alpha / omega_v`` puts the PI zero a
      factor ``alpha`` below it. The current loop and the sampling act as a delay
      ``tau = 1 / (2 pi f_c) + current_period / 2 + velocity_period`` (hold: half a period; backward difference:
      another half), so the phase margin is ``90° - atan(1 / alpha) - omega_v tau``, 65° with the defaults.
    - Position P on the closed velocity loop ``~ 1 / (1 + s / omega_v)``: ``K_p / s`` gives a second-order loop with
      damping ``0.5 sqrt(omega_v / K_p)``, 1.25 with the defaults: a 25 µm step settles to 1 % in about 40 ms
      without overshoot. The velocity feed-forward ``v_set`` removes the following error at constant velocity.
    """

    force_limit: float = param(1000.0, "peak force of motor and amplifier", "N", 1.0, 1.0e5)
    velocity_limit: float = param(2.0, "limit of the velocity command", "m/s", 1.0e-3, 100.0)
    force_constant: float = param(90.0, "motor force constant", "N per A", 0.1, 1.0e4)
    back_emf_constant: float = param(90.0, "motor back-EMF constant", "V s/m", 0.0, 1.0e4)
    resistance: float = param(8.0, "motor winding resistance", "ohm", 1.0e-3, 1.0e3)
    inductance: float = param(4.0e-3, "motor winding inductance", "H", 1.0e-6, 10.0)
    viscous_friction: float = param(20.0, "viscous friction of the guides", "N s/m", 0.0, 1.0e5)
    coulomb_friction: float = param(5.0, "Coulomb friction of the guides", "N", 0.0, 1.0e4)
    coulomb_smoothing_velocity: float = param(1.0e-3, "velocity scale of the smoothed friction sign", "m/s",
                                              1.0e-9, 1.0)
    current_bandwidth: float = param(1500.0, "current loop bandwidth", "Hz", 1.0, 1.0e5)
    velocity_bandwidth: float = param(120.0, "velocity loop bandwidth", "Hz", 0.1, 1.0e4)
    velocity_integral_factor: float = param(4.0, "velocity PI integral time times the loop's angular bandwidth",
                                            "1", 0.1, 100.0)
    position_gain: float = param(120.0, "position loop gain K_v", "1/s", 0.1, 1.0e4)
    current_period: float = param(62.5e-6, "current loop cycle", "s", 1.0e-6, 1.0e-2)
    velocity_period: float = param(125e-6, "velocity loop cycle", "s", 1.0e-6, 1.0e-2)
    position_period: float = param(250e-6, "position loop cycle", "s", 1.0e-6, 1.0e-2)

    def __post_init__(self) -> None:
        for name, unit in (
            ("force_limit", "N"),
            ("velocity_limit", "m/s"),
            ("force_constant", "N/A"),
            ("back_emf_constant", "V s/m"),
            ("resistance", "ohm"),
            ("inductance", "H"),
            ("coulomb_smoothing_velocity", "m/s"),
            ("current_bandwidth", "Hz"),
            ("velocity_bandwidth", "Hz"),
            ("velocity_integral_factor", ""),
            ("position_gain", "1/s"),
            ("current_period", "s"),
            ("velocity_period", "s"),
            ("position_period", "s"),
        ):
            _check_positive(name, getattr(self, name), unit)
        _check_positive("viscous_friction", self.viscous_friction, "N s/m", allow_zero=True)
        _check_positive("coulomb_friction", self.coulomb_friction, "N", allow_zero=True)
        _integer_ratio("velocity_period", self.velocity_period, "current_period", self.current_period)
        _integer_ratio("position_period", self.position_period, "velocity_period", self.velocity_period)
        # Sampled at its own rate, a loop is only meaningful well below the Nyquist frequency.
        for name, bandwidth, period in (
            ("current_bandwidth", self.current_bandwidth, self.current_period),
            ("velocity_bandwidth", self.velocity_bandwidth, self.velocity_period),
        ):
            if bandwidth * period > 0.25:
                raise ConfigurationError(
                    f"{name} = {bandwidth!r} Hz is invalid: allowed is at most a quarter of the loop's sampling "
                    f"rate, {0.25 / period!r} Hz"
                )

    @property
    def current_gain(self) -> float:
        """Proportional gain ``K_i = R (1 - exp(-2 pi f_c T)) / (1 - exp(-R T / L))`` of the current PI, V/A."""
        pole = math.exp(-2.0 * math.pi * self.current_bandwidth * self.current_period)
        return self.resistance * (1.0 - pole) / (1.0 - self._winding_pole)

    @property
    def current_integral_time(self) -> float:
        """Integral time ``T_n,i = T / (1 - exp(-R T / L))`` of the current PI, s (close to ``L / R``)."""
        return self.current_period / (1.0 - self._winding_pole)

    @property
    def _winding_pole(self) -> float:
        """Pole ``exp(-R T / L)`` of the winding over one current period."""
        return math.exp(-self.resistance * self.current_period / self.inductance)

    @property
    def velocity_integral_time(self) -> float:
        """Integral time ``T_n,v = alpha / (2 pi f_v)`` of the velocity PI, s."""
        return self.velocity_integral_factor / (2.0 * math.pi * self.velocity_bandwidth)


@dataclass(frozen=True)
class DriveParams(ServoParams):
    """One drive axis: its `ServoParams` and the plant's moving mass and coupling, which the testbench sets.

    Attributes
    ----------
    mass : float
        Nominal moving mass in kg, which the velocity gain is tuned for (`DriveModel.set_mass` changes the plant's
        mass, not the tuning). > 0. Keyword only.
    coupling_stiffness : float
        Stiffness ``k_j`` in N/m of the spring that pulls the axis towards its anchor (for a Y drive, the other Y
        drive): the joints' rotational stiffness about their pivots over ``d_G^2``; 0: no coupling. >= 0.
    """

    mass: float = fixed()
    coupling_stiffness: float = fixed(0.0)

    def __post_init__(self) -> None:
        _check_positive("mass", self.mass, "kg")
        _check_positive("coupling_stiffness", self.coupling_stiffness, "N/m", allow_zero=True)
        super().__post_init__()

    @classmethod
    def of(cls, servo: ServoParams, mass: float, coupling_stiffness: float = 0.0) -> DriveParams:
        """The drive of ``servo``'s motor and tuning with moving mass ``mass`` (kg) and ``coupling_stiffness``
        (N/m)."""
        return cls(**{f.name: getattr(servo, f.name) for f in fields(ServoParams)}, mass=mass,
                   coupling_stiffness=coupling_stiffness)

    @property
    def velocity_gain(self) -> float:
        """Proportional gain ``K_v = m 2 pi f_v`` of the velocity PI, N s/m."""
        return self.mass * 2.0 * math.pi * self.velocity_bandwidth


@dataclass(frozen=True)
class DriveState:
    """State of a drive at the end of a frame.

    Attributes
    ----------
    position : float
        True position, m.
    velocity : float
        True velocity, m/s.
    force : float
        Motor force ``K_f i``, N.
    measured_position : float
        Encoder reading, m: ``quantise(position + error(position))``.
    measured_velocity : float
        The drive's velocity estimate from its last velocity tick, m/s.
    saturated : bool
        Whether the velocity or force limit was active during the last frame.
    """

    position: float
    velocity: float
    force: float
    measured_position: float
    measured_velocity: float
    saturated: bool


def _clip(value: Any, limit: float) -> tuple[Any, Any]:
    """Clip ``value`` (float or array) to ``±limit``; return the clipped value and where the limit was active."""
    return np.clip(value, -limit, limit), np.abs(value) > limit


@dataclass(frozen=True)
class _Cascade:
    """The discrete plant and controller for one moving mass; `position_tick` is the one statement of the control law.

    ``plant_a`` (3 x 3) and ``plant_b`` (3 x 2: voltage in V, force in N) map ``(x, v, i)`` over one current
    period, held inputs, exact; the coupling spring is part of ``plant_a``. The integral gains are per tick of
    their loop.
    """

    plant_a: tuple[tuple[float, ...], ...]
    plant_b: tuple[tuple[float, ...], ...]
    position_gain: float
    velocity_gain: float
    velocity_integral_gain: float
    current_gain: float
    current_integral_gain: float
    force_constant: float
    velocity_period: float
    velocity_ticks: int
    current_ticks: int

    @classmethod
    def build(cls, params: DriveParams, mass: float) -> _Cascade:
        """Discretise the plant with moving mass ``mass`` (kg) under the controller tuned by ``params``."""
        a_c = np.array(
            [
                [0.0, 1.0, 0.0],
                [-params.coupling_stiffness / mass, -params.viscous_friction / mass, params.force_constant / mass],
                [0.0, -params.back_emf_constant / params.inductance, -params.resistance / params.inductance],
            ]
        )
        b_c = np.array([[0.0, 0.0], [0.0, 1.0 / mass], [1.0 / params.inductance, 0.0]])
        augmented = np.zeros((5, 5))
        augmented[:3, :3] = a_c
        augmented[:3, 3:] = b_c
        discrete = scipy.linalg.expm(augmented * params.current_period)
        return cls(
            plant_a=tuple(tuple(float(a) for a in row) for row in discrete[:3, :3]),
            plant_b=tuple(tuple(float(b) for b in row) for row in discrete[:3, 3:]),
            position_gain=params.position_gain,
            velocity_gain=params.velocity_gain,
            velocity_integral_gain=params.velocity_gain * params.velocity_period / params.velocity_integral_time,
            current_gain=params.current_gain,
            current_integral_gain=params.current_gain * params.current_period / params.current_integral_time,
            force_constant=params.force_constant,
            velocity_period=params.velocity_period,
            velocity_ticks=round(params.position_period / params.velocity_period),
            current_ticks=round(params.velocity_period / params.current_period),
        )

    def position_tick(
        self,
        state: Sequence[Any],
        setpoint: Any,
        force: Any,
        encoder_error: Any,
        velocity_limit: float,
        force_limit: float,
    ) -> tuple[list[Any], list[Any], bool]:
        """Advance the cascade by one position period.

        Every argument but the limits is a float or, to extract the linear map, an array with one column per unit
        vector (limits then infinite).

        Parameters
        ----------
        state : sequence of 7
            ``x`` m, ``v`` m/s, ``i`` A, velocity integral N, current integral V, position at the previous velocity
            tick m, velocity estimate m/s.
        setpoint : float or array
            ``K_p x_set + v_set`` in m/s: the position loop's reference, both setpoints combined.
        force : float or array
            Sum of the forces on the moving mass that are inputs (external force, anchor term of the coupling
            spring, Coulomb friction) in N, positive towards +x, held over the tick.
        encoder_error : float or array
            Encoder error in m, held.
        velocity_limit, force_limit : float
            Limits in m/s and N.

        Returns
        -------
        state : list of 7
            The state one position period later.
        commands : list of 1 + velocity_ticks
            The unclipped velocity command (m/s) and the unclipped force command (N) of each velocity tick.
        saturated : bool
            Whether a limit was active.
        """
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self.plant_a
        (b00, b01), (b10, b11), (b20, b21) = self.plant_b
        x, v, i, velocity_integral, current_integral, previous_position, velocity_estimate = state
        velocity_unclipped = setpoint - self.position_gain * (x + encoder_error)
        velocity_command, active = _clip(velocity_unclipped, velocity_limit)
        saturated = bool(np.any(active))
        commands = [velocity_unclipped]
        for _ in range(self.velocity_ticks):
            velocity_estimate = (x - previous_position) / self.velocity_period
            previous_position = x
            velocity_error = velocity_command - velocity_estimate
            force_unclipped = self.velocity_gain * velocity_error + velocity_integral
            force_command, active = _clip(force_unclipped, force_limit)
            saturated = saturated or bool(np.any(active))
            winding_up = active & (velocity_error * force_unclipped > 0.0)
            velocity_integral = velocity_integral + np.where(
                winding_up, 0.0, self.velocity_integral_gain * velocity_error
            )
            commands.append(force_unclipped)
            current_command = force_command / self.force_constant
            for _ in range(self.current_ticks):
                current_error = current_command - i
                voltage = self.current_gain * current_error + current_integral
                current_integral = current_integral + self.current_integral_gain * current_error
                x, v, i = (
                    a00 * x + a01 * v + a02 * i + b00 * voltage + b01 * force,
                    a10 * x + a11 * v + a12 * i + b10 * voltage + b11 * force,
                    a20 * x + a21 * v + a22 * i + b20 * voltage + b21 * force,
                )
        return [x, v, i, velocity_integral, current_integral, previous_position, velocity_estimate], commands, saturated


@dataclass(frozen=True)
class _FrameMaps:
    """The cascade for one mass, lifted to a frame of ``N`` position ticks.

    The commands checked against the limits are the unclipped velocity command of each position tick and the
    unclipped force command of each velocity tick (``C = 1 + velocity ticks`` per position tick), each divided by
    its limit (less a rounding margin). A frame is free of active limits if every scaled command stays below 1 in
    magnitude.

    Attributes
    ----------
    cascade : _Cascade
        The per-tick law, for the tick-by-tick path.
    transition : ndarray, shape (7, 8)
        ``Phi``: frame end state from the extended start vector (7 states, encoder error m).
    input_map : ndarray, shape (7, 2 N)
        ``Gamma``: frame end state from the stacked inputs ``[setpoint (N) m/s, force (N) N]``.
    free_commands : ndarray, shape (C N, 8)
        Scaled (dimensionless) commands at every tick from the extended start vector; row ``c N + k`` is command
        ``c`` at position tick ``k``.
    input_spectra : ndarray, shape (2, C, N + 1), complex
        Real FFT (length ``2 N``, enough for a linear convolution) of the impulse responses from the two input
        sequences to the scaled commands, per m/s and per N.
    free_gains : ndarray, shape (8,)
        The largest magnitude of each column of ``free_commands``: the free response of every command stays within
        ``free_gains @ |start|``.
    input_gains : ndarray, shape (2,)
        The largest sum of magnitudes (l1 norm) of those impulse responses, over the commands, per input: with the
        inputs within ``±u`` (2,) the forced response of every command stays within ``input_gains @ u`` (Young's
        inequality).
    """

    cascade: _Cascade
    transition: NDArray[np.float64]
    input_map: NDArray[np.float64]
    free_commands: NDArray[np.float64]
    input_spectra: NDArray[np.complex128]
    free_gains: NDArray[np.float64]
    input_gains: NDArray[np.float64]

    @classmethod
    def build(cls, cascade: _Cascade, ticks: int, params: DriveParams, mass: float) -> _FrameMaps:
        """Lift ``cascade`` (plant mass ``mass``, kg) to ``ticks`` position ticks.

        Raises ConfigurationError if the closed loop is unstable.
        """
        # Columns: the 7 states, setpoint, force, encoder error.
        basis = np.eye(_STATES + 3)
        setpoint, force, encoder_error = basis[_STATES:]
        state, commands, _ = cascade.position_tick(
            list(basis[:_STATES]), setpoint, force, encoder_error, math.inf, math.inf
        )
        one_tick = np.array(state)
        command_rows = np.array(commands)
        radius = float(np.max(np.abs(np.linalg.eigvals(one_tick[:, :_STATES]))))
        if radius >= 1.0:
            raise ConfigurationError(
                f"mass = {mass!r} kg is invalid for this tuning: the closed loop is unstable (spectral radius "
                f"{radius:.6f} per position tick, allowed < 1)"
            )
        # Extended state: the encoder error stays constant over a frame.
        a_ext = np.eye(_EXTENDED)
        a_ext[:_STATES, :_STATES] = one_tick[:, :_STATES]
        a_ext[:_STATES, _STATES:] = one_tick[:, _STATES + 2 :]
        b_ext = np.zeros((_EXTENDED, 2))
        b_ext[:_STATES] = one_tick[:, _STATES : _STATES + 2]
        c_ext = np.hstack([command_rows[:, :_STATES], command_rows[:, _STATES + 2 :]])
        d_ext = command_rows[:, _STATES : _STATES + 2]

        powers = np.empty((ticks + 1, _EXTENDED, _EXTENDED))
        powers[0] = np.eye(_EXTENDED)
        for k in range(ticks):
            powers[k + 1] = a_ext @ powers[k]
        driven = powers[:ticks] @ b_ext
        # The input of tick k reaches the frame end through A^(N-1-k) B.
        input_map = np.transpose(driven[::-1, :_STATES, :], (1, 2, 0)).reshape(_STATES, 2 * ticks)
        impulse = np.empty((ticks, c_ext.shape[0], 2))
        impulse[0] = d_ext
        impulse[1:] = c_ext @ driven[: ticks - 1]

        limits = np.array([params.velocity_limit] + [params.force_limit] * cascade.velocity_ticks)
        headroom = limits * (1.0 - _LIMIT_MARGIN)
        free = np.transpose(c_ext @ powers[:ticks], (1, 0, 2)) / headroom[:, None, None]
        scaled_impulse = np.transpose(impulse, (2, 1, 0)) / headroom[:, None]
        spectra = np.fft.rfft(scaled_impulse, n=2 * ticks, axis=-1)
        free_commands = np.ascontiguousarray(free.reshape(-1, _EXTENDED))
        return cls(
            cascade=cascade,
            transition=np.ascontiguousarray(powers[ticks, :_STATES]),
            input_map=np.ascontiguousarray(input_map),
            free_commands=free_commands,
            input_spectra=spectra,
            free_gains=np.abs(free_commands).max(axis=0),
            input_gains=np.abs(scaled_impulse).sum(axis=-1).max(axis=1),
        )

    def within_limits(self, start: NDArray[np.float64], inputs: NDArray[np.float64]) -> bool:
        """Whether no limit can become active in the frame from ``start`` (8,) with the inputs (2, N).

        Decided by the predicted commands (free response plus the convolutions), unless a bound of them,
        ``free_gains @ |start| + input_gains @ max|inputs|``, is below 1 by `_BOUND_MARGIN` already: then the
        predicted commands are below 1 too, and the prediction, most of a frame's cost, is not needed.
        """
        bound = self.free_gains @ np.abs(start) + self.input_gains @ np.abs(inputs).max(axis=1)
        if bound < 1.0 - _BOUND_MARGIN:
            return True
        free = self.free_commands @ start
        ticks = inputs.shape[1]
        forced_spectrum = self.input_spectra[0] * np.fft.rfft(inputs[0], n=2 * ticks)
        # No force input in the frame (at rest, without joints): its convolution is zero.
        if inputs[1].any():
            forced_spectrum += self.input_spectra[1] * np.fft.rfft(inputs[1], n=2 * ticks)
        forced = np.fft.irfft(forced_spectrum, n=2 * ticks)
        commands = free.reshape(forced.shape[0], ticks) + forced[:, :ticks]
        return float(np.max(np.abs(commands))) < 1.0


@dataclass(frozen=True)
class FrameInputs:
    """The inputs of ``F`` consecutive frames that do not depend on the drive's state (`DriveModel.frame_inputs`).

    Attributes
    ----------
    positions : ndarray, shape (F, R, N)
        Per frame the position setpoint and, for a coupled drive (R = 2), the spring's anchor at each position
        tick, m.
    offsets : ndarray, shape (F, 2, N)
        Per frame the velocity feed-forward (m/s) and the input forces but the spring's,
        ``F_ext - F_c tanh(v_set / v_s)`` (N).
    gains : ndarray, shape (R, 1)
        The position gain ``K_p`` (1/s) and the coupling stiffness ``k_j`` (N/m) the positions enter with.
    """

    positions: NDArray[np.float64]
    offsets: NDArray[np.float64]
    gains: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.positions)


class DriveModel:
    """One drive axis (motor, guide, encoder, cascaded servo control) stepped one frame at a time.

    Parameters
    ----------
    params : DriveParams
        Motor, friction, tuning and cycle times.
    encoder : LinearEncoder
        The axis's scale; the loop sees its error, the published reading is its quantised value.
    frame_period : float
        Duration in s of one `step`, an integer multiple of ``params.position_period`` (e.g. 0.05 s = 200 ticks).
    initial_position : float
        True position in m at which the axis starts, at rest with zero current and empty integrators. The loop
        then regulates the *measured* position, so a setpoint equal to ``initial_position`` moves the axis by
        ``-error(initial_position)`` (at most the accuracy) in the first frames; hold ``state.measured_position``
        instead to start without motion.

    Raises
    ------
    ConfigurationError
        If ``frame_period`` is not a positive integer multiple of the position period, ``initial_position`` is not
        finite, or the tuned loop is unstable for ``params.mass``.
    """

    def __init__(
        self, params: DriveParams, encoder: LinearEncoder, frame_period: float, initial_position: float = 0.0
    ) -> None:
        _check_positive("frame_period", frame_period, "s")
        if not math.isfinite(initial_position):
            raise ConfigurationError(f"initial_position = {initial_position!r} m is invalid: allowed is a finite value")
        self._params = params
        self._encoder = encoder
        self._frame_period = float(frame_period)
        self._ticks = _integer_ratio("frame_period", frame_period, "position_period", params.position_period)
        self._maps_by_mass: OrderedDict[float, _FrameMaps] = OrderedDict()
        self._mass = params.mass
        self._maps = self._frame_maps(params.mass)
        self._extended = np.zeros(_EXTENDED)
        initial = np.zeros(_STATES)
        initial[[_POSITION, _PREVIOUS_POSITION]] = initial_position
        self._state = self._publish(initial, saturated=False)

    @property
    def params(self) -> DriveParams:
        """The drive's parameters."""
        return self._params

    @property
    def encoder(self) -> LinearEncoder:
        """The axis's encoder."""
        return self._encoder

    @property
    def frame_period(self) -> float:
        """Duration of one `step`, s."""
        return self._frame_period

    @property
    def ticks_per_frame(self) -> int:
        """Position-loop ticks in one frame, ``frame_period / position_period``."""
        return self._ticks

    @property
    def mass(self) -> float:
        """Current moving mass of the plant, kg."""
        return self._mass

    @property
    def state(self) -> DriveState:
        """State at the end of the last frame (at construction: the initial state)."""
        return self._state

    def set_mass(self, mass: float) -> None:
        """Change the plant's moving mass, kg, keeping the tuning (the drive's gains stay those for ``params.mass``).

        The lifted frame maps are cached per mass value (the last 64 distinct values), so alternating between a
        few masses costs no re-discretisation; a new value costs about 2 ms for a 50 ms frame.

        Raises
        ------
        ConfigurationError
            If ``mass`` is not finite and > 0, or the tuned loop is unstable with it.
        """
        _check_positive("mass", mass, "kg")
        self._maps = self._frame_maps(float(mass))
        self._mass = float(mass)

    def step(
        self,
        setpoint_position: ArrayLike,
        setpoint_velocity: ArrayLike,
        external_force: ArrayLike = 0.0,
        anchor: ArrayLike | None = None,
    ) -> DriveState:
        """Advance by exactly one frame.

        Parameters
        ----------
        setpoint_position : array_like, shape (ticks_per_frame,)
            Position setpoint in m that the position loop samples at its k-th tick of the frame, at
            ``t0 + k * position_period``.
        setpoint_velocity : array_like, shape (ticks_per_frame,)
            Velocity feed-forward in m/s at the same ticks (normally the setpoint's derivative).
        external_force : float or array_like, shape (ticks_per_frame,)
            Force on the moving mass in N, positive towards +x, held over each position tick (a float: over the
            frame).
        anchor : float or array_like, shape (ticks_per_frame,), optional
            Position in m the coupling spring pulls towards, held over each tick; required when
            ``params.coupling_stiffness > 0``.

        Returns
        -------
        DriveState
            The state at ``t0 + frame_period``; also stored as `state`.

        Raises
        ------
        ValueError
            Inputs of the wrong shape, not finite, or no anchor for a coupled drive.
        """
        return self.step_frame(self.frame_inputs(setpoint_position, setpoint_velocity, external_force, anchor), 0)

    def step_frame(self, frames: FrameInputs, index: int) -> DriveState:
        """Advance by one frame, frame ``index`` of ``frames`` (`frame_inputs`): what `step` does with that frame's
        arguments, their state-independent part computed once for many frames."""
        start, inputs, origin = self._relative(frames, index)
        maps = self._maps
        if maps.within_limits(start, inputs):
            end = maps.transition @ start + maps.input_map @ inputs.ravel()
            saturated = False
        else:
            end, saturated = self._simulate_ticks(start, inputs)
        return self._finish(end, origin, saturated)

    def step_tick_by_tick(
        self,
        setpoint_position: ArrayLike,
        setpoint_velocity: ArrayLike,
        external_force: ArrayLike = 0.0,
        anchor: ArrayLike | None = None,
    ) -> DriveState:
        """Advance by one frame with the exact tick-by-tick simulation, limits applied at every tick.

        The reference that `step` falls back to when a limit is active, and equals otherwise; parameters and
        result as in `step`. About a hundred times slower than `step`.
        """
        frames = self.frame_inputs(setpoint_position, setpoint_velocity, external_force, anchor)
        start, inputs, origin = self._relative(frames, 0)
        end, saturated = self._simulate_ticks(start, inputs)
        return self._finish(end, origin, saturated)

    def _frame_maps(self, mass: float) -> _FrameMaps:
        maps = self._maps_by_mass.get(mass)
        if maps is None:
            maps = _FrameMaps.build(_Cascade.build(self._params, mass), self._ticks, self._params, mass)
            self._maps_by_mass[mass] = maps
            if len(self._maps_by_mass) > _MASS_CACHE_SIZE:
                self._maps_by_mass.popitem(last=False)
        else:
            self._maps_by_mass.move_to_end(mass)
        return maps

    def frame_inputs(
        self,
        setpoint_position: ArrayLike,
        setpoint_velocity: ArrayLike,
        external_force: ArrayLike = 0.0,
        anchor: ArrayLike | None = None,
    ) -> FrameInputs:
        """The inputs of consecutive frames that do not depend on the drive's state, checked once (`step_frame`).

        Parameters as in `step`, for ``F`` frames: the setpoints of shape (F, ticks_per_frame) (or
        (ticks_per_frame,) for one frame); ``external_force`` and ``anchor`` a float (held over all frames), one
        frame's values (ticks_per_frame,) or one row per frame.

        Raises
        ------
        ValueError
            Inputs of the wrong shape, not finite, or no anchor for a coupled drive.
        """
        position = np.asarray(setpoint_position, dtype=float)
        velocity = np.asarray(setpoint_velocity, dtype=float)
        if position.ndim == 1 and velocity.ndim == 1:
            position, velocity = position[None], velocity[None]
        if position.ndim != 2 or position.shape[1:] != (self._ticks,) or velocity.shape != position.shape:
            raise ValueError(
                f"setpoints must have shape ({self._ticks},) (one value per position tick) or (frames, "
                f"{self._ticks}), got {np.shape(setpoint_position)} and {np.shape(setpoint_velocity)}"
            )
        params = self._params
        # -F_c tanh(v_set / v_s) + F_ext; the spring's k_j (x_anchor - origin) is added frame by frame.
        force = np.tanh(velocity / params.coulomb_smoothing_velocity)
        force *= -params.coulomb_friction
        force += self._per_tick("external_force", external_force, len(position))
        rows, gains = [position], [params.position_gain]
        if params.coupling_stiffness > 0.0:
            if anchor is None:
                raise ValueError(
                    f"an anchor position is required: coupling_stiffness = {params.coupling_stiffness!r} N/m"
                )
            rows.append(np.broadcast_to(self._per_tick("anchor", anchor, len(position)), position.shape))
            gains.append(params.coupling_stiffness)
        positions, offsets = np.stack(rows, axis=1), np.stack([velocity, force], axis=1)
        # A non-finite input makes a sum non-finite: one reduction checks all sequences.
        if not (math.isfinite(float(positions.sum())) and math.isfinite(float(offsets.sum()))):
            raise ValueError("setpoints, external_force and anchor must be finite")
        return FrameInputs(positions, offsets, np.array(gains)[:, None])

    def _relative(
        self, frames: FrameInputs, index: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Frame ``index`` of ``frames`` from the present state: the extended start vector (8,), the inputs (2, N)
        and the origin (m), the true position at the frame's start, that positions in both are relative to."""
        origin = float(self._extended[_POSITION])
        if not math.isfinite(origin):
            raise ValueError(f"the drive's position is not finite ({origin!r} m)")
        # K_p (x_set - origin) + v_set and k_j (x_anchor - origin) + (-F_c tanh(v_set / v_s) + F_ext).
        relative = np.subtract(frames.positions[index], origin)
        relative *= frames.gains
        if len(relative) == 2:
            relative += frames.offsets[index]
            inputs = relative
        else:
            inputs = frames.offsets[index].copy()
            inputs[0] += relative[0]
        start = self._extended.copy()
        start[_POSITION] = 0.0
        start[_PREVIOUS_POSITION] -= origin
        return start, inputs, origin

    def _per_tick(self, name: str, value: ArrayLike, frames: int) -> float | NDArray[np.float64]:
        """``value`` as one float per position tick (of one frame or of each of ``frames``), or one float held."""
        values = np.asarray(value, dtype=float)
        if values.ndim == 0:
            return float(values)
        if values.shape not in ((self._ticks,), (frames, self._ticks)):
            raise ValueError(f"{name} must be a float or have shape ({self._ticks},), got shape {values.shape}")
        return values

    def _simulate_ticks(
        self, start: NDArray[np.float64], inputs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool]:
        """Tick-by-tick frame with limits; return the end state (7,) and whether a limit was active."""
        cascade = self._maps.cascade
        state: list[Any] = [float(value) for value in start[:_STATES]]
        encoder_error = float(start[_STATES])
        velocity_limit, force_limit = self._params.velocity_limit, self._params.force_limit
        saturated = False
        for setpoint, force in zip(inputs[0].tolist(), inputs[1].tolist(), strict=True):
            state, _, active = cascade.position_tick(
                state, setpoint, force, encoder_error, velocity_limit, force_limit
            )
            saturated = saturated or active
        return np.array(state, dtype=float), saturated

    def _finish(self, end: NDArray[np.float64], origin: float, saturated: bool) -> DriveState:
        end[_POSITION] += origin
        end[_PREVIOUS_POSITION] += origin
        return self._publish(end, saturated)

    def _publish(self, states: NDArray[np.float64], saturated: bool) -> DriveState:
        """Store the absolute state (7,) and the encoder error at its position; return the published state."""
        values = states.tolist()
        position = values[_POSITION]
        error = float(self._encoder.error(position))
        self._extended[:_STATES] = states
        self._extended[_STATES] = error
        self._state = DriveState(
            position=position,
            velocity=values[_VELOCITY],
            force=self._params.force_constant * values[_CURRENT],
            measured_position=float(self._encoder.quantise(position + error)),
            measured_velocity=values[_VELOCITY_ESTIMATE],
            saturated=saturated,
        )
        return self._state


def other_y_axis(axis: str) -> str:
    """The Y drive that ``axis`` ("y1" or "y2") is coupled to through the bridge."""
    return {"y1": "y2", "y2": "y1"}[axis]

