"""What pyads' own ADS test server (``AdvancedHandler``, pyads 3.6) does, as doc/user_guide.md "On the real testbench"
states it.

These are the findings the bridge's design and its test PLC (test/ads_plc.py) rest on; they fail when a pyads
release changes them: sum reads of LREALs and a ULINT are answered; an array is a block of bytes that a write
replaces whole; an unknown name is no ADS error but a timeout; a device notification (by index group and offset: by
name the server fails) is a callback called in the writer's own process and thread, not a message over TCP.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import pyads
import pytest
from ads_plc import free_port
from pyads import constants
from pyads.testserver import AdsTestServer, AdvancedHandler, PLCVariable


@pytest.fixture
def served() -> Iterator[tuple[AdvancedHandler, pyads.Connection]]:
    handler = AdvancedHandler()
    handler.add_variable(PLCVariable("GVL.a", 1.5, constants.ADST_REAL64, "LREAL"))
    handler.add_variable(PLCVariable("GVL.b", -2.5, constants.ADST_REAL64, "LREAL"))
    handler.add_variable(PLCVariable("GVL.c", 0.25, constants.ADST_REAL64, "LREAL"))
    handler.add_variable(PLCVariable("GVL.t", struct.pack("<Q", 2**40 + 7), constants.ADST_UINT64, "ULINT"))
    handler.add_variable(PLCVariable("GVL.arr", b"\0" * 64, constants.ADST_BIGTYPE, "ARRAY [1..4] OF ST_X"))
    port = free_port()
    server = AdsTestServer(handler, ip_address="127.0.0.1", port=port, logging=False)
    server.start()
    time.sleep(0.2)
    connection = pyads.Connection("127.0.0.1.1.1", 851, f"127.0.0.1:{port}")
    connection.open()
    connection.set_timeout(300)
    try:
        yield handler, connection
    finally:
        connection.close()
        server.close()


def test_a_sum_read_of_lreals_and_a_ulint_is_answered(served: tuple[AdvancedHandler, Any]) -> None:
    _, connection = served
    assert connection.read_list_by_name(["GVL.a", "GVL.b", "GVL.c", "GVL.t"]) == {
        "GVL.a": 1.5, "GVL.b": -2.5, "GVL.c": 0.25, "GVL.t": 2**40 + 7}


def test_an_array_is_bytes_that_a_shorter_write_replaces_whole(served: tuple[AdvancedHandler, Any]) -> None:
    handler, connection = served
    connection.write_by_name("GVL.arr", [1.0, 2.0], pyads.PLCTYPE_LREAL * 2)
    assert handler.get_variable_by_name("GVL.arr").value == struct.pack("<2d", 1.0, 2.0)  # 16 of 64 bytes left
    with pytest.raises(RuntimeError, match="Insufficient data"):
        connection.read_by_name("GVL.arr", pyads.PLCTYPE_LREAL * 8)


# The test server's thread dies on the KeyError (that is why the client times out): pytest's warning of it is
# what this test shows, not a fault of the suite.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_an_unknown_name_is_a_timeout_not_symbol_not_found(served: tuple[AdvancedHandler, Any]) -> None:
    _, connection = served
    with pytest.raises(pyads.ADSError) as raised:
        connection.read_by_name("GVL.nope", pyads.PLCTYPE_LREAL)
    assert raised.value.err_code == 1861  # timeout elapsed; TwinCAT answers 0x710 (1808)


def test_a_notification_is_an_in_process_callback_in_the_writers_thread(served: tuple[AdvancedHandler, Any]) -> None:
    handler, connection = served
    var = handler.get_variable_by_name("GVL.a")
    threads: list[threading.Thread] = []
    # By index group and offset: by name (a handle) the server looks the handle up as an index pair and fails.
    handles = connection.add_device_notification((var.index_group, var.index_offset), pyads.NotificationAttrib(8),
                                                 lambda *_: threads.append(threading.current_thread()))
    try:
        writer = threading.Thread(target=lambda: var.write(struct.pack("<d", 9.0)))
        writer.start()
        writer.join()
    finally:
        connection.del_device_notification(*handles)
    assert threads == [writer]  # called by the server's write itself, not delivered over the ADS connection
