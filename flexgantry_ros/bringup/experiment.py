"""The main job: the paper's experiments on the emulated testbench, all nodes as separate processes.

Starts sim_clock, trajectory_generator, three drive_emulator (y1, y2, x3), laser_interferometer and calibration
the way ``ros2 run`` starts them, over DDS on this machine only, and shows the progress. Section 5.1: the step
profile; prints the identified parameters beside the paper's Table 2. Section 5.2 (with the p1 just identified,
or ``--p1``/``--pivot-result``): the Y sweep measured, the correction table computed and applied, the sweep
measured again (``config/sweep.yaml``), once with the paper's bidirectional table and once with a table per
approach direction (``--correction``: beyond the paper); prints the ISO 230-2 statistics before and after and writes
a figure in the manner of the paper's Fig. 9, the corrections side by side, beside the last result file
(``results/angular_correction_<configuration>_<UTC time>.png``). With ``--record`` a recorder node
writes every topic of each run to a new bag. Run ``flexgantry-experiment --help`` (or ``python -m
flexgantry_ros.bringup.experiment --help``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexgantry_ros.bringup.processes import (
    PROFILES_ENV,
    ProcessGroup,
    interrupted,
    package_executable,
    package_share,
    raise_on_stop_signals,
    suite_environment,
)
from flexgantry_ros.core.calibration.angular import read_pivot_result
from flexgantry_ros.core.calibration.iso230 import Iso230Result
from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.clock import SimClockParams
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.io.bags import new_bag_path, write_failure
from flexgantry_ros.core.io.files import MAX_RESULT_FILE_BYTES, load_yaml_bounded
from flexgantry_ros.core.io.params_files import load_params_files, node_parameters
from flexgantry_ros.core.io.results import directory_problem
from flexgantry_ros.core.paper import CONFIGURATIONS, TABLE2
from flexgantry_ros.core.parameters import specs
from flexgantry_ros.core.testbench import (
    DEFAULT_OUTPUT_DIR,
    FAST_PACING,
    PACED_PACING,
    RUNNER_SUBSCRIBES,
    SWEEP_FILE,
    ClockOptions,
    Recording,
    SuiteNode,
    Testbench,
    configuration_files,
    testbench,
)
from flexgantry_ros.core.timeseries import InvalidStamp, stamp_from_parts
from flexgantry_ros.core.validation import params_file_problem, pivot_distance_warning

#: How long a given ROS domain may stay busy (nodes of ended processes fade from discovery) before giving up.
DOMAIN_WAIT_S = 10.0

#: Exit code of the main job when the calibration's result is partial (1: an error, 2: bad arguments).
EXIT_PARTIAL = 3


class PartialResultError(RuntimeError):
    """The calibration gave a result from data with something missing (or the recording stopped early); ``outcome``
    holds the run, ``args[0]`` says what is missing."""

    def __init__(self, message: str, outcome: RunResult) -> None:
        super().__init__(message)
        self.outcome = outcome


@dataclass
class RunOptions:
    """What one run of the experiment uses (command-line options of the main job)."""

    design: Path
    truth: Path | None
    configuration: str
    seed: int = 0
    rate: float = 0.0
    clock_step: float | None = None
    """None: the rate's default (`flexgantry_ros.core.testbench.ClockOptions.paced`); so is ``lag``."""
    lag: float | None = None
    output_dir: Path = DEFAULT_OUTPUT_DIR
    timeout: float = 600.0
    stall_timeout: float = 60.0
    """Wall time without progress of any node after which the run ends with an error naming who holds it."""
    domain_id: int | None = None
    progress: bool = True
    record: Path | None = None
    record_storage: str = "mcap"
    sweep_file: Path | None = None
    """The Section 5.2 sweep's params file: set, the run is the sweep instead of the step profile."""
    p1: float = 0.0
    """Section 5.2: the slope the calibration converts the yaw with, rad/m (0: from ``pivot_result``)."""
    pivot_result: Path | None = None
    """Section 5.2 alone: the Section 5.1 result file the calibration takes p1 from (its pivot_result_file)."""
    allow_partial_pivot_result: bool = False
    """Section 5.2: the calibration may take p1 from a partial Section 5.1 result (the 5.2 result is then partial)."""
    correction_mode: str = "bidirectional"
    """Section 5.2: the calibration's correction_mode (bidirectional: the paper's table; directional: one per
    approach direction)."""
    machine_files: tuple[Path, ...] = ()
    """Further params files of the emulated machine, given to the drives and the laser after the truth file."""


@dataclass
class RunResult:
    """The calibration's result document and how the run went."""

    result: dict[str, Any]
    wall_time: float
    """Wall s from the clock's first step to the result."""
    sim_time: float
    log_dir: Path
    exit_codes: dict[str, int]
    cpu_seconds: dict[str, float]
    bag: Path | None = None
    start_wait: float = 0.0
    """Wall s from the sim_clock's ~/start to its first step (not in ``wall_time``): the clock waits until it has
    heard from every node, and a node's first report reaches it only once their endpoints have matched, which
    can take a second or two after the runner has seen the whole graph."""


