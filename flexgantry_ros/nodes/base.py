"""What every node of the suite shares: typed parameters, stamped inputs, progress reports, the Jazzy main().

Time model (doc/design.md "Time"): each node emits outputs on an absolute grid of its clock (multiples of its period)
and computes the output at a stamp only from input samples whose stamps bracket it. While an input's publisher
is alive and its data has not reached the needed stamp yet, the node waits; so results depend on the seed and
the parameters only, not on message latency or machine load. Under sim time every node reports how far it has
computed on ``/sim_progress``, and the ``sim_clock`` never runs further ahead of the slowest node than its
``lag`` parameter, so no stream overruns its history.
"""

from __future__ import annotations

import collections
import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NoReturn, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy._rclpy_pybind11 import InvalidHandle, RCLError
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import GANTRY_JOINTS, PROGRESS_TOPIC
from flexgantry_ros.core.io.params_files import params_file_problem
from flexgantry_ros.core.parameters import ParamSpec, from_values, specs
from flexgantry_ros.core.timeseries import (
    ADDED,
    CONFLICT,
    DUPLICATE,
    InvalidStamp,
    StampedSeries,
    set_stamp,
    stamp_lead_problem,
    stamp_to_ns,
)
from flexgantry_ros.core.validation import joint_state_problem
from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import ParentWatch, confine_dds, loopback_profile

#: Seconds between repeated warnings about the same kind of bad input.
WARN_THROTTLE_S = 5.0

#: Most messages a subscription takes per executor wake-up: a flood cannot keep the executor from returning to
#: run_node's loop, which checks for a stop request (10,000 dropped messages take about 10 ms).
MAX_BATCH = 1000

#: Distinct reasons counted per topic between two drop reports; further ones are counted as "other reasons".
MAX_DROP_REASONS = 100

#: At a node's stop, how long (wall time, all publishers together) its readers get to acknowledge its messages.
#: A reader acknowledges when the writer's heartbeat asks it to, and Fast DDS's writers send one every 3 s when
#: no data goes out (measured: up to 2.8 s to the recorder), so 3 s covers one heartbeat.
SHUTDOWN_ACK_S = 3.0


T = TypeVar("T")


class StartupError(RuntimeError):
    """A node cannot start (bad parameter): the message names the parameter and what is allowed."""


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    text = spec.description + (f" [{spec.unit}]" if spec.unit else "")
    d = ParameterDescriptor(description=text, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None and spec.high is not None:
        if isinstance(spec.default, bool):
            pass
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)]
        elif isinstance(spec.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high),
                                                         step=0.0)]
    return d


_TYPE_HINT = {
    ParameterType.PARAMETER_DOUBLE: "a floating-point number (write 4.0, not 4)",
    ParameterType.PARAMETER_INTEGER: "an integer",
    ParameterType.PARAMETER_STRING: "a string",
    ParameterType.PARAMETER_BOOL: "true or false",
    ParameterType.PARAMETER_STRING_ARRAY: "a list of strings",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "a list of floating-point numbers",
}


def take_queued(subscription: Any, limit: int) -> list[Any]:
    """The messages ``subscription`` has received and not handed out yet, oldest first, at most ``limit``, without
    waiting (serialized bytes for a ``raw`` subscription).

    rclpy 7.1.6 has no public call for this; it is what its executor does for one message: enter the subscription's
    ``handle`` (which keeps it from being destroyed meanwhile) and call ``handle.take_message(msg_type, raw)``, which
    returns ``(message, message_info)``, or None when nothing is queued. These internals are used here only;
    test/nodes/test_take_queued.py fails, naming what changed, if an rclpy release changes them.
    """
    taken: list[Any] = []
    handle, msg_type, raw = subscription.handle, subscription.msg_type, subscription.raw
    with handle:
        for _ in range(limit):
            message = handle.take_message(msg_type, raw)
            if message is None:
                break
            taken.append(message[0])
    return taken


