"""``colcon build`` of the package, as a user of a ROS 2 Jazzy machine runs it, and ``ros2 run`` from the result.

The source tree is copied to ``<tmp>/src/flexgantry_ros`` (without the checkout's ``.venv``, ``build``, egg-info and
caches) and built with colcon into ``<tmp>/build`` and ``<tmp>/install``, both plainly and with
``--symlink-install``. The install tree is then used the way a user does: ``install/setup.sh`` is sourced on top of
the underlay (here the venv, an ament prefix in which nothing sets ``AMENT_PREFIX_PATH``), the executable is looked
up through the ament index as ``ros2 run`` looks it up, and run. The venv may hold a pip-installed copy of the
package too (in its ament index and its site-packages): every check makes sure that the colcon copy is the one found
and imported.

colcon does not resolve ``exec_depend``: the build needs colcon-core and colcon-ros only (the ``test`` extra).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import pytest
import yaml

PACKAGE = "flexgantry_ros"
REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)  # the underlay: an ament prefix holding rclpy, the message packages and ament_index_python
BINDIR = Path(sys.executable).parent
NODES = ("drive_emulator", "laser_interferometer", "trajectory_generator", "calibration", "sim_clock")
EXECUTABLES = (*NODES, "experiment")
CONFIGURATIONS = ("1a", "1b", "2a", "2b")
#: What a clone of the repository holds at the top level (that exists here); the rest is the checkout's own state.
SOURCE_ENTRIES = ("package.xml", "setup.py", "setup.cfg", "README.md", "LICENSE", "resource", PACKAGE, "config",
                  "launch", "test")
BUILD_TIMEOUT_S = 120.0
# The first test of each workspace builds it (the module fixture), with its own limit of BUILD_TIMEOUT_S.
pytestmark = pytest.mark.timeout(BUILD_TIMEOUT_S + 60)
#: Output lines mentioning a warning that are expected: colcon disables byte-compiling, and the venv underlay is
#: an ament prefix without colcon's local_setup.* files (a Jazzy install in /opt/ros/jazzy has them).
BENIGN_WARNINGS = (re.compile(r"byte-compiling is disabled"),
                   re.compile(re.escape(f"The path '{VENV}' in the environment variable AMENT_PREFIX_PATH doesn't "
                                        "contain any 'local_setup.*' files")))

_MISSING = [name for name in ("colcon_core", "colcon_ros") if importlib.util.find_spec(name) is None]
if _MISSING:
    _REASON = (f"{' and '.join(_MISSING)} not importable by {sys.executable}: install the test extra "
               "(pip install '.[test]', which lists colcon-core and colcon-ros)")
    if os.environ.get("CI"):
        # CI installs the test extra: a missing colcon there is a broken installation, not a reason to skip.
        pytest.fail(_REASON, pytrace=False)
    pytest.skip(_REASON, allow_module_level=True)

from process_helpers import end_process  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.parameter import parameter_value_to_python  # noqa: E402

from flexgantry_ros.nodes import drive_emulator, trajectory_generator  # noqa: E402  (defaults of the parameters)

# --------------------------------------------------------------------------------------------------- helpers


def _base_env(root: Path) -> dict[str, str]:
    """This process's environment (conftest's ROS_DOMAIN_ID, ROS_LOG_DIR, ...; the ROS wheels' LD_LIBRARY_PATH)
    with the venv as the only underlay, its ``bin`` first on PATH, and no colcon settings of the user's."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("COLCON_")}
    env["COLCON_HOME"] = str(root / "colcon_home")  # no defaults.yaml or mixins of the user's
    env["AMENT_PREFIX_PATH"] = str(VENV)
    env["PATH"] = os.pathsep.join([str(BINDIR), env.get("PATH", "")])
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def _copy_sources(dest: Path) -> None:
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".pytest_cache")
    for name in SOURCE_ENTRIES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, dest / name, ignore=ignore, symlinks=True)
        elif source.is_file():
            shutil.copy2(source, dest / name)


