"""Benchmark of the Section 5.1 protocol with all nodes as separate processes (doc/speed.md "Speed").

Runs the experiment once as fast as the machine allows and once slowly (2x real time by default) with the same
seed, and reports the ratio to real time, CPU per process, whether both runs gave the same result, and how many
messages per second the suite moved, beside what a bare rclpy publisher/subscriber pair moves on this machine and
how fast the ROS-free simulation of the same protocol runs (`simulate_pivot_experiment`, the same arithmetic in one
process: its ratio of machine time to CPU time, the mean of ``--simulation-runs`` runs)::

    python -m flexgantry_ros.bringup.benchmark [--config 1a] [--seed 0] [--slow-rate 2] [--skip-slow] [--sweep]
                                               [--fast-runs 1] [--simulation-runs 3] [--clock-step 20] [--lag 40]

``--fast-runs N`` runs the fast Section 5.1 run (and the Section 5.2 run of ``--sweep``) N times, one line each and
their median, minimum and maximum: on a shared machine one run's ratio varies by half from run to run.
``--sweep`` also runs the Section 5.2 experiment (``config/sweep.yaml``: two passes of the Y sweep, the table
between them) as fast as the machine allows, with the p1 the fast run identified. ``--clock-step`` and ``--lag`` set
the sim clock of the fast runs (default: the runner's as fast as possible, `flexgantry_ros.core.testbench.FAST_PACING`;
``--clock-step 0.5 --lag 2`` is the pacing of earlier versions); the slow run keeps the defaults of its rate.

Exit code: 0 when every run gave the same result (every fast run's d_G the ROS-free simulation's, to the last
digit, and the slow run's d_G and samples the fast run's); 1 when one did not, with one ``error:`` line on stderr saying
which (a speed measured on runs that disagree measures a fault, not the speed); 2 bad arguments. The Section 5.2
run of ``--sweep`` is measured for its speed only (a partial or failed result of it still ends the benchmark with
its error).
"""

from __future__ import annotations

import argparse
import ast
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from flexgantry_ros.bringup.experiment import RunOptions, RunResult, run
from flexgantry_ros.core.clock import SimClockParams
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.simulation.pivot_experiment import SimulationResult, simulate_pivot_experiment
from flexgantry_ros.core.testbench import FAST_PACING, SWEEP_FILE, ClockOptions, configuration_files
from flexgantry_ros.processes import package_share, raise_on_stop_signals, suite_environment

#: Messages the bare pair sends: no more than the stream history holds (qos.SENSOR_STREAM), so none can be lost.
PAIR_MESSAGES = 10000

_PAIR = r'''
import sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from flexgantry_ros.nodes import qos
role, n = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = rclpy.create_node("bench_" + role)
ex = SingleThreadedExecutor(); ex.add_node(node)
if role == "sub":
    got = []
    node.create_subscription(JointState, "/bench", lambda m: got.append(time.perf_counter()), qos.SENSOR_STREAM)
    deadline = time.monotonic() + 120
    while len(got) < n and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.1)
    print(len(got), got[-1] - got[0] if len(got) > 1 else 0.0)
else:
    pub = node.create_publisher(JointState, "/bench", qos.SENSOR_STREAM)
    while pub.get_subscription_count() == 0:
        ex.spin_once(timeout_sec=0.05)
    time.sleep(1.0)
    msg = JointState(name=["y1"], position=[0.0], velocity=[0.0], effort=[0.0])
    for i in range(n):
        msg.header.stamp.nanosec = i
        pub.publish(msg)
    time.sleep(30)
'''


