"""The TwinCAT bridge without ROS and without pyads: the PLC's drive states as stamped samples, the correction table
into the PLC, and a link that survives the PLC going away.

What the ``twincat_bridge`` node does is this module's `AdsBridge`, driven through an `AdsClient` (a small
protocol: open, close, symbol information, one sum read, read and write by name). The node gives it the pyads
client (`flexgantry_ros.core.io.pyads_client`); the tests give it the same client against pyads' ADS test server, or
a stand-in.

**One read per cycle.** Each cycle reads every axis's symbols and the PLC's timestamp in one ADS sum read
(``ADSIGRP_SUMUP_READ``, what pyads' ``read_list_by_name`` sends): one request, one response, which the PLC's ADS
server answers from one state of its process image, so the three axes and the stamp belong to one PLC instant. A
structure would be as consistent but asks the user to declare one; ADS device notifications come per variable
with their own timestamps and would have to be paired up again, and pyads' test server does not send them over
TCP at all (it calls the client's callback in-process), so they could not be tested here.

**Stamps.** A sample's stamp is the PLC's timestamp mapped to ROS time (`StampMapping`): ``stamp_ns =
ticks * unit + epoch + offset``; ``epoch`` is the PLC clock's zero in Unix time (``dc``: 2000-01-01, TwinCAT's
distributed clocks; ``filetime``: 1601-01-01, Windows FILETIME; ``unix``) or, with ``first_sample``, chosen at the
first sample of each connection so that it carries the node's clock then (a PLC clock that counts from its start).
A read whose stamp equals the last published one (the PLC did not run a cycle since, or it is stopped) gives no
sample: no stamp is published twice, and no stale value is published as new. A PLC's stamp passes the checks a
subscriber applies to a stamp from a topic (`flexgantry_ros.core.timeseries`), so that what the bridge publishes
is taken: at most ``MAX_STAMP_LEAD_NS`` after the node's clock (`stamp_lead_problem`), not before 1970
(`stamp_from_parts`), later than the last published; and its ticks are not negative (an all-ones LINT reads -1). A
read that fails them (a glitch: one cycle's timestamp far ahead, all ones, the clock gone back) gives no sample
and is counted (``refused_stamps`` on ``/diagnostics``); it never becomes the stamp later ones are compared with,
so the next good read is published. With ``first_sample`` a refusal right after the epoch was chosen chooses it
again: of the two reads one glitched, and the node's clock stamps either.

**The link.** A request that fails (timeout, refused connection, route removed, PLC not in RUN) closes the client;
the bridge reopens it after a back-off that doubles from ``retry.initial`` to ``retry.max``. The samples missed
meanwhile are not invented: the next sample after a loss is published with its own PLC stamp, so the calibration
sees the hole (its ``max_encoder_gap``), and the bridge reports the gap (`Gap`) on ``/diagnostics``. A symbol that
does not exist or has another type than expected is a configuration error (`PlcConfigurationError`): the bridge
stops, saying which parameter names which symbol.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from flexgantry_ros.core.calibration.exports import (
    DEFAULT_RESOLUTION,
    TWINCAT_WORK_DIRECTION,
    UNIT_SCALE,
    DirectedTable,
    ExportOptions,
    ExportReport,
    controller_tables,
)
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.interfaces import GANTRY_JOINTS, Y_AXES
from flexgantry_ros.core.machine.correction import Correction, DirectionalCorrection
from flexgantry_ros.core.machine.table_check import check_correction
from flexgantry_ros.core.parameters import param, per_axis
from flexgantry_ros.core.timeseries import NS_PER_S, InvalidStamp, stamp_from_parts, stamp_lead_problem

#: Nanoseconds per tick of each ``timestamp.unit``.
TICK_NS: dict[str, int] = {"ns": 1, "100ns": 100, "us": 1000, "ms": 1_000_000}

#: Zero of each ``timestamp.epoch`` in Unix time, ns (``first_sample`` is chosen at run time).
EPOCH_NS: dict[str, int] = {"dc": 946_684_800 * 10**9, "filetime": -11_644_473_600 * 10**9, "unix": 0}
EPOCHS = (*EPOCH_NS, "first_sample")

#: PLC types accepted for each kind of symbol (the type name the PLC's symbol information gives).
POSITION_TYPES = ("LREAL", "REAL")
TIMESTAMP_TYPES = ("ULINT", "LINT")
FLAG_TYPES = ("BOOL",)

#: Tc2_MC2 ``ST_PositionCompensationTableElement``: ``Position``, ``Compensation``, both LREAL (16 bytes).
TABLE_ELEMENT = "ST_PositionCompensationTableElement"
TABLE_ELEMENT_SIZE = 16
_ARRAY = re.compile(r"ARRAY\s*\[\s*(-?\d+)\s*\.\.\s*(-?\d+)\s*\]\s+OF\s+(\w+)", re.IGNORECASE)

#: The members of ``ST_PositionCompensationTableParameter`` the bridge writes, with their PLC types (``Direction`` is
#: the enumeration ``E_WorkDirection``, 2 bytes), written member by member so that the structure's packing on the
#: PLC does not matter.
PARAMETER_MEMBERS: tuple[tuple[str, str], ...] = (
    ("MinPosition", "LREAL"), ("MaxPosition", "LREAL"), ("NoOfTableElements", "UDINT"),
    ("Direction", "INT"), ("Modulo", "BOOL"))


class AdsLinkError(ConnectionError):
    """The PLC cannot be reached or did not answer (timeout, refused, route removed, not in RUN): retried."""


class PlcConfigurationError(ConfigurationError):
    """A configured symbol does not exist on the PLC, or has another type or size than expected: not retried."""


class WriteRefused(RuntimeError):
    """The correction table is not written, nothing was: an axis is moving, the compensation is on, the link is down,
    or the table is one no machine may get (`flexgantry_ros.core.machine.table_check`)."""


class WriteVerificationError(RuntimeError):
    """The table read back from the PLC differs from the table written."""


class WriteFailed(RuntimeError):
    """A write that failed once it had begun; the message says why and what the PLC holds now.

    Attributes
    ----------
    restored : bool
        True: what the PLC held before was written back and read back equal. False: restoring failed too, and the
        tables' symbols are in an unknown state.
    link_lost : bool
        The failure was the link's (`AdsLinkError`).
    """

    def __init__(self, message: str, *, restored: bool, link_lost: bool) -> None:
        super().__init__(message)
        self.restored = restored
        self.link_lost = link_lost


@dataclass(frozen=True)
class SymbolInfo:
    """What the PLC says about a symbol: its type name (``LREAL``, ``ARRAY [1..50] OF ...``) and size, bytes."""

    type_name: str
    size: int


class AdsClient(Protocol):
    """What the bridge needs of an ADS client; `flexgantry_ros.core.io.pyads_client.PyadsClient` is the real one.

    Every call raises `AdsLinkError` when the PLC does not answer and `PlcConfigurationError` when it answers that a
    symbol does not exist or a size is wrong. ``plc_type`` is a PLC type name (``LREAL``, ``BOOL``, ``UDINT``,
    ``INT``, ``ULINT``), ``count`` > 1 an array of it.
    """

    def open(self) -> None: ...

    def close(self) -> None: ...

    def symbol_info(self, name: str) -> SymbolInfo: ...

    def read_list_by_name(self, names: Sequence[str]) -> Mapping[str, object]: ...

    def read_by_name(self, name: str, plc_type: str, count: int = 1) -> object: ...

    def write_by_name(self, name: str, value: object, plc_type: str, count: int = 1) -> None: ...


@dataclass(frozen=True)
class AxisSymbols:
    """The PLC symbols of one axis read each cycle (``<axis>.position``, ...; doc/reference.md "twincat_bridge")."""

    position: str = param("GVL_Flexgantry.f{KEY}Position", "{key}: PLC symbol of the actual position")
    velocity: str = param("GVL_Flexgantry.f{KEY}Velocity", "{key}: PLC symbol of the actual velocity; empty: not "
                          "read (JointState velocity empty)")
    effort: str = param("GVL_Flexgantry.f{KEY}Force", "{key}: PLC symbol of the motor force or current; empty: not "
                        "read (JointState effort empty)")

    def read(self) -> dict[str, str]:
        """The symbols read each cycle: ``position`` and, when given, ``velocity``, ``effort``."""
        return {what: name for what, name in (("position", self.position), ("velocity", self.velocity),
                                              ("effort", self.effort)) if name or what == "position"}


@dataclass(frozen=True)
class TableSymbols:
    """The PLC symbols of one Y axis's correction table and the states that forbid writing it."""

    moving: str = param("GVL_Flexgantry.b{KEY}Moving", "{key}: PLC symbol of a BOOL, TRUE while the axis moves (no "
                        "table is written then)")
    compensation_enabled: str = param("GVL_Flexgantry.b{KEY}CompensationOn", "{key}: PLC symbol of a BOOL, TRUE "
                                      "while MC_TableBasedPositionCompensation is enabled (no table is written then)")
    table: str = param("GVL_Flexgantry.a{KEY}Compensation", "{key}: PLC symbol of the ARRAY OF "
                       f"{TABLE_ELEMENT} the table is written to")
    table_parameter: str = param("GVL_Flexgantry.st{KEY}CompensationParameter", "{key}: PLC symbol of the "
                                 "ST_PositionCompensationTableParameter of the table")


