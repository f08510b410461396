"""Start the suite's nodes as separate processes, the way ``ros2 run`` does, and always end them.

``ros2 run flexgantry_ros <exe>`` finds ``<prefix>/lib/flexgantry_ros/<exe>`` through the ament index
(``AMENT_PREFIX_PATH``) and executes it. :func:`package_executable` resolves executables the same way, so what
the suite runs is what a user's ``ros2 run`` would run. In a pip virtual environment nothing sets
``AMENT_PREFIX_PATH``; the venv's prefix is then used, since it is an ament prefix itself.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

PACKAGE = "flexgantry_ros"


def ament_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``env`` (default: this process's) in which this package can be found through the ament index.

    Also keeps DDS on this machine unless the caller chose otherwise, and puts this interpreter's ``bin`` first
    on ``PATH`` so that executables whose shebang is ``/usr/bin/env python3`` run in the same environment.
    The whole environment is passed on: the ROS wheels need ``LD_LIBRARY_PATH`` as their start-up hook set it.
    """
    out = dict(os.environ if env is None else env)
    prefixes = [p for p in out.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes and (Path(sys.prefix) / "share" / "ament_index").is_dir():
        prefixes.append(sys.prefix)
    out["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    out.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    bindir = str(Path(sys.executable).parent)
    if out.get("PATH", "").split(os.pathsep)[0] != bindir:
        out["PATH"] = bindir + os.pathsep + out.get("PATH", "")
    return out


def suite_environment(domain_id: int | None = None, log_dir: str | os.PathLike[str] | None = None) -> dict[str, str]:
    """Environment for one run of the suite: its own ROS_DOMAIN_ID (random in 1..100 unless given or set)."""
    env = ament_environment()
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    elif "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    return env


def package_prefix(env: Mapping[str, str] | None = None) -> Path:
    """The install prefix of this package, found through the ament index as ``ros2 run`` finds it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = ament_environment(env)["AMENT_PREFIX_PATH"]
    try:
        return Path(get_package_prefix(PACKAGE))
    except PackageNotFoundError:
        raise FileNotFoundError(f"package {PACKAGE} is not installed in any prefix of AMENT_PREFIX_PATH="
                                f"{os.environ['AMENT_PREFIX_PATH']!r}; install it first (see README)") from None
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved


def package_executable(name: str, env: Mapping[str, str] | None = None) -> Path:
    """Path of the executable ``lib/flexgantry_ros/<name>`` in the installed package."""
    path = package_prefix(env) / "lib" / PACKAGE / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise FileNotFoundError(f"no executable {name!r} in {path.parent}")
    return path


def package_share(env: Mapping[str, str] | None = None) -> Path:
    """The installed ``share/flexgantry_ros`` directory (package.xml, config/)."""
    return package_prefix(env) / "share" / PACKAGE


class ProcessGroup:
    """Processes of one run; leaving the ``with`` block ends every one of them (SIGINT, SIGTERM, SIGKILL)."""

    def __init__(self, env: Mapping[str, str], log_dir: str | os.PathLike[str]) -> None:
        self.env = dict(env)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, label: str, argv: Sequence[str]) -> subprocess.Popen[bytes]:
        """Start ``argv`` with its stdout and stderr in ``<log_dir>/<label>.log``."""
        with open(self.log_dir / f"{label}.log", "wb") as log:
            proc = subprocess.Popen(list(argv), env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        self.processes[label] = proc
        return proc

    def failed(self) -> dict[str, int]:
        """Processes that have already exited, with their exit codes."""
        return {label: p.returncode for label, p in self.processes.items() if p.poll() is not None}

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system, s) each live process has used so far, read from /proc (Linux)."""
        ticks = os.sysconf("SC_CLK_TCK")
        out = {}
        for label, p in self.processes.items():
            try:
                fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[label] = (int(fields[11]) + int(fields[12])) / ticks
        return out

    def log(self, label: str) -> str:
        """What a process has printed so far."""
        return (self.log_dir / f"{label}.log").read_text(errors="replace")

    def stop(self, timeout: float = 5.0) -> dict[str, int]:
        """End every process: SIGINT, then SIGTERM, then SIGKILL; return the exit codes by label."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [p for p in self.processes.values() if p.poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.wait(max(deadline - time.monotonic(), 0.01))
                except subprocess.TimeoutExpired:
                    pass
        return {label: p.returncode for label, p in self.processes.items()}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
