"""Stand-ins of the Jazzy launch API, to run the installed launch files' ``generate_launch_description()`` here.

ROS 2's ``launch`` and ``launch_ros`` are not on PyPI for Jazzy (only a ROS 2 install has them), so a test puts
minimal stand-ins of what the launch files use (``launch.LaunchDescription``, ``launch.actions.DeclareLaunchArgument``
and ``OpaqueFunction``, ``launch.substitutions.LaunchConfiguration``, ``launch_ros.actions.Node``,
``launch_ros.parameter_descriptions.ParameterValue``) into ``sys.modules`` (`load_launch_file`); they record the
actions and their arguments. `launched` evaluates a description with given argument values, as ``ros2 launch``
does, and `command_line` turns a recorded Node into the command line launch_ros would execute.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml

from flexgantry_ros.processes import package_executable, package_share


class _Action:
    """A recorded action: its positional and keyword arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


class LaunchDescription(_Action):
    pass


class DeclareLaunchArgument(_Action):
    def __init__(self, name: str, *, default_value: str | None = None, description: str = "",
                 choices: list[str] | None = None) -> None:
        super().__init__(name, default_value=default_value, description=description, choices=choices)


class OpaqueFunction(_Action):
    def __init__(self, *, function: Any, args: Any = None, kwargs: Any = None) -> None:
        super().__init__(function=function, args=args or [], kwargs=kwargs or {})


class LaunchConfiguration:
    def __init__(self, variable_name: str, *, default: str | None = None) -> None:
        self.variable_name, self.default = variable_name, default

    def perform(self, context: Any) -> str:
        return context.launch_configurations[self.variable_name]


class Node(_Action):
    def __init__(self, *, executable: str, package: str | None = None, name: str | None = None,
                 namespace: str | None = None, parameters: list[Any] | None = None, **kwargs: Any) -> None:
        super().__init__(executable=executable, package=package, name=name, namespace=namespace,
                         parameters=parameters or [], **kwargs)


class ParameterValue:
    def __init__(self, value: Any, *, value_type: Any = None) -> None:
        self.value, self.value_type = value, value_type


STAND_INS = {
    "launch": {"LaunchDescription": LaunchDescription},
    "launch.actions": {"DeclareLaunchArgument": DeclareLaunchArgument, "OpaqueFunction": OpaqueFunction},
    "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
    "launch_ros": {},
    "launch_ros.actions": {"Node": Node},
    "launch_ros.parameter_descriptions": {"ParameterValue": ParameterValue},
}

#: The package's module that imports launch for the launch files: imported again with the stand-ins in place.
LAUNCH_ACTIONS = "flexgantry_ros.bringup.launch_actions"


def load_launch_file(monkeypatch: pytest.MonkeyPatch, name: str) -> types.ModuleType:
    """The installed launch file ``share/flexgantry_ros/launch/<name>``, imported with the stand-ins."""
    for module_name, attributes in STAND_INS.items():
        module = types.ModuleType(module_name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, module_name, module)
    monkeypatch.delitem(sys.modules, LAUNCH_ACTIONS, raising=False)
    path = package_share() / "launch" / name
    assert path.is_file(), f"{path} is not installed (setup.py data_files)"
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py").replace(".", "_"), path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def launched(launch_file: types.ModuleType, names: Sequence[str], **arguments: str) -> list[Node]:
    """The Node actions of ``ros2 launch flexgantry_ros <launch file> name:=value ...``; ``names``: the launch
    arguments the file must declare, in order."""
    description = launch_file.generate_launch_description()
    declared = [e for e in description.args[0] if isinstance(e, DeclareLaunchArgument)]
    (opaque,) = [e for e in description.args[0] if isinstance(e, OpaqueFunction)]
    assert [d.args[0] for d in declared] == list(names)
    configurations = {d.args[0]: d.kwargs["default_value"] for d in declared}
    unknown = set(arguments) - set(configurations)
    assert not unknown, f"not launch arguments: {unknown}"
    configurations.update(arguments)
    context = types.SimpleNamespace(launch_configurations=configurations)
    return opaque.kwargs["function"](context, *opaque.kwargs["args"], **opaque.kwargs["kwargs"])


def from_launch(node: Node) -> dict[str, Any]:
    """Executable, namespace, params files and parameters of a launched node."""
    *files, values = node.kwargs["parameters"]
    assert all(isinstance(f, str) for f in files) and isinstance(values, dict)
    for value in values.values():
        # Every value typed, as launch would otherwise read a string such as "1e3" or "123" as a number.
        assert isinstance(value, ParameterValue) and value.value_type is not None
        expected = list if getattr(value.value_type, "__origin__", None) is list else value.value_type
        assert isinstance(value.value, expected), (value.value, value.value_type)
    assert node.kwargs["package"] == "flexgantry_ros" and node.kwargs["name"] == node.kwargs["executable"]
    return {"executable": node.kwargs["executable"], "namespace": node.kwargs["namespace"] or "",
            "files": files, "parameters": {name: v.value for name, v in values.items()}}


def label(node: Node) -> str:
    """A launched node's fully qualified name as a file or process label (``y1_drive_emulator``)."""
    return f"{node.kwargs['namespace'] or ''}/{node.kwargs['name']}".strip("/").replace("/", "_")


def _params_file(node: Node, folder: Path) -> Path:
    """The params file launch_ros writes for a node's dict of parameters: under its fully qualified name."""
    values = {name: value.value for name, value in node.kwargs["parameters"][-1].items()}
    fqn = f"{node.kwargs['namespace'] or ''}/{node.kwargs['name']}"
    path = folder / f"launch_params_{label(node)}.yaml"
    path.write_text(yaml.dump({fqn: {"ros__parameters": values}}, default_flow_style=False), encoding="utf-8")
    return path


def command_line(node: Node, env: Mapping[str, str], folder: Path) -> list[str]:
    """The command line launch_ros runs for ``node``: the executable, its name and namespace, ``--params-file`` per
    file and the parameters as one more params file (written into ``folder``) under the node's name."""
    name, namespace = node.kwargs["name"], node.kwargs["namespace"] or ""
    argv = [str(package_executable(node.kwargs["executable"], env)), "--ros-args", "-r", f"__node:={name}",
            *(["-r", f"__ns:={namespace}"] if namespace else [])]
    for path in [*node.kwargs["parameters"][:-1], _params_file(node, folder)]:
        argv += ["--params-file", str(path)]
    return argv
