"""calibration with ``dwells.source: positions``: no phase topic, dwells from the encoder positions, ``~/fit`` ends
the experiment with the core's result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.parameter import Parameter
from ros_harness import Ros, level_of
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from sweep_data import waiting_first_pass
from test_calibration_node import (
    DESIGN_D,
    ENCODER_PERIOD_NS,
    SETTLING_NS,
    TRUE_D,
    X_LIN,
    YAW_PERIOD_NS,
    Inputs,
    S,
    _calibration,
    _schedule,
    _values,
    _x_rel,
)

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.run import CalibrationRun
from flexgantry_ros.core.interfaces import PHASE_TOPIC
from flexgantry_ros.core.machine.correction import CorrectionTable, correction_from_flat
from flexgantry_ros.core.timeseries import set_stamp
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.calibration import CalibrationNode


def call(ros: Ros, service: str) -> Trigger.Response:
    """Call one of the calibration's Trigger services (``fit``, ``reset``) and wait for the answer."""
    client = ros.probe.create_client(Trigger, f"/calibration/{service}")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    ros.spin_until(future.done, what=f"the ~/{service} answer")
    response = future.result()
    assert response is not None
    return response


def call_fit(ros: Ros) -> None:
    """Call the calibration's ~/fit and wait for a successful answer."""
    response = call(ros, "fit")
    assert response.success, response.message


def publish(inputs: Inputs, encoders: dict[str, tuple[np.ndarray, np.ndarray]],
            yaw: tuple[np.ndarray, np.ndarray]) -> None:
    """Publish encoder readings (stamps ns, positions m) and yaw readings (stamps ns, rad) as the drives and the
    laser do."""
    for axis, (stamps, positions) in encoders.items():
        for t, position in zip(stamps.tolist(), positions.tolist(), strict=True):
            msg = JointState(name=[axis], position=[position], velocity=[0.0], effort=[0.0])
            set_stamp(msg.header.stamp, t)
            inputs.encoders[axis].publish(msg)
    for t, value in zip(*(a.tolist() for a in yaw), strict=True):
        msg = Vector3Stamped()
        set_stamp(msg.header.stamp, t)
        msg.vector.x = msg.vector.y = float("nan")
        msg.vector.z = value
        inputs.yaw.publish(msg)


def test_dwells_from_positions_need_no_phase_topic_and_fit_ends_the_experiment(ros: Ros, tmp_path: Path) -> None:
    events = _schedule([0.0, 5e-5, 1e-4, 1.5e-4, 5e-5])  # they only shape the data: none is published
    calibration = _calibration(ros, tmp_path, dwells__source="positions")
    assert not calibration.get_subscriptions_info_by_topic(PHASE_TOPIC)
    inputs = Inputs(ros)
    ros.spin_until(lambda: all(p.get_subscription_count() == 1 for p in (inputs.yaw, *inputs.encoders.values())),
                   what="discovery of the calibration's inputs")
    assert inputs.phase.get_subscription_count() == 0
    # The core run the node drives, fed with the same data.
    core = CalibrationRun(CalibrationParams(configuration="synthetic", design_pivot_distance=DESIGN_D,
                                            settling_time=SETTLING_NS / S, dwell_source="positions"))
    enc_t = np.arange(ENCODER_PERIOD_NS, events[-1].start_ns + 1, ENCODER_PERIOD_NS)
    x_rel = _x_rel(events, enc_t)
    for t, x1, x2 in zip(enc_t.tolist(), (X_LIN + x_rel / 2).tolist(), (X_LIN - x_rel / 2).tolist(), strict=True):
        for axis, position in (("y1", x1), ("y2", x2)):
            msg = JointState(name=[axis], position=[position], velocity=[0.0], effort=[0.0])
            set_stamp(msg.header.stamp, t)
            inputs.encoders[axis].publish(msg)
            core.add_encoder(axis, t, position)
    rng = np.random.default_rng(5)
    for t in range(YAW_PERIOD_NS, events[-1].start_ns + 1, YAW_PERIOD_NS):
        msg = Vector3Stamped()
        set_stamp(msg.header.stamp, t)
        msg.vector.x = msg.vector.y = float("nan")
        msg.vector.z = float(_x_rel(events, np.array([t]))[0] / TRUE_D + rng.normal(0.0, 0.3e-6))
        inputs.yaw.publish(msg)
        core.add_yaw(t, msg.vector.z)
    ros.spin_for(0.5)
    assert inputs.results == []  # the data cannot show the end: no result before ~/fit

    call_fit(ros)
    ros.spin_until(lambda: bool(inputs.d) and bool(inputs.results), what="the calibration result")
    expected = core.conclude().result
    assert expected is not None
    values = _values(inputs.results[-1])
    assert level_of(inputs.results[-1].status[0]) == 0 and values["status"] == "complete"
    # The data begin with a standstill (the hold and the first dwell) and end in one (the last): no dwells.
    assert values["dwell_source"] == "positions" and int(values["dwells_detected"]) == 3
    assert int(values["n_samples"]) == expected.document["n_samples"] == 3 * 10
    assert inputs.d == [expected.document["pivot_distance_m"]]  # to the last digit


