"""The bridge's ADS client over pyads (PyPI ``pyads``, whose wheel ships Beckhoff's ADS library): `PyadsClient`.

pyads is imported when a client opens, so the core imports without it (``pip install 'flexgantry_ros[twincat]'``
adds it). pyads raises ``ADSError`` with the ADS error code for everything; the client sorts them into the bridge's
two kinds: the PLC says a symbol does not exist or a size is wrong (`PlcConfigurationError`), or the link failed
(`AdsLinkError`: timeout, refused connection, broken pipe, route or port missing, PLC not in RUN), which the bridge
retries. Measured with pyads 3.6.0 on Linux: a PLC address whose port is closed fails ``open()`` at once with ADS
error 6 (the library also prints "connect failed" on stderr); after the server goes away the next request times out
(1861) and later ones fail at once (-1, broken pipe); the same ``Connection`` never recovers, so `close` drops it
and `open` builds a new one (pyads' ``close`` also removes the route, ``open`` adds it again). The library holds
one route per AMS Net ID in a process: a second open connection to the same Net ID at another address fails with
1286 (port already in use), so a process talks to one PLC per Net ID. Symbol information is read as pyads'
``AdsSymbol`` reads it (``adsGetSymbolInfo`` with the connection's port and address), for the size it gives.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from flexgantry_ros.core.io.ads_bridge import AdsLinkError, PlcConfigurationError, SymbolInfo

#: ADS error codes that mean the request reached the PLC and the PLC refused the symbol or the size.
SYMBOL_NOT_FOUND = 0x710
CONFIGURATION_CODES = {0x701: "service not supported", 0x705: "invalid size", SYMBOL_NOT_FOUND: "symbol not found",
                       0x706: "invalid data", 0x70A: "invalid parameter value"}
#: ``read_state`` values: the PLC's runtime is in RUN.
ADSSTATE_RUN = 5

_TYPES = ("LREAL", "REAL", "BOOL", "UDINT", "INT", "ULINT", "LINT")


def _pyads() -> Any:
    try:
        import pyads  # noqa: PLC0415 - optional dependency, only where the link is opened
    except ImportError as exc:
        raise PlcConfigurationError("the TwinCAT bridge needs pyads: pip install 'flexgantry_ros[twincat]' "
                                    f"(pyads 3.6): {exc}") from exc
    return pyads


class PyadsClient:
    """An `flexgantry_ros.core.io.ads_bridge.AdsClient` over a ``pyads.Connection`` (see module docstring).

    Parameters
    ----------
    ams_net_id, ip : str
        The PLC's AMS Net ID and IP address (``host:port`` for another TCP port than 48898).
    port : int
        AMS port (851: the first TwinCAT 3 PLC).
    timeout : float
        ADS timeout of a request, s.
    """

    def __init__(self, ams_net_id: str, ip: str, port: int, timeout: float) -> None:
        self.ams_net_id, self.ip, self.port, self.timeout = ams_net_id, ip, port, timeout
        self._connection: Any = None

    def _error(self, exc: Exception, what: str) -> Exception:
        code = getattr(exc, "err_code", None)
        if code in CONFIGURATION_CODES:
            return PlcConfigurationError(f"{what}: the PLC answers {CONFIGURATION_CODES[code]} (ADS error {code})")
        return AdsLinkError(f"{what}: {exc}".strip())

    def _call(self, what: str, function: Any, *args: Any) -> Any:
        if self._connection is None:
            raise AdsLinkError(f"{what}: the link is closed")
        pyads = _pyads()
        try:
            return function(*args)
        except pyads.ADSError as exc:
            raise self._error(exc, what) from exc
        except (OSError, RuntimeError) as exc:  # a short answer: pyads' "Insufficient data"
            raise AdsLinkError(f"{what}: {exc}") from exc

    def open(self) -> None:
        pyads = _pyads()
        if self._connection is not None:
            return
        connection = pyads.Connection(self.ams_net_id, self.port, self.ip)
        try:
            connection.open()
            connection.set_timeout(max(1, int(round(self.timeout * 1000))))
        except pyads.ADSError as exc:
            connection.close()
            raise AdsLinkError(f"opening the route: {exc}") from exc
        self._connection = connection
        state = self._call("reading the PLC state", connection.read_state)
        if not state or state[0] != ADSSTATE_RUN:
            self.close()
            raise AdsLinkError(f"the PLC is not in RUN (ADS state {state[0] if state else None})")

    def close(self) -> None:
        if self._connection is not None:
            connection, self._connection = self._connection, None
            try:
                connection.close()
            except Exception:  # noqa: BLE001 - a dead link may fail to close; it is dropped either way
                pass

    def symbol_info(self, name: str) -> SymbolInfo:
        connection = self._connection
        symbol = self._call(f"symbol {name!r}", lambda: _pyads().pyads_ex.adsGetSymbolInfo(
            connection._port, connection._adr, name))
        return SymbolInfo(str(symbol.symbol_type), int(symbol.size))

    def read_list_by_name(self, names: Sequence[str]) -> Mapping[str, object]:
        connection = self._connection
        values: dict[str, object] = self._call("sum read", lambda: connection.read_list_by_name(list(names)))
        pyads = _pyads()
        for name in names:
            value = values.get(name)
            if isinstance(value, str):  # pyads puts a failed item's error text in its place
                code = next((c for c, text in pyads.errorcodes.ERROR_CODES.items() if text == value), None)
                error = pyads.ADSError(code if code is not None else -1)
                raise self._error(error, f"sum read of {name!r}")
        return values

    def _plc_type(self, plc_type: str, count: int) -> Any:
        if plc_type not in _TYPES:
            raise PlcConfigurationError(f"PLC type {plc_type!r} is not one of {_TYPES}")
        single = getattr(_pyads(), f"PLCTYPE_{plc_type}")
        return single * count if count > 1 else single

    def read_by_name(self, name: str, plc_type: str, count: int = 1) -> object:
        connection, kind = self._connection, self._plc_type(plc_type, count)
        value = self._call(f"reading {name!r}", lambda: connection.read_by_name(name, kind))
        return list(value) if count > 1 else value

    def write_by_name(self, name: str, value: object, plc_type: str, count: int = 1) -> None:
        connection, kind = self._connection, self._plc_type(plc_type, count)
        self._call(f"writing {name!r}", lambda: connection.write_by_name(name, value, kind))
