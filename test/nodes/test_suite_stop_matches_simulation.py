"""After a protection trip the ROS-free simulation stops, marks and reports as the suite of nodes does (issue 25).

The suite: the tripping drive reports on /diagnostics, the other Y drive trips with it, the trajectory generator
stops the experiment at the trip's instant and the calibration ends with the partial result of the dwells before it.
`simulate_pivot_experiment` used to run on past the trip and report a complete result from dwells at a frozen x_rel.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import CONFIG, Ros, build, level_of, start_suite

from flexgantry_ros.core import testbench as suite_graph
from flexgantry_ros.core.interfaces import RESULT_TOPIC
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.testbench import ClockOptions
from flexgantry_ros.nodes import qos

#: The result's keys compared (as the node publishes them: str of the document's values).
KEYS = ("status", "n_samples", "n_dwells", "samples_expected", "dwells_expected", "pivot_distance_m",
        "pivot_distance_stderr_m", "p1_rad_per_m", "residual_mean_abs_rad", "missing")


def short_profile_files(folder: Path) -> tuple[Path, Path]:
    """1a's design with a short profile to x_rel 0.2 mm, and a y1 skew limit of 0.17 mm: y1 alone trips."""
    design = yaml.safe_load((CONFIG / "1a.yaml").read_text())
    design.setdefault("/trajectory_generator", {"ros__parameters": {}})["ros__parameters"].update(
        {"x_rel_max": 2.0e-4, "repetitions": 1, "dwell": 1.0})
    (folder / "short.yaml").write_text(yaml.safe_dump(design))
    (folder / "skew.yaml").write_text(yaml.safe_dump({"/y1/drive_emulator": {"ros__parameters": {
        "skew_limit": 1.7e-4}}}))
    return folder / "short.yaml", folder / "skew.yaml"


@pytest.mark.fault("protections")
@pytest.mark.parametrize("case", ["1b monolithic", "1a y1 skew limit", "1a y1 skew limit, runner's pacing"])
def test_after_a_trip_the_simulation_gives_the_suites_status_samples_and_message(ros: Ros, tmp_path: Path,
                                                                                 case: str) -> None:
    if case == "1b monolithic":
        # Both Y drives trip on the skew at 33.8 s, moving to the ninth level: 280 samples in 8 dwells (issue 25).
        design, truth, machine, configuration = (CONFIG / "1b.yaml", CONFIG / "1b_truth.yaml",
                                                 CONFIG / "monolithic.yaml", "1b")
        dwells, clock = 8, ClockOptions(autostart=True)  # the runner's pacing
    else:
        # y1 trips moving to the last level, y2 with it: the dwells at x_rel 0, 0.05, 0.1, 0.15 mm.
        (design, machine), truth, configuration = short_profile_files(tmp_path), CONFIG / "1a_truth.yaml", "1a"
        # Short steps: the generator learns of the trip before it has published the whole short profile. At the
        # runner's pacing (20 s steps) it has published all of its 10.8 s before y1 computes the frame that trips
        # (as for any trip in a protocol's last 20 s): it used to have announced done then, ignore the trip, and
        # the result was complete from the dwells after it, at a frozen x_rel.
        dwells, clock = 4, (ClockOptions(autostart=True) if case.endswith("pacing")
                            else ClockOptions(clock_step=0.1, lag=0.5, autostart=True))
    simulated = simulate_pivot_experiment(design, truth, 0, [machine])

    bench = suite_graph.testbench(design, truth, configuration, machine_files=[machine], output_dir=tmp_path / "suite",
                      clock=clock)
    results: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
    start_suite(ros, bench)
    build(ros, bench.node("sim_clock"))
    ros.spin_until(lambda: bool(results), timeout=120.0, what="the calibration result")
    status = results[0].status[0]
    suite = {kv.key: kv.value for kv in status.values}

    assert int(suite["n_samples"]) == simulated.fit.n_samples
    assert int(suite["n_dwells"]) == dwells
    assert level_of(status) == 1 and suite["status"] == simulated.result.status == "partial"
    document = {key: str(value) for key, value in simulated.result.document.items()}
    message = simulated.result.summary
    assert simulated.stop is not None
    tied = [axis for axis, record in simulated.drives.items()
            if any(t.stamp_ns == simulated.stop.stamp_ns and t.kind not in ("partner", "stop") for t in record.trips)]
    if len(tied) > 1:
        # Both Y drives tripped in the same frame: the suite names whichever trip reached the generator first.
        def anonymous(text: str) -> str:
            return re.sub(r"\by[12] tripped: ", "y? tripped: ", text)
        document["missing"], suite["missing"] = anonymous(document["missing"]), anonymous(suite["missing"])
        message, status.message = anonymous(message), anonymous(status.message)
    assert {key: suite[key] for key in KEYS} == {key: document[key] for key in KEYS}
    assert status.message == message
    assert "the testbench stopped at" in message
