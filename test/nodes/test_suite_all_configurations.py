"""The whole suite in one process at accelerated sim time recovers the true effective d_G, every configuration.

Full Section 5.1 protocol (about 400 s of machine time) with the installed configuration files; the result must
lie within three standard errors of the emulated machine's truth. Seed 0 for all: not chosen to pass.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import build, config_testbench, level_of, start_suite

from flexgantry_ros.core.interfaces import RESULT_TOPIC
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.parameters import node_parameters
from flexgantry_ros.core.testbench import ClockOptions
from flexgantry_ros.nodes import qos


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_suite_recovers_the_true_pivot_distance(ros, configuration: str, tmp_path: Path) -> None:
    bench = config_testbench(configuration, output_dir=tmp_path, clock=ClockOptions(autostart=True))
    results: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
    start_suite(ros, bench)
    build(ros, bench.node("sim_clock"))
    ros.spin_until(lambda: bool(results), timeout=240.0, what="the calibration result")
    status = results[0].status[0]
    assert level_of(status) == 0, status.message
    fit = {kv.key: kv.value for kv in status.values}
    laser = bench.node("laser_interferometer")
    truth = float(node_parameters(load_params_files(laser.params_files), laser.fqn)["truth.pivot_distance"])
    assert int(fit["n_samples"]) == 97 * 35
    assert abs(float(fit["pivot_distance_m"]) - truth) < 3 * float(fit["pivot_distance_stderr_m"])
