"""The parameter schema: one declaration gives the ROS names, defaults, ranges and the typed object."""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

import flexgantry_ros.core
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.joints import CONFIGURATIONS
from flexgantry_ros.core.paper import TABLE1
from flexgantry_ros.core.parameters import (
    ParamSpec,
    defaults,
    field_spec,
    fixed,
    from_values,
    group,
    is_parameter_class,
    is_parameter_field,
    node_parameters,
    param,
    per_axis,
    specs,
    to_values,
)


@dataclass(frozen=True)
class Example:
    period: float = param(0.1, "interval", "s", 1.0e-3, 10.0)
    resolution: float = param(1.0e-9, "step of the reading", "m", 1.0e-12, 1.0e-3, name="encoder.resolution")
    axis: str = param("y1", "which axis", choices=("y1", "y2"))
    count: int = param(3, "how many", "", 1, 10)
    enabled: bool = param(False, "on or off")


def test_specs_carry_ros_names_in_field_order() -> None:
    names = [s.name for s in specs(Example)]
    assert names == ["period", "encoder.resolution", "axis", "count", "enabled"]
    assert specs(Example)[1] == ParamSpec("encoder.resolution", 1.0e-9, "step of the reading", "m", 1.0e-12, 1.0e-3)
    assert defaults(Example)["encoder.resolution"] == 1.0e-9


def test_from_values_takes_ros_names_and_defaults() -> None:
    p = from_values(Example, {"encoder.resolution": 1.0e-8, "other_node_parameter": 5})
    assert p == Example(resolution=1.0e-8)
    assert to_values(p)["encoder.resolution"] == 1.0e-8


@pytest.mark.parametrize(("values", "says"), [
    ({"period": 1}, "expected a float"),
    ({"count": 2.0}, "expected a int"),
    ({"enabled": 1}, "expected a bool"),
    ({"period": 20.0}, "outside its allowed range [0.001, 10.0] s"),
    ({"count": 0}, "outside its allowed range"),
    ({"axis": "x9"}, "expected one of y1, y2"),
])
def test_from_values_refuses_what_rclpy_refuses(values: dict[str, object], says: str) -> None:
    with pytest.raises(ConfigurationError, match="of /node") as caught:
        from_values(Example, values, "/node")
    assert says in str(caught.value) and next(iter(values)) in str(caught.value)


def test_a_field_without_param_is_an_error() -> None:
    @dataclass(frozen=True)
    class Bad:
        x: float = 1.0

    with pytest.raises(TypeError, match="Bad.x"):
        specs(Bad)


def test_the_recorder_and_player_parameters_take_lists_and_refuse_what_the_nodes_refused() -> None:
    from flexgantry_ros.core.io.bag_params import PlayerParams, RecorderParams

    recorder = from_values(RecorderParams, {"topics": ["/a", "/b"]}, "/recorder")
    assert recorder.topics == ("/a", "/b") and recorder.wanted == {"/a", "/b"}
    assert recorder.selects("/a") and not recorder.selects("/c")
    every = from_values(RecorderParams, {}, "/recorder")
    assert every.wanted == frozenset() and every.selects("/c") and not every.selects("/rosout")
    with pytest.raises(ConfigurationError, match=r"parameter 'topics' of /recorder = \[1\] is invalid: expected a "
                                                 r"list of str"):
        from_values(RecorderParams, {"topics": [1]}, "/recorder")
    with pytest.raises(ConfigurationError, match=r"'topics' and 'exclude' take absolute topic names, got \['a'\]"):
        from_values(RecorderParams, {"exclude": ["a"]}, "/recorder")
    with pytest.raises(ConfigurationError, match="parameter 'output_dir' is empty"):
        from_values(RecorderParams, {"output_dir": " "}, "/recorder")
    with pytest.raises(ConfigurationError, match="parameter 'bag' is empty"):
        from_values(PlayerParams, {}, "/player")
    player = from_values(PlayerParams, {"bag": "b", "wait_for_subscribers": ["/clock", ""]}, "/player")
    assert player.waits_for == ["/clock"] and not player.selects("/clock") and player.selects("/yaw")


@dataclass(frozen=True)
class Scale:
    resolution: float = param(1.0e-9, "step of the reading", "m", 1.0e-12, 1.0e-3)
    accuracy: float = param(5.0e-6, "bound of the error", "m", 0.0, 1.0e-3, name="truth.encoder_accuracy")
    harmonics: int = fixed(3)

    def __post_init__(self) -> None:
        if self.accuracy > 1.0e4 * self.resolution:
            raise ConfigurationError(f"accuracy = {self.accuracy!r} m is invalid: expected at most 10000 steps")


