"""One schema for every node's parameters: name, default, unit, allowed range and description, in the core.

A node's parameters are a frozen dataclass whose fields are declared with `param`; the field's metadata holds its
`ParamSpec`. From that one declaration

- the node declares its ROS parameters (descriptors with ranges, read-only; `specs`),
- the ROS-free simulations and the bag calibration build the same object from params files (`from_values`),
- the README's parameter tables and ``<node> --help`` are generated,

so a default, a unit or a range is written once. The ROS name of a field is its own name unless `param` is given
another (dotted names such as ``encoder.resolution`` for grouped parameters)::

    @dataclass(frozen=True)
    class LaserParams:
        sample_period: float = param(0.1, "interval of the readings", "s", 1e-3, 10.0)
        pivot_distance: float = param(0.7096, "EMULATED MACHINE TRUTH: d_G", "m", 0.01, 10.0,
                                      name="truth.pivot_distance")

    specs(LaserParams)                                   # (ParamSpec('sample_period', ...), ...)
    from_values(LaserParams, {"sample_period": 0.05})    # LaserParams(sample_period=0.05, ...)
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from flexgantry_ros.core.errors import ConfigurationError

T = TypeVar("T")

_SPEC = "flexgantry_ros.parameter"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its ROS name, default (which fixes its type), description, unit and allowed values.

    ``low`` and ``high`` bound a number (both or neither), ``choices`` a string. ``read_only`` parameters cannot
    be changed while the node runs.
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True

    def allowed(self) -> str:
        """Human-readable statement of the allowed values."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.low is not None and self.high is not None:
            return f"[{self.low}, {self.high}] {self.unit}".strip()
        if isinstance(self.default, tuple):
            return "a list of " + (type(self.default[0]).__name__ if self.default else "str")
        return f"any {type(self.default).__name__}" + (f" in {self.unit}" if self.unit else "")

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not allowed for this parameter (as rclpy would refuse it), or None.

        A list parameter has a tuple default (a frozen dataclass holds tuples; ROS hands out lists): a list or tuple
        whose items have the type of the default's items is allowed.
        """
        if isinstance(self.default, tuple):
            item = type(self.default[0]) if self.default else str
            if not isinstance(value, list | tuple) or not all(type(v) is item for v in value):
                return f"expected a list of {item.__name__} like its default {list(self.default)!r}"
            return None
        if type(value) is not type(self.default):
            hint = " (write 4.0, not 4, for a floating-point parameter)" if isinstance(self.default, float) else ""
            return f"expected a {type(self.default).__name__} like its default {self.default!r}{hint}"
        if self.choices and value not in self.choices:
            return f"expected {self.allowed()}"
        if (self.low is not None and self.high is not None and not isinstance(value, bool)
                and isinstance(value, int | float) and not self.low <= value <= self.high):
            return f"outside its allowed range {self.allowed()}"
        return None


def param(default: Any, description: str, unit: str = "", low: float | None = None, high: float | None = None, *,
          choices: tuple[str, ...] = (), name: str = "", read_only: bool = True) -> Any:
    """A dataclass field that is a node parameter (see module docstring); ``name``: its ROS name if not the field's."""
    spec = ParamSpec(name, default, description, unit, low, high, choices, read_only)
    if isinstance(default, list):  # an array parameter: every instance gets its own copy of the default
        return field(default_factory=lambda: list(default), metadata={_SPEC: spec})
    return field(default=default, metadata={_SPEC: spec})


def _fields(cls: type) -> list[tuple[str, ParamSpec]]:
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a parameter dataclass")
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_SPEC)
        if spec is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with param()")
        out.append((f.name, spec if spec.name else dataclasses.replace(spec, name=f.name)))
    return out


def specs(cls: type) -> tuple[ParamSpec, ...]:
    """The parameters of a parameter dataclass, in field order, with their ROS names."""
    return tuple(spec for _, spec in _fields(cls))


def defaults(cls: type) -> dict[str, Any]:
    """``{ROS name: default}`` of a parameter dataclass."""
    return {spec.name: spec.default for spec in specs(cls)}


def from_values(cls: type[T], values: Mapping[str, Any], where: str = "") -> T:
    """Build a parameter dataclass from values by ROS name (params-file sections, a node's declared values).

    Names the dataclass does not have are ignored (a params section may hold other nodes' parameters); missing
    ones take their defaults.

    Raises
    ------
    ConfigurationError
        A value has another type than its default, or is outside its range or choices; the message names the
        parameter and ``where`` (e.g. the node's name).
    """
    kwargs = {}
    for field_name, spec in _fields(cls):
        value = values.get(spec.name, spec.default)
        problem = spec.problem(value)
        if problem is not None:
            of = f" of {where}" if where else ""
            raise ConfigurationError(f"parameter '{spec.name}'{of} = {value!r} is invalid: {problem}")
        kwargs[field_name] = tuple(value) if isinstance(spec.default, tuple) else value
    return cls(**kwargs)


def to_values(obj: Any) -> dict[str, Any]:
    """``{ROS name: value}`` of a parameter dataclass instance."""
    return {spec.name: getattr(obj, field_name) for field_name, spec in _fields(type(obj))}


def _name_pattern(name: str) -> re.Pattern[str]:
    """A node-name pattern of a params file as a regex: ``/**`` is any number of tokens, ``*`` one token."""
    parts = re.split(r"(/\*\*|\*)", name)
    regex = "".join("(/[^/]+)*" if p == "/**" else "[^/]+" if p == "*" else re.escape(p) for p in parts)
    return re.compile(regex)


def node_parameters(sections: Mapping[str, Mapping[str, Any]], node_fqn: str) -> dict[str, Any]:
    """The parameter values a node gets from `load_params_files` output.

    Every section whose name matches ``node_fqn`` (exactly or by wildcard: ``/**`` any namespace, ``*`` one name)
    contributes, in the sections' order, later ones replacing earlier values, as rclpy applies them.
    """
    values: dict[str, Any] = {}
    for name, params in sections.items():
        if _name_pattern(name).fullmatch(node_fqn):
            values.update(params)
    return values
