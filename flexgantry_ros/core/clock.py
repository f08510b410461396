"""The sim clock's pacing rule: when simulated time may advance, and to where (the ``sim_clock`` node drives it).

Every node of the testbench computes its outputs by stamp (doc/design.md "Time"), so the clock only has to make sure
that no
node is overrun: it waits until every participant has reported (``/sim_progress``) that its outputs are complete up
to at least ``t_next - lag``, and, at a real-time factor ``rate`` > 0, until the wall time for ``t_next`` has come.
It starts only once every participant has reported: a clock that started with the first would start the others
later in simulated time, and the result would depend on the order in which the processes came up.
"""

from __future__ import annotations

from dataclasses import dataclass

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.parameters import param
from flexgantry_ros.core.testbench import PARTICIPANTS
from flexgantry_ros.core.timeseries import NS_PER_S, seconds_to_ns

#: The ``participants`` entry that stands for any node that reports progress (ROS cannot type an empty list).
ANY_PARTICIPANT = ""


@dataclass(frozen=True)
class SimClockParams:
    """The sim_clock's parameters."""

    rate: float = param(0.0, "real-time factor; 0 runs as fast as the slowest participant allows", "1", 0.0, 1.0e4)
    clock_step: float = param(0.1, "clock step: the clock advances by whole steps", "s", 1.0e-4, 30.0)
    lag: float = param(0.5, "how far the clock may run ahead of the slowest participant's progress (>= clock_step; "
                       "below the 60 s a stamp may lead a receiver's clock)", "s", 1.0e-4, 50.0)
    participants: list[str] = param(list(PARTICIPANTS), "fully qualified names of the nodes to wait for before the "
                                    "first step and to hold back for (default: the testbench's nodes); [''] means "
                                    "every node that reports progress, the first one starting the clock")
    start_time: float = param(0.0, "sim time of the first /clock message", "s", 0.0, 1.0e9)
    end_time: float = param(0.0, "stop advancing at this sim time (0: never)", "s", 0.0, 1.0e9)
    autostart: bool = param(True, "start as soon as the participants are present; false: wait for ~/start")
    stall_warning: float = param(10.0, "wall time after which a participant that holds the clock back without "
                                 "progressing is reported (the clock keeps waiting for it: a frozen node must not "
                                 "change a result)", "s", 0.1, 3600.0)

    def __post_init__(self) -> None:
        if self.lag < self.clock_step:
            raise ConfigurationError(f"parameter 'lag' = {self.lag} s must be >= 'clock_step' = {self.clock_step} s "
                                     "(the clock must be allowed one step ahead)")


@dataclass(frozen=True)
class Holding:
    """A participant that holds the clock back: its name, its progress (ns) and for how long (wall s) it has not
    progressed."""

    name: str
    stamp_ns: int
    stalled_s: float


class ClockPacer:
    """Where the sim clock may be, from the participants' progress and the wall time (see module docstring).

    Wall times are passed in (s of a monotonic clock), so the rule is the same whoever drives it.

    Parameters
    ----------
    params : SimClockParams
    """

    def __init__(self, params: SimClockParams) -> None:
        self.params = params
        self._step_ns = seconds_to_ns(params.clock_step)
        self._lag_ns = seconds_to_ns(params.lag)
        self._end_ns = seconds_to_ns(params.end_time)
        self._start_ns = seconds_to_ns(params.start_time)
        self.expected = frozenset(name for name in params.participants if name != ANY_PARTICIPANT)
        """The participants waited for before the first step (empty: any one that reports)."""
        self.now_ns = self._start_ns
        """The sim time the clock is at, ns."""
        self.progress: dict[str, int] = {}
        """The newest progress (ns) of every node that reported, by name."""
        self._last_advance: dict[str, float] = {}
        self.started = params.autostart
        """False until `start` when ``autostart`` is false."""
        self.wall_start: float | None = None
        """The wall time at which every participant was first present (None before)."""

    def start(self) -> None:
        """Let the clock run once the participants are present (the ``~/start`` service)."""
        self.started = True

    def report(self, name: str, stamp_ns: int, wall: float) -> None:
        """Node ``name`` has its outputs complete up to ``stamp_ns`` (an older report than its newest changes
        nothing)."""
        if stamp_ns > self.progress.get(name, -1):
            self.progress[name] = stamp_ns
            self._last_advance[name] = wall

    @property
    def missing(self) -> list[str]:
        """The expected participants that have not reported yet, sorted."""
        return sorted(self.expected - set(self.progress))

    def ready(self) -> bool:
        """True once started with every expected participant present (any, when none is named)."""
        if not self.started:
            return False
        return not self.missing if self.expected else bool(self.progress)

    def advance(self, wall: float) -> int | None:
        """Move the clock as far as the participants and the rate allow at wall time ``wall``: the new time (ns),
        or None when it stays.

        It jumps straight to the furthest whole step allowed: one message instead of a burst of steps, since the
        nodes compute by stamp and a jump changes nothing for them.
        """
        if not self.ready():
            return None
        if self.wall_start is None:
            self.wall_start = wall
        allowed = min(self.progress.values()) + self._lag_ns
        if self.params.rate > 0:
            allowed = min(allowed, self._start_ns + int((wall - self.wall_start) * self.params.rate * NS_PER_S))
        if self._end_ns:
            allowed = min(allowed, self._end_ns)
        target = self._start_ns + (allowed - self._start_ns) // self._step_ns * self._step_ns
        if target <= self.now_ns:
            return None
        self.now_ns = target
        return target

    def holding(self, wall: float) -> list[Holding]:
        """The participants that keep the clock from its next step and have not progressed for longer than
        ``stall_warning`` (none before the clock runs)."""
        if self.wall_start is None:
            return []
        out = []
        for name, stamp in sorted(self.progress.items()):
            stalled = wall - self._last_advance[name]
            if stamp < self.now_ns + self._step_ns - self._lag_ns and stalled > self.params.stall_warning:
                out.append(Holding(name, stamp, stalled))
        return out