def ros_string(text: object) -> str:
    """``text`` as a YAML single-quoted scalar: a ``-p name:=value`` that rcl reads as a string whatever the text
    (``123``, ``true``, ``~``, ``a: b`` would otherwise be an integer, a bool, null or a mapping)."""
    return "'" + str(text).replace("'", "''") + "'"


def ros_value(value: Any) -> str:
    """A parameter value as the text of ``-p name:=<text>``, which rcl reads back as the same value and type."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    return ros_string(value)


def ros_arguments(node: SuiteNode) -> list[str]:
    """The ``--ros-args`` of a node of the suite, as ``ros2 run`` takes them: namespace, params files in order, then
    the parameters set on top."""
    args = ["--ros-args"]
    if node.namespace:
        args += ["-r", f"__ns:={node.namespace}"]
    for path in node.params_files:
        args += ["--params-file", str(path)]
    for name, value in node.overrides.items():
        args += ["-p", f"{name}:={ros_value(value)}"]
    return args


def suite_of(opts: RunOptions) -> Testbench:
    """The testbench of a run (`flexgantry_ros.core.testbench`): the runner starts the clock itself (``~/start``),
    and the clock stops a little after the experiment's end (`Testbench.end_time`): the run ends with the result."""

    def suite(clock: ClockOptions) -> Testbench:
        return testbench(opts.design, opts.truth, opts.configuration, opts.seed, sweep_file=opts.sweep_file,
                         p1=opts.p1, correction_mode=opts.correction_mode, machine_files=opts.machine_files,
                         pivot_result_file="" if opts.pivot_result is None else str(opts.pivot_result),
                         allow_partial_pivot_result=opts.allow_partial_pivot_result,
                         output_dir=opts.output_dir, clock=clock,
                         record=None if opts.record is None else Recording(opts.record, opts.record_storage))

    clock = ClockOptions.paced(opts.rate, opts.clock_step, opts.lag)
    return suite(clock.until(suite(clock).end_time()))


def command_lines(bench: Testbench, env: dict[str, str]) -> dict[str, list[str]]:
    """The command line of every process of the run, by label."""
    return {node.label: [str(package_executable(node.executable, env)), *ros_arguments(node)]
            for node in bench.nodes}


class _Watcher:
    """An in-process rclpy node of the runner: follows the phase events and waits for the result."""

    def __init__(self, env: dict[str, str]) -> None:
        import os

        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", PROFILES_ENV):
            if key in env:
                os.environ[key] = env[key]
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock as ClockMsg
        from std_msgs.msg import Header

        from flexgantry_ros.core.protocols.schedule import PhaseEvent
        from flexgantry_ros.nodes import qos

        self._rclpy = rclpy
        self._PhaseEvent = PhaseEvent
        self._unknown = qos.UNKNOWN_NODE_NAME
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("experiment_runner", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.phase: Any = None
        self.result: dict[str, Any] | None = None
        self.progress: dict[str, int] = {}
        """Newest progress report (ns) of every node, by name."""
        self.last_progress = time.monotonic()
        """When any node last reported progress (monotonic s)."""
        self.node.create_subscription(DiagnosticArray, "/trajectory_generator/phase", self._on_phase, qos.EVENTS)
        self.node.create_subscription(DiagnosticArray, "/calibration/result", self._on_result, qos.LATCHED)
        self.node.create_subscription(Header, "/sim_progress", self._on_progress, qos.PROGRESS)
        self.first_step_at: float | None = None
        """When the first /clock after the start time came (monotonic s), None before."""
        self.node.create_subscription(ClockMsg, "/clock", self._on_clock, qos.CLOCK)

    def publishers_of(self, topics: Sequence[str]) -> dict[str, list[str]]:
        """Nodes that publish on each of ``topics`` (fully qualified names; topics without any left out)."""
        out = {}
        for topic in topics:
            # A writer seen before its participant's node names (discovery of a process that comes back) has no
            # name yet: it cannot be told apart, and is taken for what the names show once they come.
            names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                            for i in self.node.get_publishers_info_by_topic(topic)
                            if i.node_name != self._unknown})
            if names:
                out[topic] = names
        return out

    def foreign_publishers(self, settle: float, topics: Sequence[str],
                           allowed: Sequence[str] = ()) -> dict[str, list[str]]:
        """Nodes other than ``allowed`` that publish on ``topics`` (after ``settle`` s of discovery).

        Only publishers count: a Jazzy user's ros2 daemon and ``ros2 topic echo`` only look.
        """
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline:
            self.spin_once(0.05)
        found = self.publishers_of(topics)
        return {t: [n for n in names if n not in allowed] for t, names in found.items()
                if any(n not in allowed for n in names)}

    def _on_clock(self, msg: Any) -> None:
        if self.first_step_at is None and (msg.clock.sec or msg.clock.nanosec):
            self.first_step_at = time.monotonic()

    def _on_progress(self, msg: Any) -> None:
        try:
            stamp = stamp_from_parts(msg.stamp.sec, msg.stamp.nanosec)
        except InvalidStamp:
            return
        if stamp > self.progress.get(msg.frame_id, -1):
            self.progress[msg.frame_id] = stamp
            self.last_progress = time.monotonic()

    def slowest(self) -> str:
        """The nodes whose progress is the lowest, and where it is."""
        if not self.progress:
            return "no node has reported progress"
        low = min(self.progress.values())
        return f"{', '.join(sorted(n for n, t in self.progress.items() if t == low))} at {low / 1e9:.3f} s"

    def graph_missing(self, expected: dict[str, tuple[int, int]]) -> list[str]:
        """Topics whose publishers or subscribers are not all discovered yet."""
        missing = []
        for topic, (pubs, subs) in expected.items():
            have = (self.node.count_publishers(topic), self.node.count_subscribers(topic))
            if have[0] < pubs or have[1] < subs:
                missing.append(f"{topic} ({have[0]}/{pubs} publishers, {have[1]}/{subs} subscribers)")
        return missing

    def start_clock(self, timeout: float) -> None:
        """Call the sim_clock's ~/start service."""
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, "/sim_clock/start")
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError("the sim_clock's start service did not appear")
        future = client.call_async(Trigger.Request())
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or not future.result().success:
            raise RuntimeError("the sim_clock did not start")

    def _on_phase(self, msg: Any) -> None:
        for status in msg.status:
            self.phase = self._PhaseEvent.from_fields({kv.key: kv.value for kv in status.values})

    def _on_result(self, msg: Any) -> None:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        values["_level"] = int.from_bytes(msg.status[0].level, "little") if isinstance(msg.status[0].level, bytes) \
            else int(msg.status[0].level)
        values["_message"] = msg.status[0].message
        self.result = values

    def wait_for_last_phase(self, timeout: float) -> None:
        """Take phase events until the schedule's last one is in, or ``timeout`` s of wall time have passed."""
        deadline = time.monotonic() + timeout
        while (self.phase is None or self.phase.index + 1 < self.phase.count) and time.monotonic() < deadline:
            self.spin_once(0.05)

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        if not self.context.ok():
            return
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _progress_line(phase: Any, wall: float) -> str:
    if phase is None:
        return "waiting for the nodes to start …"
    sim = phase.start_ns / 1e9
    ratio = f"{sim / wall:5.1f}x real time" if wall > 0 else ""
    return f"phase {phase.index + 1:4d}/{phase.count:<4d} {phase.kind:6s} sim {sim:7.1f} s  wall {wall:6.1f} s  {ratio}"