def bare_pair_rate(n: int = PAIR_MESSAGES) -> float:
    """Messages per second a plain rclpy subscriber (SingleThreadedExecutor) takes from a plain publisher in
    another process, JointState on the suite's stream QoS, publisher sending as fast as it can."""
    env = suite_environment()
    with tempfile.TemporaryDirectory() as tmp:
        env["ROS_LOG_DIR"] = tmp
        sub = subprocess.Popen([sys.executable, "-c", _PAIR, "sub", str(n)], env=env, stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        pub = subprocess.Popen([sys.executable, "-c", _PAIR, "pub", str(n)], env=env, stdout=subprocess.DEVNULL)
        try:
            out, _ = sub.communicate(timeout=150)
        finally:
            pub.kill()
            pub.wait()
    received, seconds = out.split()
    if int(received) != n:
        raise RuntimeError(f"the bare pair lost messages: {received} of {n}")
    return (n - 1) / float(seconds)


def message_counts(log_dir: Path) -> tuple[int, int]:
    """Messages published and received by all nodes of a run, from their 'message counts' log lines."""
    published = received = 0
    pattern = re.compile(r"message counts: published (\{.*?\}) received (\{.*?\}) dropped")
    for log in log_dir.glob("*.log"):
        for match in pattern.finditer(log.read_text(errors="replace")):
            published += sum(ast.literal_eval(match.group(1)).values())
            received += sum(ast.literal_eval(match.group(2)).values())
    return published, received


def machine() -> str:
    """CPU model, core count and software versions of this machine."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    return (f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}, rclpy {version('ros-jazzy-rclpy')}")


def simulation_speed(design: Path, truth: Path, seed: int, runs: int) -> tuple[SimulationResult, float]:
    """The ROS-free simulation of the protocol ``runs`` times (after one run that is not counted: imports and the
    joints' models); its last result and the mean CPU time of the counted runs, s."""
    result = simulate_pivot_experiment(design, truth, seed)
    cpu = []
    for _ in range(runs):
        result = simulate_pivot_experiment(design, truth, seed)
        cpu.append(result.process_time)
    return result, sum(cpu) / len(cpu)


def disagreements(fasts: Sequence[Mapping[str, object]], simulated_d_g: float,
                  slow: Mapping[str, object] | None) -> list[str]:
    """What the runs' results disagree on, one sentence each (empty: they agree): every fast run's d_G (its result
    document) against the ROS-free simulation's, and the slow run's d_G and samples (None: not run) against the
    first fast run's."""
    found = []
    for k, run_ in enumerate(fasts):
        if float(str(run_["pivot_distance_m"])) != simulated_d_g:
            name = "the fast run" if len(fasts) == 1 else f"fast run {k + 1}"
            found.append(f"{name}'s d_G = {run_['pivot_distance_m']} m is not the ROS-free simulation's "
                         f"{simulated_d_g!r} m")
    fast = fasts[0]
    if slow is not None and (slow["pivot_distance_m"], slow["n_samples"]) != (fast["pivot_distance_m"],
                                                                               fast["n_samples"]):
        found.append(f"the slow run's d_G = {slow['pivot_distance_m']} m from {slow['n_samples']} samples is not the "
                     f"fast run's {fast['pivot_distance_m']} m from {fast['n_samples']}")
    return found


def exit_code(found: Sequence[str]) -> int:
    """0 when nothing disagreed, else 1 and one ``error:`` line on stderr naming every disagreement."""
    if not found:
        return 0
    print(f"error: the results disagree: {'; '.join(found)}", file=sys.stderr)
    return 1


def _run(opts: RunOptions) -> tuple[RunResult, int, int]:
    result = run(opts)
    published, received = message_counts(result.log_dir)
    return result, published, received


def spread(ratios: Sequence[float]) -> str:
    """``ratios`` (x real time) as their median, minimum and maximum, for the line after repeated runs."""
    return (f"median {statistics.median(ratios):.1f}x real time, min {min(ratios):.1f}x, max {max(ratios):.1f}x "
            f"over {len(ratios)} runs")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line (exit code 2 and one error line for a bad one, before any process starts)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="1a", choices=CONFIGURATIONS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--slow-rate", type=float, default=2.0, help="real-time factor of the slow run (> 0)")
    parser.add_argument("--skip-slow", action="store_true", help="only the fast run")
    parser.add_argument("--sweep", action="store_true", help="also the Section 5.2 experiment, as fast as possible")
    parser.add_argument("--fast-runs", type=int, default=1,
                        help="how many times the fast run (and the Section 5.2 run of --sweep) is made (>= 1)")
    parser.add_argument("--simulation-runs", type=int, default=3,
                        help="runs of the ROS-free simulation whose CPU time is averaged (>= 1)")
    parser.add_argument("--output-dir", type=Path, default=Path("flexgantry_benchmark"))
    parser.add_argument("--clock-step", type=float, help=f"the fast runs' sim clock step, s (default {FAST_PACING[0]})")
    parser.add_argument("--lag", type=float, help=f"the fast runs' sim clock lag, s (default {FAST_PACING[1]})")
    a = parser.parse_args(argv)
    fast = ClockOptions.paced(0.0, a.clock_step, a.lag)
    try:
        from_values(SimClockParams, {"clock_step": fast.clock_step, "lag": fast.lag}, "the sim_clock")
    except ConfigurationError as exc:
        parser.error(str(exc))
    a.clock_step, a.lag = fast.clock_step, fast.lag
    if not (math.isfinite(a.slow_rate) and a.slow_rate > 0):
        parser.error(f"--slow-rate {a.slow_rate}: expected a real-time factor > 0")
    if a.simulation_runs < 1:
        parser.error(f"--simulation-runs {a.simulation_runs}: expected at least 1")
    if a.fast_runs < 1:
        parser.error(f"--fast-runs {a.fast_runs}: expected at least 1")
    return a


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    raise_on_stop_signals()
    config = package_share() / "config"
    design, truth = configuration_files(config, a.config)
    base = dict(design=design, truth=truth, configuration=a.config, seed=a.seed, output_dir=a.output_dir,
                progress=False)
    fast_clock = dict(clock_step=a.clock_step, lag=a.lag)
    print(f"machine: {machine()}")
    print(f"command: python -m flexgantry_ros.bringup.benchmark {' '.join(argv or sys.argv[1:])}".rstrip())
    pair = bare_pair_rate()
    print(f"bare rclpy publisher/subscriber pair: {pair:,.0f} messages/s")
    fasts = []
    for k in range(a.fast_runs):
        fast, pub, rec = _run(RunOptions(**base, **fast_clock))
        fasts.append(fast)
        cpu = sum(fast.cpu_seconds.values())
        print(f"fast run{f' {k + 1}/{a.fast_runs}' if a.fast_runs > 1 else ''} (clock step {a.clock_step:g} s, lag "
              f"{a.lag:g} s): {fast.sim_time:.1f} s of machine time in {fast.wall_time:.2f} s of wall time = "
              f"{fast.sim_time / fast.wall_time:.1f}x real time (first step {fast.start_wait:.2f} s after the start); "
              f"CPU {cpu:.1f} s ({', '.join(f'{k} {v:.1f}' for k, v in fast.cpu_seconds.items())})")
        print(f"  messages: {pub:,} published, {rec:,} received = {rec / fast.wall_time:,.0f} received/s "
              f"({rec / fast.wall_time / pair:.2f} of the bare pair's rate); CPU per received message "
              f"{cpu / rec * 1e6:.0f} us (all processes)")
        print(f"  identified d_G = {fast.result['pivot_distance_m']} m from {fast.result['n_samples']} samples")
    if a.fast_runs > 1:
        print(f"fast runs: {spread([f.sim_time / f.wall_time for f in fasts])}")
    simulated, sim_cpu = simulation_speed(design, truth, a.seed, a.simulation_runs)
    sim_ratio = simulated.machine_time / sim_cpu
    fast_found = disagreements([f.result for f in fasts], simulated.fit.pivot_distance, None)
    same_as_suite = "NOT" if fast_found else "the same as"
    print(f"ROS-free simulation (simulate_pivot_experiment, one process): {simulated.machine_time:.1f} s of machine "
          f"time in {sim_cpu:.3f} s of CPU (mean of {a.simulation_runs} runs) = {sim_ratio:.0f}x; d_G = "
          f"{simulated.fit.pivot_distance!r} m ({same_as_suite} the suite's)")
    ratios = [f.sim_time / f.wall_time for f in fasts]
    print(f"  the suite runs at {statistics.median(ratios) / sim_ratio:.1%} of the simulation's speed"
          + (" (the median fast run)" if a.fast_runs > 1 else ""))
    if a.sweep:
        sweeps = []
        for k in range(a.fast_runs):
            sweep, _, received = _run(RunOptions(**base, **fast_clock, sweep_file=config / SWEEP_FILE,
                                                 p1=float(fasts[0].result["p1_rad_per_m"])))
            sweeps.append(sweep.sim_time / sweep.wall_time)
            print(f"Section 5.2 run{f' {k + 1}/{a.fast_runs}' if a.fast_runs > 1 else ''}: {sweep.sim_time:.1f} s of "
                  f"machine time in {sweep.wall_time:.2f} s of wall time = {sweeps[-1]:.1f}x real time (first step "
                  f"{sweep.start_wait:.2f} s after the start); CPU {sum(sweep.cpu_seconds.values()):.1f} s; "
                  f"{received / sweep.wall_time:,.0f} received messages/s")
        if a.fast_runs > 1:
            print(f"Section 5.2 runs: {spread(sweeps)}")
    if a.skip_slow:
        return exit_code(fast_found)
    slow, _, _ = _run(RunOptions(**base, rate=a.slow_rate))
    d_slow = slow.result["pivot_distance_m"]
    print(f"slow run at {a.slow_rate}x: {slow.sim_time:.1f} s in {slow.wall_time:.1f} s = "
          f"{slow.sim_time / slow.wall_time:.2f}x real time; d_G = {d_slow} m")
    found = disagreements([f.result for f in fasts], simulated.fit.pivot_distance, slow.result)
    print(f"same result fast and slow: {'NO' if len(found) > len(fast_found) else 'yes'}")
    return exit_code(found)


if __name__ == "__main__":
    sys.exit(main())
