"""The bridge's table write over real ADS (pyads' client against pyads' test server, test/ads_plc.py): all or nothing.

A table no machine may get is refused before anything is written; a write that fails halfway (the PLC leaves RUN
after some of the writes) is undone, and the error says what the PLC holds: what it held before, read back equal,
or, when restoring fails too, an unknown state.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from ads_plc import GVL, EmulatedPlc, FailingWrites, failing_plc, running_plc
from test_twincat_bridge import _bridge, _close_bridges, _drive, _poll, _table  # noqa: F401 - an autouse fixture

from flexgantry_ros.core.io.ads_bridge import WriteFailed, WriteRefused
from flexgantry_ros.core.machine.correction import CorrectionTable

#: The symbols a write changes: both axes' arrays and their parameter structures' members.
TABLE_SYMBOLS = tuple(
    [f"{GVL}.a{axis}Compensation" for axis in ("Y1", "Y2")]
    + [f"{GVL}.st{axis}CompensationParameter.{member}" for axis in ("Y1", "Y2")
       for member in ("MinPosition", "MaxPosition", "NoOfTableElements", "Direction", "Modulo")])


@pytest.fixture
def plc() -> Iterator[EmulatedPlc]:
    with running_plc() as plc:
        yield plc


def _held(plc: EmulatedPlc) -> dict[str, Any]:
    return {symbol: plc.handler.get(symbol) for symbol in TABLE_SYMBOLS}


def _other_table() -> CorrectionTable:
    positions = np.linspace(-0.25, 0.25, 11)
    y1 = 3e-6 * np.cos(positions * 11.0)
    return CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4)


def _alternating(n: int, amplitude: float) -> np.ndarray:
    return amplitude * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)


BAD_TABLES = {
    # Issue 25: each of these was written and answered success.
    "+-1e6 m": (CorrectionTable(np.linspace(-0.3, 0.3, 7), _alternating(7, 1e6), -_alternating(7, 1e6), 1.4),
                r"relative correction \|y1 - y2\| = 2000000.0 m at row 0 .* beyond the bound 0.001 m"),
    "+-3 mm, beyond 1a's skew limit 5.63 mm": (
        CorrectionTable(np.linspace(-0.3, 0.3, 7), _alternating(7, 3e-3), -_alternating(7, 3e-3), 1.4),
        r"relative correction \|y1 - y2\| = 0.006 m at row 0 .* beyond the bound 0.001 m"),
    "positions beyond the travel": (
        CorrectionTable(np.array([-0.3, -0.1, 0.1, 0.3, 0.5, 0.7, 0.9]), np.zeros(7), np.zeros(7), 1.4, -1.0, 1.0),
        r"position = 0.5 m at row 4 is beyond the axis's travel: expected positions within \[-0.35, 0.35\] m"),
}


@pytest.mark.fault("implausible")
@pytest.mark.parametrize("case", BAD_TABLES)
def test_a_table_no_machine_may_get_is_refused_and_the_plc_keeps_its_table(plc: EmulatedPlc, case: str) -> None:
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    _poll(bridge)
    bridge.write_correction(_table(False))
    held = _held(plc)
    table, message = BAD_TABLES[case]
    with pytest.raises(WriteRefused, match=f"^not written: correction table {message}"):
        bridge.write_correction(table)
    assert _held(plc) == held


def _write_fails(handler: FailingWrites, plc: EmulatedPlc, fail: set[int] | range) -> tuple[WriteFailed,
                                                                                             dict[str, Any]]:
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    _poll(bridge)
    bridge.write_correction(_other_table())
    held = _held(plc)
    # Write 1 is y1's array, 2-6 its parameter members, 7 y2's array: y1 is written, then the PLC leaves RUN.
    handler.count_from_now(fail)
    with pytest.raises(WriteFailed) as caught:
        bridge.write_correction(_table(False))
    assert not bridge.connected  # the link's failure: reconnected at the next poll
    return caught.value, held


@pytest.mark.fault("results")
def test_a_write_that_fails_halfway_restores_what_the_plc_held_and_says_so() -> None:
    with failing_plc() as (plc, handler):
        error, held = _write_fails(handler, plc, {7})
        assert error.restored and "device is not in a ready state" in str(error)
        assert str(error).endswith("the PLC holds what it held before: restored and read back equal")
        assert _held(plc) == held


@pytest.mark.fault("results")
def test_a_write_whose_restoring_fails_too_says_the_tables_are_in_an_unknown_state() -> None:
    with failing_plc() as (plc, handler):
        error, held = _write_fails(handler, plc, range(7, 1000))
        assert not error.restored and "\n" not in str(error)
        assert (f"the PLC's tables ({GVL}.aY1Compensation, {GVL}.stY1CompensationParameter, {GVL}.aY2Compensation, "
                f"{GVL}.stY2CompensationParameter) are in an unknown state") in str(error)
        now = _held(plc)
        assert now[f"{GVL}.aY1Compensation"] != held[f"{GVL}.aY1Compensation"]  # y1 half the write: what it says
        assert now[f"{GVL}.aY2Compensation"] == held[f"{GVL}.aY2Compensation"]