def _domain_lock(domain: str) -> Any:
    """An exclusive lock on ROS domain ``domain`` for this machine, or None when another run holds it.

    Two runs started at the same moment both see an empty graph; the lock is the atomic claim (held while the
    returned file stays open; the kernel releases it when the process ends, however it ends).
    """
    import fcntl

    path = Path(tempfile.gettempdir()) / f"flexgantry_ros_domain_{domain}.lock"
    handle = open(path, "a+")  # noqa: SIM115 - held for the whole run
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    return handle


def _claim_domain(domain_id: int | None, log_dir: Path, topics: Sequence[str]) -> tuple[dict[str, str], _Watcher, Any]:
    """Environment, watcher and lock of a ROS domain no other run is using.

    A domain is taken when this machine's lock on it is free and no node publishes on the suite's ``topics`` (nodes
    that only look, such as the ros2 daemon or ``ros2 topic echo``, are welcome). A domain given (option or
    ROS_DOMAIN_ID) must be free: publishers of a run that has just ended can linger in discovery for a few
    seconds, so they are waited out first. Otherwise a random free domain is taken.
    """
    chosen = domain_id is not None or "ROS_DOMAIN_ID" in os.environ
    for _ in range(5):
        env = suite_environment(domain_id, log_dir)
        lock = _domain_lock(env["ROS_DOMAIN_ID"])
        if lock is None:
            if chosen:
                raise RuntimeError(f"ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']} is in use by another run of the testbench "
                                   "on this machine: two runs on one domain would mix their data; choose another "
                                   "with --domain-id")
            continue
        watcher = _Watcher(env)
        foreign = watcher.foreign_publishers(1.0, topics)
        deadline = time.monotonic() + (DOMAIN_WAIT_S if chosen else 0.0)
        while foreign and time.monotonic() < deadline:
            foreign = watcher.foreign_publishers(0.5, topics)
        if not foreign:
            return env, watcher, lock
        watcher.close()
        lock.close()
        if chosen:
            raise RuntimeError(f"ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']} is in use: {_describe(foreign)}; two runs on one "
                               "domain would mix their data; choose another with --domain-id")
    raise RuntimeError("found no free ROS domain in 5 tries")


def _describe(publishers: dict[str, list[str]]) -> str:
    return "; ".join(f"{', '.join(nodes)} on {topic}" for topic, nodes in sorted(publishers.items())[:6])