@dataclass(frozen=True)
class TwinCatBridgeParams:
    """Parameters of the ``twincat_bridge`` node (doc/user_guide.md "On the real testbench")."""

    ams_net_id: str = param("127.0.0.1.1.1", "AMS Net ID of the PLC's TwinCAT runtime: six dot-separated integers "
                            "0-255")
    ip: str = param("127.0.0.1", "IP address of the PLC (its ADS router listens on TCP 48898); host:port for "
                    "another TCP port")
    port: int = param(851, "AMS port of the PLC runtime (851: the first TwinCAT 3 PLC)", "", 1, 65535)
    cycle_time: float = param(0.01, "interval of the reads (wall time); a read with a new PLC timestamp gives one "
                              "sample of every axis", "s", 0.001, 10.0)
    timeout: float = param(0.5, "ADS timeout of one request", "s", 0.01, 60.0)
    axes: Mapping[str, AxisSymbols] = per_axis(AxisSymbols, GANTRY_JOINTS)
    position_unit: str = param("mm", "length unit of the PLC's positions, velocities (per s) and tables",
                               choices=tuple(UNIT_SCALE))
    effort_scale: float = param(1.0, "factor from the PLC's effort value to the published effort (1 for a force in "
                                "N; the force constant for a current in A)", "N per PLC unit", 1e-9, 1e9)
    timestamp_symbol: str = param("GVL_Flexgantry.nTimestamp", "PLC symbol of the timestamp of the values (ULINT "
                                  "or LINT), e.g. the task's distributed-clock time", name="timestamp.symbol")
    timestamp_unit: str = param("ns", "unit of the timestamp's ticks", choices=tuple(TICK_NS),
                                name="timestamp.unit")
    timestamp_epoch: str = param("dc", "zero of the timestamp: dc 2000-01-01 (distributed clocks), filetime "
                                 "1601-01-01, unix 1970-01-01 (all UTC), first_sample: the node's clock at each "
                                 "connection's first sample", choices=EPOCHS, name="timestamp.epoch")
    timestamp_offset: float = param(0.0, "added to every stamp (the PLC clock's difference from this host's)", "s",
                                    -1e6, 1e6, name="timestamp.offset")
    gap_report: float = param(0.1, "consecutive samples further apart than this are reported as a gap", "s",
                              0.001, 3600.0)
    stale_warning: float = param(1.0, "reads without a new PLC timestamp for this long are reported (PLC stopped?)",
                                 "s", 0.01, 3600.0)
    retry_initial: float = param(0.5, "wait before the first reconnection attempt; doubled after each failure",
                                 "s", 0.01, 60.0, name="retry.initial")
    retry_max: float = param(10.0, "longest wait between reconnection attempts", "s", 0.01, 3600.0,
                             name="retry.max")
    tables: Mapping[str, TableSymbols] = per_axis(TableSymbols, Y_AXES)
    table_file: str = param("", "~/write_correction: a correction table file (CSV or YAML, as the calibration "
                            "writes it); empty: the table last received on /calibration/correction_table")
    table_resolution: float = param(DEFAULT_RESOLUTION, "increment the written table is rounded to", "m", 1e-12,
                                    1e-3, name="table.resolution")

    def __post_init__(self) -> None:
        parts = self.ams_net_id.split(".")
        if not (len(parts) == 6 and all(part.isascii() and part.isdigit() and int(part) <= 255 for part in parts)):
            raise ConfigurationError(f"parameter 'ams_net_id' = {self.ams_net_id!r} is invalid: expected six "
                                     "dot-separated integers 0-255, like 5.80.201.232.1.1")
        for axis in GANTRY_JOINTS:
            if not self.axes[axis].position:
                raise ConfigurationError(f"parameter '{axis}.position' is empty: expected the PLC symbol of the "
                                         f"{axis} axis's actual position")
        if not self.timestamp_symbol:
            raise ConfigurationError("parameter 'timestamp.symbol' is empty: expected the PLC symbol of the values' "
                                     "timestamp")
        if self.retry_max < self.retry_initial:
            raise ConfigurationError(f"parameter 'retry.max' = {self.retry_max!r} is invalid: expected at least "
                                     f"retry.initial ({self.retry_initial!r} s)")

    def symbols(self, axis: str) -> dict[str, str]:
        """The symbols read each cycle for ``axis`` (`AxisSymbols.read`)."""
        return self.axes[axis].read()


