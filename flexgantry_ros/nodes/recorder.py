"""recorder: writes the suite's topics to a rosbag2 bag, as ``ros2 bag record`` does on the real machine.

Every ``discovery_period`` s (wall time) it looks at the ROS graph and subscribes to each new topic to record
(every topic but ``exclude``, or those of ``topics``), with the type and the QoS its publishers offer
(``get_publishers_info_by_topic``): reliable if every publisher is, transient local if every publisher is, keep
last ``max_queue_depth`` (the graph does not tell another process's history depth). Subscriptions are raw: every
``take_period`` the serialized CDR bytes that arrived go to disk as they are (`flexgantry_ros.core.io.bags.BagWriter`,
MCAP with metadata version 9 by default, sqlite3 on request), stamped with the node clock (sim time under
``use_sim_time``) when taken, with each topic's message definition and offered QoS. Each recording is a new
directory ``output_dir/name`` (``_2``, ``_3`` … appended when the name is taken); an existing bag is never
written over.

The recorder is one node, ``recorder`` (in the namespace it is started in), with the parameter services of every
node (``ros2 param list /recorder`` answers). Its recording subscriptions are in a callback group that no executor
waits on (`TakenByTimer`): the ``take_period`` timer takes what each has received in one batch
(`flexgantry_ros.nodes.base.take_queued`), where an executor would wake up once per message.

Stopping: SIGINT or SIGTERM writes the messages DDS has already received and closes the bag completely (summary,
``metadata.yaml``). A SIGKILL leaves every chunk flushed so far readable (``read_messages(..., salvage=True)``):
it loses the chunk in progress, at most ``chunk_size`` bytes of messages (1 MiB by default: about 8,700 of the
suite's messages, 90 s of machine time with every topic recorded), and what had arrived since the last take.
Memory is bounded by the chunk size and the subscriptions' histories.

Under sim time the node reports on ``/sim_progress`` how far it has taken everything that arrived, so a
sim_clock that waits for it never runs further ahead of the recording than its ``lag``.

A failing disk (full, an I/O error) stops the recording, not the experiment: the recorder logs one error naming
the bag and the reason, closes the bag at its last complete chunk (a complete bag with ``metadata.yaml``, holding
every message up to that chunk; its ``custom_data`` says that and why the recording stopped), unsubscribes, keeps
reporting progress so that the sim_clock does not wait for it, reports the error on ``/diagnostics``
(diagnostic_msgs/DiagnosticArray, level ERROR, the bag's path and message count as values) and exits with code 1
when it is stopped. The run it recorded goes on: its result does not depend on the recording, and a recorder
that aborted the run would turn a full disk into a lost experiment.
"""

from __future__ import annotations

import importlib
import os
import re
from typing import Any, Literal

from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from flexgantry_ros.core.io.bag_params import RecorderParams
from flexgantry_ros.core.io.bags import (
    JAZZY,
    BagError,
    BagWriteError,
    BagWriter,
    new_bag_path,
    offered_qos,
)
from flexgantry_ros.core.parameters import specs
from flexgantry_ros.nodes.base import GantryNode, run_node, take_queued
from flexgantry_ros.nodes.diagnostics import ERROR, OK, DiagnosticsReporter
from flexgantry_ros.processes import ament_environment

PARAMETERS = specs(RecorderParams)

_HISTORY: dict[Any, Literal["keep_last", "keep_all", "unknown"]] = {
    HistoryPolicy.KEEP_LAST: "keep_last", HistoryPolicy.KEEP_ALL: "keep_all"}


def _never(message: bytes) -> None:
    raise AssertionError("the recorder's subscriptions are read by its timer, never by an executor")


class TakenByTimer(CallbackGroup):
    """A callback group whose entities no executor waits on or runs: their owner reads them itself.

    rclpy's executors put into their wait set only the entities whose group ``can_execute`` them, so a subscription
    of this group wakes nobody; its messages wait in its history until the node takes them (`take_queued`).
    """

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


class UnknownMessageType(ValueError):
    """A message type is not an installed ROS interface (the ament index does not list it): nothing was imported."""


#: ROS 2 names (REP 144): a package is lower case, a message type name CamelCase.
_PACKAGE_NAME = re.compile(r"[a-z][a-z0-9_]*")
_MESSAGE_NAME = re.compile(r"[A-Z][A-Za-z0-9]*")


