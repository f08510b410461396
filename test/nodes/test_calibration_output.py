"""calibration with an output directory that cannot take a file: the result is still published and says where it
could not be written; no temporary file is left; an empty output_dir is refused at start."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from disk_faults import mounted_read_only_disk
from ros_harness import Ros, level_of, overrides
from std_srvs.srv import Trigger
from test_calibration_node import _schedule, _values, started

from flexgantry_ros.nodes.base import StartupError
from flexgantry_ros.nodes.calibration import CalibrationNode
from flexgantry_ros.nodes.recorder import RecorderNode

pytestmark = pytest.mark.fault("files")


def test_output_dir_that_is_a_file_still_publishes_the_result(ros: Ros, tmp_path: Path) -> None:
    target = tmp_path / "results"
    target.write_text("a file, not a directory\n")
    events = _schedule([0.0, 5e-5, 1e-4, 1.5e-4])
    _, inputs = started(ros, target, events)
    inputs.publish_measurements(events)
    ros.spin_until(lambda: bool(inputs.results), what="the calibration result")

    status = inputs.results[0].status[0]
    assert level_of(status) == 2  # ERROR: the result was not filed
    assert status.message == f"result file not written: cannot write {target}: exists and is not a directory"
    values = _values(inputs.results[0])
    assert float(values["pivot_distance_m"]) == pytest.approx(0.7158, rel=2e-3)  # the fit is in the result
    assert values["result_file"] == "" and values["status"] == "error"
    assert inputs.d == []  # not on the topic a controller takes d_G from: the run did not end complete
    assert values["result_file_error"] == f"cannot write {target}: exists and is not a directory"
    assert os.listdir(tmp_path) == ["results"] and target.read_text() == "a file, not a directory\n"

    # ~/fit still answers (it never did before), with the same reason, and no success: nothing was filed.
    client = ros.probe.create_client(Trigger, "/calibration/fit")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    ros.spin_until(future.done, what="the ~/fit answer")
    response = future.result()
    assert response is not None and not response.success
    assert f"result file not written: cannot write {target}: exists and is not a directory" in response.message


def test_output_dir_on_a_read_only_file_system_still_publishes_the_result(ros: Ros, tmp_path: Path) -> None:
    """Issue 25: on a read-only file system (a real one) the node died of EROFS and never published the result."""
    with mounted_read_only_disk(tmp_path / "disk", ("results",)) as disk:
        target = disk / "results"
        events = _schedule([0.0, 5e-5, 1e-4, 1.5e-4])
        _, inputs = started(ros, target, events)
        inputs.publish_measurements(events)
        ros.spin_until(lambda: bool(inputs.results), what="the calibration result")

        status = inputs.results[0].status[0]
        assert level_of(status) == 2  # ERROR: the result was not filed
        assert status.message.startswith(f"result file not written: cannot write {target}/"), status.message
        assert status.message.endswith(".yaml: Read-only file system"), status.message
        values = _values(inputs.results[0])
        assert float(values["pivot_distance_m"]) == pytest.approx(0.7158, rel=2e-3)
        assert values["result_file"] == "" and values["status"] == "error"
        assert inputs.d == []
        assert os.listdir(target) == []


@pytest.mark.parametrize("node_class", [CalibrationNode, RecorderNode])
@pytest.mark.parametrize("value", ["", "  "])
def test_empty_output_dir_is_refused_at_start(ros: Ros, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              node_class: type, value: str) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(StartupError, match="^parameter 'output_dir' is empty: expected the directory of the"):
        node_class(context=ros.context, parameter_overrides=overrides(output_dir=value))
    assert os.listdir(tmp_path) == []