@dataclass(frozen=True)
class StampMapping:
    """PLC timestamp ticks to ROS time (module docstring): ``stamp_ns = ticks * tick_ns + epoch_ns + offset_ns``."""

    tick_ns: int
    epoch_ns: int | None
    """None: ``first_sample`` (the bridge sets it per connection)."""
    offset_ns: int

    @classmethod
    def of(cls, params: TwinCatBridgeParams) -> StampMapping:
        return cls(TICK_NS[params.timestamp_unit], EPOCH_NS.get(params.timestamp_epoch),
                   int(round(params.timestamp_offset * 1e9)))

    def stamp_ns(self, ticks: int, epoch_ns: int) -> int:
        return ticks * self.tick_ns + epoch_ns + self.offset_ns


@dataclass(frozen=True)
class Sample:
    """One PLC instant: stamp (ns, ROS time) and per axis position (m), velocity (m/s), effort (N) or None."""

    stamp_ns: int
    plc_ticks: int
    position: dict[str, float]
    velocity: dict[str, float | None]
    effort: dict[str, float | None]


@dataclass(frozen=True)
class Gap:
    """Samples missing between two published stamps (ns): the link was lost, the reads stalled, stamps were refused."""

    start_ns: int
    end_ns: int
    reason: str

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True)
class Event:
    """Something a person should read in the log: ``level`` "info", "warning" or "error"."""

    level: str
    message: str