def installed_interfaces(package: str) -> set[str]:
    """The interfaces the ament index lists for ``package`` (its ``rosidl_interfaces`` resource), e.g.
    ``{"msg/JointState.msg", "msg/JointState.idl", …}``; empty when it lists none.

    Looked up as ``ros2 run`` would: in ``AMENT_PREFIX_PATH``, plus this interpreter's prefix when it is an ament
    prefix (a pip virtual environment, where nothing sets the variable).
    """
    from ament_index_python.resources import get_resource

    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = ament_environment()["AMENT_PREFIX_PATH"]
    try:
        content, _ = get_resource("rosidl_interfaces", package)
    except (LookupError, OSError, ValueError):  # not listed, unreadable, no prefix at all
        return set()
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved
    return {line.strip() for line in content.splitlines() if line.strip()}


def message_class(type_name: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``, imported only if the ament index lists it as an installed ROS
    interface (``pkg``'s ``rosidl_interfaces`` resource names ``msg/Name.msg`` or ``msg/Name.idl``).

    A type name comes from a bag or from the graph, so it is not trusted: importing whatever module it names
    would run that module's code (a bag of type ``this/msg/Zen`` ran ``import this``).

    Raises
    ------
    UnknownMessageType
        The name is not of the form ``pkg/msg/Name``, or the ament index does not list it; nothing was imported.
    ImportError, AttributeError
        The index lists it but its Python module cannot be imported.
    """
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not (_PACKAGE_NAME.fullmatch(parts[0])
                                                    and _MESSAGE_NAME.fullmatch(parts[2])):
        raise UnknownMessageType(f"{type_name!r} is not a ROS message type name (package/msg/Name)")
    package, _, name = parts
    if not {f"msg/{name}.msg", f"msg/{name}.idl"} & installed_interfaces(package):
        raise UnknownMessageType(f"{type_name} is not an installed ROS interface: the ament index lists no "
                                 f"msg/{name} in package {package!r}")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def matching_qos(offered: list[QoSProfile], max_depth: int) -> QoSProfile:
    """A keep-last profile that matches every one of the ``offered`` ones and gets what each delivers.

    Reliable if every profile is, transient local if every profile is (a late joiner then gets the history),
    depth the largest offered, at most ``max_depth``; keep-all and unknown histories (the graph reports another
    process's publishers as unknown, depth 0) count as ``max_depth``, as does an empty ``offered``.
    """
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    depth = max((q.depth if q.history == HistoryPolicy.KEEP_LAST else max_depth for q in offered),
                default=max_depth)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, min(depth, max_depth)),
                      reliability=ReliabilityPolicy.RELIABLE if reliable or not offered
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def describe_qos(profile: QoSProfile) -> str:
    """E.g. ``reliable, transient local, depth 1``."""
    reliable = profile.reliability == ReliabilityPolicy.RELIABLE
    latched = profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return (f"{'reliable' if reliable else 'best effort'}, {'transient local' if latched else 'volatile'}, "
            f"depth {profile.depth}")


class RecorderNode(GantryNode):
    """Bag recorder of the suite (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        p = self.declare_params(RecorderParams)
        self._selection = p
        self._wanted = p.wanted
        self._max_depth = p.max_queue_depth
        self._writer = self._open_bag(p)
        self._open = True
        self.path = self._writer.path
        self._diagnostics = DiagnosticsReporter(self, "recorder")
        self._recorded: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._node_clock = self.get_clock()
        # The recording subscriptions are in a callback group no executor waits on: the timer takes their messages
        # in batches. An executor wake-up per message (and DDS delivers the suite's messages one by one) would
        # cost several times the recording itself.
        self._taken_by_timer = TakenByTimer()
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p.discovery_period, self._discover, clock=wall)
        self.create_timer(p.take_period, self._take, clock=wall)
        self.get_logger().info(f"recording to {self.path} ({p.storage}): "
                               + (", ".join(sorted(self._wanted)) if self._wanted else "every topic"))
        self._publish_status(OK, "recording")
        self._discover()

    def _open_bag(self, p: RecorderParams) -> BagWriter:
        for _ in range(100):
            try:
                path = new_bag_path(p.output_dir, p.name)
            except FileExistsError as exc:
                self.refuse(str(exc))
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = BagWriter(path, storage=p.storage, chunk_size=p.chunk_size,
                                   start_ns=max(self.get_clock().now().nanoseconds, 0))
                writer.open()
            except FileExistsError:
                continue  # taken by a concurrent recorder between the check and the open: next name
            except (OSError, BagError) as exc:
                self.refuse(f"cannot create the bag in parameter 'output_dir' = {p.output_dir!r}: {exc}")
            return writer
        self.refuse(f"found no free bag directory name in {p.output_dir!r}")

    @property
    def recording(self) -> list[str]:
        """Topics subscribed to and recorded so far."""
        return sorted(self._recorded)

    def _discover(self) -> None:
        if self.error is not None:
            self._report()
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._skipped or not self._selection.selects(topic):
                continue
            own = self.get_fully_qualified_name()
            publishers = [p for p in self.get_publishers_info_by_topic(topic)
                          if (p.node_namespace.rstrip("/") + "/" + p.node_name) != own]
            if not publishers:
                continue  # subscribers alone do not tell the offered QoS; wait for a publisher
            self._subscribe(topic, types, publishers)
        self._report()

    def _subscribe(self, topic: str, types: list[str], publishers: list[Any]) -> None:
        if len(types) != 1:
            self._skip(topic, f"it has {len(types)} types {types}; a bag topic has one")
            return
        (type_name,) = types
        if type_name not in JAZZY.fielddefs:
            self._skip(topic, f"its type {type_name} is not a ROS 2 Jazzy message type known to rosbags")
            return
        try:
            msg_class = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self._skip(topic, f"its type {type_name} cannot be imported here ({exc})")
            return
        offered = [p.qos_profile for p in publishers]
        profile = matching_qos(offered, self._max_depth)
        try:
            self._writer.add_topic(topic, type_name, qos_profiles=[
                offered_qos(depth=q.depth, reliable=q.reliability == ReliabilityPolicy.RELIABLE,
                            transient_local=q.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                            history=_HISTORY.get(q.history, "unknown")) for q in offered])
        except BagWriteError as exc:
            self._stop_recording(exc)
            return
        # Never called: the timer takes the messages (see __init__).
        self._recorded[topic] = self.create_subscription(msg_class, topic, _never, profile, raw=True,
                                                         callback_group=self._taken_by_timer)
        self.get_logger().info(f"recording {topic} ({type_name}, {describe_qos(profile)})")

    def _take(self) -> None:
        self.write_received()
        self._report()

    def write_received(self) -> int:
        """Write what DDS has received and the node has not taken yet, on every topic (at most one history per
        topic), stamped with the node clock now; returns how many messages that was."""
        if self.error is not None:
            return 0
        now = self._node_clock.now().nanoseconds
        write = self._writer.write
        taken = 0
        for topic, subscription in self._recorded.items():
            messages = take_queued(subscription, subscription.qos_profile.depth)
            written = 0
            try:
                for data in messages:
                    write(topic, now, data)
                    written += 1
            except BagWriteError as exc:
                self.count_received(topic, len(messages))
                self._stop_recording(exc)
                return taken + written
            if messages:
                self.count_received(topic, len(messages))
                taken += len(messages)
        return taken

    def _stop_recording(self, failure: BagWriteError) -> None:
        """Writing failed: close the bag at its last complete chunk, stop taking messages, say so once."""
        self.error = str(failure)
        for subscription in self._recorded.values():
            self.destroy_subscription(subscription)
        self._recorded.clear()
        self._close_bag()
        self.get_logger().error(f"recording stopped: {self.error}; the bag {self.path} is closed there, the "
                                "experiment goes on without recording")
        self._publish_status(ERROR, f"recording stopped: {self.error}")

    def _close_bag(self) -> None:
        if not self._open:
            return
        self._open = False
        try:
            self._writer.close()
        except BagWriteError as exc:
            self.error = f"{self.error}; {exc}" if self.error else str(exc)
            self.get_logger().error(f"closing the bag: {exc}")

    def _publish_status(self, level: int, message: str) -> None:
        self._diagnostics.report(level, message, {"bag": str(self.path),
                                                  "messages_in_bag": str(self._writer.message_count)})

    def _skip(self, topic: str, reason: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warning(f"not recording {topic}: {reason}")

    def _report(self) -> None:
        # Everything that had arrived by now is taken; a chosen topic not subscribed yet holds the clock. Once the
        # recording has stopped, nothing does: the experiment goes on.
        if self.error is not None or self._wanted <= set(self._recorded):
            self.report_progress(self.now_ns())

    def finish(self) -> None:
        """At the stop: write what has been received and not taken yet (the nodes recorded stopped first)."""
        self.write_received()
        super().finish()

    def destroy_node(self) -> None:
        if self._open:
            self._close_bag()
            if self.error is None:
                self.get_logger().info(f"bag closed: {self.path}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)
