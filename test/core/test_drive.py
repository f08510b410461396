"""Tests of the drive model: closed-loop behaviour, exactness of the lifted stepping, limits, mass changes."""

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.drive import DriveModel, DriveParams, DriveState
from flexgantry_ros.core.machine.encoder import EncoderParams, LinearEncoder

# A Y drive (share of the gantry, UXX6N) and the X drive (slide, UM6N); limits are plausible drive settings.
Y_DRIVE = DriveParams(mass=22.5, force_limit=1000.0, velocity_limit=0.5)
X_DRIVE = DriveParams(mass=12.3, force_limit=400.0, velocity_limit=0.5)
DRIVES = pytest.mark.parametrize("params", [Y_DRIVE, X_DRIVE], ids=["Y", "X"])
Y_SCALE = EncoderParams(resolution=1e-9, accuracy=5e-6, travel_min=0.0, travel_max=0.7)
IDEAL_SCALE = dataclasses.replace(Y_SCALE, accuracy=0.0)
STEP = 25e-6  # m, the paper's step of each Y drive (relative step 0.05 mm split over both)


def ideal_encoder() -> LinearEncoder:
    return LinearEncoder(IDEAL_SCALE, np.random.default_rng(0))


def hold(drive: DriveModel, position: float, frames: int, external_force: float = 0.0) -> list[DriveState]:
    """Step ``frames`` frames holding ``position``; return the states at the frame ends."""
    n = drive.ticks_per_frame
    return [drive.step(np.full(n, position), np.zeros(n), external_force) for _ in range(frames)]


def state_vector(state: DriveState) -> np.ndarray:
    return np.array([state.position, state.velocity, state.force, state.measured_position, state.measured_velocity])


@DRIVES
def test_small_step_settles_quickly_without_overshoot(params: DriveParams) -> None:
    start = 0.2
    drive = DriveModel(params, ideal_encoder(), frame_period=1e-3, initial_position=start)
    moved = np.array([s.position for s in hold(drive, start + STEP, 200)]) - start
    time = np.arange(1, 201) * 1e-3
    outside = np.nonzero(np.abs(moved - STEP) > 0.01 * STEP)[0]
    settling_time = time[outside[-1] + 1]
    assert settling_time <= 0.06
    assert np.max(moved) <= 1.005 * STEP
    # At rest again: position within one encoder step of the setpoint, velocity and force gone.
    assert_allclose(moved[-1], STEP, rtol=0.0, atol=1e-9)
    assert_allclose(drive.state.measured_position, start + STEP, rtol=0.0, atol=1e-9)
    assert abs(drive.state.velocity) < 1e-6
    assert not drive.state.saturated


def test_frame_length_does_not_change_the_trajectory() -> None:
    short = DriveModel(Y_DRIVE, ideal_encoder(), frame_period=1e-3, initial_position=0.2)
    long = DriveModel(Y_DRIVE, ideal_encoder(), frame_period=50e-3, initial_position=0.2)
    short_states = hold(short, 0.2 + STEP, 100)
    long_states = hold(long, 0.2 + STEP, 2)
    for long_state, short_state in zip(long_states, short_states[49::50], strict=True):
        assert_allclose(state_vector(long_state)[[0, 1, 4]], state_vector(short_state)[[0, 1, 4]], rtol=0, atol=1e-12)
        assert_allclose(long_state.force, short_state.force, rtol=0.0, atol=1e-8)


@pytest.mark.parametrize("external_force", [150.0, -80.0])
def test_integral_action_removes_static_error_under_constant_force(external_force: float) -> None:
    encoder = LinearEncoder(Y_SCALE, np.random.default_rng(5))
    drive = DriveModel(Y_DRIVE, encoder, frame_period=0.05, initial_position=0.3)
    setpoint = 0.3 + 10e-6
    hold(drive, setpoint, 10)
    disturbed = hold(drive, setpoint, 20, external_force)
    # The force first pushes the axis off (proportional action alone would leave F / (K_v K_p), 74 nm at 150 N) ...
    assert abs(disturbed[0].position + float(encoder.error(disturbed[0].position)) - setpoint) > 1e-9
    # ... and the integrator brings the measured position back; the motor force carries the load.
    final = disturbed[-1]
    assert_allclose(final.measured_position, setpoint, rtol=0.0, atol=Y_SCALE.resolution)
    assert_allclose(final.position + float(encoder.error(final.position)), setpoint, rtol=0.0, atol=1e-12)
    assert_allclose(final.force, -external_force, rtol=1e-9)
    assert abs(final.position - setpoint) <= Y_SCALE.accuracy