@dataclass
class PollResult:
    """What one `AdsBridge.poll` gives: at most one sample, the gap it closes, the events to log."""

    sample: Sample | None = None
    gap: Gap | None = None
    events: list[Event] = field(default_factory=list)


@dataclass(frozen=True)
class WriteReport:
    """A table written and read back equal: points per drive, grid (PLC unit) and the resampling's difference (m)."""

    count: int
    start: float
    step: float
    unit: str
    max_difference: float
    export: ExportReport


def _check_type(params_name: str, symbol: str, info: SymbolInfo, allowed: Sequence[str]) -> None:
    if info.type_name.upper() not in allowed:
        raise PlcConfigurationError(f"parameter '{params_name}': PLC symbol {symbol!r} is of type {info.type_name} "
                                    f"({info.size} bytes): expected {' or '.join(allowed)}")


def _info(client: AdsClient, params_name: str, symbol: str) -> SymbolInfo:
    """The symbol's information; a PLC that does not know it gives a `PlcConfigurationError` naming the parameter."""
    try:
        return client.symbol_info(symbol)
    except PlcConfigurationError as exc:
        raise PlcConfigurationError(f"parameter '{params_name}': {exc}") from exc


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlcConfigurationError(f"PLC symbol {name!r} gave {value!r}: expected a number")
    return float(value)