class GantryNode(Node):
    """Base of the suite's nodes (see module docstring). ``**kwargs`` go to rclpy's Node."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._dropped: collections.Counter[str] = collections.Counter()
        self._drops_pending: dict[str, collections.Counter[str]] = {}
        self._drops_reported: dict[str, float] = {}
        self._drop_timer: Any = None
        self._published: collections.Counter[str] = collections.Counter()
        self._received: collections.Counter[str] = collections.Counter()
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._progress_pub = self.create_publisher(Header, PROGRESS_TOPIC, qos.PROGRESS) if self._sim_time else None
        self._progress_ns = -1
        self._taken_ns: int | None = None
        self._pending_progress_ns = -1
        self._jump_handles: list[Any] = []
        self._required: list[Any] = []
        self._readiness_timer: Any = None
        self.error: str | None = None
        """Why the node could not do its work, once it knows (a recording that stopped, a bag that broke off):
        `run_node` then ends it with that one line and exit code 1."""

    # -- parameters ---------------------------------------------------------------------------------------
    def refuse(self, message: str) -> NoReturn:
        """Give up starting: release the node (a caller never gets it to destroy) and raise StartupError."""
        Node.destroy_node(self)  # not our override: a node that never ran has no message counts to report
        raise StartupError(message)

    def declare(self, specs: Sequence[ParamSpec]) -> dict[str, Any]:
        """Declare parameters with descriptors and ranges; return their values by name.

        Raises
        ------
        StartupError
            A value is of the wrong type or outside its range; the message names the parameter.
        """
        values: dict[str, Any] = {}
        for spec in specs:
            descriptor = _descriptor(spec)
            try:
                value = self.declare_parameter(spec.name, spec.default, descriptor).value
            except InvalidParameterTypeException as exc:
                expected = _TYPE_HINT.get(descriptor.type, type(spec.default).__name__)
                self.refuse(f"parameter '{spec.name}' must be {expected}: {exc}")
            except (InvalidParameterValueException, ParameterException) as exc:
                self.refuse(f"parameter '{spec.name}' is outside its allowed range {spec.allowed()}: {exc}")
            if spec.choices and value not in spec.choices:
                self.refuse(f"parameter '{spec.name}' = {value!r} is not allowed: expected {spec.allowed()}")
            values[spec.name] = value
        return values

    def declare_params(self, cls: type[T]) -> T:
        """Declare the parameters of a core parameter dataclass (`flexgantry_ros.core.parameters`) with their
        descriptors and ranges; return the dataclass built from the values the node got.

        Raises
        ------
        StartupError
            A value is of the wrong type, outside its range or not among its choices, or the dataclass refuses
            the combination; the message names the parameter.
        """
        values = self.declare(specs(cls))
        try:
            return from_values(cls, values, self.get_fully_qualified_name())
        except ConfigurationError as exc:
            self.refuse(str(exc))

    def build(self, factory: Callable[..., Any], **fields: Any) -> Any:
        """Build a core parameter object, turning its ConfigurationError into a StartupError."""
        try:
            return factory(**fields)
        except ConfigurationError as exc:
            self.refuse(str(exc))

    def subscribe(self, msg_type: Any, topic: str, on_message: Callable[[Any], None], qos_profile: Any,
                  after_batch: Callable[[], None] | None = None, required: bool = True) -> Any:
        """A subscription that, once woken, takes every message already queued, then calls ``after_batch``.

        rclpy's executor rebuilds its wait set and waits once per message; the suite's messages come in bursts
        (one clock step's worth), and taking the rest of a burst directly from the subscription costs about 70
        instead of 170 µs of CPU per message (measured with rclpy 7.1.6, bursts of 10 JointStates). Messages are
        still handed to ``on_message`` one by one in arrival order; ``after_batch`` (e.g. a catch-up that waited
        for the data) runs once per burst instead of once per message. A burst is at most ``MAX_BATCH`` messages,
        so that under a flood the executor still returns to `run_node`'s loop, which honours a stop request.
        """
        subscription: Any = None

        def drain(first: Any) -> None:
            self._taken_ns = self.now_ns()
            try:
                on_message(first)
                # At most MAX_BATCH per wake-up: the rest wake the executor again, after run_node has seen a stop.
                for message in take_queued(subscription, MAX_BATCH - 1):
                    on_message(message)
            finally:
                self._taken_ns = None
            if after_batch is not None:
                after_batch()

        subscription = self.create_subscription(msg_type, topic, drain, qos_profile)
        if required:
            self.require(subscription)
        return subscription

    # -- time -----------------------------------------------------------------------------------------------
    def now_ns(self) -> int:
        """The node's clock (sim or wall time), integer ns."""
        return self.get_clock().now().nanoseconds

    def received_ns(self) -> int:
        """The node's clock when the burst of the message being handled was taken (`subscribe`), ns; outside a
        burst, the clock now. What a stamp may lead by at most ``MAX_STAMP_LEAD_NS``.

        Read once per burst, not per message (about 5 µs each with rclpy 7.1.6): under sim time the clock cannot
        move while a burst is handed out (its /clock callback runs in the same executor); on wall time it is the
        burst's start, earlier by the burst's duration (milliseconds)."""
        return self.now_ns() if self._taken_ns is None else self._taken_ns

    def every(self, period: float, callback: Callable[[], None]) -> None:
        """Call ``callback`` as the node clock advances: every ``period`` s of wall time, or on every /clock step.

        Under sim time a timer is not enough: rclpy fires a timer once per period crossed, but a node must also
        report its progress when the clock moves while no data arrives, or the sim_clock would wait for it
        forever. A clock jump callback runs on every /clock update; the catch-up it calls is idempotent.
        """
        if self._sim_time:
            threshold = JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=False)
            self._jump_handles.append(
                self.get_clock().create_jump_callback(threshold, post_callback=lambda _jump: callback()))
        else:
            self.create_timer(period, callback)

    def require(self, subscription: Any) -> None:
        """Count a subscription among the inputs that must be connected before this node reports progress.

        Under sim time the first progress report is what lets the sim_clock start. Discovery completes at
        different moments in different processes, so a node whose readers were not matched yet would miss the
        first samples of a stream; it therefore reports only once every required input has a publisher.
        """
        self._required.append(subscription)
        if self._sim_time and self._readiness_timer is None:
            wall = Clock(clock_type=ClockType.STEADY_TIME)
            self._readiness_timer = self.create_timer(0.05, self._check_ready, clock=wall)

    @property
    def inputs_connected(self) -> bool:
        """True when every required input has at least one matched publisher."""
        return all(sub.get_publisher_count() > 0 for sub in self._required)

    def _check_ready(self) -> None:
        if not self.inputs_connected:
            waiting = [sub.topic_name for sub in self._required if sub.get_publisher_count() == 0]
            self.get_logger().info(f"sim time: waiting for publishers on {waiting} before reporting progress to the "
                                   "sim_clock", throttle_duration_sec=10.0)
            return
        if self._readiness_timer is not None:
            self._readiness_timer.cancel()
            self.destroy_timer(self._readiness_timer)
            self._readiness_timer = None
            self.report_progress(self._pending_progress_ns)

    def report_progress(self, stamp_ns: int) -> None:
        """Tell the sim_clock that this node's outputs are complete up to ``stamp_ns`` (sim time only)."""
        self._pending_progress_ns = max(self._pending_progress_ns, stamp_ns)
        if self._progress_pub is None or self._readiness_timer is not None:
            return
        stamp_ns = self._pending_progress_ns
        if stamp_ns <= self._progress_ns:
            return
        self._progress_ns = stamp_ns
        msg = Header(frame_id=self.get_fully_qualified_name())
        set_stamp(msg.stamp, stamp_ns)
        self._progress_pub.publish(msg)

    # -- bookkeeping ------------------------------------------------------------------------------------------
    def drop(self, topic: str, reason: str) -> None:
        """Count a dropped input message; warn at once for the first of a topic, then aggregated.

        Within ``WARN_THROTTLE_S`` (wall time) of a topic's last warning, a drop is only counted by its reason (a
        dict update: about a microsecond, where a throttled rclpy warning costs about 190 µs); the counts by reason
        are then reported in one line per topic, by the next drop or a steady timer, so no reason is lost.
        """
        self._dropped[topic] += 1
        now = time.monotonic()
        last = self._drops_reported.get(topic)
        if last is not None and now - last < WARN_THROTTLE_S:
            pending = self._drops_pending.setdefault(topic, collections.Counter())
            pending[reason if reason in pending or len(pending) < MAX_DROP_REASONS else "other reasons"] += 1
            if self._drop_timer is None:
                self._drop_timer = self.create_timer(WARN_THROTTLE_S, self.report_drops,
                                                     clock=Clock(clock_type=ClockType.STEADY_TIME))
            return
        self.report_drops(topic)
        self._drops_reported[topic] = now
        self.get_logger().warning(f"dropped message on {topic} ({self._dropped[topic]} so far): {reason}")

    def report_drops(self, only: str | None = None, force: bool = False) -> None:
        """Log the drops counted since each topic's last warning (of ``only``, or of every topic due or, with
        ``force``, every topic)."""
        now = time.monotonic()
        for topic in [only] if only is not None else list(self._drops_pending):
            pending = self._drops_pending.get(topic)
            due = force or only is not None or now - self._drops_reported.get(topic, 0.0) >= WARN_THROTTLE_S
            if not pending or not due:
                continue
            del self._drops_pending[topic]
            self._drops_reported[topic] = now
            reasons = "; ".join(f"{n} x {reason}" for reason, n in pending.most_common())
            self.get_logger().warning(f"dropped {sum(pending.values())} more messages on {topic} "
                                      f"({self._dropped[topic]} so far): {reasons}")

    @property
    def received(self) -> dict[str, int]:
        """Input messages taken, by topic."""
        return dict(self._received)

    @property
    def dropped(self) -> dict[str, int]:
        """Dropped input messages by topic."""
        return dict(self._dropped)

    def count_published(self, topic: str, n: int = 1) -> None:
        self._published[topic] += n

    def count_received(self, topic: str, n: int = 1) -> None:
        self._received[topic] += n

    def message_counts(self) -> str:
        """One line with the messages this node published and received, by topic (read by the benchmark)."""
        return (f"message counts: published {dict(self._published)} received {dict(self._received)} "
                f"dropped {dict(self._dropped)}")

    def finish(self) -> None:
        """Before the node stops: wait until every matched reader has acknowledged every reliable message.

        A node is stopped as soon as the run's result is in; its last messages (the result itself, the last
        samples) may still be on their way to a reader such as a recorder, and a writer that is gone cannot
        resend a lost fragment. Waits at most ``SHUTDOWN_ACK_S`` in all and names the topics not acknowledged.
        """
        deadline = time.monotonic() + SHUTDOWN_ACK_S
        pending = []
        for publisher in self.publishers:
            # Progress only matters to a sim_clock that is still running.
            if publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE or publisher is self._progress_pub:
                continue
            left = max(deadline - time.monotonic(), 0.0)
            if not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                pending.append(publisher.topic_name)
        if pending:
            self.get_logger().warning(f"stopping with messages on {pending} not acknowledged by every reader "
                                      f"within {SHUTDOWN_ACK_S} s")

    def destroy_node(self) -> None:
        self.report_drops(force=True)
        self.get_logger().info(self.message_counts())
        super().destroy_node()