def run(opts: RunOptions, monitor: Callable[[float, Mapping[str, int]], None] | None = None) -> RunResult:
    """Run the experiment once and return the calibration's result (raises RuntimeError on failure).

    ``monitor``, if given, is called at every look of the runner (about ten times a second) with the machine time
    the experiment has reached (s, the start of its latest phase; 0 before the first) and the process id of every
    node still running, by label (`ProcessGroup.pids`), e.g. to sample the nodes' memory
    (`flexgantry_ros.bringup.soak`).
    """
    if opts.record is not None and opts.record.exists():
        raise FileExistsError(f"{opts.record} exists already; a recording never overwrites one")
    opts.output_dir.mkdir(parents=True, exist_ok=True)
    log_dir = Path(tempfile.mkdtemp(prefix="run_", dir=opts.output_dir))
    bench = suite_of(opts)
    env, watcher, lock = _claim_domain(opts.domain_id, log_dir / "ros", bench.topics())
    tty = opts.progress and sys.stdout.isatty()
    last_print = 0.0
    try:
        # Inside: whatever fails from here on (an executable not installed), the watcher and the lock are let go.
        lines = command_lines(bench, env)
        # The recorder's group is left last: it stops after every node it records has stopped, and so takes
        # every message they published.
        with ProcessGroup(env, log_dir) as recorder, ProcessGroup(env, log_dir) as group:
            try:
                for label, argv in lines.items():
                    (recorder if label == "recorder" else group).start(label, argv)
                started = time.monotonic()
                # Start the clock only once every endpoint is discovered: a stream published before its reader is
                # matched would be lost, and the nodes would wait for it.
                expected = bench.graph(subscribes=RUNNER_SUBSCRIBES)
                while missing := watcher.graph_missing(expected):
                    watcher.spin_once(0.05)
                    if group.failed() or recorder.failed() or time.monotonic() - started > 60.0:
                        failed = {**group.failed(), **recorder.failed()}
                        detail = "".join(f"\n--- {k} exited with {v}:\n{group.log(k)[-2000:]}"
                                         for k, v in failed.items())
                        raise RuntimeError(f"the suite did not come up; missing {missing}{detail}")
                time.sleep(0.5)
                watcher.start_clock(10.0)
                clock_started = time.monotonic()
                watcher.last_progress = time.monotonic()
                next_graph_check = 0.0
                while watcher.result is None:
                    watcher.spin_once(0.1)
                    if monitor is not None:
                        monitor(watcher.phase.start_ns / 1e9 if watcher.phase is not None else 0.0,
                                {**group.pids(), **recorder.pids()})
                    failed = {**group.failed(), **recorder.failed()}
                    if failed:
                        label, code = next(iter(failed.items()))
                        raise RuntimeError(f"{label} exited with code {code}:\n{group.log(label)[-3000:]}")
                    if time.monotonic() - started > opts.timeout:
                        raise RuntimeError(f"no result after {opts.timeout} s of wall time; logs in {log_dir}")
                    if time.monotonic() - watcher.last_progress > opts.stall_timeout:
                        raise RuntimeError(f"no node made progress for {opts.stall_timeout} s of wall time (the "
                                           f"slowest: {watcher.slowest()}): a node is stopped or frozen; logs in "
                                           f"{log_dir}")
                    # The graph once a second: a query per topic at every wake-up took a tenth of the run's CPU.
                    if time.monotonic() >= next_graph_check:
                        next_graph_check = time.monotonic() + 1.0
                        if foreign := watcher.foreign_publishers(0.0, bench.topics(), bench.fqns):
                            raise RuntimeError(f"a node outside this run publishes on the suite's topics: "
                                               f"{_describe(foreign)}; its data would mix with the run's")
                    now = time.monotonic()
                    if opts.progress and (tty or now - last_print > 5.0):
                        line = _progress_line(watcher.phase, now - clock_started)
                        print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
                        last_print = now
                # From the clock's first step: until then the sim_clock waits to hear from every node (start-up).
                first_step = watcher.first_step_at if watcher.first_step_at is not None else clock_started
                wall_time = time.monotonic() - first_step
                start_wait = max(first_step - clock_started, 0.0)
                # The result can arrive before the last phase events have been taken (another topic, another
                # writer): the run's machine time is the stamp of the schedule's last event.
                watcher.wait_for_last_phase(timeout=5.0)
                sim_time = float(watcher.phase.start_ns) / 1e9 if watcher.phase is not None else 0.0
                if tty:
                    print()
                cpu = {**group.cpu_seconds(), **recorder.cpu_seconds()}
                # The runner's readers go first: the nodes wait at their stop for their readers' acknowledgements.
                watcher.close()
                exit_codes = group.stop()
                exit_codes.update(recorder.stop(timeout=30.0))
            finally:
                # Before the groups stop their processes, also when the run failed: the runner's participant
                # maps every node's shared memory, and a file still mapped is not removed (a killed node's).
                watcher.close()
    finally:
        watcher.close()
        lock.close()
    result = watcher.result
    if result.get("_level", 0) == 2 or result.get("status") == "error":
        raise RuntimeError(f"calibration failed: {result.get('_message')}")
    if opts.record is not None and not (opts.record / "metadata.yaml").is_file():
        raise RuntimeError(f"the recorder did not close the bag {opts.record} (exit code "
                           f"{exit_codes.get('recorder')}); see {log_dir / 'recorder.log'}")
    outcome = RunResult(result, wall_time, sim_time, log_dir, exit_codes, cpu, opts.record, start_wait)
    if opts.record is not None and (failure := write_failure(opts.record)) is not None:
        raise PartialResultError(f"the recording stopped early ({failure}); the bag {opts.record} holds the run up to "
                                 f"then; the calibration's result is in {result.get('result_file')}", outcome)
    if result.get("status") != "complete" or result.get("_level", 0) != 0:
        raise PartialResultError(f"the calibration's result is partial: {result.get('_message')}; result in "
                                 f"{result.get('result_file')}", outcome)
    return outcome