@dataclass(frozen=True)
class Limits:
    following_error_limit: float = param(1.0e-3, "largest following error", "m", 0.0, 1.0)


@dataclass(frozen=True)
class Axis:
    period: float = param(0.05, "frame length", "s", 1.0e-3, 1.0)
    encoder: Scale = group(Scale, "encoder")
    limits: Limits = group(Limits)


def test_a_group_contributes_its_parameters_with_its_prefix_in_field_order() -> None:
    assert [s.name for s in specs(Axis)] == ["period", "encoder.resolution", "truth.encoder_accuracy",
                                             "following_error_limit"]
    assert defaults(Axis) == {"period": 0.05, "encoder.resolution": 1.0e-9, "truth.encoder_accuracy": 5.0e-6,
                              "following_error_limit": 1.0e-3}
    p = from_values(Axis, {"encoder.resolution": 1.0e-8, "following_error_limit": 0.0, "harmonics": 7})
    assert p == Axis(encoder=Scale(resolution=1.0e-8), limits=Limits(following_error_limit=0.0))
    assert p.encoder.harmonics == 3  # fixed: not a parameter, whatever the values say
    assert to_values(p) == {**defaults(Axis), "encoder.resolution": 1.0e-8, "following_error_limit": 0.0}
    assert from_values(Axis, to_values(p)) == p
    assert Axis() == from_values(Axis, {})


def test_a_group_refuses_by_the_ros_name_and_with_its_own_checks() -> None:
    with pytest.raises(ConfigurationError, match=r"parameter 'encoder.resolution' of /y1 = 1 is invalid"):
        from_values(Axis, {"encoder.resolution": 1}, "/y1")
    with pytest.raises(ConfigurationError, match="accuracy = 0.001 m is invalid"):
        from_values(Axis, {"truth.encoder_accuracy": 1.0e-3, "encoder.resolution": 1.0e-12}, "/y1")


def test_a_nest_that_declares_one_ros_name_twice_is_refused() -> None:
    @dataclass(frozen=True)
    class Twice:
        following_error_limit: float = param(2.0e-3, "again", "m", 0.0, 1.0)
        limits: Limits = group(Limits)

    with pytest.raises(TypeError, match="'following_error_limit' twice: as following_error_limit and as "
                                        "limits.following_error_limit"):
        specs(Twice)
    with pytest.raises(TypeError, match="twice"):
        from_values(Twice, {})


def test_a_group_of_a_class_that_is_not_a_parameter_dataclass_is_refused() -> None:
    @dataclass(frozen=True)
    class Plain:
        x: float = 1.0

    with pytest.raises(TypeError, match="Plain.x is declared with neither"):
        group(Plain, "plain")


def _core_dataclasses() -> list[type]:
    """Every dataclass defined in flexgantry_ros.core (all its modules imported)."""
    found: dict[str, type] = {}
    for info in pkgutil.walk_packages(flexgantry_ros.core.__path__, "flexgantry_ros.core."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[name] for name in sorted(found)]


CORE_DATACLASSES = _core_dataclasses()
PARAMETER_CLASSES = [cls for cls in CORE_DATACLASSES if is_parameter_class(cls)]

#: Plain fields that still restate a parameter's default (see the test below), by ``(class, field)``: the
#: components not yet declaring their parameters on their domain objects (issue 21). A component converted
#: removes its entries; an entry that no longer restates anything fails the test, so the list stays exact.
KNOWN_RESTATED = {
    ("CorrectionTable", "travel_max"), ("CorrectionTable", "travel_min"),
    ("SweepParams", "dwell"), ("SweepParams", "grid"), ("SweepParams", "repetitions"),
    ("SweepParams", "start_delay"), ("SweepParams", "travel_max"), ("SweepParams", "travel_min"),
    ("SweepParams", "x3"),
    ("StepProfileParams", "dwell"), ("StepProfileParams", "grid"), ("StepProfileParams", "max_acceleration"),
    ("StepProfileParams", "max_velocity"), ("StepProfileParams", "repetitions"),
    ("StepProfileParams", "start_delay"), ("StepProfileParams", "x3"), ("StepProfileParams", "x_lin"),
    ("StepProfileParams", "x_rel_max"), ("StepProfileParams", "x_rel_step"),
    ("SweepParams", "count"), ("SweepParams", "interval"), ("SweepParams", "irregularity"),
    ("SweepParams", "overrun"), ("SweepParams", "overrun_dwell"), ("SweepParams", "start"), ("SweepParams", "x_rel"),
    ("Link", "monolithic"),
    ("ExportOptions", "resolution"), ("ExportOptions", "unit"),
    ("ClockOptions", "end_time"), ("ClockOptions", "rate"), ("Recording", "storage"),
    ("PhaseEvent", "profile"), ("Provenance", "configuration"), ("Joint", "name"), ("Link", "name"),
}