class JointStateInput:
    """A JointState subscription read by stamp: one StampedSeries (position, velocity, effort) per joint.

    Parameters
    ----------
    node : GantryNode
    topic : str
    joints : sequence of str
        Joints to keep. Samples naming joints outside ``GANTRY_JOINTS`` are dropped; joints that are known but
        not wanted are ignored.
    on_sample : callable, optional
        Called after each burst of messages (a node uses it to continue a computation that waited for data).
    """

    def __init__(self, node: GantryNode, topic: str, joints: Sequence[str],
                 on_sample: Callable[[], None] | None = None) -> None:
        self.node = node
        self.topic = topic
        self.series = {j: StampedSeries(3) for j in joints}
        self.subscription = node.subscribe(JointState, topic, self._callback, qos.SENSOR_STREAM, on_sample)

    def discard_before(self, stamp_ns: int) -> None:
        """Forget samples no longer needed for interpolation at or after ``stamp_ns``."""
        for s in self.series.values():
            s.discard_before(stamp_ns)

    @property
    def alive(self) -> bool:
        """True while a publisher is matched, so waiting for its data is worthwhile."""
        return self.subscription.get_publisher_count() > 0

    @property
    def horizon_ns(self) -> int | None:
        """Stamp up to which every wanted joint has data, ns (None until all have some)."""
        horizons = [s.horizon_ns for s in self.series.values()]
        return None if any(h is None for h in horizons) else min(h for h in horizons if h is not None)

    def _callback(self, msg: JointState) -> None:
        self.node.count_received(self.topic)
        problem = joint_state_problem(msg.name, msg.position, msg.velocity, msg.effort, GANTRY_JOINTS)
        if problem is not None:
            self.node.drop(self.topic, problem)
            return
        try:
            stamp = stamp_to_ns(msg.header.stamp)
        except InvalidStamp as exc:
            self.node.drop(self.topic, str(exc))
            return
        problem = stamp_lead_problem(stamp, self.node.received_ns())
        if problem is not None:
            # Never the reference later samples are compared with: one such message would block the stream.
            self.node.drop(self.topic, problem)
            return
        for i, name in enumerate(msg.name):
            series = self.series.get(name)
            if series is None:
                continue
            velocity = msg.velocity[i] if msg.velocity else 0.0
            effort = msg.effort[i] if msg.effort else 0.0
            outcome = series.append(stamp, (msg.position[i], velocity, effort))
            if outcome == ADDED or outcome == DUPLICATE:
                # A duplicate: a writer handing its history again to a reader it matched anew. Nothing changes.
                continue
            self.node.drop(self.topic, f"stamp {stamp} ns of joint {name} " + (
                "was received before with other values: two sources disagree" if outcome == CONFLICT
                else f"is older than the newest ({series.horizon_ns} ns)"))
            return

    @property
    def delivered(self) -> bool:
        """True once any wanted joint has had a sample: from then on its data are waited for, never held."""
        return any(s.horizon_ns is not None for s in self.series.values())


