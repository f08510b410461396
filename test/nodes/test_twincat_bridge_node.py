"""twincat_bridge in-process against the test PLC over real ADS (test/ads_plc.py: pyads' test server on 127.0.0.1).

The three JointStates of one read carry the same PLC instant and the PLC's values at it; ~/write_correction writes
the table received on /calibration/correction_table and reads it back, and refuses while an axis moves; a PLC that
goes away and comes back is reconnected, the gap is on /diagnostics and no stamp is published twice; an unknown
symbol stops the node with one error; sim time is refused.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ads_plc import DC_EPOCH_NS, GVL, EmulatedPlc, free_port, gantry_positions_mm, running_plc
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import Ros, overrides
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from flexgantry_ros.core.calibration.exports import DirectedTable, ExportOptions, controller_tables
from flexgantry_ros.core.interfaces import CORRECTION_TABLE_TOPIC, GANTRY_JOINTS, JOINT_STATE_TOPICS
from flexgantry_ros.core.machine.correction import CorrectionTable, write_correction_csv
from flexgantry_ros.core.timeseries import stamp_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import StartupError
from flexgantry_ros.nodes.diagnostics import ERROR, OK, WARN, level_of, status_values
from flexgantry_ros.nodes.twincat_bridge import TwinCatBridgeNode


class Listener:
    """The probe's subscriptions to the bridge's three JointState topics and to /diagnostics."""

    def __init__(self, ros: Ros) -> None:
        self.states: dict[str, list[JointState]] = {axis: [] for axis in GANTRY_JOINTS}
        self.diagnostics: list[Any] = []
        for axis in GANTRY_JOINTS:
            ros.probe.create_subscription(JointState, JOINT_STATE_TOPICS[axis], self.states[axis].append,
                                          qos.SENSOR_STREAM)
        ros.probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.diagnostics.extend(
            s for s in m.status if s.hardware_id == "twincat"), qos.LATCHED)

    def stamps(self, axis: str) -> list[int]:
        return [stamp_to_ns(m.header.stamp) for m in self.states[axis]]


def _bridge(ros: Ros, plc: EmulatedPlc, **values: Any) -> TwinCatBridgeNode:
    return ros.add(TwinCatBridgeNode(context=ros.context, parameter_overrides=overrides(
        ip=plc.ip, cycle_time=0.01, timeout=2.0, retry__initial=0.1, retry__max=0.4, **values)))


def test_the_three_joint_states_carry_one_plc_instant_and_its_values(ros: Ros, plc: EmulatedPlc) -> None:
    listener = Listener(ros)
    _bridge(ros, plc)
    ros.spin_until(lambda: all(len(s) >= 30 for s in listener.states.values()), what="30 samples of every axis")
    ros.spin_for(0.1)
    count = min(len(s) for s in listener.states.values())
    stamps = {axis: listener.stamps(axis)[:count] for axis in GANTRY_JOINTS}
    assert stamps["y1"] == stamps["y2"] == stamps["x3"]
    assert all(b > a for a, b in zip(stamps["y1"], stamps["y1"][1:], strict=False))  # none twice, in order
    for i, stamp in enumerate(stamps["y1"]):
        expected = np.array(gantry_positions_mm(stamp - DC_EPOCH_NS)) / 1e3  # the PLC's values at that instant
        got = [listener.states[axis][i].position[0] for axis in GANTRY_JOINTS]
        assert got == expected.tolist()
    first = {axis: listener.states[axis][0] for axis in GANTRY_JOINTS}
    assert [list(first[a].name) for a in GANTRY_JOINTS] == [["y1"], ["y2"], ["x3"]]
    assert [first[a].velocity[0] for a in GANTRY_JOINTS] == [0.001, 0.002, 0.003]  # mm/s to m/s
    assert [first[a].effort[0] for a in GANTRY_JOINTS] == [10.0, 20.0, 30.0]
    ros.spin_until(lambda: listener.diagnostics and level_of(listener.diagnostics[-1]) == OK, what="an OK status")
    assert status_values(listener.diagnostics[-1])["connected"] == "true"
    assert len(listener.diagnostics) <= 5  # on change and once a second, not every cycle


def _table_msg(table: CorrectionTable) -> Float64MultiArray:
    flat = table.to_flat()
    msg = Float64MultiArray(data=list(flat.data))
    msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in flat.dims]
    return msg


def _call(ros: Ros, node: TwinCatBridgeNode) -> Trigger.Response:
    client = ros.probe.create_client(Trigger, "/twincat_bridge/write_correction")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    ros.executor.spin_until_future_complete(future, timeout_sec=10.0)
    result = future.result()
    assert result is not None
    return result


def test_write_correction_writes_the_published_table_reads_it_back_and_refuses_while_moving(
        ros: Ros, plc: EmulatedPlc) -> None:
    listener = Listener(ros)
    node = _bridge(ros, plc)
    positions = np.array([-0.32, -0.3, -0.25, -0.1, 0.02, 0.2, 0.32])  # irregular ISO 230-2 targets
    y1 = 2e-6 * np.cos(positions * 9.0)
    table = CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4)
    ros.probe.create_publisher(Float64MultiArray, CORRECTION_TABLE_TOPIC, qos.LATCHED).publish(_table_msg(table))
    ros.spin_until(lambda: node.received.get(CORRECTION_TABLE_TOPIC, 0) == 1 and listener.states["y1"],
                   what="the table and a first sample")
    response = _call(ros, node)
    assert response.success, response.message
    assert "read it back equal" in response.message
    drives, _ = controller_tables("twincat-nc", [DirectedTable(table)], ExportOptions(unit="mm"))
    for drive in drives:
        stored = plc.handler.get(f"{GVL}.a{drive.drive.upper()}Compensation")
        n = len(drive.positions)
        assert stored[: 2 * n] == (np.column_stack((drive.positions, drive.corrections)).ravel() * 1e3).tolist()
    plc.handler.set({f"{GVL}.bY2Moving": True})
    refused = _call(ros, node)
    assert not refused.success and "y2 is moving" in refused.message and f"{GVL}.bY2Moving" in refused.message


@pytest.mark.fault("results")
def test_the_plc_gone_and_back_is_reconnected_the_gap_reported_and_no_stamp_published_twice(
        ros: Ros, plc: EmulatedPlc) -> None:
    listener = Listener(ros)
    _bridge(ros, plc)
    ros.spin_until(lambda: len(listener.states["y1"]) >= 10, what="samples before the stop")
    plc.stop()
    ros.spin_until(lambda: any(level_of(s) == ERROR for s in listener.diagnostics), what="the loss on /diagnostics")
    before = len(listener.states["y1"])
    ros.spin_for(0.5)
    assert len(listener.states["y1"]) == before  # nothing published while the PLC is away
    plc.start()
    ros.spin_until(lambda: len(listener.states["y1"]) >= before + 10, what="samples after the restart")
    ros.spin_until(lambda: status_values(listener.diagnostics[-1]).get("gaps") == "1", what="the gap reported")
    values = status_values(listener.diagnostics[-1])
    assert level_of(listener.diagnostics[-1]) == OK and values["connections"] == "2"
    assert values["last_gap_reason"] == "link lost" and float(values["last_gap_s"]) >= 0.5
    stamps = listener.stamps("y1")
    assert len(stamps) == len(set(stamps)) and stamps == sorted(stamps)
    assert (int(values["last_gap_end_ns"]) - int(values["last_gap_start_ns"])) == max(
        b - a for a, b in zip(stamps, stamps[1:], strict=False))  # the gap is where the samples are missing


@pytest.mark.fault("arguments")
def test_an_unknown_symbol_stops_the_node_with_one_error_naming_it(ros: Ros, plc: EmulatedPlc) -> None:
    listener = Listener(ros)
    node = _bridge(ros, plc, x3__velocity="GVL_Flexgantry.fX3Speed")
    ros.spin_until(lambda: node.error is not None, what="the node's error")
    assert "parameter 'x3.velocity'" in node.error and "fX3Speed" in node.error and "symbol not found" in node.error
    assert not ros.context.ok()  # the node ended its context: run_node exits 1 with this error
    assert not any(listener.states.values())


@pytest.mark.fault("arguments")
def test_sim_time_is_refused(ros: Ros) -> None:
    with pytest.raises(StartupError, match="use_sim_time must be false"):
        TwinCatBridgeNode(context=ros.context, parameter_overrides=overrides(use_sim_time=True))


def test_write_correction_takes_table_file_and_a_bad_one_is_one_clear_refusal(ros: Ros, plc: EmulatedPlc,
                                                                                tmp_path: Path) -> None:
    positions = np.linspace(-0.3, 0.3, 13)
    y1 = 1e-6 * np.sin(positions * 7.0)
    path = write_correction_csv(tmp_path, "table", CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4))
    listener = Listener(ros)
    node = _bridge(ros, plc, table_file=str(path))
    ros.spin_until(lambda: bool(listener.states["y1"]), what="a first sample")
    response = _call(ros, node)
    assert response.success and str(path) in response.message and "13 points" in response.message, response.message
    assert plc.handler.get(f"{GVL}.stY2CompensationParameter.NoOfTableElements") == 13
    ros.remove(node)
    bad = tmp_path / "bad.csv"
    bad.write_text("position,y1_correction,y2_correction\n0.0,nan,0.0\n")
    node = _bridge(ros, plc, table_file=str(bad))
    refused = _call(ros, node)
    assert not refused.success and refused.message.startswith("table_file:") and "\n" not in refused.message


@pytest.mark.fault("network")
def test_an_unreachable_plc_is_an_error_on_diagnostics_and_the_node_keeps_trying(ros: Ros) -> None:
    listener = Listener(ros)
    node = ros.add(TwinCatBridgeNode(context=ros.context, parameter_overrides=overrides(
        ip=f"127.0.0.1:{free_port()}", timeout=0.2, retry__initial=0.05, retry__max=0.1)))
    ros.spin_until(lambda: listener.diagnostics and "no link" in listener.diagnostics[-1].message,
                   what="the missing link on /diagnostics")
    ros.spin_for(0.5)  # several attempts
    status = listener.diagnostics[-1]
    assert level_of(status) == ERROR and status_values(status)["connected"] == "false"
    assert "cannot reach" not in status.message and "Target port not found" in status_values(status)["last_error"]
    assert node.error is None and ros.context.ok()


@pytest.mark.fault("stamps")
def test_a_timestamp_glitch_is_refused_on_diagnostics_and_the_next_good_cycle_is_published(ros: Ros) -> None:
    """One PLC cycle 1e6 s ahead: before, published, and then nothing until the PLC's clock reached it."""
    with running_plc() as plc:
        listener = Listener(ros)
        _bridge(ros, plc)
        ticks = time.time_ns() - DC_EPOCH_NS  # a synchronised PLC's distributed-clock time

        def cycle(at_ticks: int, y1_mm: float) -> None:
            plc.handler.set({f"{GVL}.nTimestamp": at_ticks, f"{GVL}.fY1Position": y1_mm})

        cycle(ticks, 1.0)
        ros.spin_until(lambda: len(listener.states["y1"]) == 1, what="the first sample")
        cycle(ticks + 10**15, 2.0)
        ros.spin_for(0.3)  # some 30 reads of the glitch
        cycle(ticks + 2_000_000, 3.0)
        good = DC_EPOCH_NS + ticks + 2_000_000
        ros.spin_until(lambda: good in listener.stamps("y1"), what="the next good sample")
        assert listener.stamps("y1") == [DC_EPOCH_NS + ticks, good]
        assert [m.position[0] for m in listener.states["y1"]] == [0.001, 0.003]
        refusing = [s for s in listener.diagnostics if level_of(s) == WARN]
        assert refusing and "refusing its timestamp" in refusing[0].message
        ros.spin_until(lambda: level_of(listener.diagnostics[-1]) == OK, what="an OK status again")
        values = status_values(listener.diagnostics[-1])
        assert int(values["refused_stamps"]) >= 1 and "after the receiver's clock" in values["last_refused_stamp"]


@pytest.mark.fault("arguments")
def test_a_malformed_ams_net_id_refuses_the_start_in_one_line(ros: Ros) -> None:
    with pytest.raises(StartupError) as info:
        TwinCatBridgeNode(context=ros.context, parameter_overrides=overrides(ams_net_id="5.80.201.232.1"))
    assert str(info.value) == ("parameter 'ams_net_id' = '5.80.201.232.1' is invalid: expected six dot-separated "
                               "integers 0-255, like 5.80.201.232.1.1")