def test_ramp_with_velocity_feed_forward_is_tracked_with_small_following_error() -> None:
    speed, start = 0.02, 0.1
    following_error: dict[bool, list[float]] = {}
    for feed_forward in (True, False):
        drive = DriveModel(Y_DRIVE, ideal_encoder(), frame_period=0.05, initial_position=start)
        n = drive.ticks_per_frame
        following_error[feed_forward] = []
        for frame in range(10):
            t = (frame * n + np.arange(n)) * Y_DRIVE.position_period
            state = drive.step(start + speed * t, np.full(n, speed if feed_forward else 0.0))
            assert not state.saturated
            following_error[feed_forward].append(start + speed * (t[-1] + Y_DRIVE.position_period) - state.position)
    # With feed-forward only the start of the ramp (a velocity step) leaves a transient: 0.1 µm after one frame.
    assert abs(following_error[True][0]) < 0.2e-6
    assert np.max(np.abs(following_error[True][1:])) < 1e-9
    assert abs(following_error[True][-1]) < 1e-12
    # Without it the P loop lags by v / K_p, 0.17 mm here.
    assert_allclose(following_error[False][-1], speed / Y_DRIVE.position_gain, rtol=1e-6)


def test_coulomb_friction_follows_the_commanded_direction() -> None:
    speed = -0.01
    drive = DriveModel(Y_DRIVE, ideal_encoder(), frame_period=0.05, initial_position=0.4)
    n = drive.ticks_per_frame
    for frame in range(8):
        t = (frame * n + np.arange(n)) * Y_DRIVE.position_period
        drive.step(0.4 + speed * t, np.full(n, speed))
    expected = Y_DRIVE.viscous_friction * speed + Y_DRIVE.coulomb_friction * np.tanh(
        speed / Y_DRIVE.coulomb_smoothing_velocity
    )
    assert_allclose(drive.state.force, expected, rtol=1e-6)
    assert_allclose(drive.state.velocity, speed, rtol=1e-9)
    assert_allclose(drive.state.measured_velocity, speed, rtol=1e-9)


@pytest.mark.parametrize("frame_period", [250e-6, 5e-3, 50e-3])
@pytest.mark.parametrize("mass", [22.5, 31.0])
def test_lifted_stepping_equals_the_tick_by_tick_reference(frame_period: float, mass: float) -> None:
    encoder = LinearEncoder(Y_SCALE, np.random.default_rng(2))
    lifted = DriveModel(Y_DRIVE, encoder, frame_period, initial_position=0.35)
    reference = DriveModel(Y_DRIVE, encoder, frame_period, initial_position=0.35)
    lifted.set_mass(mass)
    reference.set_mass(mass)
    n = lifted.ticks_per_frame
    rng = np.random.default_rng(17)
    for _ in range(6):
        # Moving setpoints with a velocity feed-forward of either sign, a step and a force each frame.
        velocity = rng.normal(0.0, 5e-3) + np.cumsum(rng.normal(0.0, 1e-4, n))
        position = lifted.state.position + rng.normal(0.0, 20e-6) + np.cumsum(velocity) * Y_DRIVE.position_period
        force = rng.normal(0.0, 50.0)
        a = lifted.step(position, velocity, force)
        b = reference.step_tick_by_tick(position, velocity, force)
        assert not a.saturated and not b.saturated
        # Rounding only: ~1e-16 relative to the states, a few 1e-12 N on the force (integrators of ~1e2 N).
        assert_allclose(a.position, b.position, rtol=0.0, atol=1e-13)
        assert_allclose(a.velocity, b.velocity, rtol=0.0, atol=1e-13)
        assert_allclose(a.measured_velocity, b.measured_velocity, rtol=0.0, atol=1e-12)
        assert_allclose(a.force, b.force, rtol=0.0, atol=1e-9)
        assert a.measured_position == b.measured_position


COUPLED = dataclasses.replace(Y_DRIVE, coupling_stiffness=1.25e5)  # the monolithic 1a joints' k_rot / d_G^2


