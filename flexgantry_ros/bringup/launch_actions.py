"""What the package's launch files share: a bring-up (`flexgantry_ros.core.testbench.Testbench`) as launch actions.

Imported by the launch files only (``launch`` and ``launch_ros`` come with a ROS 2 install, not with the pip
wheels): each launch file names its arguments and the function that turns their values into the bring-up, and
`launch_description` declares the arguments and starts, once they are known, one ``launch_ros.actions.Node`` per
node of the bring-up, with its params files in order and its parameters on top.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, List  # noqa: UP035 - launch accepts typing.List[str] as a type, not list[str]

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from flexgantry_ros.bringup.testbench_launch import LaunchArgument
from flexgantry_ros.core.testbench import Testbench
from flexgantry_ros.processes import PACKAGE


def _typed(value: Any) -> ParameterValue:
    """A parameter value with its type stated: launch would otherwise read a string such as ``123`` as a number."""
    return ParameterValue(value, value_type=List[str] if isinstance(value, list) else type(value))  # noqa: UP006


def launch_description(arguments: Sequence[LaunchArgument],
                       bringup: Callable[[Mapping[str, str]], Testbench]) -> LaunchDescription:
    """The launch description of ``bringup``, called with the values of ``arguments`` by name (as text)."""

    def nodes(context: Any, *args: Any, **kwargs: Any) -> list[Node]:
        bench = bringup({a.name: LaunchConfiguration(a.name).perform(context) for a in arguments})
        return [Node(package=PACKAGE, executable=node.executable, name=node.name,
                     **({"namespace": node.namespace} if node.namespace else {}),
                     parameters=[*(str(path) for path in node.params_files),
                                 {name: _typed(value) for name, value in node.overrides.items()}],
                     output="screen")
                for node in bench.nodes]

    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=a.default, description=a.description,
                                **({"choices": list(a.choices)} if a.choices else {}))
          for a in arguments),
        OpaqueFunction(function=nodes),
    ])
