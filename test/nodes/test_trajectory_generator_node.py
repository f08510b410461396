"""trajectory_generator at sim time: setpoints on the grid, phases in order on a transient-local topic, tables."""

from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from numpy.testing import assert_allclose, assert_array_equal
from ros_harness import Ros, overrides
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from flexgantry_ros.core.machine.correction import (
    CorrectionTable,
    DirectionalCorrection,
    correction_csv_text,
    correction_from_flat,
)
from flexgantry_ros.core.machine.joints import max_x_rel
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import stamp_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import StartupError
from flexgantry_ros.nodes.trajectory_generator import TrajectoryGeneratorNode
from flexgantry_ros.processes import ament_environment, package_executable

GRID_NS = 50_000_000
STEP = 5.0e-5  # m
CLOCK_STEP_NS = 250_000_000
PHASE_TOPIC = "/trajectory_generator/phase"


def _events(messages: list[DiagnosticArray]) -> list[tuple[int, PhaseEvent]]:
    return [(stamp_to_ns(m.header.stamp), PhaseEvent.from_fields({kv.key: kv.value for kv in s.values}))
            for m in messages for s in m.status]


def test_setpoints_on_the_grid_and_phases_in_order(ros: Ros) -> None:
    generator = ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(
        use_sim_time=True, x_rel_step=STEP, x_rel_max=2 * STEP, repetitions=1, dwell=0.5, start_delay=0.5)))
    setpoints: list[JointState] = []
    phases: list[DiagnosticArray] = []
    ros.probe.create_subscription(JointState, "/setpoint", setpoints.append, qos.COMMAND_STREAM)
    ros.probe.create_subscription(DiagnosticArray, PHASE_TOPIC, phases.append, qos.EVENTS)
    ros.wait_for_clock_subscribers(1)
    ros.spin_until(lambda: ros.probe.count_publishers("/setpoint") >= 1 and bool(phases), what="discovery")

    # Lockstep clock: the next step only once the setpoints up to the current one have arrived.
    t = 0
    while not any(e.kind == "done" for _, e in _events(phases)):
        t += CLOCK_STEP_NS
        assert t < 20 * 1_000_000_000, "no 'done' event after 20 s of sim time"
        ros.set_clock(t)
        ros.spin_until(lambda: bool(setpoints) and stamp_to_ns(setpoints[-1].header.stamp) >= t,  # noqa: B023
                       what=f"setpoints up to {t} ns")

    # Setpoints: every grid point k * 50 ms, none twice, none missing (the one at 0 s may precede discovery).
    stamps = [stamp_to_ns(m.header.stamp) for m in setpoints]
    first = stamps[0] // GRID_NS
    assert first <= 1
    assert stamps == [k * GRID_NS for k in range(first, first + len(stamps))]
    assert all(m.name == ["y1", "y2", "x3"] and len(m.position) == 3 and len(m.velocity) == 3 for m in setpoints)

    events = _events(phases)
    kinds = [e.kind for _, e in events]
    assert kinds[0] == "hold" and kinds[-1] == "done"
    assert kinds[1:-1] == ["dwell", "move"] * 4 + ["dwell"]
    assert [e.index for _, e in events] == list(range(len(events)))
    assert all(e.count == len(events) for _, e in events)
    # Each event is stamped with its start; phases follow each other without gaps, on the grid.
    assert all(stamp == e.start_ns for stamp, e in events)
    assert all(a.end_ns == b.start_ns for (_, a), (_, b) in zip(events, events[1:], strict=False))
    assert all(e.start_ns % GRID_NS == 0 for _, e in events)
    assert events[0][1].start_ns == 0 and events[1][1].start_ns == 500_000_000
    dwells = [e for _, e in events if e.kind == "dwell"]
    assert [e.dwell_index for e in dwells] == list(range(5))
    assert_allclose([e.x_rel_target for e in dwells], np.array([0, 1, 2, 1, 0]) * STEP, rtol=0, atol=1e-15)
    assert all(e.end_ns - e.start_ns == 500_000_000 for e in dwells)
    # Setpoints inside each dwell hold its x_rel = y1 - y2 at rest; the last setpoint is at the end of the plan.
    by_stamp = {stamp_to_ns(m.header.stamp): m for m in setpoints}
    for dwell in dwells:
        for t_ns in range(dwell.start_ns, dwell.end_ns, GRID_NS):
            if t_ns in by_stamp:
                y1, y2, _ = by_stamp[t_ns].position
                assert math.isclose(y1 - y2, dwell.x_rel_target, abs_tol=1e-12)
                assert list(by_stamp[t_ns].velocity) == [0.0, 0.0, 0.0]
    assert events[-1][1].start_ns == dwells[-1].end_ns <= stamps[-1]

    # A subscriber that joins after the events still gets every one of them, in order.
    late: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, PHASE_TOPIC, late.append, qos.EVENTS)
    ros.spin_until(lambda: len(late) >= len(phases), what="the events on a late subscription")
    ros.spin_for(0.2)
    # Compared as wire fields: x_rel_target is nan outside dwells, and nan != nan.
    assert [(t, e.to_fields()) for t, e in _events(late)] == [(t, e.to_fields()) for t, e in events]
    assert generator.dropped == {}


