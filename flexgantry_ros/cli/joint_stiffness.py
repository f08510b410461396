"""Print the planar stiffness of a compliant joint: ``python -m flexgantry_ros.cli.joint_stiffness``.

Usage::

    python -m flexgantry_ros.cli.joint_stiffness --config 1a [--point X Y] [--monolithic]
    python -m flexgantry_ros.cli.joint_stiffness --params joint.yaml [--point X Y] [--monolithic]
    python -m flexgantry_ros.cli.joint_stiffness --reactions [1a 1b 2a 2b] [--config-dir DIR] [--seed N]

``--config`` takes one of the built-in configurations of Table 1 (both joints are reported, see
:func:`flexgantry_ros.core.machine.joints.configuration_joints` for the assumed layout); ``--params`` reads one joint
from a YAML file. ``--point X Y`` (m, joint frame) is the reference point of the printed stiffness matrix; by default
the pivot. ``--monolithic`` reports the joint with monolithic links instead of sheet packages; the package-vs-monolithic
comparison is printed either way.

For each joint the command prints the 3x3 stiffness matrix at the point (N/m, N/rad, N*m/rad), the elastic centre,
the geometric centre, the rotational stiffness about the pivot, and for each link its axial, bending and rotational
stiffness at the link centre as package and as monolithic block with their ratio.

``--reactions`` runs the emulated Section 5.1 experiment (`flexgantry_ros.core.simulation.pivot_experiment`, the node
suite's arithmetic) for each configuration twice, with packaged and with monolithic links (``config/monolithic.yaml``),
and prints a table of the joints' rotational stiffness about their pivots, the coupling spring it gives the Y drives,
the joints' skew limit (the largest x_rel before a sheet reaches its allowable stress), the peak reaction force of the
joints on a Y drive and the peak motor force over the profile, and the identified pivot distance. The forces are those
the joints would cost: the drives' skew protection is lifted for these runs (a joint whose limit is below the
profile's largest x_rel would trip it, see the limit column). ``--config-dir`` holds ``<cfg>.yaml``,
``<cfg>_truth.yaml`` and ``monolithic.yaml`` (default: the installed package's ``share/flexgantry_ros/config``).

Parameter file schema (SI units; keys not listed are rejected so that typos do not pass silently)::

    name: my joint              # optional, text
    pivot: [-0.0302, 0.0]       # optional, m: point for the rotational stiffness; default the geometric centre
    links:                      # required, one or more links
      - name: A1                # optional, text; default: the link is named by its index
        n_sheets: 8             # required, integer >= 1
        sheet_thickness: 0.2e-3 # required, m
        free_length: 11.7e-3    # required, m
        width: 0.02             # optional, m (default 0.02)
        centre: [0.0, 0.025]    # optional, m, link centre in the joint frame (default [0, 0])
        angle: -0.6915          # optional, rad, link axis from the x axis (default 0)
        youngs_modulus: 210.0e+9  # optional, Pa (default 210e9)
        poisson_ratio: 0.3      # optional (default 0.3)
        monolithic: false       # optional (default false)
        shear: true             # optional, Timoshenko shear on (default true)

Numbers may also be written as quoted or unquoted text such as ``210e9``, which YAML 1.1 reads as a string.
Exit codes: 0 on success, 2 for bad arguments or a bad parameter file (message on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from flexgantry_ros.core.errors import CalibrationError, ConfigurationError, JointModelError
from flexgantry_ros.core.machine.joints import (
    CONFIGURATIONS,
    Joint,
    Point,
    bridge_yaw_stiffness,
    configuration_joints,
    load_joint,
    max_x_rel,
)
from flexgantry_ros.core.simulation.pivot_experiment import Y_DRIVE_NODES, SimulationResult, simulate_pivot_experiment
from flexgantry_ros.processes import package_share

PROG = "joint_stiffness"


def _mm(point: NDArray[np.float64] | Sequence[float]) -> str:
    return f"({point[0] * 1e3:.4f}, {point[1] * 1e3:.4f}) mm"


def format_report(joint: Joint, point: Point | None = None, pivot: Point | None = None) -> str:
    """The text report of one joint.

    Parameters
    ----------
    joint : Joint
        The joint as it is to be reported (packaged or monolithic links).
    point : tuple of float, optional
        Reference point of the stiffness matrix (m); default the pivot, or the origin without one.
    pivot : tuple of float, optional
        Pivot for the rotational stiffness (m); default the geometric centre.

    Returns
    -------
    str
        Several lines, ending with a newline.
    """
    kinds = sorted({"monolithic" if link.monolithic else "packaged" for link in joint.links})
    lines = [f"joint {joint.name!r} with {len(joint.links)} {' and '.join(kinds)} link(s)"]
    geometric: NDArray[np.float64] | None
    try:
        geometric = joint.geometric_centre()
    except JointModelError as error:
        # Parallel links are a valid joint (e.g. a parallelogram guide); only the pivot-based lines drop out.
        geometric = None
        geometric_line = f"  geometric centre: none ({error})"
    else:
        geometric_line = f"  geometric centre (axes meet):      {_mm(geometric)}"
    pivot_point = np.asarray(pivot, dtype=float) if pivot is not None else geometric
    reference = np.asarray(point if point is not None else (pivot_point if pivot_point is not None else (0.0, 0.0)))
    stiffness = joint.stiffness(reference)
    lines.append(f"  stiffness matrix at {_mm(reference)}  (f = K u, u = (u_x/m, u_y/m, gamma/rad)):")
    for label, row in zip(("f_x/N  ", "f_y/N  ", "M/(N*m)"), stiffness, strict=True):
        lines.append("    " + label + "".join(f"{value:14.6e}" for value in row))
    lines.append("    units: N/m in the 2x2 translational block, N/rad in the coupling entries, N*m/rad for K[2, 2]")
    lines.append(f"  elastic centre (decoupled):        {_mm(joint.elastic_centre())}")
    lines.append(geometric_line)
    packaged, monolithic = joint.with_monolithic(False), joint.with_monolithic(True)
    if pivot_point is not None:
        lines.append(
            f"  rotational stiffness about the pivot {_mm(pivot_point)}: "
            f"{joint.rotational_stiffness(pivot_point):.6g} N*m/rad"
        )
    lines.append("  package vs monolithic block (at each link centre, local axes; ratio = package / monolithic):")
    lines.append(f"    {'link':<10}{'stiffness':<28}{'package':>14}{'monolithic':>14}{'ratio':>12}")
    quantities = (("axial k_x (N/m)", 0), ("bending k_y (N/m)", 1), ("rotation k_gamma (N*m/rad)", 2))
    for number, (sheet_link, block_link) in enumerate(zip(packaged.links, monolithic.links, strict=True)):
        sheets, block = np.diag(sheet_link.local_stiffness()), np.diag(block_link.local_stiffness())
        for row, (quantity, index) in enumerate(quantities):
            name = (sheet_link.name or f"link {number}") if row == 0 else ""
            lines.append(
                f"    {name:<10}{quantity:<28}{sheets[index]:14.6e}{block[index]:14.6e}"
                f"{sheets[index] / block[index]:12.6f}"
            )
    if pivot_point is not None:
        sheets_pivot = packaged.rotational_stiffness(pivot_point)
        block_pivot = monolithic.rotational_stiffness(pivot_point)
        lines.append(
            f"    {'joint':<10}{'rotation about the pivot':<28}{sheets_pivot:14.6e}{block_pivot:14.6e}"
            f"{sheets_pivot / block_pivot:12.6f}"
        )
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ReactionRow:
    """One configuration's joints and what they do to the emulated machine over the Section 5.1 profile.

    Attributes
    ----------
    configuration : str
    monolithic : bool
        Monolithic links in place of the sheet packages.
    joint_stiffness : float
        Rotational stiffness of one joint about its pivot, N*m/rad (both joints are mirror images).
    coupling_stiffness : float
        The spring between the Y drives, both joints' stiffness over d_G^2, N/m.
    peak_joint_force : float
        Largest force of the joints on either Y drive at a frame end, N.
    peak_motor_force : float
        Largest motor force of either Y drive at a frame end, N.
    pivot_distance : float
        The calibration's identified d_G, m.
    skew_limit : float
        The joints' skew limit with the emulated machine's d_G (`max_x_rel`), m.
    """

    configuration: str
    monolithic: bool
    joint_stiffness: float
    coupling_stiffness: float
    peak_joint_force: float
    peak_motor_force: float
    pivot_distance: float
    skew_limit: float

#: What lifts the Y drives' skew protection for `reaction_rows` (its largest value, a metre, is never reached).
_NO_SKEW_CHECK = {fqn: {"ros__parameters": {"skew_limit": 1.0}} for fqn in Y_DRIVE_NODES.values()}


def reaction_rows(configurations: Sequence[str], config_dir: Path, seed: int = 0) -> list[ReactionRow]:
    """Emulate the Section 5.1 experiment of each configuration with packaged and with monolithic links, the skew
    protection lifted (see module docstring)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="joint_stiffness_") as tmp:
        lifted = Path(tmp) / "no_skew_check.yaml"
        lifted.write_text(yaml.safe_dump(_NO_SKEW_CHECK), encoding="utf-8")
        for name in configurations:
            for monolithic in (False, True):
                extra = [config_dir / "monolithic.yaml"] if monolithic else []
                run = simulate_pivot_experiment(config_dir / f"{name}.yaml", config_dir / f"{name}_truth.yaml", seed,
                                                [*extra, lifted])
                rows.append(_reaction_row(name, monolithic, run))
    return rows


