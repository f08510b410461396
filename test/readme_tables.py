"""The reference tables of doc/reference.md (nodes, topics, QoS, services, parameters, files), generated from the
code.

``python test/readme_tables.py`` prints the Markdown; ``--write doc/reference.md --root .`` replaces the file's
section between ``<!-- reference:begin -->`` and ``<!-- reference:end -->`` with it (and nothing else).

What the tables say is read from the code, not restated:

- every node module of :mod:`flexgantry_ros.nodes` (a module with ``PARAMETERS`` and ``main``) is instantiated
  in-process, as the suite runs it (:func:`instances`, from `flexgantry_ros.core.testbench`), and its publishers,
  subscriptions, services and declared parameter descriptors are read back (the topics must be those the
  description gives: the runner waits for them); each QoS profile object is named after its variable in
  :mod:`flexgantry_ros.nodes.qos`;
- the parameters' defaults, units and descriptions come from the modules' ``ParamSpec`` tuples;
- the result file's name and keys come from a real ``~/fit`` call of a calibration node writing into a
  temporary directory, and from the core fit on a few synthetic samples;
- the configuration files are read and every parameter they set is checked against the node that declares it.

What the code cannot say (what a message's fields mean, and in which units; what a service does) is written down
once here, in :data:`TOPIC_FIELDS` and :data:`SERVICE_EFFECTS`. A topic, service or parameter the tables cannot
document, or an entry here that no longer has its topic or service, raises :class:`ReferenceDocsError`, so the
tables cannot silently fall behind the code.

The nodes are created in their own rclpy context with DDS discovery off (``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``
while the context is initialised): generating the docs next to a running suite must not put a second /clock or
extra progress reports on its domain.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import inspect
import os
import pkgutil
import re
import sys
import tempfile
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import rclpy
import yaml
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.logging import LoggingSeverity, set_logger_level
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.time_source import TimeSource
from std_srvs.srv import Trigger

import flexgantry_ros.nodes
from flexgantry_ros.core.calibration.pivot_fit import fit_pivot_distance
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.files import write_new_yaml
from flexgantry_ros.core.interfaces import GANTRY_JOINTS
from flexgantry_ros.core.io.bags import JAZZY, BagWriter, serialize
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import node_parameters
from flexgantry_ros.core.protocols.schedule import KINDS, PhaseEvent
from flexgantry_ros.core.testbench import Testbench, configuration_files, testbench
from flexgantry_ros.nodes import qos
from flexgantry_ros.nodes.base import GantryNode, ParamSpec, StartupError
from flexgantry_ros.nodes.calibration import CalibrationNode

#: Where the generated section goes in doc/reference.md.
BEGIN_MARKER = "<!-- reference:begin -->"
END_MARKER = "<!-- reference:end -->"

COMMAND = "python test/readme_tables.py --write doc/reference.md --root ."
GENERATED_NOTE = f"<!-- Generated from the code by `{COMMAND}`: edit the code, then regenerate. -->"

#: Parameters every rclpy node declares by itself; documented in one sentence instead of per node.
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")

#: rclpy's own topics, left out of the topic table.
RCLPY_TOPICS = ("/parameter_events", "/rosout")

#: Packages of rclpy's own services (parameters, type descriptions), left out of the service table.
RCLPY_SERVICE_PACKAGES = ("rcl_interfaces", "type_description_interfaces")


class ReferenceDocsError(ValueError):
    """The code has something the reference tables cannot document, or the tables document what is gone."""


@dataclass(frozen=True)
class Instance:
    """How the suite runs one node: namespace, parameter overrides, and whether on sim time."""

    namespace: str = ""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    sim_time: bool = True


#: The testbench the tables show: the Section 5.1 experiment of this configuration, as ``flexgantry-experiment``
#: runs it (`flexgantry_ros.core.testbench`), with the params files of the source tree's ``config/``.
CONFIGURATION = "1a"

#: The source tree (where ``config/`` is) when none is given.
ROOT = Path(__file__).resolve().parents[1]

#: The bag tools (TOOLS) are not part of the run: the player refuses sim time, the recorder is inspected on wall time.
TOOL_INSTANCES: dict[str, tuple[Instance, ...]] = {
    "player": (Instance(sim_time=False),),
    "recorder": (Instance(sim_time=False),),
}


#: Nodes of the real testbench, not of the emulated suite (`flexgantry_ros.core.testbench`): shown with their topics,
#: on wall time. The bridge reaches for its PLC only once it is spun, so building it here connects to nothing.
REAL_MACHINE_INSTANCES: dict[str, tuple[Instance, ...]] = {
    "twincat_bridge": (Instance(sim_time=False),),
}


def shown_testbench(root: Path = ROOT) -> Testbench:
    """The testbench whose nodes the tables show (`CONFIGURATION`, Section 5.1, the runner's defaults)."""
    return testbench(*configuration_files(root / "config", CONFIGURATION), CONFIGURATION)


def instances(root: Path = ROOT) -> dict[str, tuple[Instance, ...]]:
    """Every node module's instances by module name: the testbench's nodes with the values of their params files
    and the parameters the runner sets on top, and the bag tools."""
    out: dict[str, list[Instance]] = {}
    for node in shown_testbench(root).nodes:
        values = {**node_parameters(load_params_files(node.params_files), node.fqn), **node.overrides}
        sim_time = bool(values.pop("use_sim_time", False))
        out.setdefault(node.executable, []).append(Instance(node.namespace, values, sim_time))
    return {**{name: tuple(found) for name, found in out.items()}, **TOOL_INSTANCES, **REAL_MACHINE_INSTANCES}


#: The bag tools: documented with their parameters, not in the topic tables (their topics are the recording's).
TOOLS = ("player", "recorder")


def _tool_overrides(folder: Path) -> dict[str, dict[str, Any]]:
    """Parameters that let the bag tools start during the inspection: a bag to play, a folder to record into."""
    bag = folder / "bag"
    with BagWriter(bag) as writer:
        writer.add_topic("/reference", "std_msgs/msg/Float64")
        writer.write("/reference", 0, serialize(JAZZY.types["std_msgs/msg/Float64"](data=0.0)))
    return {"player": {"bag": str(bag), "exit_when_done": False}, "recorder": {"output_dir": str(folder)}}


_JOINT_FIELDS = ("`name`: [`{axis}`]<br>`position`: {position}, m<br>`velocity`: {velocity}, m/s<br>"
                 "`effort`: {effort}, N")

#: What each topic's fields mean, with units. ``{phase_fields}`` and ``{kinds}`` are filled in from the code.
TOPIC_FIELDS: dict[str, str] = {
    "/clock": "`clock`: the suite's sim time",
    "/sim_progress": ("`header.stamp`: sim time up to which the sender's outputs are complete<br>"
                      "`header.frame_id`: the sender's fully qualified node name"),
    "/setpoint": ("`name`: [`y1`, `y2`, `x3`]<br>`position`: setpoint, m<br>`velocity`: feed-forward, m/s<br>"
                  "`effort`: empty<br>`header.stamp`: on the grid of `grid`"),
    "/trajectory_generator/phase": ("one `status` per phase, sent when it begins<br>`header.stamp`: start of the "
                                    "phase<br>`status.message`: its kind ({kinds})<br>`status.values` (strings): "
                                    "{phase_fields}"),
    "/laser_interferometer/yaw": ("`vector.z`: yaw of the X slide, rad<br>`vector.x`, `vector.y`: NaN (roll and "
                                  "pitch are not measured)<br>`header.frame_id`: parameter `frame_id`"),
    "/calibration/pivot_distance": ("`data`: identified pivot distance d_G, m (sent only for a complete result: not "
                                    "for a partial one, nor when the fit fails)"),
    "/calibration/result": ("one `status`: `level` OK (complete), WARN (partial: `message` says what is missing) or "
                            "ERROR, `message`<br>`status.values` (strings): the keys of the result file (see Files, "
                            "`status` among them) and `result_file`, the path written"),
    "/diagnostics": ("one `status` per node, on change and every second: `hardware_id` the axis (`y1`, `y2`, `x3`), "
                     "`laser`, `recorder` or `twincat`; `level` OK, WARN (the laser's beam interrupted, the PLC's "
                     "timestamp not advancing or refused) or ERROR (a drive tripped, a recording stopped, no link to "
                     "the PLC); `message` for a person<br>`status.values` (strings): a drive's "
                     "limits (`following_error_limit_m`, `skew_limit_m`) and, once tripped, `tripped` (the kind: "
                     "`following_error`, `skew`, `partner`), `tripped_at_ns`, `tripped_axis`, `trip_reason`, "
                     "`trip_value_m`; the laser's `interrupted_readings`; the recorder's `bag`, `messages_in_bag`; "
                     "the bridge's `ams_net_id`, `port`, `ip`, `connected`, `connections`, `samples`, `stale_reads`, "
                     "`nonfinite_reads`, `refused_stamps`, `last_refused_stamp`, `gaps`, `last_stamp_ns` and the last "
                     "gap's `last_gap_start_ns`, `last_gap_end_ns`, `last_gap_s`, `last_gap_reason`, `last_error`"),
    "/calibration/correction_table": ("Section 5.2: `layout.dim`: (`position`, n, 3n), "
                                      "(`position,y1_correction,y2_correction`, 3, 3)<br>`data`: row-major, per "
                                      "row the position x_lin and the corrections added to the y1 and y2 "
                                      "setpoints, m<br>with `correction_mode: directional`: (`position`, n, 5n), "
                                      "(`position,y1_positive,y2_positive,y1_negative,y2_negative`, 5, 5), the "
                                      "tables of each approach direction<br>sent once the first pass of a sweep is "
                                      "evaluated"),
}
for _axis in GANTRY_JOINTS:
    TOPIC_FIELDS[f"/{_axis}/joint_states"] = _JOINT_FIELDS.format(
        axis=_axis, position="encoder reading", velocity="the drive's velocity estimate", effort="motor force")
    TOPIC_FIELDS[f"/{_axis}/ground_truth"] = _JOINT_FIELDS.format(
        axis=_axis, position="true position", velocity="true velocity", effort="motor force") + (
        "<br>emulator only: what the laser sees")

#: What each of the suite's own services does (all std_srvs/Trigger: the response says what happened).
SERVICE_EFFECTS: dict[str, str] = {
    "/calibration/fit": ("fit now with the samples collected so far; publish and write the result (response: d_G "
                         "or why the fit failed; `success` only for a complete result); with `dwells.source` "
                         "positions it ends the experiment (later samples wait for `/calibration/reset`; data "
                         "that end before the experiment does give a partial result) and publishes the table of a "
                         "sweep's first pass that this decides, before the result"),
    "/calibration/reset": ("discard the samples collected so far; with `dwells.source` positions, after a sweep "
                           "whose table was decided, the next experiment is its next pass, measured with the table "
                           "(no table is built from it; the response says so)"),
    "/sim_clock/start": "start the clock (with `autostart` false)",
    "/twincat_bridge/write_correction": ("write the correction table (the last on `/calibration/correction_table`, "
                                         "or `table_file`) for y1 and y2 into the PLC and read it back; refused "
                                         "while an axis moves or its compensation is enabled (response: why, or the "
                                         "grid written)"),
    "/trajectory_generator/stop": ("stop the experiment now: a `stopped` phase, the setpoints hold; the calibration "
                                   "ends with a partial result that says where it stopped"),
}

#: Name prefix of the parameters that are the emulated machine's truth, kept in the *_truth.yaml files.
TRUTH_PREFIX = "truth."

#: Configuration label of the calibration node that shows how the label enters a result file's name.
PROBE_LABEL = "LABEL"

#: Key of a result document whose fit failed, with the reason.
FAILURE_KEY = "error"

_TYPE_NAMES = {
    ParameterType.PARAMETER_BOOL: "bool", ParameterType.PARAMETER_INTEGER: "integer",
    ParameterType.PARAMETER_DOUBLE: "double", ParameterType.PARAMETER_STRING: "string",
    ParameterType.PARAMETER_BYTE_ARRAY: "byte[]", ParameterType.PARAMETER_BOOL_ARRAY: "bool[]",
    ParameterType.PARAMETER_INTEGER_ARRAY: "integer[]", ParameterType.PARAMETER_DOUBLE_ARRAY: "double[]",
    ParameterType.PARAMETER_STRING_ARRAY: "string[]",
}


# -- what the code says -------------------------------------------------------------------------------------------
@dataclass
class Endpoint:
    """One publisher or subscription of a node."""

    node: str
    msg_type: str
    qos: str


@dataclass
class ParamRow:
    """One parameter: the ParamSpec and the descriptor the node declared for it."""

    spec: ParamSpec
    descriptor: ParameterDescriptor


@dataclass
class NodeInfo:
    """One node module and its instances in the suite."""

    module: ModuleType
    name: str
    fqns: list[str]
    purpose: str
    params: list[ParamRow]


@dataclass
class Suite:
    """Everything the tables show."""

    nodes: list[NodeInfo]
    publishers: dict[str, list[Endpoint]]
    subscribers: dict[str, list[Endpoint]]
    services: list[tuple[str, str, str]]  # name, type, node
    profiles: dict[str, QoSProfile]  # canonical name -> profile
    aliases: dict[str, list[str]]  # canonical name -> every name of that profile in qos.py
    result_names: dict[str, str]  # file name written by ~/fit, by configuration label
    result_keys: list[str]  # keys of a result file whose fit failed
    fit_keys: list[str]  # keys of a successful fit


def node_modules() -> list[ModuleType]:
    """The modules of flexgantry_ros.nodes that are nodes (they define ``PARAMETERS`` and ``main``), by name."""
    package = flexgantry_ros.nodes
    modules = [importlib.import_module(f"{package.__name__}.{info.name}")
               for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name)]
    return [m for m in modules if hasattr(m, "PARAMETERS") and callable(getattr(m, "main", None))]