def _table_message(positions: list[float], y1: list[float]) -> Float64MultiArray:
    n = len(positions)
    msg = Float64MultiArray(data=[v for row in zip(positions, y1, [-c for c in y1], strict=True) for v in row])
    msg.layout.dim = [MultiArrayDimension(label="position", size=n, stride=3 * n),
                      MultiArrayDimension(label="position,y1_correction,y2_correction", size=3, stride=3)]
    return msg


#: A short sweep of two passes: three targets, two runs, x_rel = 0 (uncorrected, y1 = y2 everywhere).
SWEEP = {"profile": "sweep", "grid": 0.1, "dwell": 0.5, "repetitions": 2, "max_velocity": 0.05,
         "max_acceleration": 0.2, "sweep.start": -0.1, "sweep.interval": 0.1, "sweep.count": 3, "sweep.passes": 2}


def _first_pass(ros: Ros, **extra: object) -> tuple[TrajectoryGeneratorNode, Any, list[JointState], int]:
    """A generator of `SWEEP` run to the end of its first pass: the node, a table publisher, the setpoints so far
    and the boundary (ns), where the generator waits for a table."""
    values = {**SWEEP, **extra}
    boundary = TrajectoryGenerator(from_values(TrajectoryGeneratorParams, values), 0).setpoints.boundaries_ns[1]
    generator = ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(
        use_sim_time=True, **{k.replace(".", "__"): v for k, v in values.items()})))
    tables = ros.probe.create_publisher(Float64MultiArray, "/calibration/correction_table", qos.LATCHED)
    setpoints: list[JointState] = []
    ros.probe.create_subscription(JointState, "/setpoint", setpoints.append, qos.COMMAND_STREAM)
    ros.wait_for_clock_subscribers(1)
    ros.spin_until(lambda: tables.get_subscription_count() >= 1 and ros.probe.count_publishers("/setpoint") >= 1,
                   what="discovery")
    ros.set_clock(boundary + 5 * 10**9)
    ros.spin_until(lambda: bool(setpoints) and stamp_to_ns(setpoints[-1].header.stamp) == boundary,
                   what="the first pass")
    ros.spin_for(0.3)
    assert stamp_to_ns(setpoints[-1].header.stamp) == boundary  # waiting for the table
    return generator, tables, setpoints, boundary


def _x_rel(setpoints: list[JointState], after_ns: int = -1) -> np.ndarray:
    """y1 - y2 of the setpoints stamped after ``after_ns``, m."""
    return np.array([m.position[0] - m.position[1] for m in setpoints if stamp_to_ns(m.header.stamp) > after_ns])