def _reaction_row(name: str, monolithic: bool, run: SimulationResult) -> ReactionRow:
    joint = configuration_joints(name, monolithic=monolithic)[0]
    return ReactionRow(
        configuration=name,
        monolithic=monolithic,
        joint_stiffness=joint.rotational_stiffness(joint.geometric_centre()),
        coupling_stiffness=bridge_yaw_stiffness(name, monolithic=monolithic) / run.truth_pivot_distance**2,
        peak_joint_force=max(float(np.abs(r.joint_force).max()) for r in run.drives.values()),
        peak_motor_force=max(float(np.abs(r.motor_force).max()) for r in run.drives.values()),
        pivot_distance=run.fit.pivot_distance,
        skew_limit=max_x_rel(name, monolithic=monolithic, pivot_distance=run.truth_pivot_distance),
    )


def format_reactions(rows: Sequence[ReactionRow]) -> str:
    """The reaction-force table as Markdown (doc/results.md carries the same table)."""
    lines = [
        "| config | links | k_rot per joint about its pivot (N·m/rad) | coupling k_rot,1+2 / d_G² (N/m) "
        "| skew limit (mm) | peak joint force on a Y drive (N) | peak Y motor force at frame ends (N) "
        "| identified d_G (mm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row.configuration} | {'monolithic' if row.monolithic else 'packaged'} | {row.joint_stiffness:,.0f} "
            f"| {row.coupling_stiffness:,.0f} | {row.skew_limit * 1e3:.2f} | {row.peak_joint_force:.2f} "
            f"| {row.peak_motor_force:.2f} "
            f"| {row.pivot_distance * 1e3:.4f} |"
        )
    return "\n".join(lines) + "\n"


