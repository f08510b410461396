"""One schema for every node's parameters: name, default, unit, allowed range and description, in the core.

A node's parameters are a frozen dataclass whose fields are declared with `param`; the field's metadata holds its
`ParamSpec`. From that one declaration

- the node declares its ROS parameters (descriptors with ranges, read-only; `specs`),
- the ROS-free simulations and the bag calibration build the same object from params files (`from_values`),
- the parameter tables of doc/reference.md and ``<node> --help`` are generated,

so a default, a unit or a range is written once. The ROS name of a field is its own name unless `param` is given
another (dotted names such as ``truth.pivot_distance``)::

    @dataclass(frozen=True)
    class LaserParams:
        sample_period: float = param(0.1, "interval of the readings", "s", 1e-3, 10.0)
        pivot_distance: float = param(TABLE1["1a"].pivot_distance, "EMULATED MACHINE TRUTH: d_G", "m", 0.01, 10.0,
                                      name="truth.pivot_distance")

    specs(LaserParams)                                   # (ParamSpec('sample_period', ...), ...)
    from_values(LaserParams, {"sample_period": 0.05})    # LaserParams(sample_period=0.05, ...)

A domain object declares its own parameters the same way, and a node's parameters nest it with `group` instead of
restating them: the group's fields are parameters of the node, named ``<prefix>.<field>`` (a ``name`` given to
`param` is the whole ROS name and takes no prefix; an empty prefix keeps the field names)::

    @dataclass(frozen=True)
    class EncoderParams:
        resolution: float = param(1e-9, "encoder resolution", "m", 1e-12, 1e-3)     # encoder.resolution
        harmonics: int = fixed(3)                                                  # not a parameter

    @dataclass(frozen=True)
    class DriveEmulatorParams:
        encoder: EncoderParams = group(EncoderParams, "encoder")

A component that serves several axes declares its parameters once and `per_axis` maps them over the axes (as
generate_parameter_library's ``__map_`` does): the field holds a read-only ``{key: group}``, the parameters are named
``<prefix>.<key>.<field>`` (``<key>.<field>`` for an empty prefix), and ``{key}`` and ``{KEY}`` (upper case) in a
string default or a description stand for the key::

    @dataclass(frozen=True)
    class AxisSymbols:
        position: str = param("GVL.f{KEY}Position", "{key}: PLC symbol of the position")    # y1.position, ...

    @dataclass(frozen=True)
    class BridgeParams:
        axes: Mapping[str, AxisSymbols] = per_axis(AxisSymbols, ("y1", "y2", "x3"))
        # p.axes["y2"].position == "GVL.fY2Position"

A field declared with `fixed` is not a parameter: it keeps its default when the object is built from values.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeVar, cast, get_args

from flexgantry_ros.core.errors import ConfigurationError

T = TypeVar("T")

#: Start of the description of a parameter that only the emulators read: what the emulated machine really is.
TRUTH = "EMULATED MACHINE TRUTH: "

_SPEC = "flexgantry_ros.parameter"
_GROUP = "flexgantry_ros.parameter_group"
_FIXED = "flexgantry_ros.not_a_parameter"
_MAP = "flexgantry_ros.parameter_map"
_KEY = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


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
    """A dataclass field that is a node parameter (see module docstring); ``name``: its whole ROS name if not the
    field's (a group's prefix does not apply to it)."""
    spec = ParamSpec(name, default, description, unit, low, high, choices, read_only)
    if isinstance(default, list):  # an array parameter: every instance gets its own copy of the default
        return field(default_factory=lambda: list(default), metadata={_SPEC: spec})
    return field(default=default, metadata={_SPEC: spec})


def group(cls: type[T], prefix: str = "") -> Any:
    """A dataclass field holding a nested parameter dataclass ``cls``, whose parameters are named
    ``<prefix>.<field>`` (the field names alone for an empty prefix); its default is ``cls()``."""
    _leaves(cls, "")  # a group of a class that is not a parameter dataclass fails at the declaration
    return field(default_factory=cls, metadata={_GROUP: prefix})


def per_axis(cls: type[T], keys: tuple[str, ...], prefix: str = "") -> Any:
    """A dataclass field holding a read-only ``{key: cls}`` for each of ``keys`` in order, whose parameters are named
    ``<prefix>.<key>.<field>`` (``<key>.<field>`` for an empty prefix); ``{key}`` and ``{KEY}`` in ``cls``'s string
    defaults and descriptions become the key and its upper case. Its default holds each key's defaults."""
    if not keys or len(set(keys)) != len(keys) or not all(_KEY.fullmatch(key) for key in keys):
        raise TypeError(f"per_axis({cls.__name__}) keys {keys!r} are invalid: expected distinct names like 'y1'")
    for key in keys:
        _leaves(cls, key, key)  # a map of a class that is not a parameter dataclass fails at the declaration

    def default() -> Mapping[str, T]:
        return MappingProxyType({key: cast("T", _build(cls, _members(cls, key, key), {}, "")) for key in keys})

    return field(default_factory=default, metadata={_MAP: (cls, tuple(keys), prefix)})


