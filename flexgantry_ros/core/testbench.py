"""The emulated testbench described once: its nodes, their params files and parameters, its topics, who waits for whom.

The experiments of "Compliant joints with remote centre of compliance for the improvement of the motion accuracy of
a gantry stage" run on one testbench: the trajectory generator, three drive emulators (Y drives x1, x2 and the X
slide x3, Section 2), the laser interferometer that measures the yaw, and the calibration (Section 5.1: the pivot
distance, Eqs. 16-17; Section 5.2: the angular correction), paced by the sim clock. `testbench` says, for one
experiment and configuration, which nodes run (executable, node name, namespace), which params files each reads in
which order, which parameters are set on top (seeds, ``output_dir``, ``use_sim_time``, the clock's pacing), which
topics each node publishes and subscribes to, and so how many publishers and subscribers every topic has once the
suite is up (`Testbench.graph`), and whom the sim clock waits for (`PARTICIPANTS`).

Plain data, no rclpy: the runner (``flexgantry-experiment``), the launch file (``launch/testbench.launch.py``), the
reference generator and the tests' fixtures all build the suite from it, so they cannot start different suites.
"""

from __future__ import annotations

import dataclasses
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexgantry_ros.core.interfaces import (
    CLOCK_TOPIC,
    CORRECTION_TABLE_TOPIC,
    DIAGNOSTICS_TOPIC,
    ENCODER_TOPICS,
    GANTRY_JOINTS,
    GROUND_TRUTH_TOPICS,
    JOINT_STATE_TOPICS,
    PHASE_TOPIC,
    PIVOT_DISTANCE_TOPIC,
    PROGRESS_TOPIC,
    RESULT_TOPIC,
    SETPOINT_TOPIC,
    Y_AXES,
    YAW_TOPIC,
)
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import from_values, node_parameters, specs
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.seeds import source_seeds
from flexgantry_ros.core.timeseries import NS_PER_S, seconds_to_ns

#: The experiments: Section 5.1 (the step profile, the pivot distance) and Section 5.2 (the Y sweep measured,
#: corrected and measured again).
EXPERIMENTS = ("pivot", "sweep")

#: The params file of the Section 5.2 sweep in the package's ``config/``, given after the configuration's design file.
SWEEP_FILE = "sweep.yaml"

#: The runner's folder for a run's results and logs (``flexgantry-experiment --output-dir``).
DEFAULT_OUTPUT_DIR = Path("flexgantry_output")

#: Which params files a node reads: the design (what the machine's operator knows: the configuration's file, then
#: the sweep's) or the emulated machine (the design, then the truth and any further machine files).
DESIGN, MACHINE = "design", "machine"


@dataclass(frozen=True)
class Role:
    """One node of the testbench, independent of the run: what it is, what it reads, what it talks on.

    ``publishes`` and ``subscribes`` are the suite's topics of the node itself; a node on sim time also publishes
    its progress and subscribes to the clock (rclpy's time source), which `SuiteNode` adds.
    """

    label: str
    """The runner's name for the node's process (and its log file, ``<label>.log``)."""
    executable: str
    """The executable in ``lib/flexgantry_ros`` (``ros2 run flexgantry_ros <executable>``), also the node's name."""
    namespace: str = ""
    reads: str = ""
    """`DESIGN`, `MACHINE` or "" (no params file)."""
    seed_source: str = ""
    """The noise source of `flexgantry_ros.core.seeds.SOURCES` whose seed the node's ``seed`` parameter gets."""
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    sim_time: bool = True

    @property
    def fqn(self) -> str:
        """The node's fully qualified name."""
        return f"{self.namespace}/{self.executable}"


