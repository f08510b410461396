"""A test-side TwinCAT PLC: pyads' ADS test server (real ADS over TCP on 127.0.0.1) serving the bridge's symbols.

``pyads.testserver.AdsTestServer`` with its ``AdvancedHandler`` answers symbol information, handles, reads and
writes by handle and sum reads and writes (what was probed with pyads 3.6.0; doc/user_guide.md "On the real
testbench"). Where
it differs from a TwinCAT runtime in what the bridge relies on, `PlcHandler` answers as TwinCAT does:

- an unknown symbol name: ADS error 0x710 (symbol not found); the AdvancedHandler raises KeyError in its thread, so
  the client only sees a timeout;
- a write shorter than the variable writes its first bytes (the AdvancedHandler replaces the whole value, so the
  variable shrinks); a longer one, or a read longer than the variable, is ADS error 0x705 (invalid size);
- read state: RUN, or what the test sets (``state``);
- every request under one lock, which the test's updates take too: a sum read sees one PLC cycle, as on a PLC.

`FailingWrites` (`failing_plc`) is a PLC that fails chosen value writes, as one that leaves RUN in the middle of a
table write.

Limits of the test server kept in mind: it reads a request with one ``recv(4096)`` (a request larger than that,
such as a table of more than about 250 elements, is cut), it calls notification callbacks in-process instead of
sending them over TCP, and it keeps every request in ``request_history``.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from pyads import constants
from pyads.testserver import AdsTestServer, AdvancedHandler, PLCVariable
from pyads.testserver.handler import AmsPacket, AmsResponseData

SYMBOL_NOT_FOUND = 0x710
INVALID_SIZE = 0x705

_SCALARS = {  # PLC type: (ADS type, struct format)
    "LREAL": (constants.ADST_REAL64, "<d"), "REAL": (constants.ADST_REAL32, "<f"),
    "ULINT": (constants.ADST_UINT64, "<Q"), "LINT": (constants.ADST_INT64, "<q"),
    "UDINT": (constants.ADST_UINT32, "<I"), "INT": (constants.ADST_INT16, "<h"),
    "BOOL": (constants.ADST_BIT, "<?"), "E_WorkDirection": (constants.ADST_INT16, "<h"),
}


class _SizeError(Exception):
    pass


class PlcVariable(PLCVariable):
    """A variable written as TwinCAT writes one: from its first byte, never beyond its size."""

    def write(self, value: bytes, request: Any = None) -> None:
        if len(value) > len(self.value):
            raise _SizeError(self.name)
        self.value = value + self.value[len(value):]


class PlcHandler(AdvancedHandler):
    """The AdvancedHandler with TwinCAT's answers where the bridge needs them (module docstring)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.state = constants.ADSSTATE_RUN
        super().__init__()

    def handle_request(self, request: AmsPacket) -> AmsResponseData:
        command = struct.unpack("<H", request.ams_header.command_id)[0]
        flags = struct.pack("<H", struct.unpack("<H", request.ams_header.state_flags)[0] | 0x0001)
        with self.lock:
            try:
                if command == constants.ADSCOMMAND_READSTATE:
                    return AmsResponseData(flags, request.ams_header.error_code,
                                           struct.pack("<IHH", 0, self.state, 0))
                if command == constants.ADSCOMMAND_READ:
                    group, offset, length = struct.unpack("<III", request.ams_header.data[:12])
                    if group == constants.ADSIGRP_SYM_VALBYHND:
                        value = self.get_variable_by_handle(offset).value
                        if length > len(value):
                            raise _SizeError(length)
                        return AmsResponseData(flags, request.ams_header.error_code,
                                               struct.pack("<II", 0, length) + value[:length])
                return super().handle_request(request)
            except KeyError:
                return AmsResponseData(flags, request.ams_header.error_code, struct.pack("<II", SYMBOL_NOT_FOUND, 0))
            except _SizeError:
                return AmsResponseData(flags, request.ams_header.error_code, struct.pack("<II", INVALID_SIZE, 0))

    # -- the PLC program's variables ------------------------------------------------------------------------
    def declare(self, name: str, plc_type: str, value: Any = 0) -> None:
        """A scalar variable of ``plc_type`` (`_SCALARS`)."""
        ads_type, fmt = _SCALARS[plc_type]
        self.add_variable(PlcVariable(name, struct.pack(fmt, value), ads_type, plc_type))

    def declare_table(self, name: str, parameter: str, capacity: int) -> None:
        """``name : ARRAY[1..capacity] OF ST_PositionCompensationTableElement`` and its parameter structure's
        members (a TwinCAT runtime resolves ``parameter.Member`` by name)."""
        self.add_variable(PlcVariable(name, b"\0" * (16 * capacity), constants.ADST_BIGTYPE,
                                      f"ARRAY [1..{capacity}] OF ST_PositionCompensationTableElement"))
        for member, plc_type in (("MinPosition", "LREAL"), ("MaxPosition", "LREAL"), ("NoOfTableElements", "UDINT"),
                                 ("Direction", "E_WorkDirection"), ("Modulo", "BOOL")):
            self.declare(f"{parameter}.{member}", plc_type)

    def set(self, values: Mapping[str, Any]) -> None:
        """Set variables in one PLC cycle (no request sees some of them changed and others not)."""
        with self.lock:
            for name, value in values.items():
                var = self.get_variable_by_name(name)
                var.value = struct.pack(_SCALARS[var.symbol_type][1], value)

    def get(self, name: str) -> Any:
        var = self.get_variable_by_name(name)
        if var.symbol_type.startswith("ARRAY"):
            return list(struct.unpack(f"<{len(var.value) // 8}d", var.value))
        return struct.unpack(_SCALARS[var.symbol_type][1], var.value)[0]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class EmulatedPlc:
    """A `PlcHandler` behind an ADS test server on 127.0.0.1:``port``, which the test can stop and start again."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.handler = PlcHandler()
        self.server: AdsTestServer | None = None

    @property
    def ip(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self) -> None:
        self.server = AdsTestServer(self.handler, ip_address="127.0.0.1", port=self.port, logging=False)
        self.server.start()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # listening once a connection is accepted
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.01)
        raise RuntimeError(f"the ADS test server on port {self.port} did not start")

    def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server.join(timeout=5.0)
            self.server = None


#: The symbols of the bridge's defaults, as doc/user_guide.md "On the real testbench" declares them.
GVL = "GVL_Flexgantry"


def declare_gantry(handler: PlcHandler, capacity: int = 50) -> None:
    """Every symbol the bridge's default parameters name, zero."""
    handler.declare(f"{GVL}.nTimestamp", "ULINT")
    for axis in ("Y1", "Y2", "X3"):
        for what in ("Position", "Velocity", "Force"):
            handler.declare(f"{GVL}.f{axis}{what}", "LREAL", 0.0)
    for axis in ("Y1", "Y2"):
        handler.declare(f"{GVL}.b{axis}Moving", "BOOL", False)
        handler.declare(f"{GVL}.b{axis}CompensationOn", "BOOL", False)
        handler.declare_table(f"{GVL}.a{axis}Compensation", f"{GVL}.st{axis}CompensationParameter", capacity)