class AdsBridge:
    """The bridge's state (module docstring): call `poll` every cycle with the time now.

    Parameters
    ----------
    params : TwinCatBridgeParams
    client : AdsClient
        Not open yet; the bridge opens, closes and reopens it.
    """

    def __init__(self, params: TwinCatBridgeParams, client: AdsClient) -> None:
        self.params = params
        self.client = client
        self.mapping = StampMapping.of(params)
        self.connected = False
        self.failed: PlcConfigurationError | None = None
        self.last_error = ""
        self.samples = 0
        self.stale_reads = 0
        self.nonfinite_reads = 0
        self.refused_stamps = 0
        """Reads whose PLC timestamp was refused (module docstring)."""
        self.last_refused_stamp = ""
        self.connections = 0
        self.gaps: list[Gap] = []
        self.last_stamp_ns: int | None = None
        self._epoch_ns = self.mapping.epoch_ns
        self._attempts = 0
        self._next_try_s = -math.inf
        self._lost_since_sample = False
        self._last_new_s: float | None = None
        self._stale_reported = False
        self._refused_since_sample = 0
        # first_sample: the last sample published is the one the epoch was chosen at.
        self._epoch_sample = False
        self._names = [params.timestamp_symbol] + [s for a in GANTRY_JOINTS for s in params.symbols(a).values()]

    # -- the link ---------------------------------------------------------------------------------------------
    @property
    def retry_in_s(self) -> float:
        """Wait before the next reconnection attempt, s (after ``_attempts`` failures)."""
        p = self.params
        return float(min(p.retry_initial * 2.0 ** max(self._attempts - 1, 0), p.retry_max))

    def _connect(self, now_s: float, result: PollResult) -> None:
        p = self.params
        try:
            self.client.open()
            self._check_symbols()
        except PlcConfigurationError as exc:
            self.client.close()
            self.failed = exc
            self.last_error = str(exc)
            result.events.append(Event("error", f"PLC {self.where}: {exc}"))
            return
        except AdsLinkError as exc:
            self.client.close()
            self._attempts += 1
            self._next_try_s = now_s + self.retry_in_s
            first = self._attempts == 1 and not self.last_error
            self.last_error = str(exc)
            result.events.append(Event(
                "error" if first else "info",
                f"cannot reach the PLC {self.where}: {exc}; retrying in {self.retry_in_s:g} s (attempt "
                f"{self._attempts}, the wait doubles up to retry.max = {p.retry_max:g} s)"))
            return
        self.connected = True
        self.connections += 1
        self._attempts = 0
        self._last_new_s = now_s
        if p.timestamp_epoch == "first_sample":
            self._epoch_ns = None
        result.events.append(Event("info", f"connected to the PLC {self.where}"
                                   + (f" (connection {self.connections})" if self.connections > 1 else "")))

    def _lose(self, now_s: float, exc: Exception, result: PollResult) -> None:
        self.client.close()
        self.connected = False
        self._attempts = 1
        self._next_try_s = now_s + self.retry_in_s
        self._lost_since_sample = True
        self.last_error = str(exc)
        result.events.append(Event("error", f"lost the PLC {self.where}: {exc}; no samples until it answers again "
                                   f"(retrying in {self.retry_in_s:g} s)"))

    @property
    def where(self) -> str:
        p = self.params
        return f"{p.ams_net_id}:{p.port} at {p.ip}"

    def _check_symbols(self) -> None:
        """Every configured symbol exists with an accepted type (`PlcConfigurationError` names the parameter)."""
        p = self.params
        checks: list[tuple[str, str, Sequence[str]]] = [("timestamp.symbol", p.timestamp_symbol, TIMESTAMP_TYPES)]
        for axis in GANTRY_JOINTS:
            checks += [(f"{axis}.{what}", name, POSITION_TYPES) for what, name in p.symbols(axis).items()]
        for params_name, symbol, allowed in checks:
            _check_type(params_name, symbol, _info(self.client, params_name, symbol), allowed)

    # -- the cycle --------------------------------------------------------------------------------------------
    def poll(self, now_s: float, ros_now_ns: int) -> PollResult:
        """One cycle: (re)connect when due, else read; ``now_s`` a monotonic clock, ``ros_now_ns`` the node's."""
        result = PollResult()
        if self.failed is not None:
            return result
        if not self.connected:
            if now_s < self._next_try_s:
                return result
            self._connect(now_s, result)
            if not self.connected:
                return result
        try:
            values = self.client.read_list_by_name(self._names)
        except (AdsLinkError, PlcConfigurationError) as exc:
            # A symbol that vanishes while connected is a PLC program being replaced: reconnect, check again.
            self._lose(now_s, exc, result)
            return result
        try:
            self._sample(values, now_s, ros_now_ns, result)
        except PlcConfigurationError as exc:
            self.client.close()
            self.connected = False
            self.failed = exc
            self.last_error = str(exc)
            result.events.append(Event("error", f"PLC {self.where}: {exc}"))
        return result

    def _stamp(self, ticks: int, ros_now_ns: int) -> tuple[int, str | None]:
        """The stamp (ns) of a read whose PLC timestamp is ``ticks``, and why it is refused (None: taken)."""
        if ticks < 0:
            return 0, f"{ticks} ticks: the PLC's clock counts from zero (an all-ones LINT reads -1)"
        if self._epoch_ns is None:
            self._epoch_ns = ros_now_ns - ticks * self.mapping.tick_ns - self.mapping.offset_ns
        stamp = self.mapping.stamp_ns(ticks, self._epoch_ns)
        try:
            stamp_from_parts(*divmod(stamp, NS_PER_S))  # as a subscriber reads the published stamp
        except InvalidStamp as exc:
            return stamp, str(exc)
        problem = stamp_lead_problem(stamp, ros_now_ns)
        if problem is None and self.last_stamp_ns is not None and stamp < self.last_stamp_ns:
            problem = (f"stamp {stamp} ns is older than the last published ({self.last_stamp_ns} ns): the PLC's clock "
                       "went back")
        return stamp, problem

    def _refuse(self, ticks: int, problem: str) -> str:
        """Count a refused timestamp; return what was refused and why."""
        self.refused_stamps += 1
        self.last_refused_stamp = f"{self.params.timestamp_symbol} = {ticks}: {problem}"
        return self.last_refused_stamp

    def _sample(self, values: Mapping[str, object], now_s: float, ros_now_ns: int, result: PollResult) -> None:
        p = self.params
        ticks = values[p.timestamp_symbol]
        if isinstance(ticks, bool) or not isinstance(ticks, int):
            raise PlcConfigurationError(f"PLC symbol {p.timestamp_symbol!r} gave {ticks!r}: expected an integer")
        choosing_epoch = self._epoch_ns is None
        stamp, problem = self._stamp(ticks, ros_now_ns)
        if problem is not None and self._epoch_sample:
            result.events.append(Event("warning", f"refused the PLC timestamp {self._refuse(ticks, problem)}; it or "
                                       "the one the epoch was chosen at glitched: the epoch is chosen again here"))
            self._epoch_ns, choosing_epoch = None, True
            stamp, problem = self._stamp(ticks, ros_now_ns)
        if problem is not None:
            refused = self._refuse(ticks, problem)
            if not self._refused_since_sample:
                result.events.append(Event("warning", f"refused the PLC timestamp {refused}; no sample until a read "
                                           "with a good one"))
            self._refused_since_sample += 1
            return
        if stamp == self.last_stamp_ns:
            self.stale_reads += 1
            since = now_s - (self._last_new_s if self._last_new_s is not None else now_s)
            if since >= p.stale_warning and not self._stale_reported:
                self._stale_reported = True
                result.events.append(Event("warning", f"the PLC timestamp {p.timestamp_symbol} has not advanced for "
                                           f"{since:.1f} s (PLC stopped?): no samples"))
            return
        scale = UNIT_SCALE[p.position_unit]
        position: dict[str, float] = {}
        velocity: dict[str, float | None] = {}
        effort: dict[str, float | None] = {}
        for axis in GANTRY_JOINTS:
            names = p.symbols(axis)
            position[axis] = _number(names["position"], values[names["position"]]) / scale
            velocity[axis] = (_number(names["velocity"], values[names["velocity"]]) / scale
                              if "velocity" in names else None)
            effort[axis] = (_number(names["effort"], values[names["effort"]]) * p.effort_scale
                            if "effort" in names else None)
        numbers = [*position.values(), *(v for v in (*velocity.values(), *effort.values()) if v is not None)]
        if not all(math.isfinite(v) for v in numbers):
            self.nonfinite_reads += 1
            return
        if self.last_stamp_ns is not None:
            reason = ("link lost" if self._lost_since_sample else
                      "" if stamp - self.last_stamp_ns <= p.gap_report * 1e9 else
                      "stamps refused" if self._refused_since_sample else "reads stalled")
            if reason:
                result.gap = Gap(self.last_stamp_ns, stamp, reason)
                self.gaps.append(result.gap)
                result.events.append(Event("warning", f"gap in the samples ({reason}): {result.gap.duration_s:.3f} s "
                                           f"without samples, from {self.last_stamp_ns} ns to {stamp} ns"))
        if self._refused_since_sample:
            result.events.append(Event("info", f"the PLC timestamp is good again, after {self._refused_since_sample} "
                                       "refused read(s)"))
        self._lost_since_sample = False
        self._stale_reported = False
        self._refused_since_sample = 0
        self._epoch_sample = choosing_epoch
        self._last_new_s = now_s
        self.last_stamp_ns = stamp
        self.samples += 1
        result.sample = Sample(stamp, ticks, position, velocity, effort)

    def status(self) -> tuple[str, str, dict[str, str]]:
        """Level ("ok", "warn", "error"), message and key/values of the link, for /diagnostics."""
        values = {"ams_net_id": self.params.ams_net_id, "port": str(self.params.port), "ip": self.params.ip,
                  "connected": str(self.connected).lower(), "connections": str(self.connections),
                  "samples": str(self.samples), "stale_reads": str(self.stale_reads),
                  "nonfinite_reads": str(self.nonfinite_reads), "refused_stamps": str(self.refused_stamps),
                  "last_refused_stamp": self.last_refused_stamp, "gaps": str(len(self.gaps)),
                  "last_stamp_ns": str(self.last_stamp_ns if self.last_stamp_ns is not None else ""),
                  "last_error": self.last_error}
        if self.gaps:
            gap = self.gaps[-1]
            values.update(last_gap_start_ns=str(gap.start_ns), last_gap_end_ns=str(gap.end_ns),
                          last_gap_s=f"{gap.duration_s:.6f}", last_gap_reason=gap.reason)
        if self.failed is not None:
            return "error", f"configuration error: {self.failed}", values
        if not self.connected:
            return "error", f"no link to the PLC {self.where}: {self.last_error}", values
        if self._refused_since_sample:
            return "warn", f"connected to {self.where}, but refusing its timestamp {self.last_refused_stamp}", values
        if self._stale_reported:
            return "warn", f"connected to {self.where}, but the PLC timestamp does not advance", values
        return "ok", f"connected to {self.where}", values

    # -- the correction table ---------------------------------------------------------------------------------
    def write_correction(self, table: Correction) -> WriteReport:
        """Write ``table`` for y1 and y2 into the PLC and read it back (module docstring of `write_correction`)."""
        if not self.connected:
            raise WriteRefused(f"not connected to the PLC {self.where}"
                               + (f": {self.last_error}" if self.last_error else ""))
        try:
            return write_correction(self.client, self.params, table)
        except (AdsLinkError, WriteFailed) as exc:
            if isinstance(exc, AdsLinkError) or exc.link_lost:
                # The cycle reconnects at its next poll; the samples missed meanwhile are a gap like any other.
                self.client.close()
                self.connected = False
                self._next_try_s = -math.inf
                self._lost_since_sample = True
                self.last_error = str(exc)
            raise