def test_the_walk_finds_every_node_schema_and_the_drive_emulators_groups() -> None:
    names = {cls.__name__ for cls in PARAMETER_CLASSES}
    assert {"DriveEmulatorParams", "ServoParams", "EncoderParams", "ProtectionParams", "LaserInterferometerParams",
            "CalibrationParams", "TrajectoryGeneratorParams", "SimClockParams", "RecorderParams", "PlayerParams",
            "TwinCatBridgeParams"} <= names


@pytest.mark.parametrize("cls", PARAMETER_CLASSES, ids=lambda cls: cls.__name__)
def test_every_parameter_class_declares_every_field_and_each_ros_name_once_in_its_nest(cls: type) -> None:
    """`specs` walks the class and its groups: it refuses a field declared with neither param(), group() nor
    fixed() (a plain field in a parameter class would be a second, silent default) and a ROS name that two
    fields of one nest declare (two defaults for one parameter, one of them never read)."""
    assert specs(cls)


def _equal(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b


def test_no_dataclass_of_the_core_restates_the_default_of_a_parameter() -> None:
    """No default written twice: a plain field (declared with neither param(), group() nor fixed()) of any core
    dataclass must not carry the default of a parameter it mirrors.

    A plain field mirrors a parameter when it has the parameter's field name, the last part of its ROS name
    (``resolution`` of ``encoder.resolution``) or the last part of a prefixed field name
    (``max_error_slope`` of ``encoder_max_error_slope``), and restates it when its default is the parameter's
    (same type, same value). A same-named field with another default is taken for another quantity (a laser's
    resolution is not an encoder's): matching by name alone would flag every homonym. Within a nest a mirror
    cannot differ: the domain object declares the parameter itself (`group`), so there is no second field.

    Before the drive emulator nested its drive, encoder and protection, this failed on the 14 motor, friction,
    tuning and cycle-time defaults of DriveParams, on EncoderParams.max_error_slope and on both limits of
    ProtectionParams. The remaining components are listed in `KNOWN_RESTATED`.
    """
    declared: dict[str, list[tuple[str, Any]]] = {}
    for cls in PARAMETER_CLASSES:
        for f in dataclasses.fields(cls):
            spec = field_spec(f)
            if spec is None:
                continue
            where = f"{cls.__name__}.{f.name}"
            for name in {f.name, (spec.name or f.name).rsplit(".", 1)[-1], f.name.rsplit("_", 1)[-1]}:
                declared.setdefault(name, []).append((where, spec.default))
            for cut in range(1, f.name.count("_") + 1):
                declared.setdefault(f.name.split("_", cut)[-1], []).append((where, spec.default))
    restated: dict[tuple[str, str], list[str]] = {}
    for cls in CORE_DATACLASSES:
        for f in dataclasses.fields(cls):
            if is_parameter_field(f) or f.default is dataclasses.MISSING:
                continue
            same = sorted({where for where, default in declared.get(f.name, []) if _equal(default, f.default)})
            if same:
                restated[(cls.__name__, f.name)] = same
    new = {key: value for key, value in restated.items() if key not in KNOWN_RESTATED}
    assert not new, f"plain fields restate parameter defaults (declare them with param() and group()): {new}"
    assert not KNOWN_RESTATED - set(restated), f"no longer restated, remove from KNOWN_RESTATED: " \
                                                 f"{sorted(KNOWN_RESTATED - set(restated))}"


@pytest.mark.parametrize("configuration", sorted(TABLE1))
def test_the_design_files_and_the_joint_model_state_table_1(configuration: str) -> None:
    """Table 1 (`flexgantry_ros.core.paper.TABLE1`) is the one place of the design d_G and l_G: the joint model
    takes its configurations from it, and each design file (what an operator edits) states the same numbers."""
    row = TABLE1[configuration]
    assert CONFIGURATIONS[configuration].pivot_distance == row.pivot_distance
    assert CONFIGURATIONS[configuration].links == row.links
    design = Path(__file__).parents[2] / "config" / f"{configuration}.yaml"
    values = node_parameters(load_params_files([design]), "/calibration")
    assert (values["design.pivot_distance"], values["design.pivot_offset"]) == (row.pivot_distance, row.pivot_offset)


@dataclass(frozen=True)
class Symbols:
    position: str = param("GVL_Flexgantry.f{KEY}Position", "{key}: PLC symbol of the actual position")
    velocity: str = param("", "{key}: PLC symbol of the velocity; empty: not read")
    scale: float = param(1.0, "factor of {key}", "", 1.0e-9, 1.0e9)
    limits: Limits = group(Limits, "limits")


@dataclass(frozen=True)
class Bridge:
    cycle_time: float = param(0.01, "interval of the reads", "s", 1.0e-3, 10.0)
    axes: Mapping[str, Symbols] = per_axis(Symbols, ("y1", "y2", "x3"))


def test_a_map_declares_a_group_once_for_each_key_with_the_key_in_its_names_defaults_and_descriptions() -> None:
    assert [s.name for s in specs(Bridge)] == ["cycle_time"] + [
        f"{axis}.{name}" for axis in ("y1", "y2", "x3")
        for name in ("position", "velocity", "scale", "limits.following_error_limit")]
    spec = {s.name: s for s in specs(Bridge)}
    assert spec["y2.position"] == ParamSpec("y2.position", "GVL_Flexgantry.fY2Position",
                                            "y2: PLC symbol of the actual position")
    assert spec["x3.scale"].description == "factor of x3" and spec["x3.scale"].low == 1.0e-9
    p = from_values(Bridge, {"y2.position": "MAIN.fPos", "x3.limits.following_error_limit": 0.5, "y1.scale": 2.0})
    assert list(p.axes) == ["y1", "y2", "x3"]
    with pytest.raises(TypeError):
        p.axes["y1"] = Symbols()  # type: ignore[index]  # a frozen snapshot: the map is read-only too
    assert p.axes["y2"] == Symbols(position="MAIN.fPos")
    assert p.axes["y1"] == Symbols(position="GVL_Flexgantry.fY1Position", scale=2.0)
    assert p.axes["x3"].limits == Limits(following_error_limit=0.5)
    assert to_values(p) == {**defaults(Bridge), "y2.position": "MAIN.fPos", "x3.limits.following_error_limit": 0.5,
                            "y1.scale": 2.0}
    assert from_values(Bridge, to_values(p)) == p
    assert Bridge() == from_values(Bridge, {})
    with pytest.raises(ConfigurationError, match=r"parameter 'x3.scale' of /bridge = 0.0 is invalid: outside"):
        from_values(Bridge, {"x3.scale": 0.0}, "/bridge")


def test_a_map_with_a_prefix_and_a_map_that_is_refused() -> None:
    @dataclass(frozen=True)
    class Prefixed:
        axes: Mapping[str, Limits] = per_axis(Limits, ("y1", "y2"), "axes")

    assert [s.name for s in specs(Prefixed)] == ["axes.y1.following_error_limit", "axes.y2.following_error_limit"]
    for keys in [(), ("y1", "y1"), ("y1", "a.b"), ("",)]:
        with pytest.raises(TypeError, match="keys .* are invalid"):
            per_axis(Limits, keys)

    @dataclass(frozen=True)
    class Misannotated:
        axes: Limits = per_axis(Limits, ("y1",))

    with pytest.raises(TypeError, match=r"Misannotated.axes is annotated 'Limits' but maps Limits"):
        specs(Misannotated)

    @dataclass(frozen=True)
    class Named:
        resolution: float = param(1.0e-9, "one name for every key", "m", 1.0e-12, 1.0e-3, name="resolution")

    @dataclass(frozen=True)
    class Clash:
        axes: Mapping[str, Named] = per_axis(Named, ("y1", "y2"))

    with pytest.raises(TypeError, match="'resolution' twice"):
        specs(Clash)


def test_a_map_gives_the_twincat_bridges_per_axis_names_and_defaults() -> None:
    """The bridge's symbols that every axis has are one map's names and defaults (doc/reference.md "twincat_bridge")."""
    from flexgantry_ros.core.interfaces import GANTRY_JOINTS
    from flexgantry_ros.core.io.ads_bridge import TwinCatBridgeParams

    @dataclass(frozen=True)
    class Read:
        position: str = param("GVL_Flexgantry.f{KEY}Position", "{key}: PLC symbol of the actual position")
        velocity: str = param("GVL_Flexgantry.f{KEY}Velocity", "{key}: PLC symbol of the actual velocity")
        effort: str = param("GVL_Flexgantry.f{KEY}Force", "{key}: PLC symbol of the motor force or current")

    @dataclass(frozen=True)
    class Mapped:
        axes: Mapping[str, Read] = per_axis(Read, GANTRY_JOINTS)

    bridge = {s.name: s.default for s in specs(TwinCatBridgeParams)}
    assert {name: bridge[name] for name in defaults(Mapped)} == defaults(Mapped)
    assert [s.name for s in specs(TwinCatBridgeParams) if s.name in defaults(Mapped)] == list(defaults(Mapped))