def fixed(default: Any = dataclasses.MISSING) -> Any:
    """A field of a parameter dataclass that is not a parameter: built from values, it keeps ``default``. Without a
    default it is a keyword-only field that the code sets (a subclass's plant quantity, say); `from_values` cannot
    build such a class."""
    if default is dataclasses.MISSING:
        return field(kw_only=True, metadata={_FIXED: True})
    return field(default=default, metadata={_FIXED: True})


@dataclass(frozen=True)
class _Leaf:
    """A parameter of a (possibly nested) parameter dataclass: the field path to it and its spec."""

    path: tuple[str, ...]
    spec: ParamSpec


@dataclass(frozen=True)
class _Group:
    """A nested parameter dataclass: its field name, class and the leaves and groups in it."""

    field_name: str
    cls: type
    members: tuple[_Leaf | _Group | _Map, ...]


@dataclass(frozen=True)
class _Map:
    """A `per_axis` field: its field name, class and each key's members."""

    field_name: str
    cls: type
    keyed: tuple[tuple[str, tuple[_Leaf | _Group | _Map, ...]], ...]


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix and name else prefix or name


def _keyed(spec: ParamSpec, key: str | None) -> ParamSpec:
    """``spec`` with ``{key}`` and ``{KEY}`` replaced in a string default and the description (inside a map)."""
    if key is None:
        return spec
    fill = {"key": key, "KEY": key.upper()}
    default = spec.default.format_map(fill) if isinstance(spec.default, str) else spec.default
    return dataclasses.replace(spec, default=default, description=spec.description.format_map(fill))


def _members(cls: type, prefix: str, key: str | None = None) -> tuple[_Leaf | _Group | _Map, ...]:
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a parameter dataclass")
    out: list[_Leaf | _Group | _Map] = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_SPEC)
        if spec is not None:
            name = spec.name or _join(prefix, f.name)
            out.append(_Leaf((f.name,), dataclasses.replace(_keyed(spec, key), name=name)))
        elif _GROUP in f.metadata:
            nested: type = f.default_factory  # type: ignore[assignment]
            if f.type not in (nested, nested.__name__):
                raise TypeError(f"{cls.__name__}.{f.name} is annotated {f.type!r} but groups {nested.__name__}")
            out.append(_Group(f.name, nested, _members(nested, _join(prefix, f.metadata[_GROUP]), key)))
        elif _MAP in f.metadata:
            mapped: type = f.metadata[_MAP][0]
            keys, inner = f.metadata[_MAP][1:]
            if f.type != f"Mapping[str, {mapped.__name__}]" and get_args(f.type) != (str, mapped):
                raise TypeError(f"{cls.__name__}.{f.name} is annotated {f.type!r} but maps {mapped.__name__}: "
                                f"expected Mapping[str, {mapped.__name__}]")
            out.append(_Map(f.name, mapped, tuple(
                (k, _members(mapped, _join(_join(prefix, inner), k), k)) for k in keys)))
        elif not f.metadata.get(_FIXED):
            raise TypeError(f"{cls.__name__}.{f.name} is declared with neither param(), group(), per_axis() nor "
                            "fixed()")
    return tuple(out)