def _tree(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*")}


def _colcon(args: Sequence[str], cwd: Path, env: Mapping[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "colcon", *args], cwd=cwd, env=dict(env), capture_output=True,
                          text=True, timeout=BUILD_TIMEOUT_S, stdin=subprocess.DEVNULL)


def _transcript(proc: subprocess.CompletedProcess[str], lines: int = 150) -> str:
    """stdout and stderr of a colcon run, without setuptools' per-file copying lines, for a failure message."""
    out = [line for line in proc.stdout.splitlines()
           if not line.startswith(("copying ", "creating ", "symbolically linking "))]
    return ("--- stdout (tail) ---\n" + "\n".join(out[-lines:]) + "\n--- stderr ---\n" + proc.stderr)


def _sourced_env(setup_sh: Path, env: Mapping[str, str], cwd: Path) -> dict[str, str]:
    """The environment after ``. install/setup.sh``, as a user's shell has it before ``ros2 run``."""
    proc = subprocess.run(["sh", "-c", '. "$1" && env -0', "sh", str(setup_sh)], cwd=cwd, env=dict(env),
                          capture_output=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, f"sourcing {setup_sh} failed:\n{proc.stderr.decode(errors='replace')}"
    pairs = (item.split("=", 1) for item in proc.stdout.decode().split("\0") if "=" in item)
    return {key: value for key, value in pairs}


@dataclass(frozen=True)
class Workspace:
    """A colcon workspace built in a temporary directory."""

    mode: str                 # "install" (plain) or "symlink-install"
    root: Path
    build_output: subprocess.CompletedProcess[str]
    build_seconds: float
    sources_before: set[str]  # files of src/flexgantry_ros before the build
    env: dict[str, str]       # after sourcing install/setup.sh

    @property
    def src(self) -> Path:
        return self.root / "src" / PACKAGE

    @property
    def prefix(self) -> Path:
        return self.root / "install" / PACKAGE

    @property
    def site_packages(self) -> Path:
        return self.prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"

    @property
    def module_dir(self) -> Path:
        """Where the package's modules must be imported from: the install tree, or, with --symlink-install, the
        build directory whose ``flexgantry_ros`` links to the sources (colcon puts it on PYTHONPATH)."""
        if self.mode == "symlink-install":
            return self.root / "build" / PACKAGE / PACKAGE
        return self.site_packages / PACKAGE

    def executable(self, name: str) -> Path:
        return self.prefix / "lib" / PACKAGE / name


@pytest.fixture(scope="module", params=("install", "symlink-install"))
def workspace(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    mode = request.param
    root = tmp_path_factory.mktemp(f"colcon_{mode}")
    _copy_sources(root / "src" / PACKAGE)
    sources_before = _tree(root / "src" / PACKAGE)
    env = _base_env(root)
    args = ["build", "--base-paths", "src", "--build-base", "build", "--install-base", "install",
            "--event-handlers", "console_direct+"]
    if mode == "symlink-install":
        args.append("--symlink-install")
    start = time.monotonic()
    proc = _colcon(args, root, env)
    seconds = time.monotonic() - start
    assert proc.returncode == 0, f"colcon {' '.join(args)} failed ({proc.returncode}):\n{_transcript(proc)}"
    sourced = _sourced_env(root / "install" / "setup.sh", env, root)
    return Workspace(mode, root, proc, seconds, sources_before, sourced)


@dataclass
class Started:
    proc: subprocess.Popen[bytes]
    log: Path
    name: str
    namespace: str

    def output(self) -> str:
        return self.log.read_text(errors="replace")



def _in_graph(probe: tuple, name: str, namespace: str) -> bool:
    node, _ = probe
    return (name, namespace) in node.get_node_names_and_namespaces()


def _spin_until(probe: tuple, condition: Callable[[], bool], timeout: float,
                failure: Callable[[], str | None]) -> None:
    """Spin the probe until ``condition()`` (its docstring says what it waits for); fail on ``failure()``."""
    _, executor = probe
    deadline = time.monotonic() + timeout
    while not condition():
        failure_now = failure()
        assert failure_now is None, failure_now
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting until {condition.__doc__}"
        executor.spin_once(timeout_sec=0.05)


@contextmanager
def _nodes(probe: tuple, ws: Workspace, log_dir: Path, runs: Sequence[tuple[str, str, str, Sequence[str]]],
           env: Mapping[str, str] | None = None) -> Iterator[list[Started]]:
    """Start ``(executable, node name, namespace, ros args)`` from the workspace, wait until every node is in the
    graph, and end them all on leaving (whatever happened)."""
    for _, name, namespace, _ in runs:
        # A node of the same name from an earlier test may linger in the graph for a moment after it ended.
        def gone(name: str = name, namespace: str = namespace) -> bool:
            """an earlier node of this name left the graph"""
            return not _in_graph(probe, name, namespace)
        _spin_until(probe, gone, 10.0, lambda: None)
    with ExitStack() as stack:
        started = []
        for exe, name, namespace, ros_args in runs:
            log = log_dir / f"{exe}_{ws.mode}.log"
            with open(log, "wb") as out:
                proc = subprocess.Popen([str(ws.executable(exe)), "--ros-args", *ros_args], cwd=ws.root,
                                        env=dict(ws.env if env is None else env), stdout=out,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
            stack.callback(end_process, proc, 5.0)
            started.append(Started(proc, log, name, namespace))
        for s in started:
            def present(s: Started = s) -> bool:
                """the node appeared in the graph"""
                return _in_graph(probe, s.name, s.namespace)

            def exited(s: Started = s) -> str | None:
                if s.proc.poll() is None:
                    return None
                return f"{s.name} exited with {s.proc.returncode} before it appeared in the graph:\n{s.output()}"
            _spin_until(probe, present, 20.0, exited)
        yield started


def _stop_cleanly(probe: tuple, started: Sequence[Started], within: float = 5.0) -> None:
    """SIGINT to every node: each must exit with 0 within ``within`` seconds, without a traceback."""
    for s in started:
        s.proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + within
    for s in started:
        try:
            s.proc.wait(max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            pytest.fail(f"{s.name} still running {within} s after SIGINT:\n{s.output()}")
        output = s.output()
        assert s.proc.returncode == 0, f"{s.name} exited with {s.proc.returncode} on SIGINT:\n{output}"
        assert "Traceback" not in output, output
    for s in started:  # leave the graph clean for the next test
        def gone(s: Started = s) -> bool:
            """the stopped node left the graph"""
            return not _in_graph(probe, s.name, s.namespace)
        _spin_until(probe, gone, 10.0, lambda: None)


#: ``python -v`` reports where every module comes from; these are the lines of the package's top module.
_PACKAGE_INIT = re.compile(r"(?:code object from|matches) '?(/\S*?/" + PACKAGE + r"/__init__\.py)'?$", re.M)


def _imported_package_inits(verbose_output: str) -> set[Path]:
    return {Path(p) for p in _PACKAGE_INIT.findall(verbose_output)}


# --------------------------------------------------------------------------------------------------- tests


def test_build_is_clean(workspace: Workspace) -> None:
    ws = workspace
    lines = (ws.build_output.stdout + ws.build_output.stderr).splitlines()
    warnings = [line for line in lines
                if re.search(r"warn|deprecat", line, re.I) and not any(p.search(line) for p in BENIGN_WARNINGS)]
    assert not warnings, "colcon build warned:\n" + "\n".join(warnings) + "\n" + _transcript(ws.build_output)
    assert f"Finished <<< {PACKAGE}" in ws.build_output.stdout, _transcript(ws.build_output)
    # The build writes nothing into the sources (egg-info, build/ belong in the build base).
    assert _tree(ws.src) == ws.sources_before, sorted(_tree(ws.src) ^ ws.sources_before)
    assert ws.build_seconds < 60.0, f"colcon build took {ws.build_seconds:.1f} s"


def test_install_layout_is_what_ros2_run_relies_on(workspace: Workspace) -> None:
    ws = workspace
    for name in (*EXECUTABLES, "joint_stiffness"):
        path = ws.executable(name)
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
        assert path.read_text().startswith("#!"), f"{path} has no shebang"
        assert path.resolve().is_relative_to(ws.root.resolve()), f"{path} -> {path.resolve()} is outside the build"
    share = ws.prefix / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    assert (share / "package.xml").read_text() == (REPO / "package.xml").read_text()
    for config in CONFIGURATIONS:
        assert (share / "config" / f"{config}.yaml").is_file()
        assert (share / "config" / f"{config}_truth.yaml").is_file()
    launch_files = sorted(p.relative_to(REPO) for p in (REPO / "launch").glob("*.launch.py"))
    assert [p.name for p in launch_files] == ["real_testbench.launch.py", "testbench.launch.py"]
    for launch_file in launch_files:
        assert (share / launch_file).read_text() == (REPO / launch_file).read_text()
    assert (ws.prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    # Built as a ROS package (colcon-ros' ament_python task, not colcon-core's plain python one): the hook that
    # puts the prefix on AMENT_PREFIX_PATH, and the run dependencies read from package.xml.
    assert (share / "hook" / "ament_prefix_path.dsv").is_file(), "not built by colcon-ros as ament_python"
    assert (share / "package.dsv").is_file()
    exec_depends = sorted(e.text.strip() for e in ElementTree.parse(REPO / "package.xml").iter("exec_depend"))
    recorded = (ws.prefix / "share" / "colcon-core" / "packages" / PACKAGE).read_text().strip().split(":")
    assert sorted(recorded) == exec_depends

    found = sorted((ws.prefix / "lib").glob("python3.*/site-packages"))
    assert found == [ws.site_packages], found
    sources = {p.relative_to(REPO) for p in (REPO / PACKAGE).rglob("*.py")}
    installed = {p.relative_to(ws.module_dir.parent) for p in ws.module_dir.rglob("*.py")}
    assert sources <= installed, f"modules not installed: {sorted(map(str, sources - installed))}"
    if ws.mode == "install":
        assert sorted(ws.site_packages.glob(f"{PACKAGE}-*.egg-info")), "no egg-info in the install tree"


def test_sourced_environment_puts_the_colcon_install_first(workspace: Workspace) -> None:
    ws = workspace
    assert ws.env["AMENT_PREFIX_PATH"].split(os.pathsep) == [str(ws.prefix), str(VENV)]
    pythonpath = ws.env["PYTHONPATH"].split(os.pathsep)
    assert str(ws.site_packages) in pythonpath
    assert str(ws.module_dir.parent) == pythonpath[0], pythonpath
    # ``/usr/bin/env python3`` in the executables' shebang must find the venv's interpreter.
    python3 = shutil.which("python3", path=ws.env["PATH"])
    assert python3 is not None and Path(python3).parent == BINDIR, python3


def test_ament_index_and_imports_resolve_to_the_colcon_install(workspace: Workspace) -> None:
    """What ``ros2 run`` sees: get_package_prefix() finds the colcon prefix, not the venv (which may hold a
    pip-installed copy), and the interpreter the shebang picks imports the colcon copy of the package."""
    ws = workspace
    script = (
        "import json, sys\n"
        "from ament_index_python.packages import get_package_prefix, get_package_share_directory\n"
        f"import {PACKAGE}, {PACKAGE}.nodes.sim_clock, {PACKAGE}.bringup.experiment\n"
        "print(json.dumps({'prefix': get_package_prefix(%r), 'share': get_package_share_directory(%r),\n"
        f"                  'package': {PACKAGE}.__file__, 'node': {PACKAGE}.nodes.sim_clock.__file__,\n"
        "                  'prefix_of_python': sys.prefix}))\n" % (PACKAGE, PACKAGE))
    # Run from the executables' directory: that is sys.path[0] for them.
    proc = subprocess.run(["python3", "-c", script], cwd=ws.executable("sim_clock").parent, env=ws.env,
                          capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert Path(seen["prefix"]) == ws.prefix, seen
    assert Path(seen["share"]) == ws.prefix / "share" / PACKAGE, seen
    assert Path(seen["package"]) == ws.module_dir / "__init__.py", seen
    assert Path(seen["node"]) == ws.module_dir / "nodes" / "sim_clock.py", seen
    assert Path(seen["prefix_of_python"]) == VENV, seen


def test_experiment_executable_runs_the_colcon_copy(workspace: Workspace) -> None:
    ws = workspace
    env = dict(ws.env, PYTHONVERBOSE="1")
    proc = subprocess.run([str(ws.executable("experiment")), "--help"], cwd=ws.root, env=env, capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-5000:]
    assert "--seed" in proc.stdout and "--config" in proc.stdout, proc.stdout
    assert _imported_package_inits(proc.stderr) == {ws.module_dir / "__init__.py"}


def test_sim_clock_starts_from_the_install_and_stops_on_sigint(probe: tuple, workspace: Workspace,
                                                               tmp_path: Path) -> None:
    ws = workspace
    env = dict(ws.env, PYTHONVERBOSE="1")  # the node's log then says which copy of the package it imported
    with _nodes(probe, ws, tmp_path, [("sim_clock", "sim_clock", "/", ["-p", "clock_step:=0.1"])], env=env) as started:
        _stop_cleanly(probe, started)
    assert _imported_package_inits(started[0].output()) == {ws.module_dir / "__init__.py"}


def _section(params_file: Path, node: str) -> dict[str, object]:
    """The ``ros__parameters`` of one node's section of a params file, with nested names joined by dots."""
    def flatten(values: dict, prefix: str = "") -> dict[str, object]:
        out: dict[str, object] = {}
        for key, value in values.items():
            if isinstance(value, dict):
                out.update(flatten(value, f"{prefix}{key}."))
            else:
                out[f"{prefix}{key}"] = value
        return out
    return flatten(yaml.safe_load(params_file.read_text())[node]["ros__parameters"])


def _get_parameters(probe: tuple, node_name: str, names: Sequence[str]) -> dict[str, object]:
    node, executor = probe
    client = node.create_client(GetParameters, f"{node_name}/get_parameters")
    try:
        assert client.wait_for_service(timeout_sec=10.0), f"no parameter service of {node_name}"
        future = client.call_async(GetParameters.Request(names=list(names)))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), f"get_parameters of {node_name} did not answer"
        return dict(zip(names, (parameter_value_to_python(v) for v in future.result().values), strict=True))
    finally:
        node.destroy_client(client)


def test_installed_params_file_is_accepted(probe: tuple, workspace: Workspace, tmp_path: Path) -> None:
    """``--params-file <install>/share/flexgantry_ros/config/1a.yaml``: nodes start with it and take its values."""
    ws = workspace
    params = ws.prefix / "share" / PACKAGE / "config" / "1a.yaml"
    runs = [("trajectory_generator", "trajectory_generator", "/", ["--params-file", str(params)]),
            ("drive_emulator", "drive_emulator", "/y1", ["-r", "__ns:=/y1", "--params-file", str(params)])]
    defaults = {"/trajectory_generator": {p.name: p.default for p in trajectory_generator.PARAMETERS},
                "/y1/drive_emulator": {p.name: p.default for p in drive_emulator.PARAMETERS}}
    with _nodes(probe, ws, tmp_path, runs) as started:
        for node_name, node_defaults in defaults.items():
            expected = _section(params, node_name)
            assert expected, f"{params} has no parameters for {node_name}"
            # Some value of the file must differ from the node's default, or this would prove nothing.
            assert any(node_defaults.get(k) != v for k, v in expected.items()), (node_name, expected)
            assert _get_parameters(probe, node_name, sorted(expected)) == expected, node_name
        for s in started:
            assert s.proc.poll() is None, f"{s.name} exited with {s.proc.returncode}:\n{s.output()}"
        _stop_cleanly(probe, started)
