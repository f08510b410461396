"""What ``launch/real_testbench.launch.py`` starts: its launch arguments and the real testbench's bring-up they select.

Free of rclpy and of ``launch`` itself, like `flexgantry_ros.bringup.testbench_launch`: the arguments are checked
here, each refused with one line that names it, before a node starts; the bring-up is
`flexgantry_ros.core.real_testbench`'s. The params files are read as the nodes will read them, and their values
checked with the nodes' own parameter classes, so a malformed AMS Net ID, an unknown parameter value, a bridge
params file without a section of the bridge's own (a design file's ``/**`` is not one) or a design file that does
not fit the dwells' detection is said here rather than by a node that stops or tries a PLC after launch.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from flexgantry_ros.bringup.testbench_launch import LaunchArgument, check_choices, number, params_file
from flexgantry_ros.core.calibration.angular import read_pivot_result
from flexgantry_ros.core.calibration.dwell_detection import DWELL_SOURCES
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.io.ads_bridge import TwinCatBridgeParams
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.machine.correction import read_correction_file
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.schedule import PROFILES
from flexgantry_ros.core.real_testbench import (
    BRIDGE_TEMPLATE,
    LASER_SOURCES,
    TWINCAT_BRIDGE,
    bridge_sections_problem,
    real_testbench,
)
from flexgantry_ros.core.testbench import DEFAULT_OUTPUT_DIR, Testbench
from flexgantry_ros.processes import package_share

ARGUMENTS = (
    LaunchArgument("bridge_params", "", "required: twincat_bridge's params file, a copy of the installed "
                   f"config/{BRIDGE_TEMPLATE} with your PLC's AMS Net ID, IP address and symbol names"),
    LaunchArgument("design", "1a.yaml", "the design params file the calibration reads (design d_G and l_G, "
                   "settling_time, dwells.*); a bare name is one of the installed config/"),
    LaunchArgument("dwells", "positions", "where the calibration's dwells come from: positions, detected in the Y "
                   "positions (the PLC drives the machine); phases, the events on /trajectory_generator/phase (a "
                   "trajectory_generator drives it)", DWELL_SOURCES),
    LaunchArgument("profile", "step", "the experiment the machine runs: step, Section 5.1 (d_G); sweep, Section 5.2 "
                   "(the correction table)", PROFILES),
    LaunchArgument("p1", "", "sweep: the slope dphi/dx_rel (rad/m) the yaw is converted with (the p1 of a Section "
                   "5.1 result)"),
    LaunchArgument("pivot_result", "", "sweep: a Section 5.1 result file of the calibration to take p1 from, "
                   "instead of p1 (its status complete, or partial with allow_partial_pivot_result:=true)"),
    LaunchArgument("allow_partial_pivot_result", "false", "sweep: true takes p1 from a partial pivot_result; the "
                   "Section 5.2 result is then partial and says why", ("false", "true")),
    LaunchArgument("laser", "topic", "topic: a ROS driver publishes the yaw on /laser_interferometer/yaw and the "
                   "calibration runs online; export: the laser PC exports its readings, the bridge's streams are "
                   "recorded to a bag for import_laser and calibrate_bag (no online calibration)", LASER_SOURCES),
    LaunchArgument("record", "false", "true: record every topic to a bag in <output_dir>/bags (always with "
                   "laser:=export)", ("false", "true")),
    LaunchArgument("table_file", "", "a correction table file (CSV or YAML) that /twincat_bridge/write_correction "
                   "writes; empty: the table last published on /calibration/correction_table"),
    LaunchArgument("output_dir", str(DEFAULT_OUTPUT_DIR), "results into <output_dir>/results, bags into "
                   "<output_dir>/bags"),
)


def _read(name: str, path: Path) -> dict[str, dict[str, Any]]:
    """The sections of a params file, or ValueError (one line) if it cannot be read as one."""
    try:
        return load_params_files([path])
    except (OSError, UnicodeDecodeError, yaml.YAMLError, ConfigurationError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else " ".join(str(exc).split())
        raise ValueError(f"launch argument {name}:={str(path)!r}: cannot be read as a params file: {reason}") from None


def _bridge_file(text: str) -> Path:
    if not text.strip():
        raise ValueError("launch argument bridge_params is required: twincat_bridge's params file (copy "
                         f"{package_share() / 'config' / BRIDGE_TEMPLATE} and set your PLC's AMS Net ID, IP address "
                         "and symbol names)")
    path = Path(text).expanduser()
    if not path.is_file():
        raise ValueError(f"launch argument bridge_params:={text!r}: no such file")
    sections = _read("bridge_params", path)
    problem = bridge_sections_problem(sections, str(package_share() / "config" / BRIDGE_TEMPLATE))
    if problem is not None:
        raise ValueError(f"launch argument bridge_params:={text!r}: {problem}")
    values = node_parameters(sections, TWINCAT_BRIDGE.fqn)
    try:
        from_values(TwinCatBridgeParams, values, TWINCAT_BRIDGE.fqn)
    except ConfigurationError as exc:
        raise ValueError(f"launch argument bridge_params:={text!r}: {exc}") from None
    return path


def _p1(values: Mapping[str, str]) -> dict[str, Any]:
    """The calibration's p1 or pivot_result_file from the arguments p1 and pivot_result (at most one)."""
    if values["p1"] and values["pivot_result"]:
        raise ValueError("launch arguments p1 and pivot_result: give one of them, not both")
    if values["p1"]:
        p1 = number(values, "p1")
        if not p1 > 0:
            raise ValueError(f"launch argument p1:={values['p1']!r}: expected a slope > 0 rad/m")
        return {"p1": p1}
    if values["pivot_result"]:
        path = Path(values["pivot_result"]).expanduser()
        if not path.is_file():
            raise ValueError(f"launch argument pivot_result:={values['pivot_result']!r}: no such file")
        allow = values["allow_partial_pivot_result"] == "true"
        try:
            read_pivot_result(path, allow)
        except CalibrationError as exc:
            raise ValueError(f"launch argument pivot_result:={values['pivot_result']!r}: {exc}") from None
        return {"pivot_result_file": str(path), **({"allow_partial_pivot_result": True} if allow else {})}
    return {}