@pytest.mark.fault("files")
def test_a_malformed_table_is_refused_and_the_second_pass_waits_for_a_valid_one(ros: Ros) -> None:
    generator, tables, setpoints, boundary = _first_pass(ros)
    tables.publish(_table_message([0.1, 0.0, 0.2], [1e-6, 0.0, 1e-6]))  # positions not increasing
    ros.spin_until(lambda: generator.dropped.get("/calibration/correction_table", 0) == 1, what="the refusal")
    ros.spin_for(0.3)
    assert stamp_to_ns(setpoints[-1].header.stamp) == boundary
    tables.publish(_table_message([-0.2, 0.0, 0.2], [1e-6, 0.0, 1e-6]))
    ros.spin_until(lambda: stamp_to_ns(setpoints[-1].header.stamp) == boundary + 5 * 10**9, what="the second pass")
    # The first pass ran uncorrected (y1 = y2), the second with the table: at the overrun points, 0.105 m from
    # the centre, each column gives 1e-6 m * 0.105 / 0.2, so y1 - y2 = 1.05e-6 m.
    assert not np.any(_x_rel([m for m in setpoints if stamp_to_ns(m.header.stamp) <= boundary]))
    assert_allclose(np.abs(_x_rel(setpoints, boundary)).max(), 1.05e-6, rtol=1e-6)


def test_a_direction_dependent_correction_on_the_topic_runs_the_second_pass_as_the_core_generator(ros: Ros) -> None:
    """The calibration's five-column message (correction_mode directional): the second pass applies the positive
    table moving up and the negative one moving down, setpoint for setpoint as the core's generator does."""
    generator, tables, setpoints, boundary = _first_pass(ros)
    up = CorrectionTable(np.array([-0.2, 0.0, 0.2]), np.array([1e-6, 0.0, 1e-6]), np.array([-1e-6, 0.0, -1e-6]))
    down = CorrectionTable(up.positions, -up.y1, -up.y2)
    flat = DirectionalCorrection(up, down).to_flat()
    msg = Float64MultiArray(data=list(flat.data))
    msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in flat.dims]
    tables.publish(msg)
    end = boundary + 5 * 10**9
    ros.spin_until(lambda: stamp_to_ns(setpoints[-1].header.stamp) == end, what="the second pass")
    core = TrajectoryGenerator(from_values(TrajectoryGeneratorParams, SWEEP), 0)
    core.catch_up(end)
    assert core.last_ns == boundary and core.catch_up(end).waiting_for_table
    assert core.accept_table(correction_from_flat(flat.data, flat.dims)) == 1
    batch = core.catch_up(end)
    second = [m for m in setpoints if stamp_to_ns(m.header.stamp) > boundary]
    assert [stamp_to_ns(m.header.stamp) for m in second] == batch.stamps_ns.tolist()
    assert_array_equal(np.array([m.position for m in second]).T, batch.positions)
    x_rel = _x_rel(second)
    assert x_rel.max() > 1e-7 and x_rel.min() < -1e-7  # both tables were applied
    assert generator.dropped == {}


@pytest.mark.fault("files")
def test_an_unreadable_correction_file_leaves_the_generator_running_uncorrected(ros: Ros, tmp_path: Path) -> None:
    bad = tmp_path / "table.csv"
    bad.write_text("position,y1_correction,y2_correction\n0.0,nan,0.0\n")
    assert not np.any(_x_rel(_first_setpoints(ros, bad)))


def _first_setpoints(ros: Ros, correction_file: Path) -> list[JointState]:
    """The first second of setpoints of a sweep generator started with ``correction_file``."""
    ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(
        use_sim_time=True, profile="sweep", grid=0.1, correction_file=str(correction_file))))
    setpoints: list[JointState] = []
    ros.probe.create_subscription(JointState, "/setpoint", setpoints.append, qos.COMMAND_STREAM)
    ros.wait_for_clock_subscribers(1)
    ros.spin_until(lambda: ros.probe.count_publishers("/setpoint") >= 1, what="discovery")
    ros.set_clock(10**9)
    ros.spin_until(lambda: bool(setpoints) and stamp_to_ns(setpoints[-1].header.stamp) == 10**9, what="setpoints")
    return setpoints


