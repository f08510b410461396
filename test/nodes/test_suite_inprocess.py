"""The whole suite in one process at accelerated sim time: a short Section 5.1 experiment identifies d_G."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import Ros, build, config_testbench, level_of, start_suite, wait_for_graph
from rosgraph_msgs.msg import Clock as ClockMsg

from flexgantry_ros.core.interfaces import CLOCK_TOPIC, RESULT_TOPIC
from flexgantry_ros.core.testbench import ClockOptions
from flexgantry_ros.core.timeseries import stamp_to_ns
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.sim_clock import SimClock

TRUE_D = 0.7157867  # m, config/1a_truth.yaml
SHORT_PROFILE = {"x_rel_max": 1.0e-4, "repetitions": 1, "dwell": 1.0}  # 5 dwells, 6.2 s of machine time
#: The clock's pacing of these runs (a finer step than the runner's: the short profile is a few seconds).
CLOCK = ClockOptions(clock_step=0.1, lag=0.5, autostart=True)


def run_suite(ros: Ros, output_dir: Path, seeds: dict[str, int], timeout: float = 30.0,
              profile: dict[str, Any] = SHORT_PROFILE, drives: dict[str, dict[str, Any]] | None = None,
              level: int = 0, by_hand: bool = False) -> dict[str, str]:
    """Build every node of the 1a testbench in ``ros``'s context, start the clock once all streams are matched,
    return the result (whose level must be ``level``); ``drives`` gives further parameters of drives by axis;
    ``by_hand``: without the seeds the runner gives (each node with its params files, as ``ros2 run`` starts it)."""
    bench = config_testbench("1a", output_dir=output_dir, clock=CLOCK)
    if by_hand:
        bench = dataclasses.replace(bench, nodes=tuple(
            dataclasses.replace(node, overrides={k: v for k, v in node.overrides.items() if k != "seed"})
            for node in bench.nodes))
    extra = {label: {"seed": seed, **(drives or {}).get(label, {})} for label, seed in seeds.items()}
    extra["trajectory_generator"] = profile
    calibration = start_suite(ros, bench, extra)["calibration"]
    results: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, "/calibration/result", results.append, qos.LATCHED)
    wait_for_graph(ros, bench)
    clock = build(ros, bench.node("sim_clock"))
    ros.spin_until(lambda: bool(results), timeout=timeout, what="the calibration result")
    if level == 0:
        assert clock.time_ns >= 6_200_000_000
    assert calibration.dropped == {}
    status = results[0].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert level_of(status) == level, status.message
    return {**values, "_message": status.message}


SEEDS = {"y1": 11, "y2": 12, "x3": 13, "laser_interferometer": 14}


def test_short_experiment_identifies_d_g_near_the_truth(ros: Ros, tmp_path: Path) -> None:
    result = run_suite(ros, tmp_path, SEEDS)
    d, se = float(result["pivot_distance_m"]), float(result["pivot_distance_stderr_m"])
    assert int(result["n_samples"]) == 5 * 5  # 0.5 s .. 0.9 s into each 1 s dwell, at 0.1 s
    assert int(result["n_dwells"]) == 5
    assert int(result["samples_without_encoder_data"]) == 0
    assert 0 < se < 5e-3
    assert abs(d - TRUE_D) < 4 * se
    assert list((tmp_path / "results").glob("*.yaml"))


def _run_fresh(tmp_path: Path, seeds: dict[str, int], by_hand: bool = False) -> str:
    harness = Ros()
    try:
        return run_suite(harness, tmp_path, seeds, by_hand=by_hand)["pivot_distance_m"]
    finally:
        harness.close()


def test_same_seeds_give_the_same_d_g(tmp_path: Path) -> None:
    first = _run_fresh(tmp_path / "a", SEEDS)
    second = _run_fresh(tmp_path / "b", SEEDS)
    assert first == second  # as printed by repr: bit for bit
    # The seeds do reach the noise sources: another laser seed gives another d_G.
    assert float(_run_fresh(tmp_path / "c", {**SEEDS, "laser_interferometer": 15})) != float(first)


@pytest.mark.fault("results")
def test_nodes_started_by_hand_without_seeds_give_the_runners_result_of_seed_0(tmp_path: Path) -> None:
    """Issue 25: started by hand (each node with its params files, no seed) the nodes drew their noise with seed 0
    each, and the result was not the main job's. Now a node's ``seed`` defaults to its source's seed of
    ``testbench_seed`` 0, which the runner gives for its default run seed 0."""
    runner = _run_fresh(tmp_path / "runner", {})
    assert _run_fresh(tmp_path / "by_hand", {}, by_hand=True) == runner  # bit for bit


@pytest.mark.fault("protections")
def test_a_drive_that_trips_stops_the_testbench_and_the_result_is_partial_and_says_why(ros: Ros,
                                                                                     tmp_path: Path) -> None:
    """y1's skew limit below the profile's 0.2 mm: it trips moving to the last level, y2 trips with it, the
    generator stops the experiment at that instant, the calibration fits the dwells before it and says why."""
    statuses: list[Any] = []
    ros.probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(m.status), qos.LATCHED)
    result = run_suite(ros, tmp_path, SEEDS, profile={**SHORT_PROFILE, "x_rel_max": 2.0e-4},
                       drives={"y1": {"skew_limit": 1.7e-4}}, level=1)
    assert result["status"] == "partial"
    assert "the testbench stopped at" in result["_message"] and "y1 tripped: skew x1 - x2 = " in result["_message"]
    assert "beyond the joints' limit 0.170 mm" in result["_message"]
    assert int(result["n_dwells"]) == 4  # x_rel 0, 0.05, 0.1, 0.15 mm
    assert int(result["n_samples"]) == 4 * 5
    def trips() -> dict[str, dict[str, str]]:
        return {s.hardware_id: {kv.key: kv.value for kv in s.values} for s in statuses if level_of(s) == 2}

    # y2 learns of y1's trip from /diagnostics: maybe after the result.
    ros.spin_until(lambda: {"y1", "y2"} <= set(trips()), what="both Y drives' trips")
    assert trips()["y1"]["tripped"] == "skew" and trips()["y2"]["tripped"] == "partner"
    assert int(trips()["y2"]["tripped_at_ns"]) >= int(trips()["y1"]["tripped_at_ns"])


def test_a_clock_started_by_hand_with_its_defaults_waits_for_every_node(ros: Ros, tmp_path: Path) -> None:
    """Issue 10: a sim_clock started by hand with its defaults began with the first node that reported, and the
    nodes started later began later in sim time (y2 0.3 s after y1: another d_G). Now the clock, started first and
    the nodes one by one a second apart, does not move before the last is there, and the result is the one of the
    runner's bring-up (clock started once every stream is matched)."""
    undelayed = _run_fresh(tmp_path / "undelayed", SEEDS)
    clock = ros.add(SimClock(context=ros.context))  # every parameter at its default
    times: list[int] = []
    ros.probe.create_subscription(ClockMsg, CLOCK_TOPIC, lambda msg: times.append(stamp_to_ns(msg.clock)), qos.CLOCK)
    results: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, RESULT_TOPIC, results.append, qos.LATCHED)
    bench = config_testbench("1a", output_dir=tmp_path / "delayed")
    extra = {label: {"seed": seed} for label, seed in SEEDS.items()}
    extra["trajectory_generator"] = SHORT_PROFILE
    for node in bench.nodes:
        if node.label != "sim_clock":
            ros.spin_for(1.0)
            assert set(times) == {0}, f"the clock moved before {node.fqn} was started"
            build(ros, node, **extra.get(node.label, {}))
    ros.spin_until(lambda: bool(results), timeout=30.0, what="the calibration result")
    assert clock.time_ns >= 6_200_000_000
    values = {kv.key: kv.value for kv in results[0].status[0].values}
    assert level_of(results[0].status[0]) == 0, results[0].status[0].message
    assert values["pivot_distance_m"] == undelayed  # bit for bit
