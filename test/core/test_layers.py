"""The package's layer order, a contract checked on every run (in the manner of import-linter's layers contract).

`LAYERS` lists the package's folders (and top-level modules) from the top down; folders on one row are siblings
and must not import each other. Every import of the package (at module top, under ``if``, inside a function body,
or named to ``importlib.import_module``) is read from the source with `ast`. The test fails when a module imports
a layer above its own, when two folders import each other, when a function body (or ``import_module``) imports
another folder of the package (a hidden import that would get around the order) other than the few in
`LAZY_IMPORTS`, or when a module belongs to no layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[2] / "flexgantry_ros"

#: The layers, top first. A module belongs to the longest entry its name starts with.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("flexgantry_ros.cli",),
    ("flexgantry_ros.bringup",),
    ("flexgantry_ros.nodes",),
    ("flexgantry_ros.processes",),
    ("flexgantry_ros.core.simulation", "flexgantry_ros.core.clock", "flexgantry_ros.core.real_testbench"),
    ("flexgantry_ros.core.testbench",),
    ("flexgantry_ros.core.io",),
    ("flexgantry_ros.core.calibration",),
    ("flexgantry_ros.core.protocols",),
    ("flexgantry_ros.core.machine",),
    ("flexgantry_ros.core.parameters", "flexgantry_ros.core.validation"),
    ("flexgantry_ros.core.errors", "flexgantry_ros.core.files", "flexgantry_ros.core.interfaces",
     "flexgantry_ros.core.paper", "flexgantry_ros.core.seeds", "flexgantry_ros.core.timeseries"),
)

#: Package containers that hold no code of their own (they must import nothing of the package).
CONTAINERS = ("flexgantry_ros", "flexgantry_ros.core")

#: Function-body imports of another folder allowed, (importing module, imported module): why each is lazy.
LAZY_IMPORTS: dict[tuple[str, str], str] = {
    ("flexgantry_ros.bringup.experiment", "flexgantry_ros.nodes.experiment_runner"):
        "rclpy (an optional dependency, the ros extra) only once a run starts: the command line"
        " (flexgantry_ros.cli.experiment) imports the runner and must import without ROS (test_core_is_ros_free)",
}

def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path for path in sorted(PACKAGE_DIR.rglob("*.py"))}


def _layer_of(module: str) -> str | None:
    """The layer entry a module belongs to (the longest matching one), None for the containers."""
    matches = [entry for row in LAYERS for entry in row if module == entry or module.startswith(entry + ".")]
    return max(matches, key=len) if matches else None


def _row(entry: str) -> int:
    """The entry's row, 0 at the top."""
    return next(index for index, row in enumerate(LAYERS) if entry in row)


def _imports(module: str, path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """Every import of the package in one module: (imported module, line, inside a function body)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    in_function = {id(node) for function in ast.walk(tree) if isinstance(function, (ast.FunctionDef,
                   ast.AsyncFunctionDef, ast.Lambda)) for node in ast.walk(function)}
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found: list[tuple[str, int, bool]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            # ``from flexgantry_ros.core import io`` imports the module flexgantry_ros.core.io.
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in
              ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            # importlib.import_module("flexgantry_ros...") is an import too, and always a hidden one.
            name = node.args[0].value
            found += [(name, node.lineno, True)] if name.startswith("flexgantry_ros") else []
            continue
        else:
            continue
        found += [(name, node.lineno, id(node) in in_function) for name in dict.fromkeys(names)
                  if name == "flexgantry_ros" or name.startswith("flexgantry_ros.")]
    return found


def _problems() -> list[str]:
    modules = _modules()
    known = set(modules)
    problems: list[str] = []
    edges: dict[tuple[str, str], list[str]] = {}
    for module, path in modules.items():
        layer = _layer_of(module)
        where = path.relative_to(PACKAGE_DIR.parent)
        if layer is None and module not in CONTAINERS:
            problems.append(f"{where}: module {module} belongs to no layer (add its folder to LAYERS)")
        for imported, line, lazy in _imports(module, path, known):
            target = _layer_of(imported)
            if layer is None:
                problems.append(f"{where}:{line}: the container {module} imports {imported}")
                continue
            if target is None or target == layer:
                continue
            edges.setdefault((layer, target), []).append(f"{where}:{line}")
            if lazy and (module, imported) not in LAZY_IMPORTS:
                problems.append(f"{where}:{line}: {imported} imported inside a function body or by import_module"
                                " (import it at the module's top, or list it in LAZY_IMPORTS with the reason)")
            if _row(target) < _row(layer):
                problems.append(f"{where}:{line}: {layer} imports {imported}, a layer above it")
            elif _row(target) == _row(layer):
                problems.append(f"{where}:{line}: {layer} imports its sibling {imported}")
    for (a, b), places in sorted(edges.items()):
        if a < b and (b, a) in edges:
            problems.append(f"{a} and {b} import each other: {', '.join(places)} and {', '.join(edges[b, a])}")
    return problems


def test_every_folder_imports_only_the_layers_below_it() -> None:
    problems = _problems()
    assert not problems, "\n".join(problems)


def test_the_allow_list_names_imports_that_exist() -> None:
    modules = _modules()
    known = set(modules)
    present = {(module, imported) for module, path in modules.items()
               for imported, _, _ in _imports(module, path, known)}
    stale = sorted(set(LAZY_IMPORTS) - present)
    assert not stale, f"LAZY_IMPORTS entries for imports that are gone: {stale}"


def test_the_contract_sees_a_back_arrow_and_a_hidden_import(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The checker itself: a core module importing a node, inside a function, is reported twice."""
    package = tmp_path / "flexgantry_ros"
    for folder in ("core/machine", "nodes"):
        (package / folder).mkdir(parents=True)
    for init in ("__init__.py", "core/__init__.py", "core/machine/__init__.py", "nodes/__init__.py"):
        (package / init).write_text("")
    (package / "nodes" / "qos.py").write_text("from flexgantry_ros.core.machine import drive\n")
    (package / "core" / "machine" / "drive.py").write_text("def f():\n    from flexgantry_ros.nodes import qos\n")
    (package / "core" / "machine" / "laser.py").write_text(
        "import importlib\n\nqos = importlib.import_module('flexgantry_ros.nodes.qos')\n")
    monkeypatch.setitem(globals(), "PACKAGE_DIR", package)
    problems = _problems()
    assert any("inside a function body" in p for p in problems), problems
    assert any("a layer above it" in p for p in problems), problems
    assert any("import each other" in p for p in problems), problems
    assert any(p.startswith("flexgantry_ros/core/machine/laser.py:3:") and "function body" in p for p in problems)