def default_ros_environment() -> None:
    """Keep DDS on this machine's loopback unless the user chose otherwise (Fast DDS multicasts out of the NIC by
    default); read when rclpy.init creates the participant (processes.confine_dds)."""
    confine_dds(os.environ, loopback_profile(os.environ))


def _node_arguments(argv: Sequence[str]) -> list[str]:
    """The arguments of ``argv`` (program name first) that are the node's own, not within ``--ros-args``."""
    own, ros = [], False
    for a in argv[1:]:
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif not ros:
            own.append(a)
    return own


def params_file_arguments(argv: Sequence[str]) -> list[str]:
    """The files of the ``--params-file`` arguments of ``argv``, in order (a trailing ``--params-file`` without one
    gives an empty name)."""
    files, ros = [], False
    for i, a in enumerate(argv):
        if a in ("--ros-args", "--"):
            ros = a == "--ros-args"
        elif ros and a == "--params-file":
            files.append(argv[i + 1] if i + 1 < len(argv) and argv[i + 1] not in ("--", "--ros-args") else "")
    return files


def params_files_problem(argv: Sequence[str]) -> str | None:
    """Why a ``--params-file`` argument of ``argv`` cannot be read (one line), or None when all can.

    rcl refuses a missing, unreadable or malformed params file with an RCLError whose text is a C stack; this
    checks each file before ``rclpy.init`` (exists, a readable file, UTF-8, YAML of the ``node: ros__parameters:
    {...}`` layout, `flexgantry_ros.core.io.params_files.params_file_problem`), so a node can say what is wrong.
    """
    for name in params_file_arguments(argv):
        if not name:
            return "--params-file needs a file name"
        problem = params_file_problem(name)
        if problem is not None:
            return f"--params-file {name}: {problem}"
    return None