def _valid_csv() -> str:
    return correction_csv_text(CorrectionTable(np.array([-0.2, 0.0, 0.2]), np.array([1e-6, 0.0, 1e-6]),
                                               np.array([-1e-6, 0.0, -1e-6]), 1.4))


# Issue 9: each of these crashed the generator with a traceback (or, the last, was sent as setpoints).
BAD_FILES = {
    "binary": ("table.yaml", b"\x89PNG\r\n\x1a\n\x00\xff"),
    "latin-1": ("table.csv", _valid_csv().replace("# units: m", "# units: \u00b5m").encode("latin-1")),
    "non-numeric header field": ("table.csv", _valid_csv().replace("# count: 3", "# count: three").encode()),
    "malformed YAML": ("table.yaml", b"correction_table: {count: [3\n"),
    "1e6 m corrections": ("table.csv", _valid_csv().replace("0,0,0", "0,1e6,-1e6").encode()),
}


@pytest.mark.fault("files")
@pytest.mark.parametrize("case", BAD_FILES.values(), ids=BAD_FILES.keys())
def test_a_bad_correction_file_leaves_the_generator_running_uncorrected(ros: Ros, tmp_path: Path,
                                                                        case: tuple[str, bytes]) -> None:
    name, data = case
    path = tmp_path / name
    path.write_bytes(data)
    assert not np.any(_x_rel(_first_setpoints(ros, path)))


def test_the_valid_file_of_these_cases_is_taken(ros: Ros, tmp_path: Path) -> None:
    path = tmp_path / "table.csv"
    path.write_text(_valid_csv(), encoding="utf-8")
    assert "\n0,0,0\n" in path.read_text()  # the row the 1e6 case edits
    # The sweep starts below the table, which holds its end values there: y1 - y2 = 2 * 1e-6 m.
    assert_allclose(_x_rel(_first_setpoints(ros, path)), 2e-6, rtol=1e-9)


@pytest.mark.fault("protections")
def test_a_table_beyond_the_skew_limit_of_the_configuration_is_refused_on_the_topic(ros: Ros) -> None:
    generator, tables, setpoints, boundary = _first_pass(ros, configuration="2b")
    limit = max_x_rel("2b")
    # |y1 - y2| = 2 * y1: just beyond the limit, then just within.
    tables.publish(_table_message([-0.2, 0.0, 0.2], [0.0, 0.51 * limit, 0.0]))
    ros.spin_until(lambda: generator.dropped.get("/calibration/correction_table", 0) == 1, what="the refusal")
    ros.spin_for(0.3)
    assert stamp_to_ns(setpoints[-1].header.stamp) == boundary  # still waiting
    tables.publish(_table_message([-0.2, 0.0, 0.2], [0.0, 0.49 * limit, 0.0]))
    ros.spin_until(lambda: stamp_to_ns(setpoints[-1].header.stamp) > boundary, what="the second pass")


@pytest.mark.fault("files")
def test_a_bad_correction_file_is_one_log_line_and_the_process_runs_on(tmp_path: Path) -> None:
    """As a process: the error is one line naming the file and the reason; no traceback; still running."""
    path = tmp_path / "table.yaml"
    path.write_bytes(b"\x00\x01\xff\xfe")
    env = ament_environment()
    proc = subprocess.Popen([str(package_executable("trajectory_generator", env)), "--ros-args", "-p",
                             f"correction_file:={path}"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # until the node has started: the line that ends its __init__
            lines.append(line)
            if " profile: " in line:
                break
        assert proc.poll() is None, "".join(lines)
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=15)
    output = "".join(lines) + rest
    assert proc.returncode == 0, output
    assert "Traceback" not in output
    refused = [line for line in output.splitlines() if "correction table refused, running uncorrected" in line]
    assert len(refused) == 1 and f"{path}: not a UTF-8 text file" in refused[0], output


@pytest.mark.fault("arguments")
def test_a_profile_of_unbounded_work_is_refused_at_start(ros: Ros) -> None:
    """Issue 9: x_rel_step 1e-9 m with x_rel_max 0.05 m (both in range) reached 2.7 GB in 13 s with no output."""
    start = time.perf_counter()
    with pytest.raises(StartupError, match="gives 50000000 levels: at most 10000"):
        TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(x_rel_step=1e-9, x_rel_max=0.05))
    assert time.perf_counter() - start < 5.0