def _check_table_symbols(client: AdsClient, p: TwinCatBridgeParams, axis: str) -> int:
    """Check ``axis``'s table symbols; return how many elements the PLC's array holds."""
    name = p.tables[axis].table
    info = _info(client, f"{axis}.table", name)
    match = _ARRAY.fullmatch(info.type_name.strip())
    if match is None or match.group(3) != TABLE_ELEMENT:
        raise PlcConfigurationError(f"parameter '{axis}.table': PLC symbol {name!r} is of type {info.type_name}: "
                                    f"expected ARRAY [..] OF {TABLE_ELEMENT}")
    capacity = int(match.group(2)) - int(match.group(1)) + 1
    if info.size != capacity * TABLE_ELEMENT_SIZE:
        raise PlcConfigurationError(f"parameter '{axis}.table': PLC symbol {name!r} has {info.size} bytes: expected "
                                    f"{capacity} x {TABLE_ELEMENT_SIZE} (two LREALs per element)")
    parameter = p.tables[axis].table_parameter
    for member, plc_type in PARAMETER_MEMBERS:
        member_info = _info(client, f"{axis}.table_parameter", f"{parameter}.{member}")
        if member == "Direction":
            if member_info.size != 2:
                raise PlcConfigurationError(f"parameter '{axis}.table_parameter': {parameter}.Direction has "
                                            f"{member_info.size} bytes: expected E_WorkDirection (2 bytes)")
        else:
            _check_type(f"{axis}.table_parameter", f"{parameter}.{member}", member_info, (plc_type,))
    return capacity