#: The nodes that compute on the sim clock, in the order the runner starts them (after the clock).
NODES: tuple[Role, ...] = (
    # The generator reads the drives' trips on /diagnostics, and their encoders: ``done`` waits for them.
    Role("trajectory_generator", "trajectory_generator", reads=DESIGN, publishes=(SETPOINT_TOPIC, PHASE_TOPIC),
         subscribes=(CORRECTION_TABLE_TOPIC, DIAGNOSTICS_TOPIC, *ENCODER_TOPICS.values())),
    Role("laser_interferometer", "laser_interferometer", reads=MACHINE, seed_source="laser",
         publishes=(YAW_TOPIC, DIAGNOSTICS_TOPIC), subscribes=tuple(GROUND_TRUTH_TOPICS[a] for a in Y_AXES)),
    Role("calibration", "calibration", reads=DESIGN,
         publishes=(PIVOT_DISTANCE_TOPIC, RESULT_TOPIC, CORRECTION_TABLE_TOPIC),
         subscribes=(*ENCODER_TOPICS.values(), YAW_TOPIC, PHASE_TOPIC)),
    # Each drive reads the setpoints; a Y drive also the other's trip on /diagnostics (it trips with it).
    *(Role(axis, "drive_emulator", namespace=f"/{axis}", reads=MACHINE, seed_source=axis,
           publishes=(JOINT_STATE_TOPICS[axis], GROUND_TRUTH_TOPICS[axis], DIAGNOSTICS_TOPIC),
           subscribes=(SETPOINT_TOPIC, *((DIAGNOSTICS_TOPIC,) if axis != "x3" else ())))
      for axis in GANTRY_JOINTS),
)

#: The clock source: it waits for `PARTICIPANTS` and never runs further ahead of them than its lag.
SIM_CLOCK = Role("sim_clock", "sim_clock", publishes=(CLOCK_TOPIC,), subscribes=(PROGRESS_TOPIC,), sim_time=False)

#: The recorder of ``flexgantry-experiment --record``: it subscribes to every topic that has a publisher (see
#: `Testbench`), reports progress like the nodes and its state on /diagnostics.
RECORDER = Role("recorder", "recorder", publishes=(DIAGNOSTICS_TOPIC,))

#: Whom the sim clock waits for before its first step, and holds back for: the testbench's nodes (the sim_clock's
#: ``participants`` default). A clock that started with the first of them would start the others later in sim time,
#: and the result would depend on the order in which the processes came up.
PARTICIPANTS: tuple[str, ...] = tuple(role.fqn for role in NODES)

#: The runner's own subscriptions (its progress display, the result and the stall watch), which the graph counts.
RUNNER_SUBSCRIBES = (PHASE_TOPIC, RESULT_TOPIC, PROGRESS_TOPIC)


#: The sim clock's step and lag (s) when they are not given, by pace. As fast as the machine allows: long steps, so
#: that each node computes many frames per wake-up (rclpy rebuilds its wait set at every one), and a lag of two
#: steps, so that the nodes of the pipeline (generator, drives, laser, calibration) work at the same time; the lag
#: stays well below the 60 s a stamp may lead a receiver's clock (`MAX_STAMP_LEAD_NS`). The same results to the
#: last digit at any pacing (doc/speed.md "Speed"). At a real-time rate: short steps, a smooth clock.
FAST_PACING = (20.0, 40.0)
PACED_PACING = (0.5, 2.0)

#: The sim clock's stop past the experiment's end (`Testbench.end_time`): this many of the longest sample period,
#: and at least this many seconds.
END_MARGIN_PERIODS = 10
END_MARGIN_S = 1.0


@dataclass(frozen=True)
class ClockOptions:
    """How the sim clock paces a run (its parameters ``rate``, ``clock_step``, ``lag``; the runner's defaults).

    Build it with `paced` to get the defaults of the rate (`FAST_PACING`, `PACED_PACING`): the fields' own defaults
    are those of rate 0 only.
    """

    rate: float = 0.0
    """Real-time factor; 0: as fast as the slowest node allows."""
    clock_step: float = FAST_PACING[0]
    """s, the clock's step."""
    lag: float = FAST_PACING[1]
    """s, how far the clock may run ahead of the slowest participant."""
    autostart: bool = False
    """Start once every participant has reported; False: on ``~/start`` (the runner calls it once the graph is up)."""
    end_time: float = 0.0
    """s, where the clock stops (0: never); the runner gives `Testbench.end_time`, the launch file never."""

    @classmethod
    def paced(cls, rate: float, clock_step: float | None = None, lag: float | None = None,
              autostart: bool = False) -> ClockOptions:
        """The options at ``rate``, the step and the lag not given (None) being that rate's defaults; a lag given
        alone shorter than the default step takes a step of the lag (the clock may always run one step ahead), a
        step given alone longer than the default lag a lag of the step."""
        default_step, default_lag = FAST_PACING if rate == 0 else PACED_PACING
        if clock_step is None:
            clock_step = default_step if lag is None else min(default_step, lag)
        if lag is None:
            lag = max(default_lag, clock_step)
        return cls(rate, clock_step, lag, autostart)

    def until(self, end_time: float) -> ClockOptions:
        """These options with the clock stopping at ``end_time`` s."""
        return dataclasses.replace(self, end_time=end_time)