@pytest.mark.fault("protections")
def test_a_stop_request_or_a_drive_trip_ends_the_experiment_with_a_stopped_phase(ros: Ros) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from std_srvs.srv import Trigger

    from flexgantry_ros.nodes.diagnostics import DIAGNOSTICS_TOPIC

    def start() -> tuple[list[DiagnosticArray], list[JointState]]:
        ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(
            use_sim_time=True, x_rel_step=STEP, x_rel_max=4 * STEP, repetitions=1, dwell=0.5, start_delay=0.5)))
        phases: list[DiagnosticArray] = []
        setpoints: list[JointState] = []
        ros.probe.create_subscription(DiagnosticArray, PHASE_TOPIC, phases.append, qos.EVENTS)
        ros.probe.create_subscription(JointState, "/setpoint", setpoints.append, qos.COMMAND_STREAM)
        ros.wait_for_clock_subscribers(1)
        ros.spin_until(lambda: ros.probe.count_publishers("/setpoint") >= 1 and bool(phases), what="discovery")
        ros.set_clock(1_500_000_000)
        ros.spin_until(lambda: bool(setpoints) and stamp_to_ns(setpoints[-1].header.stamp) >= 1_500_000_000,
                       what="setpoints up to 1.5 s")
        return phases, setpoints

    phases, setpoints = start()
    client = ros.probe.create_client(Trigger, "/trajectory_generator/stop")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    ros.spin_until(future.done, what="the stop service")
    assert future.result().success and "stopped at 1.500 s: stop requested" in future.result().message
    ros.set_clock(3_000_000_000)
    ros.spin_until(lambda: any(e.kind == "stopped" for _, e in _events(phases)), what="the stopped phase")
    ros.spin_until(lambda: stamp_to_ns(setpoints[-1].header.stamp) >= 3_000_000_000, what="setpoints up to 3 s")
    events = [e for _, e in _events(phases)]
    stopped = events[-1]
    assert stopped.kind == "stopped" and stopped.start_ns == 1_500_000_000 and "stop requested" in stopped.reason
    assert stopped.index == events[-2].index + 1 and not any(e.kind == "done" for e in events)
    held = [m.position for m in setpoints if stamp_to_ns(m.header.stamp) > 1_500_000_000]
    assert held and all(p == held[0] for p in held)  # the setpoints hold from the stop on

    # A drive's trip (an ERROR with its trip on /diagnostics) stops a second experiment at the trip's instant.
    for node in list(ros.nodes):
        if isinstance(node, TrajectoryGeneratorNode):
            ros.remove(node)
    phases.clear()
    ros.spin_until(lambda: ros.probe.count_publishers("/setpoint") == 0, what="the first generator to go")
    phases, _ = start()
    diagnostics = ros.probe.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos.LATCHED)
    trip = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="/y2/drive_emulator", hardware_id="y2",
                            message="tripped", values=[KeyValue(key=k, value=v) for k, v in {
                                "tripped": "following_error", "tripped_at_ns": "1200000000",
                                "trip_reason": "following error 2.000 mm beyond the limit 1.000 mm"}.items()])
    diagnostics.publish(DiagnosticArray(status=[trip]))
    ros.spin_until(lambda: any(e.kind == "stopped" for _, e in _events(phases)), what="the stopped phase")
    stopped = [e for _, e in _events(phases)][-1]
    assert stopped.start_ns == 1_200_000_000 and stopped.reason.startswith("y2 tripped: following error 2.000 mm")