def comparison_table(configuration: str, result: dict[str, Any], truth_d: float | None) -> str:
    """The identified parameters beside the paper's Table 2 (and the emulated machine's truth, if known)."""
    r = {k: float(v) for k, v in result.items() if k.endswith(("_m", "_rad", "_rad_per_m", "_fraction"))
         and _is_float(v)}
    paper = TABLE2.get(configuration)
    rows = [
        ("gradient p1 (rad/m)", paper.p1 if paper else None, r.get("p1_rad_per_m"), r.get("p1_stderr_rad_per_m"),
         1.0, "{:.5f}", 1 / truth_d if truth_d else None),
        ("phi_max (1e-3 rad)", paper.phi_max if paper else None, r.get("phi_max_rad"), None, 1e3, "{:.4f}", None),
        ("mean error (1e-6 rad)", paper.mean_error if paper else None, r.get("residual_mean_abs_rad"), None, 1e6,
         "{:.3f}", None),
        ("identified d_G (mm)", paper.pivot_distance if paper else None, r.get("pivot_distance_m"),
         r.get("pivot_distance_stderr_m"), 1e3, "{:.2f}", truth_d),
        ("(d_G - design)/design (%)", paper.deviation if paper else None, r.get("deviation_fraction"),
         _ratio(r.get("pivot_distance_stderr_m"), r.get("design_pivot_distance_m")), 1e2, "{:+.3f}", None),
    ]
    out = [f"Configuration {configuration}: identified parameters beside the paper's Table 2",
           f"{'quantity':28s}{'paper':>10s}{'this run':>12s}{'std err':>10s}{'truth':>10s}"]
    for name, p, v, se, scale, fmt, truth in rows:
        cells = [("" if x is None else fmt.format(x * scale)) for x in (p, v, se, truth)]
        if se is not None:
            cells[2] = fmt.replace("+", "").format(se * scale)
        out.append(f"{name:28s}{cells[0]:>10s}{cells[1]:>12s}{cells[2]:>10s}{cells[3]:>10s}")
    if "pivot_distance_ci_low_m" in r:
        out.append(f"{'confidence interval d_G (mm)':28s}{'':10s}  [{r['pivot_distance_ci_low_m'] * 1e3:.2f}, "
                   f"{r['pivot_distance_ci_high_m'] * 1e3:.2f}]")
    out.append(f"{result.get('n_samples', '?')} samples in {result.get('n_dwells', '?')} dwells "
               f"({result.get('samples_expected', '?')} expected): result {result.get('status', '?')}")
    return "\n".join(out)


#: The ISO 230-2 quantities of the Section 5.2 summary: label, key of the result's pass documents.
SWEEP_ROWS = (
    ("range of the mean yaw M", "range_M_rad"),
    ("reversal B (max |B_i|)", "axis_reversal_B_rad"),
    ("mean reversal B", "mean_reversal_B_rad"),
    ("repeatability R", "repeatability_R_rad"),
    ("systematic deviation E", "systematic_E_rad"),
    ("accuracy A", "accuracy_A_rad"),
)


def sweep_table(configuration: str, document: dict[str, Any]) -> str:
    """The Section 5.2 result: the ISO 230-2 statistics of the yaw before and after the correction."""
    before, after = document.get("pass_0", {}), document.get("pass_1", {})
    mode = document.get("table_direction_mode", "bidirectional")
    out = [f"Configuration {configuration}: yaw over the Y travel (ISO 230-2), before and after the {mode} correction",
           f"{'quantity (1e-6 rad)':30s}{'before':>10s}{'after':>10s}{'after/before':>14s}"]
    for label, key in SWEEP_ROWS:
        b, a = before.get(key), after.get(key)
        cells = [("" if v is None else f"{v * 1e6:.3f}") for v in (b, a)]
        ratio = f"{a / b:.3f}" if a is not None and b else ""
        out.append(f"{label:30s}{cells[0]:>10s}{cells[1]:>10s}{ratio:>14s}")
    out.append(f"{len(before.get('positions_m', []))} targets, p1 = {document.get('p1_rad_per_m', float('nan')):.5f} "
               f"rad/m ({document.get('p1_source', '?')}), correction up to "
               f"{document.get('table_max_correction_m', float('nan')) * 1e6:.2f} um per drive")
    out.append(f"{document.get('samples_used', '?')} of {document.get('samples_expected', '?')} expected samples: "
               f"result {document.get('status', '?')}")
    return "\n".join(out)


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else a / b