def _default_config_dir() -> Path:
    return package_share() / "config"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Planar stiffness of a compliant joint built from flexible links (SI units)."
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--config", choices=sorted(CONFIGURATIONS), help="built-in configuration of Table 1")
    source.add_argument("--params", type=Path, metavar="FILE", help="YAML file describing the links of a joint")
    source.add_argument("--reactions", nargs="*", choices=sorted(CONFIGURATIONS), metavar="CONFIG",
                        help="table of reaction forces over the emulated Section 5.1 profile, packaged vs "
                             "monolithic, for these configurations (default all)")
    parser.add_argument("--config-dir", type=Path, help="with --reactions: directory of the params files")
    parser.add_argument("--seed", type=int, default=0, help="with --reactions: run seed (default 0)")
    parser.add_argument(
        "--point", nargs=2, type=float, metavar=("X", "Y"), help="reference point of the matrix (m); default the pivot"
    )
    parser.add_argument("--monolithic", action="store_true", help="report monolithic links instead of sheet packages")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (0 success, 2 bad arguments or parameter file)."""
    args = _parser().parse_args(argv)
    point: Point | None = (args.point[0], args.point[1]) if args.point is not None else None
    joints: list[tuple[Joint, Point | None]]
    if args.reactions is not None:
        try:
            config_dir = args.config_dir or _default_config_dir()
            report = format_reactions(reaction_rows(args.reactions or sorted(CONFIGURATIONS), config_dir, args.seed))
        except (OSError, ConfigurationError, CalibrationError) as error:
            print(f"{PROG}: error: {error}", file=sys.stderr)
            return 2
        sys.stdout.write(report)
        return 0
    try:
        if args.config is not None:
            joints = [(joint, None) for joint in configuration_joints(args.config)]
        else:
            joints = [load_joint(args.params)]
        report = "".join(format_report(joint.with_monolithic(args.monolithic), point, pivot) for joint, pivot in joints)
    except (OSError, yaml.YAMLError, JointModelError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    sys.stdout.write(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
