"""Start the suite's nodes as separate processes, the way ``ros2 run`` does, and always end them.

``ros2 run flexgantry_ros <exe>`` finds ``<prefix>/lib/flexgantry_ros/<exe>`` through the ament index
(``AMENT_PREFIX_PATH``) and executes it. :func:`package_executable` resolves executables the same way, so what
the suite runs is what a user's ``ros2 run`` would run. In a pip virtual environment nothing sets
``AMENT_PREFIX_PATH``; the venv's prefix is then used, since it is an ament prefix itself.

No process outlives the run, whatever ends it: the runner turns SIGTERM and SIGHUP into the same orderly stop as
SIGINT (:func:`raise_on_stop_signals`), every child stops by itself when the runner dies, even by SIGKILL
(:class:`ParentWatch`, Linux's parent-death signal), and the Fast DDS shared-memory files that killed
processes leave in ``/dev/shm`` are removed (:class:`ShmFiles`).

DDS stays on this machine's loopback: every entry point applies the suite's Fast DDS profile
(``config/fastdds_loopback.xml``) unless the user chose otherwise (:func:`confine_dds`).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, MutableMapping, Sequence
from pathlib import Path
from types import FrameType, TracebackType

PACKAGE = "flexgantry_ros"

#: The Fast DDS profile that keeps every participant on the loopback, in ``share/flexgantry_ros/config``.
LOOPBACK_PROFILE = "fastdds_loopback.xml"

#: The variable from which Fast DDS 2.x (Jazzy) reads its default XML profiles.
PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"

#: Set by :class:`ProcessGroup` for its children: the pid of the process whose end makes them stop.
PARENT_PID_ENV = "FLEXGANTRY_PARENT_PID"

#: Set by :class:`ProcessGroup` for its children: the parent's own shared-memory lock files (comma-separated), which
#: the children remove when the parent was killed before it could.
PARENT_SHM_ENV = "FLEXGANTRY_PARENT_SHM"

#: Where Fast DDS keeps its shared-memory segments and ports on Linux.
SHM_DIR = Path("/dev/shm")

#: The signals that end a run in order (the runner stops its processes and exits with 128 + the signal number).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _prefix_path(env: Mapping[str, str]) -> str:
    """``AMENT_PREFIX_PATH`` of ``env`` with this interpreter's prefix added if it is an ament prefix."""
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes and (Path(sys.prefix) / "share" / "ament_index").is_dir():
        prefixes.append(sys.prefix)
    return os.pathsep.join(prefixes)