@pytest.mark.fault("protections")
def test_done_waits_for_the_drives_so_a_trip_they_report_before_the_end_stops_the_experiment(ros: Ros) -> None:
    """The setpoints go out a clock step ahead of the drives: ``done`` waits until both Y drives' encoders read past
    the plan's end, and a trip before the end, reported before those readings, stops the experiment instead. The
    generator used to announce done with the setpoints, and to ignore a trip after it."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from flexgantry_ros.core.interfaces import ENCODER_TOPICS
    from flexgantry_ros.nodes.diagnostics import DIAGNOSTICS_TOPIC

    diagnostics = ros.probe.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos.LATCHED)
    encoders: dict[str, Any] = {}

    def start() -> tuple[TrajectoryGeneratorNode, list[DiagnosticArray]]:
        # New encoder publishers for each generator: they keep their readings for late subscribers.
        for axis, topic in ENCODER_TOPICS.items():
            if axis in encoders:
                ros.probe.destroy_publisher(encoders[axis])
            encoders[axis] = ros.probe.create_publisher(JointState, topic, qos.SENSOR_STREAM)
        node = ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=overrides(
            use_sim_time=True, x_rel_step=STEP, x_rel_max=2 * STEP, repetitions=1, dwell=0.5, start_delay=0.5)))
        phases: list[DiagnosticArray] = []
        ros.probe.create_subscription(DiagnosticArray, PHASE_TOPIC, phases.append, qos.EVENTS)
        ros.wait_for_clock_subscribers(1)
        # As in the suite, the drives' publishers are matched before they report.
        ros.spin_until(lambda: bool(phases) and all(node.count_publishers(t) for t in (*ENCODER_TOPICS.values(),
                                                                                       DIAGNOSTICS_TOPIC)),
                       what="discovery")
        return node, phases

    def reading(axis: str, stamp_ns: int) -> JointState:
        msg = JointState(name=[axis], position=[0.0], velocity=[0.0], effort=[0.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        return msg

    node, phases = start()
    end = node._generator.end_ns
    ros.set_clock(end + 20 * CLOCK_STEP_NS)  # a step past the end: every setpoint and phase but done published
    ros.spin_until(lambda: node._generator.last_ns >= end, what="the setpoints up to the end")
    encoders["y1"].publish(reading("y1", end))
    encoders["y2"].publish(reading("y2", end - GRID_NS))
    ros.spin_for(0.3)
    assert [e.kind for _, e in _events(phases)][-1] == "dwell"
    encoders["y2"].publish(reading("y2", end))
    ros.spin_until(lambda: any(e.kind == "done" for _, e in _events(phases)), what="done once both drives are there")

    # A drive that trips before the end reports it before its readings after the trip: the experiment stops there.
    ros.remove(node)
    phases.clear()
    ros.spin_until(lambda: ros.probe.count_publishers(PHASE_TOPIC) == 0, what="the first generator to go")
    node, phases = start()
    end = node._generator.end_ns
    ros.set_clock(end + 20 * CLOCK_STEP_NS)
    ros.spin_until(lambda: node._generator.last_ns >= end, what="the setpoints up to the end")
    at = end - 10 * GRID_NS
    trip = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="/y1/drive_emulator", hardware_id="y1",
                            message="tripped", values=[KeyValue(key=k, value=v) for k, v in {
                                "tripped": "skew", "tripped_at_ns": str(at),
                                "trip_reason": "skew x1 - x2 = 0.200 mm beyond the joints' limit 0.170 mm"}.items()])
    diagnostics.publish(DiagnosticArray(status=[trip]))
    for axis in encoders:
        encoders[axis].publish(reading(axis, end))
    ros.spin_until(lambda: any(e.kind == "stopped" for _, e in _events(phases)), what="the stopped phase")
    ros.spin_for(0.3)
    events = [e for _, e in _events(phases)]
    assert events[-1].kind == "stopped" and events[-1].start_ns == at and "done" not in [e.kind for e in events]
    assert events[-1].reason.startswith("y1 tripped: skew")