@pytest.mark.parametrize("frame_period", [5e-3, 50e-3])
def test_lifted_stepping_with_coupling_spring_and_varying_force_equals_the_reference(frame_period: float) -> None:
    encoder = LinearEncoder(Y_SCALE, np.random.default_rng(3))
    lifted = DriveModel(COUPLED, encoder, frame_period, initial_position=0.35)
    reference = DriveModel(COUPLED, encoder, frame_period, initial_position=0.35)
    n = lifted.ticks_per_frame
    rng = np.random.default_rng(5)
    for _ in range(6):
        velocity = rng.normal(0.0, 5e-3) + np.cumsum(rng.normal(0.0, 1e-4, n))
        position = lifted.state.position + rng.normal(0.0, 20e-6) + np.cumsum(velocity) * Y_DRIVE.position_period
        anchor = 0.35 + rng.normal(0.0, 0.4e-3) + np.cumsum(rng.normal(0.0, 1e-7, n))
        force = rng.normal(0.0, 20.0, n)
        a = lifted.step(position, velocity, force, anchor)
        b = reference.step_tick_by_tick(position, velocity, force, anchor)
        assert not a.saturated and not b.saturated
        assert_allclose(state_vector(a)[[0, 1, 4]], state_vector(b)[[0, 1, 4]], rtol=0.0, atol=1e-12)
        assert_allclose(a.force, b.force, rtol=0.0, atol=1e-9)


def test_limits_are_reported_as_the_reference_meets_them_from_far_below_to_beyond() -> None:
    """Most frames are cleared by a bound of the commands, those near a limit by the predicted commands, the rest
    run tick by tick: over jumps from 1 µm to 3 mm a frame is reported saturated exactly where the reference is."""
    rng = np.random.default_rng(11)
    saturated = []
    for jump in np.geomspace(1e-6, 3e-3, 30):
        lifted = DriveModel(COUPLED, LinearEncoder(Y_SCALE, np.random.default_rng(4)), 5e-3, initial_position=0.3)
        reference = DriveModel(COUPLED, LinearEncoder(Y_SCALE, np.random.default_rng(4)), 5e-3, initial_position=0.3)
        n = lifted.ticks_per_frame
        for _ in range(2):
            velocity = rng.normal(0.0, 1e-3) + np.cumsum(rng.normal(0.0, 1e-5, n))
            position = lifted.state.position + jump + np.cumsum(velocity) * Y_DRIVE.position_period
            anchor = 0.3 + rng.normal(0.0, jump) + np.cumsum(rng.normal(0.0, 1e-7, n))
            force = rng.normal(0.0, 20.0, n)
            a = lifted.step(position, velocity, force, anchor)
            b = reference.step_tick_by_tick(position, velocity, force, anchor)
            saturated.append(a.saturated)
            assert a.saturated == b.saturated
            assert_allclose(state_vector(a)[[0, 1, 4]], state_vector(b)[[0, 1, 4]], rtol=0.0, atol=1e-12)
    first_frames = saturated[::2]  # the frames of the jumps; the second ones settle
    assert not any(first_frames[:15]) and all(first_frames[-5:])


@pytest.mark.parametrize("params", [Y_DRIVE, COUPLED], ids=["uncoupled", "coupled"])
def test_frames_prepared_at_once_step_as_frame_by_frame_to_the_last_bit(params: DriveParams) -> None:
    encoder = LinearEncoder(Y_SCALE, np.random.default_rng(6))
    one_by_one = DriveModel(params, encoder, 5e-3, initial_position=0.35)
    prepared = DriveModel(params, encoder, 5e-3, initial_position=0.35)
    n, frames = one_by_one.ticks_per_frame, 8
    rng = np.random.default_rng(9)
    velocity = rng.normal(0.0, 5e-3, (frames, 1)) + np.cumsum(rng.normal(0.0, 1e-4, (frames, n)), axis=1)
    velocity[2] = 0.0  # at rest: the friction's sign of zero
    position = 0.35 + np.cumsum(velocity, axis=1) * params.position_period
    force = rng.normal(0.0, 20.0, (frames, n))
    anchor = 0.35 + rng.normal(0.0, 0.4e-3, (frames, n)) if params.coupling_stiffness > 0.0 else None
    inputs = prepared.frame_inputs(position, velocity, force, anchor)
    assert len(inputs) == frames
    for j in range(frames):
        a = one_by_one.step(position[j], velocity[j], force[j], None if anchor is None else anchor[j])
        b = prepared.step_frame(inputs, j)
        assert state_vector(a).tobytes() == state_vector(b).tobytes() and a.saturated == b.saturated
    with pytest.raises(ValueError, match="shape"):
        prepared.frame_inputs(position, velocity[:-1], force, anchor)
    with pytest.raises(ValueError, match="external_force"):
        prepared.frame_inputs(position, velocity, force[:-1], anchor)