def node_class(module: ModuleType) -> type:
    """The one GantryNode subclass a node module defines."""
    classes = [c for c in vars(module).values()
               if inspect.isclass(c) and issubclass(c, GantryNode) and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise ReferenceDocsError(f"{module.__name__} must define exactly one GantryNode subclass, found "
                                 f"{[c.__name__ for c in classes]}")
    return classes[0]


def module_name(module: ModuleType) -> str:
    """The node's module name, which is also its executable's and its node's name."""
    return module.__name__.rsplit(".", 1)[-1]


def node_plan(root: Path = ROOT) -> list[tuple[ModuleType, Instance]]:
    """Every node module with each of its instances in the suite."""
    found = instances(root)
    unknown = [module_name(m) for m in node_modules() if module_name(m) not in found]
    if unknown:
        raise ReferenceDocsError(f"node modules {unknown} are neither nodes of the testbench (flexgantry_ros.core."
                                 f"testbench) nor bag tools ({TOOLS}) nor of the real machine "
                                 f"({tuple(REAL_MACHINE_INSTANCES)})")
    return [(m, inst) for m in node_modules() for inst in found[module_name(m)]]


def _purpose(module: ModuleType) -> str:
    """First line of the module docstring, without the leading ``name:``."""
    lines = (module.__doc__ or "").strip().splitlines()
    if not lines:
        raise ReferenceDocsError(f"{module.__name__} has no docstring: its first line is the node's purpose")
    first, prefix = lines[0], f"{module_name(module)}:"
    return first[len(prefix):].strip() if first.startswith(prefix) else first


def _type_name(cls: type) -> str:
    """``sensor_msgs.msg._joint_state.JointState`` -> ``sensor_msgs/msg/JointState``."""
    package, kind = cls.__module__.split(".")[:2]
    return f"{package}/{kind}/{cls.__name__}"


def _qos_names() -> dict[int, list[str]]:
    """Names of the QoS profile objects of qos.py by object id, in definition order (aliases share an object)."""
    names: dict[int, list[str]] = {}
    for name, value in vars(qos).items():
        if isinstance(value, QoSProfile) and name.isupper():
            names.setdefault(id(value), []).append(name)
    return names


def _policy(profile: Any) -> tuple[str, str, str]:
    """Reliability, durability and history of a QoS profile as words."""
    history = profile.history.name.lower().replace("_", " ")
    if profile.history.name == "KEEP_LAST":
        history += f", depth {profile.depth}"
    return (profile.reliability.name.lower().replace("_", " "), profile.durability.name.lower().replace("_", " "),
            history)


@contextmanager
def _quiet(logger_names: Sequence[str]) -> Iterator[None]:
    """Silence the nodes' loggers (their start-up and fit messages are not the docs); restore them afterwards."""
    for name in logger_names:
        set_logger_level(name, LoggingSeverity.FATAL)
    try:
        yield
    finally:
        for name in logger_names:
            set_logger_level(name, LoggingSeverity.UNSET)


@contextmanager
def _isolated_context() -> Iterator[Any]:
    """An initialised rclpy context that discovers nobody; shut down on exit."""
    key = "ROS_AUTOMATIC_DISCOVERY_RANGE"
    saved = os.environ.get(key)
    os.environ[key] = "OFF"  # read by rcl when the context is initialised
    context = rclpy.Context()
    try:
        rclpy.init(args=[], context=context)
    finally:
        if saved is None:
            del os.environ[key]
        else:
            os.environ[key] = saved
    try:
        yield context
    finally:
        context.try_shutdown()


def _logger_name(namespace: str, name: str) -> str:
    return ".".join([part for part in namespace.split("/") if part] + [name])


def _build(cls: type, context: Any, namespace: str, overrides: Mapping[str, Any]) -> Any:
    return cls(context=context, namespace=namespace,
               parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def _fit_keys() -> list[str]:
    """Keys the core's fit adds to a result document, from a fit of a few synthetic samples."""
    x_rel = np.repeat(np.arange(4) * 1.0e-4, 2)
    phi = x_rel / 0.7 + np.tile([1.0e-7, -1.0e-7], 4)
    return list(fit_pivot_distance(x_rel, phi, 0.7).to_dict())


def _result_files(context: Any, labels: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """Call ``~/fit`` on calibration nodes (no samples: the fit fails) and read back the files they write.

    Returns the file names (one per configuration label) and the keys of the first document.
    """
    names: dict[str, str] = {}
    keys: list[str] = []
    executor = SingleThreadedExecutor(context=context)
    with tempfile.TemporaryDirectory(prefix="flexgantry_reference_") as tmp:
        for i, label in enumerate(labels):
            folder = Path(tmp) / str(i)
            namespace = f"/reference_probe_{i}"
            with _quiet([_logger_name(namespace, "calibration")]):
                node = _build(CalibrationNode, context, namespace,
                              {"use_sim_time": True, "output_dir": str(folder), "configuration": label})
                client = node.create_client(Trigger, f"{namespace}/calibration/fit")
                executor.add_node(node)
                try:
                    if not client.wait_for_service(timeout_sec=5.0):
                        raise ReferenceDocsError("the calibration node's ~/fit service did not come up")
                    future = client.call_async(Trigger.Request())
                    executor.spin_until_future_complete(future, timeout_sec=5.0)
                    if future.result() is None:
                        raise ReferenceDocsError("the calibration node's ~/fit service did not answer")
                finally:
                    executor.remove_node(node)
                    node.destroy_node()
            files = sorted(folder.glob("*.yaml"))
            if len(files) != 1:
                raise ReferenceDocsError(f"~/fit was expected to write one result file, wrote {files}")
            names[label] = files[0].name
            if not keys:
                keys = list(yaml.safe_load(files[0].read_text(encoding="utf-8")))
    executor.shutdown()
    return names, keys


def inspect_suite(root: Path = ROOT) -> Suite:
    """Instantiate every node as the suite runs it and read back what it offers."""
    inventory = _Inventory()
    plan = node_plan(root)
    infos: list[NodeInfo] = []
    with _isolated_context() as context, tempfile.TemporaryDirectory() as tmp:
        # The calibration writes no result here, but its output_dir would be created in the working directory.
        tools = {**_tool_overrides(Path(tmp)), "calibration": {"output_dir": str(Path(tmp) / "results")}}
        nodes: list[Any] = []
        with _quiet([_logger_name(inst.namespace, module_name(m)) for m, inst in plan]):
            try:
                for module, inst in plan:
                    try:
                        nodes.append(_build(node_class(module), context, inst.namespace,
                                            {"use_sim_time": inst.sim_time, **inst.overrides,
                                             **tools.get(module_name(module), {})}))
                    except StartupError as exc:
                        raise ReferenceDocsError(f"{module_name(module)} does not start as {inst}: {exc} (as "
                                                 "flexgantry_ros.core.testbench says the suite runs it)") from exc
                for module in dict.fromkeys(m for m, _ in plan):
                    infos.append(_node_info(module, [n for (m, _), n in zip(plan, nodes, strict=True) if m is module]))
                for (module, _), node in zip(plan, nodes, strict=True):
                    if module_name(module) not in TOOLS:
                        inventory.add(node)
                _check_description(shown_testbench(root), inventory)
            finally:
                for node in nodes:
                    node.destroy_node()
        result_names, result_keys = _result_files(context, ("", PROBE_LABEL))
    return Suite(infos, inventory.publishers, inventory.subscribers, sorted(inventory.services), inventory.profiles,
                 {names[0]: names for names in inventory.qos_names.values()}, result_names, result_keys, _fit_keys())


def _check_description(bench: Testbench, inventory: _Inventory) -> None:
    """The topics each node of the description publishes and subscribes to are those the node really has.

    The runner waits for the graph the description gives (`Testbench.graph`): a topic it gets wrong would make a
    run wait for an endpoint that never comes, or start the clock before a stream is matched.
    """
    def endpoints(table: dict[str, list[Endpoint]], fqn: str) -> Counter[str]:
        return Counter(topic for topic, found in table.items() for e in found if e.node == fqn)

    for node in bench.nodes:
        have = endpoints(inventory.publishers, node.fqn), endpoints(inventory.subscribers, node.fqn)
        described = Counter(node.publishes), Counter(node.subscribes)
        if have != described:
            raise ReferenceDocsError(
                f"{node.fqn} publishes {sorted(have[0].elements())} and subscribes to {sorted(have[1].elements())}, "
                f"but flexgantry_ros.core.testbench says {sorted(described[0].elements())} and "
                f"{sorted(described[1].elements())}")


class _Inventory:
    """The suite's own topics and services, collected node by node (rclpy's own entities left out)."""

    def __init__(self) -> None:
        self.qos_names = _qos_names()
        self.publishers: dict[str, list[Endpoint]] = {}
        self.subscribers: dict[str, list[Endpoint]] = {}
        self.services: list[tuple[str, str, str]] = []
        self.profiles: dict[str, QoSProfile] = {}

    def add(self, node: Any) -> None:
        fqn = node.get_fully_qualified_name()
        for pub in node.publishers:
            if pub.topic_name not in RCLPY_TOPICS:
                self.publishers.setdefault(pub.topic_name, []).append(
                    Endpoint(fqn, _type_name(pub.msg_type), self._qos_name(pub.qos_profile, pub.topic_name, fqn)))
        for sub in node.subscriptions:
            if sub.topic_name in RCLPY_TOPICS:
                continue
            if isinstance(getattr(sub.callback, "__self__", None), TimeSource):
                name = "rclpy time source ({}, {}, {})".format(*_policy(sub.qos_profile))
            else:
                name = self._qos_name(sub.qos_profile, sub.topic_name, fqn)
            self.subscribers.setdefault(sub.topic_name, []).append(Endpoint(fqn, _type_name(sub.msg_type), name))
        for srv in node.services:
            if srv.srv_type.__module__.split(".")[0] not in RCLPY_SERVICE_PACKAGES:
                self.services.append((node.resolve_service_name(srv.srv_name), _type_name(srv.srv_type), fqn))

    def _qos_name(self, profile: QoSProfile, topic: str, node: str) -> str:
        names = self.qos_names.get(id(profile))
        if names is None:
            raise ReferenceDocsError(f"{node} uses a QoS profile on {topic} that is not one of {qos.__name__} "
                                     f"({profile}): the suite has one QoS module")
        self.profiles[names[0]] = profile
        return names[0]


def _node_info(module: ModuleType, nodes: list[Any]) -> NodeInfo:
    name = module_name(module)
    first = nodes[0]
    if first.get_name() != name:
        raise ReferenceDocsError(f"node {first.get_name()!r} of module {module.__name__} must be named like its "
                                 f"module and executable, {name!r}")
    specs = list(module.PARAMETERS)
    declared = set(first.list_parameters([], 0).names) - set(RCLPY_PARAMETERS)
    extra = declared - {s.name for s in specs}
    if extra:
        raise ReferenceDocsError(f"{name} declares parameters outside its PARAMETERS: {sorted(extra)}")
    descriptors = first.describe_parameters([s.name for s in specs])
    return NodeInfo(module, name, [n.get_fully_qualified_name() for n in nodes], _purpose(module),
                    [ParamRow(s, d) for s, d in zip(specs, descriptors, strict=True)])


# -- Markdown -----------------------------------------------------------------------------------------------------
def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _value(value: Any) -> str:
    """A parameter value as it is written in a parameter file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return repr(value)


def _allowed(descriptor: Any) -> str:
    if descriptor.floating_point_range:
        r = descriptor.floating_point_range[0]
        return f"[{r.from_value!r}, {r.to_value!r}]"
    if descriptor.integer_range:
        r = descriptor.integer_range[0]
        return f"[{r.from_value}, {r.to_value}]"
    return descriptor.additional_constraints or "—"


def _names(items: Sequence[str]) -> str:
    return "<br>".join(f"`{i}`" for i in items) if items else "—"


def _nodes_section(suite: Suite, root: Path) -> list[str]:
    for info in suite.nodes:
        executable = root / "resource" / "lib" / info.name
        if not executable.is_file() or f"from {info.module.__name__} import main" not in executable.read_text():
            raise ReferenceDocsError(f"node {info.name} has no executable {executable} that runs "
                                     f"{info.module.__name__}.main (setup.py installs resource/lib/*)")
    lines = ["### Nodes", "",
             ("Each is started with `ros2 run flexgantry_ros <executable>`. Node names are those of the suite's "
             "run (`flexgantry-experiment`): the drive emulator runs once per axis, in the axis's namespace, with "
             "`axis` set. The bag tools " + ", ".join(f"`{t}`" for t in TOOLS) + " record and replay whatever "
             "topics there are (user guide \"Bags\"), so the topic tables below leave them out. "
             + ", ".join(f"`{t}`" for t in REAL_MACHINE_INSTANCES) + " runs on the real testbench in place of the "
             "drive emulators (user guide \"On the real testbench\"), never in the emulated suite."), ""]
    rows = [(f"`{n.name}`", _names(n.fqns), n.purpose) for n in suite.nodes]
    return lines + _table(("Executable", "Node", "Purpose"), rows)


def _topics_section(suite: Suite) -> list[str]:
    topics = sorted(set(suite.publishers) | set(suite.subscribers))
    missing = [t for t in topics if t not in TOPIC_FIELDS]
    stale = [t for t in TOPIC_FIELDS if t not in topics]
    if missing or stale:
        raise ReferenceDocsError(f"TOPIC_FIELDS in {__name__} does not match the nodes' topics: undocumented "
                                 f"{missing}, no longer used {stale}")
    fill = {"phase_fields": ", ".join(f"`{k}`" for k in PhaseEvent("hold", 0, 0, 0).to_fields()),
            "kinds": ", ".join(KINDS)}
    rows = []
    for topic in topics:
        pubs, subs = suite.publishers.get(topic, []), suite.subscribers.get(topic, [])
        types = sorted({e.msg_type for e in pubs + subs})
        if len(types) != 1:
            raise ReferenceDocsError(f"topic {topic} is used with different message types: {types}")
        pub_qos, sub_qos = sorted({e.qos for e in pubs}), sorted({e.qos for e in subs})
        if len(set(pub_qos) | set(sub_qos)) == 1:
            qos_text = _code_unless_rclpy((pub_qos or sub_qos)[0])
        else:
            qos_text = "<br>".join([*(f"pub: `{q}`" for q in pub_qos), *(f"sub: {_code_unless_rclpy(q)}"
                                                                          for q in sub_qos)])
        rows.append((f"`{topic}`", f"`{types[0]}`", qos_text, _names(sorted({e.node for e in pubs})),
                     _names(sorted({e.node for e in subs})), TOPIC_FIELDS[topic].format(**fill)))
    lines = ["### Topics", "",
             ("Every node except `sim_clock` and " + ", ".join(f"`{t}`" for t in REAL_MACHINE_INSTANCES) + " runs on "
             "sim time (`use_sim_time:=true`) and then subscribes to `/clock` through rclpy's time source and reports "
             "its progress on `/sim_progress`. Stamps are sim time (the bridge's: the PLC's clock). QoS profiles are "
             "those of `flexgantry_ros/nodes/qos.py` (next table)."), ""]
    return lines + _table(("Topic", "Type", "QoS", "Published by", "Subscribed by", "Fields and units"), rows)


def _code_unless_rclpy(name: str) -> str:
    return name if name.startswith("rclpy") else f"`{name}`"


def _qos_section(suite: Suite) -> list[str]:
    used: dict[str, set[str]] = {}
    for topic, endpoints in [*suite.publishers.items(), *suite.subscribers.items()]:
        for e in endpoints:
            used.setdefault(e.qos, set()).add(topic)
    rows = []
    for name in suite.aliases:
        if name not in suite.profiles:
            continue
        rel, dur, hist = _policy(suite.profiles[name])
        label = " = ".join(f"`{n}`" for n in suite.aliases[name])
        rows.append((label, rel, dur, hist, ", ".join(f"`{t}`" for t in sorted(used.get(name, ())))))
    unused = [n for n in suite.aliases if n not in suite.profiles]
    lines = ["### QoS profiles", "",
             "From `flexgantry_ros/nodes/qos.py`; names joined by `=` are one profile object.", ""]
    lines += _table(("Profile", "Reliability", "Durability", "History", "Topics"), rows)
    if unused:
        lines += ["", "Defined but not used by any node: " + ", ".join(f"`{n}`" for n in unused) + "."]
    return lines


def _services_section(suite: Suite) -> list[str]:
    names = [s[0] for s in suite.services]
    missing = [n for n in names if n not in SERVICE_EFFECTS]
    stale = [n for n in SERVICE_EFFECTS if n not in names]
    if missing or stale:
        raise ReferenceDocsError(f"SERVICE_EFFECTS in {__name__} does not match the nodes' services: undocumented "
                                 f"{missing}, no longer offered {stale}")
    rows = [(f"`{name}`", f"`{srv_type}`", f"`{node}`", SERVICE_EFFECTS[name]) for name, srv_type, node in
            suite.services]
    lines = ["### Services", "",
             "Besides rclpy's parameter services, which every node offers.", ""]
    return lines + _table(("Service", "Type", "Node", "Effect"), rows)


def _parameters_section(suite: Suite) -> list[str]:
    lines = ["### Parameters", "",
             "Declared with a `ParameterDescriptor` each (`ros2 param describe` shows the same). Every node also "
             "has rclpy's own " + ", ".join(f"`{p}`" for p in RCLPY_PARAMETERS) + ".", ""]
    for info in suite.nodes:
        rows = [(f"`{r.spec.name}`", _TYPE_NAMES.get(r.descriptor.type, str(r.descriptor.type)),
                 f"`{_value(r.spec.default)}`", r.spec.unit or "—", _allowed(r.descriptor),
                 "yes" if r.descriptor.read_only else "no", r.spec.description) for r in info.params]
        lines += [f"#### {info.name}", ""]
        lines += _table(("Parameter", "Type", "Default", "Unit", "Allowed", "Read-only", "Description"), rows)
        lines.append("")
    return lines[:-1]


def _read_config(path: Path) -> tuple[str, dict[str, dict[str, Any]]]:
    """First comment line and the parameters by node section of one parameter file (read as rcl reads it)."""
    first = next((line.lstrip("#").strip() for line in path.read_text(encoding="utf-8").splitlines()
                  if line.startswith("#")), "")
    try:
        return first, load_params_files([path])
    except ConfigurationError as exc:
        raise ReferenceDocsError(str(exc)) from exc


def _launch_files(launch_dir: Path) -> list[tuple[str, str, str]]:
    """(file, what it starts, its arguments) of every launch file: the first line of its docstring, and the names
    in ``ARGUMENTS`` of the ROS-free module it imports them from (the files themselves import ``launch``)."""
    rows = []
    for path in sorted(launch_dir.glob("*.launch.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree) or ""
        sources = [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module
                   and any(alias.name == "ARGUMENTS" for alias in node.names)]
        if not doc or len(sources) != 1:
            raise ReferenceDocsError(f"{path.name}: expected a docstring and ARGUMENTS imported from one module")
        summary = re.sub(r"``([^`]+)``", r"`\1`", doc.splitlines()[0]).removesuffix("::").rstrip(":.")
        arguments = importlib.import_module(sources[0]).ARGUMENTS
        rows.append((f"`launch/{path.name}`", summary + ".", ", ".join(f"`{a.name}`" for a in arguments)))
    if not rows:
        raise ReferenceDocsError(f"no launch files in {launch_dir}")
    return rows


def _files_section(suite: Suite, config_dir: Path) -> list[str]:
    calibration = _calibration(suite)
    if any(spec.name.startswith(TRUTH_PREFIX) for spec in calibration.module.PARAMETERS):
        raise ReferenceDocsError(f"the calibration declares a {TRUTH_PREFIX}* parameter: it must never see the truth")
    specs_by_node = {fqn: {s.name: s for s in info.module.PARAMETERS} for info in suite.nodes for fqn in info.fqns}
    # A parameter in the /** section reaches every node; it is known when some node declares it.
    any_node: dict[str, ParamSpec] = {}
    for info in suite.nodes:
        for spec in info.module.PARAMETERS:
            any_node.setdefault(spec.name, spec)
    specs_by_node["/**"] = any_node
    files = sorted(config_dir.glob("*.yaml"))
    if not files:
        raise ReferenceDocsError(f"no parameter files in {config_dir}")
    # A configuration is a design file with its truth file; any other file is an option added after them.
    stems = {p.stem for p in files}
    configurations = [p.stem for p in files if not p.stem.endswith("_truth") and f"{p.stem}_truth" in stems]
    values: dict[tuple[str, str], dict[str, Any]] = {}
    options: list[tuple[str, str]] = []
    groups: dict[tuple[str, tuple[str, ...]], list[str]] = {}
    for path in files:
        summary, sections = _read_config(path)
        summary = re.sub(r"^Configuration \S+: ", "", summary)
        summary = summary[:1].upper() + summary[1:]
        configuration = path.stem.removesuffix("_truth")
        truth_file = path.stem.endswith("_truth")
        for section, params in sections.items():
            known = specs_by_node.get(section)
            if known is None:
                raise ReferenceDocsError(f"{path.name}: section {section!r} is no node of the suite "
                                         f"(nodes: {sorted(specs_by_node)})")
            unknown = sorted(set(params) - set(known))
            if unknown:
                raise ReferenceDocsError(f"{path.name}: {section} sets parameters its node does not declare: {unknown}")
            misplaced = sorted(n for n in params if n.startswith(TRUTH_PREFIX) != truth_file)
            # A truth file's /** section reaches the calibration only if it is given the truth file, and even
            # then the calibration declares no truth parameter (checked below) and ignores it.
            if misplaced or (truth_file and section in calibration.fqns):
                raise ReferenceDocsError(
                    f"{path.name}: {section} {misplaced or 'section'}: the emulated machine's truth (parameters "
                    f"{TRUTH_PREFIX}*) belongs in the <configuration>_truth.yaml files, which hold nothing else and "
                    "are never read by the calibration")
            for name, value in params.items():
                if truth_file or configuration in configurations:
                    values.setdefault((section, name), {})[configuration] = value
                else:
                    quantity = specs_by_node[section][name].unit
                    options.append((f"`config/{path.name}`", f"{_section(section)}: `{name}` = {_value(value)}"
                                    + (f" {quantity}" if quantity not in ("", "1") else "")))
        groups.setdefault((summary, tuple(sections)), []).append(f"`config/{path.name}`")
    file_rows = [(", ".join(names), summary, ", ".join(_section(s) for s in sections))
                 for (summary, sections), names in groups.items()]

    def unit(section: str, name: str) -> str:
        return specs_by_node[section][name].unit

    differ: list[tuple[str, str, dict[str, Any]]] = []
    shared: dict[str, list[str]] = {}
    for (section, name), by_config in values.items():
        if set(by_config) == set(configurations) and len({_value(v) for v in by_config.values()}) == 1:
            quantity = unit(section, name)
            shared.setdefault(section, []).append(f"`{name}` = {_value(next(iter(by_config.values())))}"
                                                  + (f" {quantity}" if quantity not in ("", "1") else ""))
        else:
            differ.append((section, name, by_config))
    lines = ["### Files", "",
             ("Parameter files in `config/` (installed in `share/flexgantry_ros/config/`), one pair per "
             "configuration of the paper's Table 1: `<configuration>.yaml` holds the DESIGN values and the "
             "experiment's protocol, all a real machine's operator knows and all the calibration reads; "
             "`<configuration>_truth.yaml` holds the EMULATED MACHINE TRUTH (`truth.*` parameters), read by the "
             "emulators only."), ""]
    lines += _table(("File", "Holds", "Node sections"), file_rows)
    lines += ["", "Launch files in `launch/` (installed in `share/flexgantry_ros/launch/`: `ros2 launch flexgantry_ros "
              "<file> name:=value ...`, `--show-args` lists the arguments):", ""]
    lines += _table(("File", "Starts", "Arguments"), _launch_files(config_dir.parent / "launch"))
    lines += ["", "Values that differ between the configurations:", ""]
    lines += _table(("Node section", "Parameter", "Unit", *configurations),
                    [(_section(s), f"`{n}`", unit(s, n) or "—", *(_value(v[c]) if c in v else "—"
                                                                       for c in configurations))
                     for s, n, v in differ])
    lines += ["", "Values set alike in every configuration:", ""]
    lines += _table(("Node section", "Parameters"), [(_section(s), ", ".join(p)) for s, p in shared.items()])
    if options:
        lines += ["", "Option files, given after a configuration's files to change the emulated machine:", ""]
        lines += _table(("File", "Sets"), options)

    pattern = _literal(write_new_yaml.__doc__ or "")
    stems = {label: re.sub(r"_\d{8}T\d{6}Z(_\d+)?\.yaml$", "", name) for label, name in suite.result_names.items()}
    stem = stems[PROBE_LABEL].replace(PROBE_LABEL, "<configuration>")
    if FAILURE_KEY not in suite.result_keys:
        raise ReferenceDocsError(f"a failed fit's result file has no key {FAILURE_KEY!r}: {suite.result_keys}")
    always = [k for k in suite.result_keys if k != FAILURE_KEY]
    fit_only = [k for k in suite.fit_keys if k not in always]
    output_dir = next(r.spec.default for r in calibration.params if r.spec.name == "output_dir")
    lines += ["", "Result files, written by `calibration` into its `output_dir` (default `" + output_dir + "`) when "
              "the experiment is done and on every `~/fit`; each result is a new file, never written over an "
              "earlier one:", ""]
    lines += _table(("File", "Content"), [(
        f"`<output_dir>/{pattern}`<br>`<stem>` = `{stem}` (`{stems['']}` when `configuration` is empty)",
        "YAML mapping; a quantity's key ends in its unit. Always: " + ", ".join(f"`{k}`" for k in always)
        + ".<br>After a successful fit also: " + ", ".join(f"`{k}`" for k in fit_only)
        + f".<br>After a failed fit: `{FAILURE_KEY}` (why).")])
    return lines


def _calibration(suite: Suite) -> NodeInfo:
    return next(info for info in suite.nodes if node_class(info.module) is CalibrationNode)


def _section(name: str) -> str:
    return "`/**` (every node)" if name == "/**" else f"`{name}`"


def _literal(doc: str) -> str:
    """The first ``literal`` file name (``*.yaml``) of a docstring."""
    match = re.search(r"``([^`]+\.yaml)``", doc)
    if match is None:
        raise ReferenceDocsError("write_new_yaml's docstring no longer names its file pattern as a ``literal``")
    return match.group(1)


def generate(root: Path | str = ".") -> str:
    """The reference section (without the markers) for the source tree at ``root`` (the README's directory).

    Raises
    ------
    ReferenceDocsError
        The code and what this module documents about it disagree (the message says where).
    """
    root = Path(root)
    suite = inspect_suite(root)
    lines = [GENERATED_NOTE]
    for part in (_nodes_section(suite, root), _topics_section(suite), _qos_section(suite), _services_section(suite),
                 _parameters_section(suite), _files_section(suite, root / "config")):
        lines += ["", *part]
    return "\n".join(lines) + "\n"


def _bounds(text: str) -> tuple[int, int]:
    begin, end = text.find(BEGIN_MARKER), text.find(END_MARKER)
    if begin < 0 or end < begin or text.count(BEGIN_MARKER) != 1 or text.count(END_MARKER) != 1:
        raise ReferenceDocsError(f"the reference file needs one line {BEGIN_MARKER} followed by one line {END_MARKER}")
    return begin + len(BEGIN_MARKER), end


def section_of(text: str) -> str:
    """What the reference file holds between the markers (without the newlines that frame it)."""
    begin, end = _bounds(text)
    return text[begin:end].removeprefix("\n").removesuffix("\n")


def with_section(text: str, section: str) -> str:
    """``text`` with the part between the markers replaced by ``section``."""
    begin, end = _bounds(text)
    return text[:begin] + "\n" + section.removesuffix("\n") + "\n" + text[end:]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python test/readme_tables.py", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", type=Path, metavar="README", help="replace the reference section of this file")
    parser.add_argument("--root", type=Path, help="the package's source tree, where config/ is (default: the "
                        "README's directory with --write, else the current directory)")
    args = parser.parse_args(argv)
    root = args.root or (args.write.resolve().parent if args.write else Path.cwd())
    try:
        section = generate(root)
        if args.write:
            text = args.write.read_text(encoding="utf-8")
            updated = with_section(text, section)
            if updated != text:
                args.write.write_text(updated, encoding="utf-8")
            print(f"{args.write}: reference section {'updated' if updated != text else 'already up to date'}")
        else:
            sys.stdout.write(section)
    except (ReferenceDocsError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
