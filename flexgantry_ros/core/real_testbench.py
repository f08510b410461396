"""The real testbench's bring-up described once: the bridge to its PLC, the calibration on the bridge's streams.

On the real testbench a TwinCAT 3 PLC drives the gantry and `twincat_bridge` takes the place of the three drive
emulators (doc/user_guide.md "On the real testbench"): it reads the axes over ADS and publishes ``/y1/joint_states``,
``/y2/joint_states`` and ``/x3/joint_states`` at the PLC's stamps; ``~/write_correction`` writes the correction
table into the PLC's compensation tables and reads it back. The laser's yaw comes from one of two places
(`LASER_SOURCES`):

- ``topic``: a ROS driver of the laser publishes ``/laser_interferometer/yaw``; `calibration` runs beside the
  bridge on wall time and identifies d_G (and, for a sweep, the table, which the bridge takes from
  ``/calibration/correction_table``) while the machine runs;
- ``export``: the laser is read by its own PC; the recorder writes the bridge's streams into a bag, into which
  ``import_laser`` later merges the laser PC's export, and ``calibrate_bag`` calibrates the merged bag; the
  bridge's ``table_file`` then names the table to write.

The dwells come from the positions (``dwells.source: positions``, `flexgantry_ros.core.calibration.dwell_detection`)
when the PLC drives the machine after its own program, from the phase events when a trajectory generator drives it
(``phases``); ``dwells.profile`` says which experiment the positions show. Everything runs on wall time: the stamps
are the PLC's.

Plain data, no rclpy: ``launch/real_testbench.launch.py`` (through `flexgantry_ros.bringup.real_testbench_launch`,
which checks its arguments) and the tests build the bring-up from `real_testbench`; the nodes are the emulated
suite's own (`flexgantry_ros.core.testbench`'s `SuiteNode`), so the same `Testbench` describes both.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, calibration_params
from flexgantry_ros.core.interfaces import (
    CORRECTION_TABLE_TOPIC,
    DIAGNOSTICS_TOPIC,
    ENCODER_TOPICS,
    GANTRY_JOINTS,
    JOINT_STATE_TOPICS,
    PHASE_TOPIC,
    PIVOT_DISTANCE_TOPIC,
    RESULT_TOPIC,
    YAW_TOPIC,
)
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.parameters import node_parameters
from flexgantry_ros.core.testbench import DEFAULT_OUTPUT_DIR, RECORDER, Role, SuiteNode, Testbench

#: Where the laser's yaw comes from: a ROS driver on ``/laser_interferometer/yaw``, or the laser PC's export.
LASER_SOURCES = ("topic", "export")

#: The bridge to the PLC: the drives' states from it, the correction table into it.
TWINCAT_BRIDGE = Role("twincat_bridge", "twincat_bridge",
                      publishes=(*(JOINT_STATE_TOPICS[axis] for axis in GANTRY_JOINTS), DIAGNOSTICS_TOPIC),
                      subscribes=(CORRECTION_TABLE_TOPIC,), sim_time=False)


#: The bridge's params file to copy, in the installed ``config/``.
BRIDGE_TEMPLATE = "twincat_bridge.yaml"


def bridge_sections_problem(sections: Mapping[str, Mapping[str, Any]], template: str) -> str | None:
    """Why params files with these ``sections`` (`load_params_files`) are not the bridge's, or None.

    The bridge's file sets a parameter in a section named after the bridge (``/twincat_bridge``, or a namespaced
    ``/<ns>/twincat_bridge``); a wildcard section (``/**``, a design file's) does not count: with one alone the
    bridge would try a PLC at its default address. ``template`` names the file to copy, for the message.
    """
    own = {name: values for name, values in sections.items() if name.rsplit("/", 1)[-1] == TWINCAT_BRIDGE.executable}
    if node_parameters(own, TWINCAT_BRIDGE.fqn):
        return None
    design = f" (a design file? it has a {CALIBRATION_NODE} section)" if CALIBRATION_NODE in sections else ""
    return (f"sets no parameter of {TWINCAT_BRIDGE.fqn} in a section of its own{design}; expected twincat_bridge's "
            f"params file, a copy of {template} (a section '{TWINCAT_BRIDGE.fqn}:' with 'ros__parameters:')")


def _calibration(dwell_source: str) -> Role:
    """The calibration on the bridge's streams (no phase events with dwells from positions)."""
    return Role("calibration", "calibration", publishes=(PIVOT_DISTANCE_TOPIC, RESULT_TOPIC, CORRECTION_TABLE_TOPIC),
                subscribes=(*ENCODER_TOPICS.values(), YAW_TOPIC, *((PHASE_TOPIC,) if dwell_source == "phases" else ())),
                sim_time=False)


def design_configuration(design: Path) -> str:
    """The ``configuration`` label the calibration reads from the design params file ("" if it sets none)."""
    return str(node_parameters(load_params_files([design]), CALIBRATION_NODE).get("configuration", ""))


def real_testbench(bridge_params: Path, design: Path, *, dwell_source: str = "positions", dwell_profile: str = "step",
                   laser: str = "topic", calibration: Mapping[str, Any] | None = None, table_file: str = "",
                   record: bool = False, output_dir: Path = DEFAULT_OUTPUT_DIR) -> Testbench:
    """The bring-up of the real testbench.

    Parameters
    ----------
    bridge_params : Path
        The bridge's params file (a copy of ``config/twincat_bridge.yaml`` with the PLC's AMS Net ID, address and
        symbol names).
    design : Path
        The design params file the calibration reads (``config/1a.yaml`` or the machine's own).
    dwell_source, dwell_profile : str
        The calibration's ``dwells.source`` (``positions`` or ``phases``) and ``dwells.profile`` (``step`` or
        ``sweep``).
    laser : str
        One of `LASER_SOURCES` (module docstring): ``topic`` starts the calibration, ``export`` the recorder
        instead.
    calibration : mapping, optional
        Further calibration parameters by ROS name, set after the design file (``p1``, ``pivot_result_file``).
    table_file : str
        The bridge's ``table_file``: the table ``~/write_correction`` writes ("" : the last one on
        ``/calibration/correction_table``).
    record : bool
        Record every topic to a bag in ``output_dir/bags`` (always with ``laser`` ``export``).
    output_dir : Path
        The calibration writes its results into ``output_dir/results``, the recorder its bags into
        ``output_dir/bags``.
    """
    bridge = SuiteNode(TWINCAT_BRIDGE, (bridge_params,),
                       {"use_sim_time": False, **({"table_file": table_file} if table_file else {})},
                       TWINCAT_BRIDGE.subscribes, TWINCAT_BRIDGE.publishes)
    nodes = [bridge]
    if laser == "topic":
        role = _calibration(dwell_source)
        overrides = {"use_sim_time": False, "output_dir": str(output_dir / "results"), "dwells.source": dwell_source,
                     "dwells.profile": dwell_profile, **(calibration or {})}
        # The node reads its own section only: the dwells the design file's protocol has are handed to it.
        sections = load_params_files([design])
        sections[CALIBRATION_NODE] = {**sections.get(CALIBRATION_NODE, {}), **overrides}
        expected = calibration_params(sections).dwell_expected
        if expected and "dwells.expected" not in node_parameters(sections, CALIBRATION_NODE):
            overrides["dwells.expected"] = expected
        nodes.append(SuiteNode(role, (design,), overrides, role.subscribes, role.publishes))
    if record or laser == "export":
        # The recorder subscribes to every topic that has a publisher.
        published = sorted({t for n in nodes for t in n.publishes})
        nodes.append(SuiteNode(RECORDER, (), {"use_sim_time": False, "output_dir": str(output_dir / "bags")},
                               tuple(published), (DIAGNOSTICS_TOPIC,)))
    return Testbench("sweep" if dwell_profile == "sweep" else "pivot", design_configuration(design), tuple(nodes))
