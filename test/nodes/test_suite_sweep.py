"""Section 5.2 as separate nodes at accelerated sim time: measure the yaw over Y, correct, measure again."""

from __future__ import annotations

from pathlib import Path

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import Ros, build, config_testbench, level_of, start_suite, wait_for_graph
from std_msgs.msg import Float64MultiArray

from flexgantry_ros.core import testbench as description
from flexgantry_ros.core.machine.correction import CorrectionTable, read_correction_csv, read_correction_yaml
from flexgantry_ros.core.testbench import ClockOptions
from flexgantry_ros.nodes import qos

# A short sweep of config/sweep.yaml: 5 targets 100 mm apart, both directions, two runs, 1 s dwells, two passes.
SHORT_SWEEP = {"sweep__start": -0.2, "sweep__interval": 0.1, "sweep__count": 5, "repetitions": 2, "dwell": 1.0,
               "max_velocity": 0.05}
#: Where the short sweep starts (its first target less the overrun): the Y drives stand there at the start.
SWEEP_START = -0.205
#: The seeds of the noise sources and the short sweep, by node label.
EXTRA = {"trajectory_generator": SHORT_SWEEP, "laser_interferometer": {"seed": 4},
         "y1": {"seed": 1, "initial_position": SWEEP_START}, "y2": {"seed": 2, "initial_position": SWEEP_START},
         "x3": {"seed": 3}}
P1 = 1.397  # rad/m, Table 2 for 1a


def sweep_testbench(output_dir: Path, **options: object) -> description.Testbench:
    """The Section 5.2 testbench of configuration 1a with p1 = `P1`, its clock started once all have reported."""
    return config_testbench("1a", sweep=True, p1=P1, output_dir=output_dir, clock=ClockOptions(autostart=True),
                            **options)


def test_the_nodes_measure_correct_and_measure_again(ros: Ros, tmp_path: Path) -> None:
    bench = sweep_testbench(tmp_path)
    nodes = start_suite(ros, bench, EXTRA)
    calibration, generator = nodes["calibration"], nodes["trajectory_generator"]
    results: list[DiagnosticArray] = []
    tables: list[Float64MultiArray] = []
    ros.probe.create_subscription(DiagnosticArray, "/calibration/result", results.append, qos.LATCHED)
    ros.probe.create_subscription(Float64MultiArray, "/calibration/correction_table", tables.append, qos.LATCHED)
    wait_for_graph(ros, bench)
    build(ros, bench.node("sim_clock"))
    ros.spin_until(lambda: bool(results), timeout=120.0, what="the sweep result")

    status = results[0].status[0]
    assert level_of(status) == 0, status.message
    assert calibration.dropped == {} and generator.dropped == {}
    # The table came between the passes, once, and the files hold the same table.
    assert len(tables) == 1
    published = CorrectionTable.from_flat(list(tables[0].data), list(tables[0].layout.dim))
    assert [d.label for d in tables[0].layout.dim] == ["position", "position,y1_correction,y2_correction"]
    results_dir = tmp_path / "results"
    from_csv = read_correction_csv(next(results_dir.glob("correction_table_1a_*.csv")))
    from_yaml = read_correction_yaml(next(results_dir.glob("correction_table_1a_*.yaml")))
    for table in (from_csv, from_yaml):
        assert table.positions.tolist() == published.positions.tolist()
        assert table.y1.tolist() == published.y1.tolist() and table.y2.tolist() == published.y2.tolist()
        assert table.p1 == P1
    assert (published.y1 == -published.y2).all()

    document = yaml.safe_load(next(results_dir.glob("angular_correction_1a_*.yaml")).read_text())
    before, after = document["pass_0"], document["pass_1"]
    assert before["runs_up"] == [2] * 5 and after["runs_down"] == [2] * 5
    assert before["n_samples"] == 5 * 2 * 2 * 5  # 0.5 s .. 0.9 s into each 1 s dwell, at 0.1 s
    assert before["range_M_rad"] > 10e-6
    # The second pass ran with the table: the yaw's range is a fifth or less of the first pass's.
    assert after["range_M_rad"] <= before["range_M_rad"] / 5.0
    assert document["range_M_after_over_before"] == after["range_M_rad"] / before["range_M_rad"]
    # The reversal stays: it is what remains.
    assert after["axis_reversal_B_rad"] > 3.0 * after["range_M_rad"]
