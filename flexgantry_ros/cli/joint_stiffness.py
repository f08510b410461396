"""Print the planar stiffness of a compliant joint: ``python -m flexgantry_ros.cli.joint_stiffness``.

Usage::

    python -m flexgantry_ros.cli.joint_stiffness --config 1a [--point X Y] [--monolithic]
    python -m flexgantry_ros.cli.joint_stiffness --params joint.yaml [--point X Y] [--monolithic]

``--config`` takes one of the built-in configurations of Table 1 (both joints are reported, see
:func:`flexgantry_ros.core.joints.configuration_joints` for the assumed layout); ``--params`` reads one joint from a
YAML file. ``--point X Y`` (m, joint frame) is the reference point of the printed stiffness matrix; by default the
pivot. ``--monolithic`` reports the joint with monolithic links instead of sheet packages; the package-vs-monolithic
comparison is printed either way.

For each joint the command prints the 3x3 stiffness matrix at the point (N/m, N/rad, N*m/rad), the elastic centre,
the geometric centre, the rotational stiffness about the pivot, and for each link its axial, bending and rotational
stiffness at the link centre as package and as monolithic block with their ratio.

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
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from flexgantry_ros.core.errors import JointModelError
from flexgantry_ros.core.joints import CONFIGURATIONS, Joint, Link, configuration_joints

PROG = "joint_stiffness"

Point = tuple[float, float]


def _number(where: str, key: str, value: object) -> float:
    # YAML 1.1 reads 210e9 (no dot) and 2e-4 (no dot) as strings: accept any text that Python reads as a float.
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    raise JointModelError(f"{where}: {key} must be a number, got {value!r}")


def _integer(where: str, key: str, value: object) -> int:
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise JointModelError(f"{where}: {key} must be an integer, got {value!r}")


def _flag(where: str, key: str, value: object) -> bool:
    if isinstance(value, bool):
        return value
    raise JointModelError(f"{where}: {key} must be true or false, got {value!r}")


def _text(where: str, key: str, value: object) -> str:
    if isinstance(value, str):
        return value
    raise JointModelError(f"{where}: {key} must be text, got {value!r}")


def _point(where: str, key: str, value: object) -> Point:
    if not isinstance(value, list) or len(value) != 2:
        raise JointModelError(f"{where}: {key} must be a list [x, y] in m, got {value!r}")
    return (_number(where, f"{key} x", value[0]), _number(where, f"{key} y", value[1]))


_LINK_FIELDS: dict[str, Callable[[str, str, object], object]] = {
    "name": _text,
    "n_sheets": _integer,
    "sheet_thickness": _number,
    "free_length": _number,
    "width": _number,
    "centre": _point,
    "angle": _number,
    "youngs_modulus": _number,
    "poisson_ratio": _number,
    "monolithic": _flag,
    "shear": _flag,
}
_REQUIRED_LINK_FIELDS = ("n_sheets", "sheet_thickness", "free_length")
_TOP_KEYS = ("name", "pivot", "links")


def _unknown_keys(where: str, mapping: dict[object, object], allowed: Sequence[str]) -> None:
    unknown = sorted(str(key) for key in mapping if key not in allowed)
    if unknown:
        raise JointModelError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")


def _parse_link(source: str, index: int, entry: object) -> Link:
    where = f"{source}: link {index}"
    if not isinstance(entry, dict):
        raise JointModelError(f"{where}: must be a mapping of link parameters, got {entry!r}")
    _unknown_keys(where, entry, tuple(_LINK_FIELDS))
    missing = [key for key in _REQUIRED_LINK_FIELDS if key not in entry]
    if missing:
        raise JointModelError(f"{where}: missing required key(s) {', '.join(missing)}")
    fields = {key: _LINK_FIELDS[key](where, key, value) for key, value in entry.items()}
    try:
        # Each value has passed its field's parser above, so the types match Link's fields.
        return Link(**fields)  # type: ignore[arg-type]
    except JointModelError as error:
        # Link names itself only by its name; the index locates it in the file.
        raise JointModelError(f"{where}: {error}") from None


def load_joint(path: Path) -> tuple[Joint, Point | None]:
    """Read a joint from a YAML parameter file (schema in the module docstring).

    Parameters
    ----------
    path : pathlib.Path
        The file.

    Returns
    -------
    tuple
        The joint, and the pivot (m, joint frame) if the file gives one, else None.

    Raises
    ------
    OSError
        If the file cannot be read.
    yaml.YAMLError
        If it is not YAML.
    JointModelError
        If it does not describe a valid joint; the message names the link index and the problem.
    """
    with path.open(encoding="utf-8") as stream:
        document = yaml.safe_load(stream)
    where = f"{PROG}: {path}"
    if not isinstance(document, dict):
        raise JointModelError(f"{where}: expected a mapping with a 'links' list, got {document!r}")
    _unknown_keys(where, document, _TOP_KEYS)
    entries = document.get("links")
    if not isinstance(entries, list) or not entries:
        raise JointModelError(f"{where}: 'links' must be a non-empty list of links, got {entries!r}")
    name = _text(where, "name", document.get("name", path.stem))
    pivot = _point(where, "pivot", document["pivot"]) if "pivot" in document else None
    links = tuple(_parse_link(where, index, entry) for index, entry in enumerate(entries))
    return Joint(links=links, name=name), pivot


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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Planar stiffness of a compliant joint built from flexible links (SI units)."
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--config", choices=sorted(CONFIGURATIONS), help="built-in configuration of Table 1")
    source.add_argument("--params", type=Path, metavar="FILE", help="YAML file describing the links of a joint")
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
