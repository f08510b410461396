"""The main job as a process of its own, caught mid-run, and what its processes hold: children, sockets, /dev/shm.

Read from Linux's /proc: a child of the runner by its parent pid while the runner lives, and by the marker the
runner puts in every child's environment (``FLEXGANTRY_PARENT_PID``) once it may have been killed.
"""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from flexgantry_ros.core.testbench import NODES, SIM_CLOCK
from flexgantry_ros.processes import PARENT_PID_ENV, SHM_DIR, ament_environment, package_executable, shm_locks

CONFIG = Path(__file__).resolve().parents[2] / "config"

#: Processes the runner starts for Section 5.1: the sim_clock and the testbench's nodes.
N_CHILDREN = len((SIM_CLOCK, *NODES))

#: Written by the sim_clock once the clock runs: the run is under way.
CLOCK_RUNNING = "all participants present"


def short_design(path: Path) -> Path:
    """config/1a.yaml with the profile shortened: x_rel_max 0.2 mm, one repetition, 1 s dwells (10.8 s)."""
    document = yaml.safe_load((CONFIG / "1a.yaml").read_text())
    document["/trajectory_generator"]["ros__parameters"].update(x_rel_max=0.2e-3, repetitions=1, dwell=1.0)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def parent_pid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting to be reaped has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _pids() -> list[int]:
    return [int(d) for d in os.listdir("/proc") if d.isdigit()]


def children(pid: int) -> list[int]:
    return [p for p in _pids() if parent_pid(p) == pid]


def marked(runner_pid: int) -> list[int]:
    """Live processes whose environment says the runner ``runner_pid`` started them."""
    marker = f"{PARENT_PID_ENV}={runner_pid}".encode()
    out = []
    for p in _pids():
        try:
            if marker in Path(f"/proc/{p}/environ").read_bytes().split(b"\0") and alive(p):
                out.append(p)
        except OSError:
            continue
    return out


def wait_until_gone(pids: list[int], bound: float) -> list[int]:
    """Wait up to ``bound`` s for every process of ``pids`` to end; those still running."""
    deadline = time.monotonic() + bound
    while (left := [p for p in pids if alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def shm_files_of(pids: list[int]) -> set[str]:
    """The /dev/shm files of the processes ``pids``: their locks, the segments and ports locked, the semaphores."""
    out = set()
    for lock in shm_locks(pids):
        base = lock[:-3]
        out |= {lock, base} | ({f"sem.{base}_mutex"} if (SHM_DIR / f"sem.{base}_mutex").exists() else set())
    return out


def left_unused(names: set[str]) -> list[str]:
    """The files of ``names`` still in /dev/shm whose segment or port no live process has mapped or locked: garbage.

    A file of a run can outlive it in use: a port of Fast DDS's machine-wide range (7000 + n) is taken over by a
    process of another run as soon as the run's process that had it is gone (a port's semaphore is not kept open).
    """
    in_use = set(shm_locks(_pids()))
    for pid in _pids():
        try:
            maps = Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            continue
        in_use |= {line.rsplit(f"{SHM_DIR}/", 1)[1].removesuffix(" (deleted)") for line in maps.splitlines()
                   if f" {SHM_DIR}/" in line}
    in_use_bases = {_base(name) for name in in_use}
    return sorted(name for name in names if (SHM_DIR / name).exists() and _base(name) not in in_use_bases)


def _base(name: str) -> str:
    """The segment or port a file belongs to: itself, or the one of a lock file or a port's semaphore."""
    if name.startswith("sem.") and name.endswith("_mutex"):
        return name[len("sem."):-len("_mutex")]
    return name[:-3] if name.endswith(("_el", "_sl")) else name


def inet_sockets(pid: int) -> list[tuple[str, str, int]]:
    """(table, address, port) of every UDP and TCP socket, IPv4 and IPv6, that the process ``pid`` holds.

    The kernel lists the sockets of the whole network namespace in ``/proc/<pid>/net/*``; those of the process are
    the ones whose inode one of its file descriptors points to.
    """
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[len("socket:["):-1]))
    out = []
    for table, family in (("udp", socket.AF_INET), ("udp6", socket.AF_INET6), ("tcp", socket.AF_INET),
                          ("tcp6", socket.AF_INET6)):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if int(fields[9]) not in inodes:
                continue
            address, port = fields[1].split(":")
            # The kernel prints the address as 32-bit words in host byte order.
            raw = b"".join(struct.pack("=I", int(address[i:i + 8], 16)) for i in range(0, len(address), 8))
            out.append((table, socket.inet_ntop(family, raw), int(port, 16)))
    return out


@dataclass
class Run:
    """The main job caught mid-run."""

    proc: subprocess.Popen[str]
    output_dir: Path
    children: list[int]

    def child(self, arg: str) -> int:
        """The child with ``arg`` on its command line (``__ns:=/y1``), or running the executable ``arg``."""
        for pid in self.children:
            argv = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
            if any(a == arg or a.endswith(f"/{arg}") for a in argv):
                return pid
        raise LookupError(arg)

    def logs(self) -> dict[str, str]:
        return {p.stem: p.read_text(errors="replace") for p in self.output_dir.glob("run_*/*.log")}

    def end(self) -> None:
        """Leave nothing running, whatever the test did (SIGKILL)."""
        for pid in [*marked(self.proc.pid), *self.children]:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate()


def _default_stop_signals() -> None:
    """In the child before it executes the main job: SIGINT, SIGTERM and SIGHUP as a shell's foreground job has them."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def start_mid_run(tmp_path: Path, timeout: float = 60.0) -> Run:
    """Start ``flexgantry-experiment`` on the short profile at real time and return once its clock runs.

    The main job starts with the default disposition of the stop signals, whatever this process inherited: it keeps a
    signal that it was started with ignored (``nohup``, a background job of a script), and a test run under ``nohup``
    would otherwise see SIGHUP ignored (as a local CI run once did)."""
    env = ament_environment()
    output_dir = tmp_path / "out"
    argv = [str(package_executable("experiment", env)), "--params", str(short_design(tmp_path / "short.yaml")),
            "--truth", str(CONFIG / "1a_truth.yaml"), "--section", "5.1", "--rate", "1.0", "--no-progress",
            "--output-dir", str(output_dir)]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            text=True, preexec_fn=_default_stop_signals)
    run = Run(proc, output_dir, [])
    deadline = time.monotonic() + timeout
    try:
        while not any(CLOCK_RUNNING in p.read_text(errors="replace") for p in output_dir.glob("run_*/sim_clock.log")):
            assert proc.poll() is None, f"the main job exited with {proc.returncode}: {proc.communicate()}"
            assert time.monotonic() < deadline, f"the clock did not start within {timeout} s: {run.logs()}"
            time.sleep(0.1)
        run.children = children(proc.pid)
        assert len(run.children) == N_CHILDREN, run.children
    except BaseException:
        run.end()
        raise
    return run