def test_coupling_spring_is_held_by_the_motor_at_rest() -> None:
    """At rest the integrator supplies the spring force k (x - anchor): the drive's effort shows the reaction."""
    drive = DriveModel(COUPLED, ideal_encoder(), frame_period=50e-3, initial_position=0.2)
    n = drive.ticks_per_frame
    anchor = 0.2 - 0.8e-3
    for _ in range(20):
        state = drive.step(np.full(n, 0.2), np.zeros(n), anchor=np.full(n, anchor))
    assert_allclose(state.position, 0.2, rtol=0.0, atol=1e-10)
    assert_allclose(state.force, COUPLED.coupling_stiffness * (0.2 - anchor), rtol=1e-6)
    # An array of one constant and the scalar are the same input.
    again = DriveModel(COUPLED, ideal_encoder(), frame_period=50e-3, initial_position=0.2)
    for _ in range(20):
        scalar = again.step(np.full(n, 0.2), np.zeros(n), 0.0, anchor)
    assert state_vector(scalar).tolist() == state_vector(state).tolist()


def test_coupled_drive_needs_an_anchor_and_per_tick_inputs_of_the_frame_length() -> None:
    drive = DriveModel(COUPLED, ideal_encoder(), frame_period=5e-3, initial_position=0.2)
    n = drive.ticks_per_frame
    with pytest.raises(ValueError, match="anchor"):
        drive.step(np.full(n, 0.2), np.zeros(n))
    with pytest.raises(ValueError, match="external_force"):
        drive.step(np.full(n, 0.2), np.zeros(n), np.zeros(n + 1), 0.2)
    with pytest.raises(ValueError, match="finite"):
        drive.step(np.full(n, 0.2), np.zeros(n), 0.0, np.nan)


def jump_setpoint(amplitude: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A position jump (m): the force peaks at the first velocity tick, through the direct feed-through."""
    return np.full(t.shape, 0.2 + amplitude), np.zeros(t.shape)


def acceleration_setpoint(amplitude: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Constant acceleration (m/s²) from rest: the force builds up over many ticks, through the impulse response."""
    return 0.2 + 0.5 * amplitude * t**2, amplitude * t


@pytest.mark.parametrize(
    ("setpoint", "amplitudes"),
    [(jump_setpoint, np.linspace(0.4e-3, 0.6e-3, 21)), (acceleration_setpoint, np.linspace(25.0, 40.0, 21))],
    ids=["jump", "acceleration"],
)
def test_limit_detection_agrees_with_the_reference_around_the_threshold(
    setpoint: Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]], amplitudes: np.ndarray
) -> None:
    first_frame_saturated = []
    for amplitude in amplitudes:
        lifted = DriveModel(Y_DRIVE, ideal_encoder(), 5e-3, initial_position=0.2)
        reference = DriveModel(Y_DRIVE, ideal_encoder(), 5e-3, initial_position=0.2)
        n = lifted.ticks_per_frame
        for frame in range(3):
            position, velocity = setpoint(amplitude, (frame * n + np.arange(n)) * Y_DRIVE.position_period)
            a = lifted.step(position, velocity)
            b = reference.step_tick_by_tick(position, velocity)
            assert a.saturated == b.saturated
            assert_allclose(state_vector(a), state_vector(b), rtol=0.0, atol=1e-9)
            if frame == 0:
                first_frame_saturated.append(a.saturated)
    # The amplitudes span the force limit: the small ones stay linear, the large ones hit it.
    assert not first_frame_saturated[0] and first_frame_saturated[-1]