def usage(factory: Callable[..., Any], program: str = "") -> str:
    """``<node> --help``: how to start the node and its parameters (from the ``PARAMETERS`` of its module)."""
    module = sys.modules.get(getattr(factory, "__module__", ""), None)
    name = os.path.basename(program) or (module.__name__.rsplit(".", 1)[-1] if module else "node")
    specs: Sequence[ParamSpec] = getattr(module, "PARAMETERS", ())
    summary = ((module.__doc__ or "") if module else "").strip().split("\n\n")[0]
    lines = [f"usage: {name} [--help] [--ros-args [-r __ns:=/NAMESPACE] [--params-file FILE]... "
             "[-p NAME:=VALUE]...]", "", " ".join(summary.split()), "", "parameters (name = default [allowed]: what):"]
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default  # as ROS and YAML write it
        lines.append(f"  {spec.name} = {default!r} [{spec.allowed()}]: {spec.description}")
    return "\n".join(lines)


def run_node(factory: Callable[..., GantryNode], args: Sequence[str] | None = None,
             files_problem: Callable[[list[str]], str | None] | None = None) -> int:
    """The Jazzy main(): init, build the node, spin a SingleThreadedExecutor, finish and shut down cleanly.

    SIGINT and SIGTERM only ask the spin loop to stop (within 0.1 s, between callbacks): rclpy's own handlers would
    shut the context down at once, and the node could no longer hand over what it has published. With the context
    still up, the node then finishes (:meth:`GantryNode.finish`: its readers acknowledge its last messages, at most
    ``SHUTDOWN_ACK_S``), and is destroyed. Started by the runner, the node also gets SIGTERM when the runner ends,
    even by SIGKILL (processes.ParentWatch). Returns the exit code: 0 after a normal stop (a signal, or the
    node shutting its context down itself), 1 (with one ``error:`` line) when the node ended with an ``error``
    (a recording that stopped early, a bag that broke off), 2 when it refused to start or its arguments were bad.
    ``files_problem`` is the node's own check of its readable ``--params-file`` files (their names, in order).
    """
    default_ros_environment()
    argv = list(args) if args is not None else list(sys.argv)
    if any(a in ("-h", "--help") for a in _node_arguments(argv)):
        print(usage(factory, argv[0] if argv else ""))
        return 0
    problem = params_files_problem(argv)
    if problem is None and files_problem is not None:
        problem = files_problem(params_file_arguments(argv))
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    parent = ParentWatch(lambda: stop.append(signal.SIGTERM))
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:
        # rclpy stays the authority on its arguments: whatever the checks above let through and rcl refuses.
        print(f"error: invalid ROS arguments {argv[1:]}: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    node = None
    executor = None
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except StartupError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ExternalShutdownException:
        pass
    finally:
        parent.note()
        if node is not None and rclpy.ok():
            node.finish()
        if executor is not None:
            # Before the context goes: an executor collected after rclpy's shutdown destroys its SIGINT guard
            # condition in __del__ and prints rclpy's InvalidHandle traceback (seen once in CI on SIGINT).
            with contextlib.suppress(InvalidHandle, RCLError):
                executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        parent.tidy()
    if node is not None and node.error is not None:
        print(f"error: {node.error}", file=sys.stderr)
        return 1
    return 0