def _is_float(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def truth_pivot_distance(truth: Path | None) -> float | None:
    """The emulated machine's effective d_G from a truth params file, if it has one."""
    if truth is None:
        return None
    value = node_parameters(load_params_files([truth]), "/laser_interferometer").get("truth.pivot_distance")
    return None if value is None else float(value)


#: ROS_DOMAIN_ID values Fast DDS can open ports for with its default port mapping (7400 + 250 * id + offsets must
#: stay below 65536); ROS 2's "Domain ID" concept page calls 0..101 safe everywhere and up to 232 possible on Linux.
DOMAIN_ID_RANGE = (0, 232)


def _numeric_problem(a: argparse.Namespace) -> str | None:
    """What is wrong with the numeric options (one line), or None: each is checked here, not by a node later."""
    # The clock options go to the sim_clock, whose parameter schema has their ranges.
    clock = {spec.name: spec for spec in specs(SimClockParams)}
    if a.seed < 0:
        return f"--seed = {a.seed}: expected an integer >= 0"
    for name in ("rate", "clock_step", "lag"):
        value, spec = getattr(a, name), clock[name]
        assert spec.low is not None and spec.high is not None
        if not (math.isfinite(value) and spec.low <= value <= spec.high):
            unit = "" if spec.unit in ("", "1") else f" {spec.unit}"
            option = "--" + name.replace("_", "-")
            return f"{option} = {value}: expected a value in [{spec.low:g}, {spec.high:g}]{unit} ({spec.description})"
    if a.lag < a.clock_step:
        return (f"--lag = {a.lag} s must be >= --clock-step = {a.clock_step} s (the clock must be allowed one step "
                "ahead)")
    if not (math.isfinite(a.timeout) and a.timeout > 0):
        return f"--timeout = {a.timeout}: expected a finite number of wall seconds > 0"
    if not (math.isfinite(a.stall_timeout) and a.stall_timeout > 0):
        return f"--stall-timeout = {a.stall_timeout}: expected a finite number of wall seconds > 0"
    low, high = DOMAIN_ID_RANGE
    if a.domain_id is not None and not low <= a.domain_id <= high:
        return (f"--domain-id = {a.domain_id}: expected a ROS_DOMAIN_ID in {low}..{high} (0..101 is safe on every "
                "platform; up to 232 on Linux)")
    env = os.environ.get("ROS_DOMAIN_ID")
    if a.domain_id is None and env is not None and not (env.strip().isdigit() and low <= int(env) <= high):
        return f"ROS_DOMAIN_ID = {env!r} in the environment: expected an integer in {low}..{high}, or use --domain-id"
    return None


def _truth_warning(design: Path, emulated: Sequence[Path]) -> str | None:
    """A warning when the emulated machine's pivot distance lies far from the design the calibration is given."""
    truth = node_parameters(load_params_files(emulated), "/laser_interferometer").get("truth.pivot_distance")
    design_d = node_parameters(load_params_files([design]), "/calibration").get("design.pivot_distance")
    if not (_is_float(truth) and _is_float(design_d)) or not float(design_d) > 0:
        return None
    return pivot_distance_warning(float(truth), float(design_d))


#: ``--correction``: the Section 5.2 runs, by the calibration's correction_mode, in order.
CORRECTIONS = {"bidirectional": ("bidirectional",), "directional": ("directional",),
               "both": ("bidirectional", "directional")}


def parse_args(argv: Sequence[str] | None) -> tuple[RunOptions, list[str], Path, float | None, Path | None,
                                                     tuple[str, ...]]:
    """The run's options, the sections to run, the sweep file, p1 or a result file to take it from, and the
    Section 5.2 runs' correction modes."""
    parser = argparse.ArgumentParser(prog="flexgantry-experiment", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="1a", choices=CONFIGURATIONS,
                        help="paper configuration whose installed params files are used (default 1a)")
    parser.add_argument("--params", type=Path, help="your own design params file (replaces the configuration's)")
    parser.add_argument("--truth", type=Path, help="your own emulated-machine truth params file")
    parser.add_argument("--machine", type=Path, action="append", default=[], metavar="FILE",
                        help="a further params file of the emulated machine, read by the drives and the laser after "
                             "the truth file (repeatable), e.g. the installed config/monolithic.yaml")
    parser.add_argument("--seed", type=int, default=0, help="run seed; the same seed gives the same result")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="real-time factor of the sim clock; 0 (default) runs as fast as the machine allows")
    parser.add_argument("--clock-step", type=float,
                        help=f"sim clock step in s (default {FAST_PACING[0]} with --rate 0, else {PACED_PACING[0]})")
    parser.add_argument("--lag", type=float,
                        help=f"how far (s) the sim clock may run ahead of the slowest node (default {FAST_PACING[1]} "
                             f"with --rate 0, else {PACED_PACING[1]})")
    parser.add_argument("--output-dir", type=Path, default=DEFAULT_OUTPUT_DIR,
                        help="where result files and logs go (default ./flexgantry_output)")
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    parser.add_argument("--stall-timeout", type=float, default=60.0,
                        help="end the run with an error when no node has made progress for this many wall seconds "
                             "(a frozen node makes the run wait until then; default 60)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or a random one)")
    parser.add_argument("--no-progress", action="store_true", help="do not show the progress display")
    parser.add_argument("--record", nargs="?", const="", type=str, metavar="BAG",
                        help="record every topic to a new bag directory BAG (default: "
                             "<output-dir>/bags/<configuration>_seed<seed>_<UTC time>); never overwrites one")
    parser.add_argument("--record-storage", choices=("mcap", "sqlite3"), default="mcap",
                        help="storage of the recording (default mcap, as Jazzy's ros2 bag)")
    parser.add_argument("--section", choices=("5.1", "5.2", "both"), default="both",
                        help="the pivot-distance experiment (5.1), the angular correction (5.2, needs p1: from a "
                             "5.1 run, --p1 or --pivot-result), or 5.1 then 5.2 with its p1 (default)")
    parser.add_argument("--sweep", type=Path, help="Section 5.2: your own sweep params file (default the installed "
                                                   "config/sweep.yaml)")
    parser.add_argument("--correction", choices=tuple(CORRECTIONS), default="both",
                        help="Section 5.2: correct with the paper's bidirectional table, with a table per approach "
                             "direction (beyond the paper), or both, one run after the other, drawn side by side "
                             "(default)")
    p1 = parser.add_mutually_exclusive_group()
    p1.add_argument("--p1", type=float, help="Section 5.2 alone: the identified slope dphi/dx_rel, rad/m")
    p1.add_argument("--pivot-result", type=Path, help="Section 5.2 alone: a Section 5.1 result file to take p1 from "
                                                      "(complete, or partial with --allow-partial-pivot-result)")
    parser.add_argument("--allow-partial-pivot-result", action="store_true",
                        help="Section 5.2: take p1 from a partial Section 5.1 result (the --pivot-result file's); "
                             "the Section 5.2 result is then partial and says why")
    a = parser.parse_args(argv)
    if a.section == "5.2" and a.p1 is None and a.pivot_result is None:
        parser.error("--section 5.2 needs p1: give --p1 or --pivot-result (or run both sections)")
    p1_high = next(spec.high for spec in specs(CalibrationParams) if spec.name == "p1")
    if a.p1 is not None and not (math.isfinite(a.p1) and 0 < a.p1 <= p1_high):
        parser.error(f"--p1 = {a.p1}: expected a finite slope in (0, {p1_high:g}] rad/m (the calibration's p1)")
    pacing = ClockOptions.paced(a.rate, a.clock_step, a.lag)
    a.clock_step, a.lag = pacing.clock_step, pacing.lag
    problem = _numeric_problem(a)
    if problem is not None:
        parser.error(problem)
    for option, path in (("--params", a.params), ("--truth", a.truth), ("--sweep", a.sweep),
                         ("--pivot-result", a.pivot_result), *(("--machine", m) for m in a.machine)):
        if option == "--pivot-result" and path is not None and not path.is_file():
            parser.error(f"{option}: no such file {path}")
        # A FIFO or a link to a device is refused here, never waited for or read (params_file_problem).
        problem = None if path is None or option == "--pivot-result" else params_file_problem(path)
        if problem is not None:
            parser.error(f"{option} {path}: {problem}")
    p1_value = a.p1
    if a.pivot_result is not None:
        try:
            p1_value = read_pivot_result(a.pivot_result, a.allow_partial_pivot_result).p1
        except CalibrationError as exc:
            parser.error(f"--pivot-result: {exc}")
    problem = directory_problem(a.output_dir)
    if problem is not None:
        parser.error(f"--output-dir: {problem}")
    config_dir = package_share() / "config"
    design, installed_truth = configuration_files(config_dir, a.config)
    design = a.params or design
    truth = a.truth or (None if a.params else installed_truth)
    warning = _truth_warning(design, [*([truth] if truth else []), *a.machine])
    if warning is not None:
        print(f"{parser.prog}: warning: {warning}", file=sys.stderr)
    label = a.config if a.params is None else a.params.stem
    record = None
    if a.record is not None:
        if a.record and Path(a.record).exists():
            parser.error(f"--record: {a.record} exists already; a recording never overwrites one")
        record = Path(a.record) if a.record else new_bag_path(
            a.output_dir / "bags", f"{label}_seed{a.seed}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    opts = RunOptions(design=design, truth=truth, configuration=label, seed=a.seed, rate=a.rate,
                      clock_step=a.clock_step, lag=a.lag, output_dir=a.output_dir, timeout=a.timeout,
                      stall_timeout=a.stall_timeout, domain_id=a.domain_id,
                      progress=not a.no_progress, record=record, record_storage=a.record_storage,
                      machine_files=tuple(a.machine),
                      # The calibration reads the file itself, so that its result says what the file lacks.
                      pivot_result=a.pivot_result.resolve() if a.section == "5.2" and a.pivot_result else None,
                      allow_partial_pivot_result=a.allow_partial_pivot_result)
    sections = ["5.1", "5.2"] if a.section == "both" else [a.section]
    sweep_file = a.sweep or config_dir / SWEEP_FILE
    # Each section's suite is built now, and with it the trajectory generator's plan, which checks the design's
    # profile (a NaN dwell, an x_lin beyond the travel): a bad value is a bad argument, not a run that fails.
    for section in sections:
        sweep = dataclasses.replace(opts, sweep_file=sweep_file, p1=p1_value or 0.0) if section == "5.2" else opts
        try:
            suite_of(sweep)
        except ConfigurationError as exc:
            files = " + ".join(str(f) for f in (design, *((sweep_file,) if section == "5.2" else ())))
            parser.error(f"{files}: {' '.join(str(exc).split())}")
    return opts, sections, sweep_file, p1_value, a.pivot_result, CORRECTIONS[a.correction]