@DRIVES
def test_large_jump_runs_into_the_limits_and_reports_it(params: DriveParams) -> None:
    start, target = 0.1, 0.13
    drive = DriveModel(params, ideal_encoder(), frame_period=params.position_period, initial_position=start)
    states = hold(drive, target, 1200)  # 0.3 s, one state per position tick
    force = np.array([s.force for s in states])
    velocity = np.array([s.velocity for s in states])
    saturated = np.array([s.saturated for s in states])
    # The commands are clipped; the current loop follows its command without overshoot, the velocity loop's PI
    # overshoots its limited command by about 1.5 %.
    assert np.max(np.abs(force)) <= params.force_limit
    assert np.max(np.abs(force)) >= 0.98 * params.force_limit
    assert np.max(np.abs(velocity)) <= 1.02 * params.velocity_limit
    # Cruising at the velocity limit for most of the 30 mm: without the limit the P loop would ask K_p * 30 mm.
    assert np.count_nonzero(np.abs(velocity - params.velocity_limit) < 1e-3 * params.velocity_limit) > 100
    assert saturated[:100].all()
    assert not saturated[-100:].any()
    assert_allclose(states[-1].position, target, rtol=0.0, atol=1e-9)


def test_set_mass_changes_the_dynamics_and_is_reproducible() -> None:
    def response(mass: float | None, drive: DriveModel | None = None) -> np.ndarray:
        drive = drive or DriveModel(Y_DRIVE, ideal_encoder(), frame_period=1e-3, initial_position=0.2)
        if mass is not None:
            drive.set_mass(mass)
        return np.array([s.position for s in hold(drive, 0.2 + STEP, 30)]) - 0.2

    nominal = response(None)
    heavy = response(2.0 * Y_DRIVE.mass)
    # Heavier with unchanged gains: slower rise.
    assert heavy[4] < 0.9 * nominal[4]
    assert_array_equal(response(2.0 * Y_DRIVE.mass), heavy)

    drive = DriveModel(Y_DRIVE, ideal_encoder(), frame_period=1e-3, initial_position=0.2)
    drive.set_mass(2.0 * Y_DRIVE.mass)
    drive.set_mass(Y_DRIVE.mass)
    assert drive.mass == Y_DRIVE.mass
    assert_array_equal(response(None, drive), nominal)


def test_initial_state_and_holding_the_initial_reading() -> None:
    encoder = LinearEncoder(Y_SCALE, np.random.default_rng(9))
    drive = DriveModel(Y_DRIVE, encoder, frame_period=0.05, initial_position=0.25)
    initial = drive.state
    assert initial.position == 0.25 and initial.velocity == 0.0 and initial.force == 0.0
    assert initial.measured_position == float(encoder.read(0.25))
    assert not initial.saturated
    assert drive.ticks_per_frame == 200
    # Holding the initial reading keeps the axis where it is (to within the reading's quantisation).
    final = hold(drive, initial.measured_position, 20)[-1]
    assert abs(final.position - 0.25) <= Y_SCALE.resolution


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass", -1.0),
        ("mass", 0.0),
        ("force_limit", 0.0),
        ("velocity_limit", float("nan")),
        ("viscous_friction", -1.0),
        ("coupling_stiffness", -1.0),
        ("inductance", -1e-3),
        ("velocity_period", 100e-6),
        ("position_period", 300e-6),
        ("current_bandwidth", 5000.0),
    ],
)
def test_invalid_drive_parameters_are_refused_naming_the_parameter(field: str, value: float) -> None:
    with pytest.raises(ConfigurationError, match=field):
        dataclasses.replace(Y_DRIVE, **{field: value})


@pytest.mark.parametrize("frame_period", [0.0501, 0.0, -0.05, 1e-4])
def test_frame_period_must_be_a_multiple_of_the_position_period(frame_period: float) -> None:
    with pytest.raises(ConfigurationError, match="frame_period"):
        DriveModel(Y_DRIVE, ideal_encoder(), frame_period)


def test_unusable_masses_and_setpoints_are_refused() -> None:
    drive = DriveModel(Y_DRIVE, ideal_encoder(), 0.05)
    with pytest.raises(ConfigurationError, match="mass"):
        drive.set_mass(-3.0)
    with pytest.raises(ConfigurationError, match="unstable"):
        drive.set_mass(0.05 * Y_DRIVE.mass)
    assert drive.mass == Y_DRIVE.mass
    with pytest.raises(ValueError, match="shape"):
        drive.step(np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match="finite"):
        drive.step(np.full(200, np.nan), np.zeros(200))