@contextmanager
def running_plc(capacity: int = 50) -> Iterator[EmulatedPlc]:
    """An emulated PLC with the bridge's default symbols, started; stopped at the end."""
    plc = EmulatedPlc()
    declare_gantry(plc.handler, capacity)
    plc.start()
    try:
        yield plc
    finally:
        plc.stop()


def gantry_positions_mm(ticks: int) -> tuple[float, float, float]:
    """The test PLC's axis positions at PLC time ``ticks`` (ns), mm: slow sines, y1 and y2 a little apart."""
    t = ticks * 1e-9
    return (100.0 * math.sin(0.5 * t), 100.0 * math.sin(0.5 * t) - 0.01, 50.0 * math.cos(0.3 * t))


class PlcTask(threading.Thread):
    """The PLC's task: every ``period`` s its distributed-clock time (ns since 2000-01-01, from this host's clock)
    and the axes' positions (`gantry_positions_mm`), velocities and forces, set in one cycle."""

    def __init__(self, handler: PlcHandler, period: float = 0.002) -> None:
        super().__init__(daemon=True)
        self.handler, self.period = handler, period
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(self.period):
            ticks = time.time_ns() - DC_EPOCH_NS
            y1, y2, x3 = gantry_positions_mm(ticks)
            self.handler.set({f"{GVL}.nTimestamp": ticks, f"{GVL}.fY1Position": y1, f"{GVL}.fY2Position": y2,
                              f"{GVL}.fX3Position": x3, f"{GVL}.fY1Velocity": 1.0, f"{GVL}.fY2Velocity": 2.0,
                              f"{GVL}.fX3Velocity": 3.0, f"{GVL}.fY1Force": 10.0, f"{GVL}.fY2Force": 20.0,
                              f"{GVL}.fX3Force": 30.0})

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5.0)


#: The distributed clocks' zero, 2000-01-01 UTC, in Unix ns.
DC_EPOCH_NS = 946_684_800 * 10**9


#: ADS error 0x707, "device is not in a ready state": what a PLC that leaves RUN answers.
DEVICE_NOT_READY = 0x707


class FailingWrites(PlcHandler):
    """A PLC that answers the value writes whose numbers (from 1, counted from `count_from_now`) are in ``fail``
    with `DEVICE_NOT_READY`, writing nothing."""

    def __init__(self) -> None:
        super().__init__()
        self.writes = 0
        self.fail: set[int] | range = set()

    def count_from_now(self, fail: set[int] | range) -> None:
        with self.lock:
            self.writes, self.fail = 0, fail

    def handle_request(self, request: AmsPacket) -> AmsResponseData:
        command = struct.unpack("<H", request.ams_header.command_id)[0]
        group = struct.unpack("<I", request.ams_header.data[:4])[0] if len(request.ams_header.data) >= 4 else None
        if command == constants.ADSCOMMAND_WRITE and group == constants.ADSIGRP_SYM_VALBYHND:
            with self.lock:
                self.writes += 1
                if self.writes in self.fail:
                    flags = struct.pack("<H", struct.unpack("<H", request.ams_header.state_flags)[0] | 0x0001)
                    return AmsResponseData(flags, request.ams_header.error_code, struct.pack("<I", DEVICE_NOT_READY))
        return super().handle_request(request)


@contextmanager
def failing_plc() -> Iterator[tuple[EmulatedPlc, FailingWrites]]:
    plc = EmulatedPlc()
    handler = FailingWrites()
    plc.handler = handler
    declare_gantry(handler)
    plc.start()
    try:
        yield plc, handler
    finally:
        plc.stop()
