"""A Section 5.2 sweep of the suite's nodes, recorded and calibrated offline: the offline angular correction equals
the online one, result and table, to the last bit, and the pivot calibration lets the sweep bag pass."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import CONFIG, Ros, build, level_of, start_suite, wait_for_graph
from std_msgs.msg import Float64MultiArray
from test_suite_sweep import EXTRA, P1, sweep_testbench

from flexgantry_ros.cli import calibrate_bag as command
from flexgantry_ros.core.interfaces import CORRECTION_TABLE_TOPIC, ENCODER_TOPICS, PHASE_TOPIC, RESULT_TOPIC, YAW_TOPIC
from flexgantry_ros.core.io.bag_calibration import AngularCorrectionFromBag, PivotDistanceFromBag, calibrate_bag
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.correction import (
    CorrectionTable,
    DirectionalCorrection,
    read_correction_csv,
    read_correction_yaml,
)
from flexgantry_ros.core.testbench import Recording
from flexgantry_ros.nodes import qos

RECORDED = [PHASE_TOPIC, YAW_TOPIC, *ENCODER_TOPICS.values(), RESULT_TOPIC, CORRECTION_TABLE_TOPIC]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The short sweep of test_suite_sweep, recorded (the recorder a sim-time participant, so it keeps up)."""
    tmp = tmp_path_factory.mktemp("sweep")
    bench = sweep_testbench(tmp / "out", record=Recording(tmp / "sweep"))
    ros = Ros()
    try:
        nodes = start_suite(ros, bench, {**EXTRA, "recorder": {"topics": RECORDED}})
        recorder, calibration = nodes["recorder"], nodes["calibration"]
        results: list[DiagnosticArray] = []
        tables: list[Float64MultiArray] = []
        ros.probe.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
        ros.probe.create_subscription(Float64MultiArray, CORRECTION_TABLE_TOPIC, tables.append, qos.LATCHED)
        # The recorder takes only RECORDED here, not every topic as the description's does: its own condition.
        wait_for_graph(ros, bench, without=("sim_clock", "recorder"))
        ros.spin_until(lambda: set(RECORDED) <= set(recorder.recording), what="the recorder")
        build(ros, bench.node("sim_clock"))
        ros.spin_until(lambda: bool(results), timeout=180.0, what="the sweep result")
        ros.spin_until(lambda: recorder.received.get(RESULT_TOPIC, 0) >= 1, what="the recorder to take the result")
        assert level_of(results[0].status[0]) == 0, results[0].status[0].message
        assert calibration.dropped == {}
        path = recorder.path
        ros.remove(recorder)  # closes the bag
        return {"bag": path, "online_dir": tmp / "out" / "results", "table": tables[0],
                "published": {kv.key: kv.value for kv in results[0].status[0].values}}
    finally:
        ros.close()


def test_the_offline_angular_correction_equals_the_online_one(recorded: dict[str, Any]) -> None:
    sections = {**load_params_files([CONFIG / "1a.yaml", CONFIG / "sweep.yaml"])}
    sections["/calibration"] = {**sections.get("/calibration", {}), "p1": P1}
    report = calibrate_bag(recorded["bag"], [lambda: PivotDistanceFromBag.from_sections(sections),
                                             lambda: AngularCorrectionFromBag.from_sections(sections)])
    # The sweep gives the pivot calibration nothing to fit, and no error; the angular calibration one result.
    (result,) = report.results
    assert result.calibration == "angular_correction" and result.error is None and result.warnings == []
    assert result.stem == "angular_correction_1a"
    (online_file,) = recorded["online_dir"].glob("angular_correction_1a_*.yaml")
    assert result.document == yaml.safe_load(online_file.read_text())
    assert result.online == recorded["published"]
    # The table, bit for bit: as published, as recorded in the bag, and as the node's files hold it.
    published = CorrectionTable.from_flat(list(recorded["table"].data), list(recorded["table"].layout.dim))
    (online_csv,) = recorded["online_dir"].glob("correction_table_1a_*.csv")
    (online_yaml,) = recorded["online_dir"].glob("correction_table_1a_*.yaml")
    assert result.table is not None and result.table.p1 == P1
    for online in (published, result.online_table, read_correction_csv(online_csv), read_correction_yaml(online_yaml)):
        assert online is not None
        assert result.table.positions.tolist() == online.positions.tolist()
        assert result.table.y1.tolist() == online.y1.tolist() and result.table.y2.tolist() == online.y2.tolist()


def test_the_command_calibrates_the_sweep_bag_and_finds_it_equal(recorded: dict[str, Any], tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    code = command.main([str(recorded["bag"]), "--params", str(CONFIG / "1a.yaml"), "--p1", str(P1),
                         "--output-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    assert "pivot_distance: no result" in out
    assert "equal to the online result recorded in the bag" in out
    assert "correction table equal to the online one recorded in the bag" in out and "DIFFERENT" not in out
    assert "before and after the bidirectional correction" in out
    (offline_file,) = tmp_path.glob("angular_correction_1a_*.yaml")
    (online_file,) = recorded["online_dir"].glob("angular_correction_1a_*.yaml")
    assert offline_file.read_text() == online_file.read_text()
    for suffix in ("csv", "yaml"):
        (offline_table,) = tmp_path.glob(f"correction_table_1a_*.{suffix}")
        (online_table,) = recorded["online_dir"].glob(f"correction_table_1a_*.{suffix}")
        assert offline_table.read_text() == online_table.read_text()


def test_the_command_builds_a_table_per_direction_on_request_and_says_the_online_one_was_not(
        recorded: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--correction-mode directional (the node's correction_mode) on a bag whose online calibration built the
    paper's table: the direction-dependent correction is written, and the comparison names both kinds."""
    code = command.main([str(recorded["bag"]), "--params", str(CONFIG / "1a.yaml"), "--p1", str(P1),
                         "--output-dir", str(tmp_path), "--correction-mode", "directional"])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    n = len(recorded["table"].data) // 3
    assert (f"correction table DIFFERENT from the online one: a direction-dependent correction of {n} positions "
            f"offline, a table of {n} positions online") in out
    assert "before and after the directional correction" in out
    (written,) = tmp_path.glob("correction_table_1a_directional_*.csv")
    correction = read_correction_csv(written)
    assert isinstance(correction, DirectionalCorrection)
    published = CorrectionTable.from_flat(list(recorded["table"].data), list(recorded["table"].layout.dim))
    np.testing.assert_allclose(0.5 * (correction.positive.y1 + correction.negative.y1), published.y1, rtol=0,
                               atol=1e-18)