def test_fit_on_a_sweep_waiting_after_its_first_pass_publishes_the_table_first(ros: Ros, tmp_path: Path) -> None:
    # Another controller's sweep: after the first pass the machine waits for the table, which only ~/fit decides
    # (test_dwell_detection); the node must publish it, so that twincat_bridge's ~/write_correction can take it.
    data = waiting_first_pass(tmp_path)
    calibration = ros.add(CalibrationNode(context=ros.context, parameter_overrides=[
        Parameter(name, value=value) for name, value in
        {**data.parameters, "output_dir": str(tmp_path / "results")}.items()]))
    inputs = Inputs(ros)
    tables: list[Float64MultiArray] = []
    ros.probe.create_subscription(Float64MultiArray, "/calibration/correction_table", tables.append, qos.LATCHED)
    ros.spin_until(lambda: all(p.get_subscription_count() == 1 for p in (inputs.yaw, *inputs.encoders.values())),
                   what="discovery of the calibration's inputs")
    publish(inputs, data.encoders, data.yaw)
    ros.spin_for(1.0)
    assert tables == [] and inputs.results == []  # the data do not show the pass's end
    call_fit(ros)
    ros.spin_until(lambda: bool(tables) and bool(inputs.results), what="the table and the result")
    assert len(tables) == 1
    table = correction_from_flat(list(tables[0].data), tables[0].layout.dim, data.params.p1,
                                 tables[0].layout.data_offset)
    assert isinstance(table, CorrectionTable)
    assert table.y1.tolist() == data.whole.table.y1.tolist() and table.y2.tolist() == data.whole.table.y2.tolist()
    assert _values(inputs.results[-1])["status"] == "complete"
    # The operator writes the table, ~/reset, the PLC runs the corrected pass: the node takes it as pass 1, measured
    # with the table, and publishes no second (residual) table, which twincat_bridge would take for the correction.
    reset = call(ros, "reset")
    assert reset.success and reset.message.startswith("samples discarded; the next experiment is pass 1"), reset
    publish(inputs, *data.corrected_pass())
    ros.spin_for(1.0)
    call_fit(ros)
    ros.spin_until(lambda: len(inputs.results) == 2, what="the corrected pass's result")
    values = _values(inputs.results[-1])
    assert values["status"] == "complete" and "pass_1" in values and "pass_0" not in values
    ros.spin_for(0.5)
    assert len(tables) == 1
    assert calibration.get_name() == "calibration"  # the node under test stays referenced until here


def test_fit_before_the_experiment_is_over_gives_a_partial_result(ros: Ros, tmp_path: Path) -> None:
    # ~/fit called 0.3 s into the last dwell: the drives have just arrived, the experiment goes on. The node answers
    # as calibrate_bag exits (partial), with the core's result, and publishes no d_G.
    events = _schedule([0.0, 5e-5, 1e-4, 1.5e-4, 5e-5])
    end_ns = events[-2].start_ns + 3 * S // 10
    calibration = _calibration(ros, tmp_path, dwells__source="positions")
    inputs = Inputs(ros)
    ros.spin_until(lambda: all(p.get_subscription_count() == 1 for p in (inputs.yaw, *inputs.encoders.values())),
                   what="discovery of the calibration's inputs")
    enc_t = np.arange(ENCODER_PERIOD_NS, end_ns + 1, ENCODER_PERIOD_NS)
    x_rel = _x_rel(events, enc_t)
    yaw_t = np.arange(YAW_PERIOD_NS, end_ns + 1, YAW_PERIOD_NS)
    data = ({"y1": (enc_t, X_LIN + x_rel / 2), "y2": (enc_t, X_LIN - x_rel / 2)},
            (yaw_t, _x_rel(events, yaw_t) / TRUE_D + np.random.default_rng(5).normal(0.0, 0.3e-6, len(yaw_t))))
    publish(inputs, *data)
    core = CalibrationRun(CalibrationParams(configuration="synthetic", design_pivot_distance=DESIGN_D,
                                            settling_time=SETTLING_NS / S, dwell_source="positions"))
    for axis, (stamps, positions) in data[0].items():
        for t, position in zip(stamps.tolist(), positions.tolist(), strict=True):
            core.add_encoder(axis, t, position)
    for t, value in zip(*(a.tolist() for a in data[1]), strict=True):
        core.add_yaw(t, value)
    ros.spin_for(0.5)
    response = call(ros, "fit")
    assert not response.success and response.message.startswith("d_G = "), response.message
    assert "PARTIAL: pivot distance identified from partial data: the encoder data end while the Y drives move" \
        in response.message
    ros.spin_until(lambda: bool(inputs.results), what="the calibration result")
    expected = core.result_now().result
    assert expected is not None and expected.status == "partial"
    values = _values(inputs.results[-1])
    assert level_of(inputs.results[-1].status[0]) == 1 and values["status"] == "partial"
    assert values["missing"] == str(expected.document["missing"])
    assert values["pivot_distance_m"] == repr(expected.document["pivot_distance_m"])
    ros.spin_for(0.3)
    assert inputs.d == []  # no d_G from a partial result
    assert calibration.get_name() == "calibration"
