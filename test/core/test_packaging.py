"""Every import of the package is declared: in package.xml for a Jazzy machine (rosdep keys), in setup.py for pip
(install_requires or an extra), and the two agree. A new third-party import fails here until it is declared."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
from pathlib import Path
from xml.etree import ElementTree

import flexgantry_ros

REPO = Path(__file__).resolve().parents[2]
PACKAGE = Path(flexgantry_ros.__file__).resolve().parent

#: A third-party module the package imports -> (its package.xml key, its pip requirement: a distribution of
#: install_requires, or "extra:<name>" when only an extra installs it). Jazzy's own packages come from the ``ros``
#: extra on a machine without ROS; pyads has no rosdep key (the ``twincat`` extra).
DECLARED: dict[str, tuple[str | None, str]] = {
    "numpy": ("python3-numpy", "numpy"),
    "scipy": ("python3-scipy", "scipy"),
    "yaml": ("python3-yaml", "pyyaml"),
    "ruamel": ("python3-ruamel.yaml", "ruamel.yaml"),
    "matplotlib": ("python3-matplotlib", "matplotlib"),
    "rosbags": ("python3-rosbags-pip", "rosbags"),
    "pyads": (None, "extra:twincat"),
    "rclpy": ("rclpy", "extra:ros"),
    "ament_index_python": ("ament_index_python", "extra:ros"),
    "rcl_interfaces": ("rcl_interfaces", "extra:ros"),
    "std_msgs": ("std_msgs", "extra:ros"),
    "sensor_msgs": ("sensor_msgs", "extra:ros"),
    "geometry_msgs": ("geometry_msgs", "extra:ros"),
    "rosgraph_msgs": ("rosgraph_msgs", "extra:ros"),
    "diagnostic_msgs": ("diagnostic_msgs", "extra:ros"),
    "std_srvs": ("std_srvs", "extra:ros"),
    # ros2 launch brings them on a Jazzy machine; the launch files' stand-ins test them here (test/system).
    "launch": ("launch", "ros2 launch"),
    "launch_ros": ("launch_ros", "ros2 launch"),
}


def imported_modules() -> dict[str, set[str]]:
    """Top-level third-party modules imported anywhere in the package (function bodies too) -> the files."""
    found: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != PACKAGE.name:
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def _requirements() -> tuple[set[str], dict[str, set[str]]]:
    """The installed distribution's requirements: (install_requires names, extra -> names), names normalised."""
    plain: set[str] = set()
    extras: dict[str, set[str]] = {}
    for requirement in importlib.metadata.requires(PACKAGE.name) or []:
        name = re.split(r"[\s\[<>=!~;]", requirement, maxsplit=1)[0].lower().replace("_", "-")
        extra = re.search(r"""extra\s*==\s*["']([^"']+)["']""", requirement)
        if extra:
            extras.setdefault(extra.group(1), set()).add(name)
        else:
            plain.add(name)
    return plain, extras


def test_every_third_party_import_is_declared_for_rosdep_and_for_pip() -> None:
    imported = imported_modules()
    undeclared = {m: sorted(files) for m, files in imported.items() if m not in DECLARED}
    assert not undeclared, f"imports not declared in package.xml and setup.py (add them, and to DECLARED): {undeclared}"
    exec_depends = {e.text.strip() for e in ElementTree.parse(REPO / "package.xml").iter("exec_depend") if e.text}
    plain, extras = _requirements()
    for module in imported:
        key, pip = DECLARED[module]
        assert key is None or key in exec_depends, f"{module}: package.xml has no <exec_depend>{key}</exec_depend>"
        if pip.startswith("extra:"):
            assert extras.get(pip.removeprefix("extra:")), f"{module}: setup.py has no extra {pip}"
        elif pip != "ros2 launch":
            assert pip.replace("_", "-") in plain, f"{module}: setup.py's install_requires lacks {pip}"
    # Nothing declared that nothing imports (a dependency left behind).
    assert set(DECLARED) == set(imported), sorted(set(DECLARED) ^ set(imported))


def test_the_package_states_its_python_and_its_types() -> None:
    metadata = importlib.metadata.metadata(PACKAGE.name)
    assert metadata["Requires-Python"] == ">=3.11"  # numpy 2.4 and scipy 1.17 need it
    assert (PACKAGE / "py.typed").is_file()