@dataclass(frozen=True)
class Recording:
    """Where the recorder writes the run's bag (``output_dir/name``) and in which storage."""

    path: Path
    storage: str = "mcap"


@dataclass(frozen=True)
class SuiteNode:
    """One node of one run: its role, the params files it reads (in order) and the parameters set on top."""

    role: Role
    params_files: tuple[Path, ...] = ()
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Parameter values by ROS name (bool, int, float, str or list of str), applied after the params files."""
    subscribes: tuple[str, ...] = ()
    """Topics it subscribes to, one entry per subscription (rclpy's time source on /clock included)."""
    publishes: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return self.role.label

    @property
    def executable(self) -> str:
        return self.role.executable

    @property
    def name(self) -> str:
        """The node's name (the executable's: one name for module, executable and node)."""
        return self.role.executable

    @property
    def namespace(self) -> str:
        return self.role.namespace

    @property
    def fqn(self) -> str:
        return self.role.fqn


@dataclass(frozen=True)
class Testbench:
    """One run's suite (see the module docstring): build it with `testbench`."""

    experiment: str
    configuration: str
    nodes: tuple[SuiteNode, ...]

    def node(self, label: str) -> SuiteNode:
        """The node of ``label`` (KeyError if the run has none)."""
        for node in self.nodes:
            if node.label == label:
                return node
        raise KeyError(f"the testbench has no node {label!r}: {[n.label for n in self.nodes]}")

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(node.label for node in self.nodes)

    @property
    def fqns(self) -> tuple[str, ...]:
        return tuple(node.fqn for node in self.nodes)

    def topics(self) -> tuple[str, ...]:
        """The topics the suite publishes on, sorted: a node outside it that publishes there is a second testbench."""
        return tuple(sorted({t for node in self.nodes for t in node.publishes}))

    def end_time(self) -> float:
        """Where the sim clock may stop, s: the whole clock step at or after the experiment's end (the trajectory
        generator's plan, both passes of a sweep) plus `END_MARGIN_PERIODS` of the longest sample period any node
        is given (at least `END_MARGIN_S`): what the drives, the laser and the calibration need past the end to
        bracket the last samples. A clock that runs on computes samples nobody uses: with a lag of 40 s, a tenth of
        Section 5.1's work. Too short a margin would stall the run (never change its result): every node waits for
        its inputs.
        """
        generator = self.node("trajectory_generator")
        sections = load_params_files(generator.params_files)
        values = {**node_parameters(sections, generator.fqn), **generator.overrides}
        values = {k: v for k, v in values.items() if k in {spec.name for spec in specs(TrajectoryGeneratorParams)}}
        plan = TrajectoryGenerator(from_values(TrajectoryGeneratorParams, values, generator.fqn), 0)
        periods = [float(v) for node in self.nodes
                   for k, v in {**node_parameters(load_params_files(node.params_files), node.fqn),
                                **node.overrides}.items()
                   if (k.endswith("_period") or k == "grid") and isinstance(v, int | float)]
        margin_ns = seconds_to_ns(max(END_MARGIN_S, END_MARGIN_PERIODS * max(periods, default=0.0)))
        step_ns = seconds_to_ns(float(self.node("sim_clock").overrides["clock_step"]))
        # In ns: the clock's steps are whole multiples of step_ns, and an end a rounding below one would stop it
        # a step short.
        return -(-(plan.end_ns + margin_ns) // step_ns) * step_ns / NS_PER_S

    def graph(self, subscribes: Sequence[str] = (), without: Sequence[str] = ()) -> dict[str, tuple[int, int]]:
        """Publishers and subscribers of every topic once the suite is up, by topic.

        Parameters
        ----------
        subscribes : sequence of str
            Further subscriptions counted, such as the runner's own (`RUNNER_SUBSCRIBES`).
        without : sequence of str
            Labels of nodes left out (a test that starts the clock only once the others are matched).
        """
        nodes = [n for n in self.nodes if n.label not in without]
        pubs = Counter(t for n in nodes for t in n.publishes)
        subs = Counter([*(t for n in nodes for t in n.subscribes), *subscribes])
        return {topic: (pubs[topic], subs[topic]) for topic in sorted(set(pubs) | set(subs))}


def configuration_files(config_dir: str | os.PathLike[str], configuration: str) -> tuple[Path, Path]:
    """The design and truth params files of a paper configuration in ``config_dir`` (the installed ``config/``)."""
    folder = Path(config_dir)
    return folder / f"{configuration}.yaml", folder / f"{configuration}_truth.yaml"


def testbench(design: Path, truth: Path | None, configuration: str, seed: int = 0, *,
              sweep_file: Path | None = None, p1: float = 0.0, correction_mode: str = "bidirectional",
              pivot_result_file: str = "", allow_partial_pivot_result: bool = False,
              machine_files: Sequence[Path] = (),
              output_dir: Path = DEFAULT_OUTPUT_DIR, clock: ClockOptions | None = None,
              record: Recording | None = None) -> Testbench:
    """The suite of one run of an experiment.

    Parameters
    ----------
    design, truth : Path
        The configuration's design params file (what the calibration reads) and the emulated machine's truth
        (read by the emulators only; None: the design file's values and the nodes' defaults).
    configuration : str
        The label of the result files (the calibration's ``configuration``).
    seed : int
        The run seed; every noise source gets its own seed from it (`flexgantry_ros.core.seeds.source_seeds`).
    sweep_file : Path, optional
        Section 5.2: the sweep's params file, read after the design file by every node; the run is the sweep.
    p1 : float
        Section 5.2: the slope dphi/dx_rel (rad/m) the calibration converts the yaw with (0: from
        ``pivot_result_file``).
    pivot_result_file : str
        Section 5.2: the Section 5.1 result file the calibration takes p1 from ("" for none).
    allow_partial_pivot_result : bool
        Section 5.2: the calibration may take p1 from a partial Section 5.1 result (its result is then partial).
    correction_mode : str
        Section 5.2: the calibration's ``correction_mode``, ``bidirectional`` (the paper's table) or
        ``directional`` (a table per approach direction).
    machine_files : sequence of Path
        Further params files of the emulated machine (``config/monolithic.yaml``), read by the drives and the
        laser after the truth file.
    output_dir : Path
        The run's folder; the calibration writes its results into ``output_dir/results``.
    clock : ClockOptions, optional
        The sim clock's pacing (default: `ClockOptions`, the runner's).
    record : Recording, optional
        Record every topic to a bag (the recorder joins the suite and the clock waits for it too).
    """
    design_files = (design, *((sweep_file,) if sweep_file else ()))
    files = {DESIGN: design_files, MACHINE: (*design_files, *((truth,) if truth else ()), *machine_files),
             "": ()}
    seeds = source_seeds(seed)
    own: dict[str, dict[str, Any]] = {
        "calibration": {"output_dir": str(output_dir / "results"), "configuration": configuration,
                        **({"p1": p1, "correction_mode": correction_mode} if sweep_file else {}),
                        **({"pivot_result_file": pivot_result_file} if sweep_file and pivot_result_file else {}),
                        **({"allow_partial_pivot_result": True} if sweep_file and allow_partial_pivot_result
                           else {})},
    }
    if record is not None:
        own["recorder"] = {"output_dir": str(record.path.parent), "name": record.path.name,
                           "storage": record.storage}
    roles = [*NODES, *((RECORDER,) if record is not None else ())]
    nodes = []
    for role in roles:
        overrides: dict[str, Any] = {"use_sim_time": True, **own.get(role.label, {})}
        if role.seed_source:
            overrides["seed"] = seeds[role.seed_source]
        nodes.append(SuiteNode(role, files[role.reads], overrides, (*role.subscribes, CLOCK_TOPIC),
                               (*role.publishes, PROGRESS_TOPIC)))
    if record is not None:
        # The recorder subscribes to every topic that has a publisher (/clock then a second time: its time source
        # and its recording).
        published = sorted({t for n in nodes for t in n.publishes} | set(SIM_CLOCK.publishes))
        recorder = nodes.pop()
        nodes.append(SuiteNode(RECORDER, (), recorder.overrides, (*published, CLOCK_TOPIC), recorder.publishes))
    participants = [n.fqn for n in nodes]
    clock = clock or ClockOptions()
    sim_clock = SuiteNode(SIM_CLOCK, (), {"rate": clock.rate, "clock_step": clock.clock_step, "lag": clock.lag,
                                          "participants": participants, "autostart": clock.autostart,
                                          **({"end_time": clock.end_time} if clock.end_time else {})},
                          SIM_CLOCK.subscribes, SIM_CLOCK.publishes)
    return Testbench("sweep" if sweep_file else "pivot", configuration, (sim_clock, *nodes))
