"""twincat_bridge's ~/write_correction against the test PLC over real ADS (test/ads_plc.py): all or nothing.

A table no machine may get, from ``table_file`` or from /calibration/correction_table, is refused and the PLC keeps
what it holds; a write that fails halfway is undone and the response says what the PLC holds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ads_plc import GVL, EmulatedPlc, PlcTask, failing_plc
from ros_harness import Ros
from std_msgs.msg import Float64MultiArray
from test_twincat_bridge_node import Listener, _bridge, _call, _table_msg

from flexgantry_ros.core.interfaces import CORRECTION_TABLE_TOPIC
from flexgantry_ros.core.machine.correction import CorrectionTable, write_correction_csv
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.nodes import qos

ARRAYS = (f"{GVL}.aY1Compensation", f"{GVL}.aY2Compensation")


def _alternating(n: int, amplitude: float) -> np.ndarray:
    return amplitude * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)


def _held(plc: EmulatedPlc) -> dict[str, Any]:
    return {symbol: plc.handler.get(symbol) for symbol in ARRAYS}


@pytest.mark.fault("implausible")
def test_a_table_of_1e6_m_from_table_file_is_refused_and_the_plc_keeps_its_table(ros: Ros, plc: EmulatedPlc,
                                                                                  tmp_path: Path) -> None:
    """Issue 25: the generator refused this file; the bridge wrote it and answered success."""
    positions = np.linspace(-0.3, 0.3, 7)
    path = write_correction_csv(tmp_path, "table", CorrectionTable(positions, _alternating(7, 1e6),
                                                                   -_alternating(7, 1e6), 1.4, -0.4, 0.4))
    listener = Listener(ros)
    node = _bridge(ros, plc, table_file=str(path))
    ros.spin_until(lambda: bool(listener.states["y1"]), what="a first sample")
    held = _held(plc)
    response = _call(ros, node)
    assert not response.success and "\n" not in response.message
    assert response.message.startswith(f"{path}: not written: correction table relative correction |y1 - y2| = "
                                       "2000000.0 m at row 0"), response.message
    assert _held(plc) == held
    # The one check: the trajectory generator refuses the same file with the same words.
    refused = TrajectoryGenerator(TrajectoryGeneratorParams(correction_file=str(path)), 0).table_problem
    assert refused == f"parameter 'correction_file': {response.message.removeprefix(f'{path}: not written: ')}"


@pytest.mark.fault("implausible")
def test_a_table_of_3_mm_from_the_topic_is_refused_and_the_plc_keeps_its_table(ros: Ros, plc: EmulatedPlc) -> None:
    """+-3 mm: |y1 - y2| = 6 mm, beyond even the skew limit of 1a's joints (5.63 mm)."""
    positions = np.linspace(-0.3, 0.3, 7)
    table = CorrectionTable(positions, _alternating(7, 3e-3), -_alternating(7, 3e-3), 1.4, -0.4, 0.4)
    listener = Listener(ros)
    node = _bridge(ros, plc)
    ros.probe.create_publisher(Float64MultiArray, CORRECTION_TABLE_TOPIC, qos.LATCHED).publish(_table_msg(table))
    ros.spin_until(lambda: node.received.get(CORRECTION_TABLE_TOPIC, 0) == 1 and listener.states["y1"],
                   what="the table and a first sample")
    held = _held(plc)
    response = _call(ros, node)
    assert not response.success
    assert response.message.startswith(f"{CORRECTION_TABLE_TOPIC}: not written: correction table relative "
                                       "correction |y1 - y2| = 0.006 m at row 0"), response.message
    assert _held(plc) == held


@pytest.mark.fault("results")
def test_a_write_that_fails_halfway_is_undone_and_the_response_says_so(ros: Ros, tmp_path: Path) -> None:
    positions = np.linspace(-0.3, 0.3, 13)
    y1 = 1e-6 * np.sin(positions * 7.0)
    path = write_correction_csv(tmp_path, "table", CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4))
    with failing_plc() as (plc, handler):
        task = PlcTask(handler)
        task.start()
        try:
            listener = Listener(ros)
            node = _bridge(ros, plc, table_file=str(path))
            ros.spin_until(lambda: bool(listener.states["y1"]), what="a first sample")
            held = _held(plc)
            handler.count_from_now({7})  # y1 written, then y2's array fails
            response = _call(ros, node)
        finally:
            task.stop()
    assert not response.success and "\n" not in response.message
    assert response.message.endswith("the PLC holds what it held before: restored and read back equal")
    assert _held(plc) == held