def _report_run(outcome: RunResult, opts: RunOptions) -> None:
    ratio = outcome.sim_time / outcome.wall_time if outcome.wall_time > 0 else float("nan")
    print(f"{outcome.sim_time:.1f} s of machine time in {outcome.wall_time:.1f} s of wall time "
          f"({ratio:.1f}x real time; the clock's first step {outcome.start_wait:.1f} s after its start); result and "
          f"logs in {opts.output_dir}")
    if outcome.bag is not None:
        print(f"recorded to {outcome.bag}")


def run_sweep(opts: RunOptions, p1: float, sweep_file: Path, correction_mode: str) -> tuple[RunResult, dict[str, Any]]:
    """Run Section 5.2 with ``p1`` and the calibration's ``correction_mode``; the run and the result document (read
    from its file)."""
    suffix = "_sweep" + ("_directional" if correction_mode == "directional" else "")
    record = None if opts.record is None else opts.record.with_name(opts.record.name + suffix)
    sweep_opts = dataclasses.replace(opts, sweep_file=sweep_file, p1=p1 if opts.pivot_result is None else 0.0,
                                     record=record,
                                     correction_mode=correction_mode)
    outcome = run(sweep_opts)
    return outcome, load_yaml_bounded(outcome.result["result_file"], MAX_RESULT_FILE_BYTES, "result file")