#: One value the write puts into the PLC: symbol, value (a list for an array), PLC type, count.
_Item = tuple[str, object, str, int]


def _as_written(value: object) -> list[object]:
    return list(value) if isinstance(value, list | tuple) else [value]


def _verify(client: AdsClient, items: Sequence[_Item], what: str) -> None:
    """Read every item back; `WriteVerificationError` at the first value that differs."""
    for symbol, value, plc_type, count in items:
        got, expected = _as_written(client.read_by_name(symbol, plc_type, count)), _as_written(value)
        if got != expected:
            first = next((i for i, (g, e) in enumerate(zip(got, expected, strict=False)) if g != e),
                         min(len(got), len(expected)))
            raise WriteVerificationError(
                f"{what}: {symbol} read back differs from what was written, at value {first} of {len(expected)}: "
                f"{got[first] if first < len(got) else 'missing'!r} instead of "
                f"{expected[first] if first < len(expected) else 'nothing'!r}")


def _restore(client: AdsClient, before: Sequence[_Item], cause: Exception) -> WriteFailed:
    """Write back what the PLC held (``before``) after ``cause`` stopped a write; the error saying what it holds."""
    link_lost = isinstance(cause, AdsLinkError)
    try:
        for symbol, value, plc_type, count in before:
            client.write_by_name(symbol, value, plc_type, count)
        _verify(client, before, "restoring")
    except (AdsLinkError, PlcConfigurationError, WriteVerificationError) as exc:
        members = {f".{member}" for member, _ in PARAMETER_MEMBERS}
        # The arrays and the parameter structures, by name (a member's name without the member).
        symbols = ", ".join(dict.fromkeys(symbol[: symbol.rfind(".")] if symbol[symbol.rfind("."):] in members
                                          else symbol for symbol, *_ in before))
        return WriteFailed(f"the table was not written whole ({cause}) and restoring what the PLC held before failed "
                           f"too ({exc}): the PLC's tables ({symbols}) are in an unknown state; do not enable the "
                           "compensation before a write succeeds", restored=False, link_lost=link_lost)
    return WriteFailed(f"the table was not written whole ({cause}); the PLC holds what it held before: restored and "
                       "read back equal", restored=True, link_lost=link_lost)