def confine_dds(env: MutableMapping[str, str], profile: Path | None) -> None:
    """Keep DDS on this machine's loopback unless the user chose otherwise (changes ``env`` in place).

    With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone, rmw_fastrtps_cpp still binds sockets to 0.0.0.0 and to
    the network card's address (it adds an unrestricted UDPv4 transport, even to a profile's own). So when the user
    has set no profile, no static peers and no range other than LOCALHOST, the loopback ``profile`` is applied with
    the range SYSTEM_DEFAULT, which leaves the transports and the discovery to the profile. Otherwise (or without a
    profile) the range defaults to LOCALHOST. Applying it twice changes nothing.
    """
    chosen = (PROFILES_ENV in env or "FASTDDS_DEFAULT_PROFILES_FILE" in env or env.get("ROS_STATIC_PEERS")
              or env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST") not in ("", "LOCALHOST"))
    if profile is None or chosen:
        if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return
    env[PROFILES_ENV] = str(profile)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"


def loopback_profile(env: Mapping[str, str] | None = None) -> Path | None:
    """The installed loopback profile (``share/flexgantry_ros/config/fastdds_loopback.xml``), if there is one."""
    try:
        path = package_share(env) / "config" / LOOPBACK_PROFILE
    except FileNotFoundError:
        return None
    return path if path.is_file() else None


def ament_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``env`` (default: this process's) in which this package can be found through the ament index.

    Also keeps DDS on this machine's loopback unless the caller chose otherwise (:func:`confine_dds`), and puts
    this interpreter's ``bin`` first on ``PATH`` so that executables whose shebang is ``/usr/bin/env python3`` run
    in the same environment. The whole environment is passed on: the ROS wheels need ``LD_LIBRARY_PATH`` as their
    start-up hook set it.
    """
    out = dict(os.environ if env is None else env)
    out["AMENT_PREFIX_PATH"] = _prefix_path(out)
    confine_dds(out, loopback_profile(out))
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
    os.environ["AMENT_PREFIX_PATH"] = _prefix_path(os.environ if env is None else env)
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


# -- signals ------------------------------------------------------------------------------------------------------
class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; it unwinds like Ctrl-C, so every ``with ProcessGroup`` block ends its processes."""

    def __init__(self, signum: int) -> None:
        self.signum = signal.Signals(signum)
        super().__init__(self.signum.name)


def raise_on_stop_signals() -> None:
    """Make SIGTERM and SIGHUP end this process the way SIGINT does: :class:`Interrupted` raised in the main thread.

    Their default action ends the process at once, and its children would keep running. A signal the process was
    started with ignored (``nohup``, a background job of a script) stays ignored.
    """

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise Interrupted(signum)

    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, interrupt)


def interrupted(exc: KeyboardInterrupt) -> int:
    """Say on stderr which signal ended the run; return the exit code for it (128 + the signal number)."""
    signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
    print(f"interrupted by {signum.name}: the run was stopped and its processes ended", file=sys.stderr)
    return 128 + signum


#: prctl(2) option: the signal the kernel sends this process when the thread that started it ends (Linux).
_PR_SET_PDEATHSIG = 1

#: How long (s) a child of a killed parent waits for its siblings to close their participants before it tidies
#: /dev/shm: their orderly stop (at most 3 s for their readers' acknowledgements, nodes.base.SHUTDOWN_ACK_S).
ORPHAN_TIDY_WAIT_S = 5.0


class ParentWatch:
    """In a child of a :class:`ProcessGroup`: stop when the parent ends, even by SIGKILL, and tidy up after it.

    Asks the kernel for SIGTERM at the parent's death (Linux ``PR_SET_PDEATHSIG``, set here in the running image, so
    it holds whatever exec'd before: the shebang's ``env``, the ROS wheels' re-exec); the process's own SIGTERM
    handler then stops it in order. Calls ``stop`` at once if the parent has already ended. Does nothing in a
    process that no ProcessGroup started. The variables are taken out of the environment, so that a process this
    one starts does not take them for its own.

    A killed parent can not remove its shared-memory files, and it never releases the ports of its children that it
    wrote to, so Fast DDS keeps those when the children close them: :meth:`note` and :meth:`tidy` remove them.
    """

    def __init__(self, stop: Callable[[], None]) -> None:
        parent = os.environ.pop(PARENT_PID_ENV, "")
        parent_shm = [name for name in os.environ.pop(PARENT_SHM_ENV, "").split(",") if name]
        self.parent = int(parent) if parent.isdigit() and sys.platform.startswith("linux") else None
        self.shm = ShmFiles(dict.fromkeys(parent_shm, self.parent or 0))
        if self.parent is None:
            return
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            print(f"warning: prctl(PR_SET_PDEATHSIG) refused ({os.strerror(ctypes.get_errno())}): this process will "
                  "not stop by itself if its parent is killed", file=sys.stderr)
        # The parent may have ended before the request was made; the kernel would never send the signal then.
        if self.orphaned:
            stop()

    @property
    def orphaned(self) -> bool:
        """True once the parent that started this process has ended."""
        return self.parent is not None and os.getppid() != self.parent

    def note(self) -> None:
        """Remember this process's shared-memory files and those of others it has open (while its participant is up).

        Called when the process is asked to stop: it knows every process it talks to by then, and the one of a killed
        parent's children that closes last removes what all of them left.
        """
        if self.parent is not None:
            self.shm.note([os.getpid()])
            self.shm.note_mapped(os.getpid())

    def tidy(self, wait: float = ORPHAN_TIDY_WAIT_S) -> None:
        """When this process has closed its participant: if the parent was killed, remove the noted files that no
        process holds any more (the parent's, this process's and those of the others it talked to).

        Waits first, up to ``wait`` s, until the parent's other children have closed theirs too (they stop at the same
        moment): a file is only removed once nobody has it mapped, and each child knows only the files it had open.
        """
        if not self.orphaned:
            return
        marker = f"{PARENT_PID_ENV}={self.parent}".encode()
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(shm_mapped(pid) for pid in _started_by(marker)):
            time.sleep(0.05)
        self.shm.remove_dead(closed=True)


def _started_by(marker: bytes) -> list[int]:
    """The other processes whose environment at start held ``marker`` (``FLEXGANTRY_PARENT_PID=<pid>``)."""
    out = []
    for entry in os.scandir("/proc"):
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if marker in Path(entry.path, "environ").read_bytes().split(b"\0"):
                    out.append(int(entry.name))
            except OSError:
                continue
    return out


# -- shared memory --------------------------------------------------------------------------------------------------
def _is_lock_file(name: str) -> bool:
    return name.startswith(("fastrtps_", "fast_datasharing_")) and name.endswith(("_el", "_sl"))


def shm_locks(pids: Iterable[int]) -> dict[str, int]:
    """The Fast DDS lock files in ``/dev/shm`` that the processes ``pids`` hold locked now, with the holder's pid.

    Read from Linux's ``/proc/locks`` (flock locks by pid and inode); empty where that is not available.
    """
    return _lock_holders({str(pid) for pid in pids}) or {}


def _lock_holders(pids: set[str] | None) -> dict[str, int] | None:
    """Fast DDS lock files held by ``pids`` (None: by anyone), with the holder's pid; None if /proc/locks is unread.

    Read, not tested by taking the lock as ``fastdds shm clean`` does: two processes testing one lock at the same
    moment would each take the other's test for an owner.
    """
    try:
        lines = Path("/proc/locks").read_text().splitlines()
        shm_dev = SHM_DIR.stat().st_dev
        entries = list(os.scandir(SHM_DIR))
    except OSError:
        return None
    holders: dict[int, int] = {}
    for line in lines:
        # "1: FLOCK  ADVISORY  WRITE 6339 00:1c:1315 0 EOF"; a request still waiting has "->" after the number.
        fields = line.split()
        if len(fields) < 6 or fields[1] != "FLOCK" or (pids is not None and fields[4] not in pids):
            continue
        major, minor, inode = fields[5].split(":")
        if os.makedev(int(major, 16), int(minor, 16)) == shm_dev:
            holders[int(inode)] = int(fields[4])
    out = {}
    for entry in entries:
        try:
            if _is_lock_file(entry.name) and entry.inode() in holders:
                out[entry.name] = holders[entry.inode()]
        except OSError:
            continue
    return out


def shm_mapped(pid: int) -> set[str]:
    """The Fast DDS segments and ports in ``/dev/shm`` that the process ``pid`` has mapped (Linux /proc/<pid>/maps).

    A process maps its own and, to write to them, the ports and segments of the processes it talks to.
    """
    try:
        lines = Path(f"/proc/{pid}/maps").read_text().splitlines()
    except OSError:
        return set()
    out = set()
    for line in lines:
        fields = line.split(maxsplit=5)
        if len(fields) < 6 or not fields[5].startswith(f"{SHM_DIR}/"):
            continue
        name = fields[5][len(f"{SHM_DIR}/"):].removesuffix(" (deleted)")
        if name.startswith("sem.") and name.endswith("_mutex"):
            name = name[len("sem."):-len("_mutex")]
        if name.startswith(("fastrtps_", "fast_datasharing_")):
            out.add(name)
    return out


def shm_in_use(but: int | None = None) -> set[str]:
    """The Fast DDS segments and ports that some live process has mapped (of the processes this one may read),
    leaving out the mappings of the process ``but``."""
    out: set[str] = set()
    for entry in os.scandir("/proc"):
        if entry.name.isdigit() and int(entry.name) != but:
            out |= shm_mapped(int(entry.name))
    return out


class ShmFiles:
    """Fast DDS shared-memory files of some processes, noted while they live and removed once they are dead.

    Fast DDS keeps each segment (``fastrtps_<id>``) and port (``fastrtps_port<n>``, with its semaphore
    ``sem.fastrtps_port<n>_mutex``) in ``/dev/shm`` beside a lock file (``<name>_el``, ``<name>_sl``) that its owner
    holds locked while it lives and removes with the rest when it closes; a killed process leaves them all behind.
    Owners are found by pid (:func:`shm_locks`), so only files of the processes noted are removed, and only once no
    process holds their lock or has them mapped (:func:`shm_in_use`): a live process that wrote to a dead one's
    port keeps it open, and would go on writing into a removed file that a new owner of the port never reads.

    Parameters
    ----------
    locks : dict of str to int, optional
        Lock file names already known, with their owners' pids.
    """

    def __init__(self, locks: dict[str, int] | None = None) -> None:
        self.locks = dict(locks or {})

    def note(self, pids: Iterable[int]) -> None:
        """Remember the lock files that the live processes ``pids`` hold now."""
        self.locks.update(shm_locks(pids))

    def note_mapped(self, pid: int) -> None:
        """Remember the segments and ports that the live process ``pid`` has mapped, its own and others'."""
        for base in shm_mapped(pid):
            self.locks.setdefault(f"{base}_el", pid)

    def remove_dead(self, pids: Iterable[int] | None = None, *, closed: bool = False) -> list[str]:
        """Remove the files of the noted locks (of ``pids``, default all) that nobody holds; the names removed.

        The names stay noted: a live process that still writes to a dead one's port makes Fast DDS create it again.
        ``closed``: this process has closed its participants (or is exiting), so its own mappings do not count as
        use: Fast DDS keeps the segments and ports a process has opened mapped until it exits (measured: the
        runner, its participant closed, still mapped every node's segment at its exit, and a killed node's segment
        was left behind once it had exited).
        """
        owners = None if pids is None else set(pids)
        bases = {name[:-3] for name, pid in self.locks.items() if owners is None or pid in owners}
        held = _lock_holders(None)
        if not bases or held is None:
            return []
        in_use = shm_in_use(but=os.getpid() if closed else None)
        removed = []
        for base in sorted(bases):
            if base in in_use or f"{base}_el" in held or f"{base}_sl" in held:
                continue
            for name in (base, f"sem.{base}_mutex", f"{base}_el", f"{base}_sl"):
                try:
                    (SHM_DIR / name).unlink()
                    removed.append(name)
                except FileNotFoundError:
                    pass
        return removed


# -- processes ------------------------------------------------------------------------------------------------------
#: How often (s) a group notes its children's shared-memory files while it is polled.
SHM_NOTE_PERIOD_S = 0.5

#: The shared-memory files of this process and of the processes it started, noted while they lived; what is left of
#: them is removed at exit. A process killed while it wrote to a port of another keeps Fast DDS from removing that
#: port when its owner closes it, and a process that still writes to a dead one's port creates it again.
_NOTED_SHM = ShmFiles()
atexit.register(lambda: _NOTED_SHM.remove_dead(closed=True))


class ProcessGroup:
    """Processes of one run; leaving the ``with`` block ends every one of them (SIGINT, SIGTERM, SIGKILL).

    A child stops by itself when this process ends, also by SIGKILL (:class:`ParentWatch`, used by every node), and
    the shared-memory files of the children that died are removed (:class:`ShmFiles`). Start the processes from the
    thread that lives as long as the group, the main thread: Linux sends the parent-death signal when the thread
    that started a child ends.
    """

    def __init__(self, env: Mapping[str, str], log_dir: str | os.PathLike[str]) -> None:
        self.env = dict(env)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self._shm_noted = 0.0
        self._shm_removed: set[int] = set()

    def start(self, label: str, argv: Sequence[str]) -> subprocess.Popen[bytes]:
        """Start ``argv`` with its stdout and stderr in ``<log_dir>/<label>.log``."""
        own = shm_locks([os.getpid()])
        _NOTED_SHM.locks.update(own)
        env = {**self.env, PARENT_PID_ENV: str(os.getpid()), PARENT_SHM_ENV: ",".join(own)}
        with open(self.log_dir / f"{label}.log", "wb") as log:
            proc = subprocess.Popen(list(argv), env=env, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        self.processes[label] = proc
        return proc

    def failed(self) -> dict[str, int]:
        """Processes that have already exited, with their exit codes; their shared-memory files are removed."""
        self._note_shm()
        ended = {label: p.returncode for label, p in self.processes.items() if p.poll() is not None}
        if dead := {self.processes[label].pid for label in ended} - self._shm_removed:
            _NOTED_SHM.remove_dead(dead)
            self._shm_removed |= dead
        return ended

    def _note_shm(self, now: bool = False) -> None:
        if now or time.monotonic() - self._shm_noted >= SHM_NOTE_PERIOD_S:
            self._shm_noted = time.monotonic()
            _NOTED_SHM.note(p.pid for p in self.processes.values() if p.poll() is None)

    def pids(self) -> dict[str, int]:
        """The process id of every process of the group that is still running, by label."""
        return {label: p.pid for label, p in self.processes.items() if p.poll() is None}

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
        """End every process (SIGINT, then SIGTERM, then SIGKILL), remove what they left in /dev/shm; exit codes."""
        self._note_shm(now=True)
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
        _NOTED_SHM.remove_dead(p.pid for p in self.processes.values())
        return {label: p.returncode for label, p in self.processes.items()}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