#: Panel titles of the figure, by correction mode.
CORRECTION_LABELS = {"bidirectional": "after the bidirectional table (paper)",
                     "directional": "after the direction-dependent tables"}


def sweep_figure(opts: RunOptions, runs: Mapping[str, tuple[RunResult, dict[str, Any]]]) -> Path:
    """The Fig. 9-like figure of the Section 5.2 runs (by correction mode, in order): the first run's uncorrected
    pass, then each run's corrected pass; beside the last run's result file, named like it (a figure of an earlier
    run is never replaced)."""
    # matplotlib only when a figure is drawn: the benchmarks and tests that import the runner do not need it.
    from flexgantry_ros.cli.figure import plot_correction

    documents = [document for _, document in runs.values()]
    panels = [("before correction", Iso230Result.from_dict(documents[0]["pass_0"]))] if "pass_0" in documents[0] else []
    panels += [(CORRECTION_LABELS[mode], Iso230Result.from_dict(document["pass_1"]))
               for mode, (_, document) in runs.items() if "pass_1" in document]
    last, _ = list(runs.values())[-1]
    figure = Path(last.result["result_file"]).with_suffix(".png")
    plot_correction(figure, f"Configuration {opts.configuration}: yaw of the X slide over the Y travel "
                            f"(emulated, seed {opts.seed})", panels)
    return figure


def main(argv: Sequence[str] | None = None) -> int:
    raise_on_stop_signals()
    try:
        opts, sections, sweep_file, p1, _, corrections = parse_args(argv)
        if "5.1" in sections:
            print(f"Section 5.1 experiment, configuration {opts.configuration}, seed {opts.seed}: "
                  f"{opts.design}" + (f" + {opts.truth}" if opts.truth else ""))
            outcome = run(opts)
            print(comparison_table(opts.configuration, outcome.result, truth_pivot_distance(opts.truth)))
            _report_run(outcome, opts)
            p1 = float(outcome.result["p1_rad_per_m"])
        if "5.2" in sections:
            assert p1 is not None  # parse_args requires --p1 or --pivot-result, else 5.1 gave it
            runs: dict[str, tuple[RunResult, dict[str, Any]]] = {}
            for mode in corrections:
                print(f"\nSection 5.2 experiment, configuration {opts.configuration}, seed {opts.seed}, "
                      f"p1 = {p1:.6g} rad/m, {mode} correction: {sweep_file}")
                runs[mode] = outcome, document = run_sweep(opts, p1, sweep_file, mode)
                print(sweep_table(opts.configuration, document))
                _report_run(outcome, opts)
            print(f"figure {sweep_figure(opts, runs)}; the correction tables in the same folder")
    except PartialResultError as exc:
        if "pivot_distance_m" in exc.outcome.result:
            print(comparison_table(opts.configuration, exc.outcome.result, truth_pivot_distance(opts.truth)))
        print(f"PARTIAL: {exc}", file=sys.stderr)
        return EXIT_PARTIAL
    except (RuntimeError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        # The output directory failing after parse_args checked it (a file system made read-only, a full disk).
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        return interrupted(exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