def write_correction(client: AdsClient, p: TwinCatBridgeParams, table: Correction) -> WriteReport:
    """Write a correction table into the PLC for ``MC_TableBasedPositionCompensation`` and verify it, all or nothing.

    Refused (`WriteRefused`, nothing written) for a table no machine may get (`check_correction`: positions beyond
    the axis's travel, ``|y1 - y2|`` beyond the bound without known joints, 1 mm), while a Y axis's ``moving`` or
    ``compensation_enabled`` symbol is TRUE, and for a direction-dependent correction (the calibration's
    ``correction_mode: directional``): the bridge has one table per axis, applied in both directions.
    The table goes onto the TwinCAT NC export's equidistant grid (`controller_tables`, format ``twincat-nc``, in
    ``position_unit``, rounded to ``table.resolution``; at most as many points as the PLC's array holds), the
    elements as ``Position``, ``Compensation`` pairs from index 1, the parameter structure member by member
    (``MinPosition``, ``MaxPosition``, ``NoOfTableElements``, ``Direction`` = WorkDirectionBoth, ``Modulo`` =
    FALSE); then everything is read back and compared value by value.

    All or nothing: before the first write, everything the write will overwrite (both axes' elements and parameter
    members) is read; if a write or the read-back fails, that is written back and read back, and `WriteFailed` says
    whether the PLC holds what it held before or, restoring having failed too, is in an unknown state.

    Raises
    ------
    WriteRefused
        The table is refused, an axis is moving or its compensation is enabled; nothing written.
    PlcConfigurationError
        A table symbol is missing or of the wrong type or size, or the table does not fit; nothing written.
    AdsLinkError
        The PLC stopped answering before the first write; nothing written.
    WriteFailed
        A write or the read-back failed once writing had begun (its message: why, and what the PLC holds).
    """
    if isinstance(table, DirectionalCorrection):
        raise WriteRefused("not written: a direction-dependent correction (a table per approach direction) needs two "
                           "compensation tables per axis, and the bridge writes one per axis for both directions; "
                           "export it with export_table --format twincat-nc (a table per axis and direction), or "
                           "calibrate with correction_mode bidirectional")
    try:
        check_correction(table)
    except ConfigurationError as exc:
        raise WriteRefused(f"not written: {exc}") from None
    flags = {f"{axis}.{what}": str(getattr(p.tables[axis], what)) for axis in Y_AXES
             for what in ("moving", "compensation_enabled")}
    for params_name, symbol in flags.items():
        _check_type(params_name, symbol, _info(client, params_name, symbol), FLAG_TYPES)
    capacity = min(_check_table_symbols(client, p, axis) for axis in Y_AXES)
    state = client.read_list_by_name(list(flags.values()))
    says = {"moving": "is moving", "compensation_enabled": "has its compensation enabled"}
    on = [f"{params_name.split('.')[0]} {says[params_name.split('.')[1]]} ({symbol} = TRUE)"
          for params_name, symbol in flags.items() if state[symbol] is True]
    if on:
        raise WriteRefused(f"not written: {', '.join(on)}; the table is written only while both Y axes stand still "
                           "with the compensation disabled")
    try:
        drives, export = controller_tables(
            "twincat-nc", [DirectedTable(table)],
            ExportOptions(resolution=p.table_resolution, unit=p.position_unit, max_points=capacity))
    except ConfigurationError as exc:
        raise PlcConfigurationError(f"{exc} (the PLC's table arrays hold {capacity} elements)") from exc
    scale = UNIT_SCALE[p.position_unit]
    items: list[_Item] = []
    for drive in drives:
        elements = np.column_stack((drive.positions * scale, drive.corrections * scale)).ravel()
        n = len(drive.positions)
        parameter = p.tables[drive.drive].table_parameter
        items.append((p.tables[drive.drive].table, elements.tolist(), "LREAL", 2 * n))
        items += [(f"{parameter}.{member}", value, plc_type, 1) for (member, plc_type), value in zip(
            PARAMETER_MEMBERS, (float(elements[0]), float(elements[-2]), n,
                                TWINCAT_WORK_DIRECTION[drive.direction], False), strict=True)]
    before: list[_Item] = [(symbol, client.read_by_name(symbol, plc_type, count), plc_type, count)
                           for symbol, _, plc_type, count in items]
    try:
        for symbol, value, plc_type, count in items:
            client.write_by_name(symbol, value, plc_type, count)
        _verify(client, items, "y1 and y2")
    except (AdsLinkError, PlcConfigurationError, WriteVerificationError) as exc:
        raise _restore(client, before, exc) from exc
    y1 = drives[0]
    return WriteReport(len(y1.positions), float(y1.positions[0] * scale), export.step * scale, p.position_unit,
                       export.max_difference, export)