def launch_real_testbench(values: Mapping[str, str], config_dir: Path | None = None) -> Testbench:
    """The bring-up the launch arguments ``values`` (by name, as text, every one of `ARGUMENTS`) select.

    ``config_dir``: where a bare ``design`` name is looked up, default the installed ``share/flexgantry_ros/config``.

    Raises
    ------
    ValueError
        An argument is invalid; the one-line message names it and what is allowed.
    """
    check_choices(ARGUMENTS, values)
    bridge = _bridge_file(values["bridge_params"])
    design = params_file("design", values["design"], config_dir or package_share() / "config")
    p1 = _p1(values)
    try:
        params = from_values(CalibrationParams, {**node_parameters(_read("design", design), CALIBRATION_NODE),
                                                 "dwells.source": values["dwells"], "dwells.profile": values["profile"],
                                                 **p1}, CALIBRATION_NODE)
    except ConfigurationError as exc:
        raise ValueError(f"launch argument design:={values['design']!r}: {exc}") from None
    if values["laser"] == "topic" and values["profile"] == "sweep" and not (params.p1 > 0 or params.pivot_result_file):
        raise ValueError("launch argument profile:='sweep': the yaw is converted with p1: give p1:=<rad/m> or "
                         "pivot_result:=<a Section 5.1 result file> (or set p1 in the design file)")
    if values["table_file"]:
        try:
            read_correction_file(Path(values["table_file"]).expanduser())
        except (ConfigurationError, OSError) as exc:
            raise ValueError(f"launch argument table_file:={values['table_file']!r}: {exc}") from None
    if not values["output_dir"].strip():
        raise ValueError("launch argument output_dir:='': expected the folder of the results and bags")
    return real_testbench(bridge, design, dwell_source=values["dwells"], dwell_profile=values["profile"],
                          laser=values["laser"], calibration=p1,
                          table_file=str(Path(values["table_file"]).expanduser()) if values["table_file"] else "",
                          record=values["record"] == "true", output_dir=Path(values["output_dir"]).expanduser())
