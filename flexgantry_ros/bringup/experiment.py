"""The runner of the main job: one run of the suite on the emulated testbench, every node a separate process.

`run` starts sim_clock, trajectory_generator, three drive_emulator (y1, y2, x3), laser_interferometer and
calibration (and a recorder with ``RunOptions.record``) the way ``ros2 run`` starts them, over DDS on this machine
only, on a ROS domain no other run uses, follows the run with the runner's node
(`flexgantry_ros.nodes.experiment_runner`) and returns the calibration's result. The command line
(``flexgantry-experiment``) is `flexgantry_ros.cli.experiment`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flexgantry_ros.core.files import MAX_RESULT_FILE_BYTES, load_yaml_bounded
from flexgantry_ros.core.io.bags import write_failure
from flexgantry_ros.core.testbench import (
    DEFAULT_OUTPUT_DIR,
    RUNNER_SUBSCRIBES,
    ClockOptions,
    Recording,
    SuiteNode,
    Testbench,
    testbench,
)
from flexgantry_ros.processes import (
    ProcessGroup,
    package_executable,
    suite_environment,
)

if TYPE_CHECKING:
    from flexgantry_ros.nodes.experiment_runner import RunWatcher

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


def _claim_domain(domain_id: int | None, log_dir: Path,
                  topics: Sequence[str]) -> tuple[dict[str, str], RunWatcher, Any]:
    """Environment, watcher and lock of a ROS domain no other run is using.

    A domain is taken when this machine's lock on it is free and no node publishes on the suite's ``topics`` (nodes
    that only look, such as the ros2 daemon or ``ros2 topic echo``, are welcome). A domain given (option or
    ROS_DOMAIN_ID) must be free: publishers of a run that has just ended can linger in discovery for a few
    seconds, so they are waited out first. Otherwise a random free domain is taken.
    """
    # rclpy only once a run starts: the command line (flexgantry_ros.cli) imports this module without ROS.
    from flexgantry_ros.nodes.experiment_runner import RunWatcher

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
        watcher = RunWatcher(env)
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
