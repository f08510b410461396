"""drive_emulator at sim time: bad setpoints are dropped and counted, good ones keep the drive running."""

from __future__ import annotations

import numpy as np
from ros_harness import Ros, overrides, stamp_ns
from sensor_msgs.msg import JointState

from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import set_stamp
from flexgantry_ros.nodes.drive_emulator import DriveEmulatorNode

FRAME_NS = 50_000_000  # publish_period 0.05 s
TARGET = 20e-6  # m


def _setpoint(t_ns: int, names: list[str], position: list[float], velocity: list[float] | None = None) -> JointState:
    msg = JointState(name=names, position=position, velocity=velocity or [])
    set_stamp(msg.header.stamp, t_ns)
    return msg


def test_bad_setpoints_are_dropped_and_counted(ros: Ros) -> None:
    drive = ros.add(DriveEmulatorNode(context=ros.context, namespace="y1",
                                      parameter_overrides=overrides(axis="y1", use_sim_time=True)))
    setpoints = ros.probe.create_publisher(JointState, "/setpoint", qos.COMMAND_STREAM)
    states: list[JointState] = []
    ros.probe.create_subscription(JointState, "/y1/joint_states", states.append, qos.SENSOR_STREAM)
    ros.wait_for_clock_subscribers(1)
    ros.spin_until(lambda: setpoints.get_subscription_count() >= 1
                   and ros.probe.count_publishers("/y1/joint_states") >= 1, what="discovery")

    bad = [
        _setpoint(FRAME_NS, ["y1"], [float("nan")]),
        _setpoint(FRAME_NS, ["z9"], [0.0]),
        _setpoint(FRAME_NS, ["y1"], [0.0, 0.0]),
        _setpoint(FRAME_NS, ["y1"], [0.0], [0.0, 1.0]),
    ]
    for msg in bad:
        setpoints.publish(msg)
    ros.spin_until(lambda: drive.dropped.get("/setpoint", 0) == len(bad), what="the bad setpoints to be dropped")

    # The drive still runs: a good setpoint stream (a step to TARGET, with a bad sample in between) moves it.
    end_ns = 40 * FRAME_NS
    for k in range(1, 41):
        setpoints.publish(_setpoint(k * FRAME_NS, ["y1", "y2", "x3"], [TARGET, -TARGET, 0.0], [0.0, 0.0, 0.0]))
        if k == 20:
            setpoints.publish(_setpoint(k * FRAME_NS + 1, ["y1"], [float("inf")]))
    ros.set_clock(end_ns)
    ros.spin_until(lambda: bool(states) and stamp_ns(states[-1].header.stamp) >= end_ns, what="joint_states")

    assert drive.dropped == {"/setpoint": len(bad) + 1}
    stamps = [stamp_ns(m.header.stamp) for m in states]
    assert stamps == [k * FRAME_NS for k in range(1, 41)]
    assert all(m.name == ["y1"] for m in states)
    positions = np.array([m.position[0] for m in states])
    assert np.all(np.isfinite(positions))
    # 2 s after a 20 um step with a 120/s position gain, the encoder reads the target within its error (5 um).
    assert abs(positions[-1] - TARGET) < 6e-6