def _leaves(cls: type, prefix: str, key: str | None = None) -> list[_Leaf]:
    """Every parameter of ``cls`` and its groups, in field order (depth first).

    Raises
    ------
    TypeError
        A field is declared with neither `param`, `group` nor `fixed`, or two parameters have one ROS name.
    """
    out: list[_Leaf] = []

    def walk(members: tuple[_Leaf | _Group | _Map, ...], path: tuple[str, ...]) -> None:
        for member in members:
            if isinstance(member, _Leaf):
                out.append(_Leaf(path + member.path, member.spec))
            elif isinstance(member, _Group):
                walk(member.members, (*path, member.field_name))
            else:
                for k, keyed in member.keyed:
                    walk(keyed, (*path, member.field_name, k))

    walk(_members(cls, prefix, key), ())
    seen: dict[str, str] = {}
    for leaf in out:
        where = ".".join(leaf.path)
        if leaf.spec.name in seen:
            raise TypeError(f"{cls.__name__} declares the ROS parameter '{leaf.spec.name}' twice: as "
                            f"{seen[leaf.spec.name]} and as {where}")
        seen[leaf.spec.name] = where
    return out


def is_parameter_class(cls: type) -> bool:
    """Whether ``cls`` is a dataclass with a field declared by `param`, `group` or `per_axis` (a parameter
    dataclass)."""
    return isinstance(cls, type) and dataclasses.is_dataclass(cls) and any(
        key in f.metadata for f in dataclasses.fields(cls) for key in (_SPEC, _GROUP, _MAP))


def field_spec(f: dataclasses.Field[Any]) -> ParamSpec | None:
    """The `ParamSpec` of a dataclass field declared by `param` (its ROS name as declared: empty for the field's
    own name), None for any other field."""
    spec = f.metadata.get(_SPEC)
    return spec if isinstance(spec, ParamSpec) else None


def is_parameter_field(f: dataclasses.Field[Any]) -> bool:
    """Whether a dataclass field is declared by `param`, `group`, `per_axis` or `fixed` (not a plain field)."""
    return any(key in f.metadata for key in (_SPEC, _GROUP, _MAP, _FIXED))


def specs(cls: type) -> tuple[ParamSpec, ...]:
    """The parameters of a parameter dataclass, its groups and maps, in field order (a map key by key), with their
    ROS names."""
    return tuple(leaf.spec for leaf in _leaves(cls, ""))


def defaults(cls: type) -> dict[str, Any]:
    """``{ROS name: default}`` of a parameter dataclass."""
    return {spec.name: spec.default for spec in specs(cls)}


def from_values(cls: type[T], values: Mapping[str, Any], where: str = "") -> T:
    """Build a parameter dataclass, its groups and maps included, from values by ROS name (params-file sections, a
    node's declared values).

    Names the dataclass does not have are ignored (a params section may hold other nodes' parameters); missing
    ones take their defaults.

    Raises
    ------
    ConfigurationError
        A value has another type than its default, or is outside its range or choices; the message names the
        parameter and ``where`` (e.g. the node's name). Or a dataclass (a group too) refuses the combination.
    """
    _leaves(cls, "")  # the ROS names are unique
    return cast("T", _build(cls, _members(cls, ""), values, where))


def _build(cls: type, members: tuple[_Leaf | _Group | _Map, ...], values: Mapping[str, Any], where: str) -> Any:
    kwargs: dict[str, Any] = {}
    for member in members:
        if isinstance(member, _Group):
            kwargs[member.field_name] = _build(member.cls, member.members, values, where)
            continue
        if isinstance(member, _Map):
            kwargs[member.field_name] = MappingProxyType(
                {k: _build(member.cls, keyed, values, where) for k, keyed in member.keyed})
            continue
        spec = member.spec
        value = values.get(spec.name, spec.default)
        problem = spec.problem(value)
        if problem is not None:
            of = f" of {where}" if where else ""
            raise ConfigurationError(f"parameter '{spec.name}'{of} = {value!r} is invalid: {problem}")
        kwargs[member.path[0]] = tuple(value) if isinstance(spec.default, tuple) else value
    return cls(**kwargs)


def to_values(obj: Any) -> dict[str, Any]:
    """``{ROS name: value}`` of a parameter dataclass instance, its groups and maps included."""
    out: dict[str, Any] = {}
    for leaf in _leaves(type(obj), ""):
        value = obj
        for name in leaf.path:
            value = value[name] if isinstance(value, Mapping) else getattr(value, name)
        out[leaf.spec.name] = value
    return out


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
