"""The TwinCAT bridge's core over real ADS: pyads' client against pyads' ADS test server on 127.0.0.1 (test/ads_plc.py).

One sum read per cycle gives one sample of every axis at one PLC stamp; a read without a new PLC timestamp gives
none; the table written reads back equal in the PLC's unit; a write while an axis moves is refused; a server that
stops and starts again is reconnected, with the gap reported and no stamp published twice; unknown symbols, wrong
types and an unreachable PLC each give one clear error.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from ads_plc import GVL, EmulatedPlc, free_port, running_plc

from flexgantry_ros.core.calibration.exports import DirectedTable, ExportOptions, controller_tables
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.ads_bridge import (
    EPOCH_NS,
    AdsBridge,
    PollResult,
    TwinCatBridgeParams,
    WriteRefused,
)
from flexgantry_ros.core.io.pyads_client import PyadsClient
from flexgantry_ros.core.machine.correction import CorrectionTable, DirectionalCorrection
from flexgantry_ros.core.parameters import from_values

_OPEN: list[AdsBridge] = []


@pytest.fixture(autouse=True)
def _close_bridges() -> Iterator[None]:
    """Every bridge's link closed after its test: the ADS library holds one route per AMS Net ID in the process."""
    yield
    while _OPEN:
        _OPEN.pop().client.close()


def _bridge(plc_ip: str, **values: object) -> AdsBridge:
    # A generous ADS timeout: the test server is Python on a loaded 2-core machine; no test waits for one to pass.
    p = from_values(TwinCatBridgeParams, {"ip": plc_ip, "timeout": 2.0, "retry.initial": 0.05, "retry.max": 0.2,
                                          **values})
    bridge = AdsBridge(p, PyadsClient(p.ams_net_id, p.ip, p.port, p.timeout))
    _OPEN.append(bridge)
    return bridge


def _poll(bridge: AdsBridge) -> PollResult:
    return bridge.poll(time.monotonic(), time.time_ns())


def _poll_until(bridge: AdsBridge, condition: object, timeout: float = 5.0) -> list[PollResult]:
    results: list[PollResult] = []
    deadline = time.monotonic() + timeout
    while True:
        results.append(_poll(bridge))
        if callable(condition) and condition(results[-1]):
            return results
        if time.monotonic() > deadline:
            pytest.fail(f"condition not met within {timeout} s: {results[-3:]}")
        time.sleep(0.01)


@pytest.fixture
def plc() -> Iterator[EmulatedPlc]:
    with running_plc() as plc:
        yield plc


def _drive(plc: EmulatedPlc, ticks: int, y1_mm: float, y2_mm: float, x3_mm: float) -> None:
    plc.handler.set({f"{GVL}.nTimestamp": ticks, f"{GVL}.fY1Position": y1_mm, f"{GVL}.fY2Position": y2_mm,
                     f"{GVL}.fX3Position": x3_mm, f"{GVL}.fY1Velocity": 2.0, f"{GVL}.fY1Force": 3.5})


def test_one_sum_read_gives_every_axis_at_one_plc_stamp_and_a_repeated_stamp_gives_nothing(plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip)
    _drive(plc, 123_456_789, 12.5, -7.25, 100.0)
    first = _poll(bridge)
    assert first.sample is not None, first
    assert first.sample.stamp_ns == EPOCH_NS["dc"] + 123_456_789
    assert first.sample.position == {"y1": 0.0125, "y2": -0.00725, "x3": 0.1}
    assert first.sample.velocity["y1"] == 0.002 and first.sample.effort["y1"] == 3.5
    assert _poll(bridge).sample is None and bridge.stale_reads == 1  # the PLC ran no cycle since
    _drive(plc, 123_456_790, 12.6, -7.25, 100.0)
    second = _poll(bridge)
    assert second.sample is not None and second.sample.stamp_ns == first.sample.stamp_ns + 1
    # One request per cycle: the test server saw one sum read (ADSIGRP_SUMUP_READ) per poll after the symbol look-ups.
    sum_reads = [r for r in plc.server.request_history if r.ams_header.data[:4] == (0xF080).to_bytes(4, "little")]
    assert len(sum_reads) == 3


@pytest.mark.parametrize(("unit", "epoch", "ticks", "expected_ns"), [
    ("100ns", "filetime", 133_000_000_000_000_000, 133_000_000_000_000_000 * 100 + EPOCH_NS["filetime"]),
    ("us", "unix", 1_700_000_000_000_000, 1_700_000_000_000_000_000),
    ("ms", "dc", 5, EPOCH_NS["dc"] + 5_000_000),
])
def test_the_plc_clock_maps_to_ros_time_by_unit_epoch_and_offset(plc: EmulatedPlc, unit: str, epoch: str,
                                                                   ticks: int, expected_ns: int) -> None:
    bridge = _bridge(plc.ip, **{"timestamp.unit": unit, "timestamp.epoch": epoch, "timestamp.offset": 0.25})
    _drive(plc, ticks, 0.0, 0.0, 0.0)
    sample = _poll(bridge).sample
    assert sample is not None and sample.stamp_ns == expected_ns + 250_000_000


def test_first_sample_epoch_stamps_the_first_sample_with_the_node_clock(plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip, **{"timestamp.epoch": "first_sample", "timestamp.unit": "us"})
    _drive(plc, 1_000, 0.0, 0.0, 0.0)
    first = bridge.poll(time.monotonic(), 50_000_000_000).sample
    _drive(plc, 3_500, 0.0, 0.0, 0.0)
    second = bridge.poll(time.monotonic(), 99_000_000_000).sample
    assert first is not None and second is not None
    assert (first.stamp_ns, second.stamp_ns) == (50_000_000_000, 50_002_500_000)


def _table(irregular: bool) -> CorrectionTable:
    positions = np.array([-0.32, -0.3, -0.27, -0.1, 0.0, 0.13, 0.3]) if irregular else np.linspace(-0.3, 0.3, 7)
    y1 = 1e-6 * np.sin(positions * 20.0)
    return CorrectionTable(positions, y1, -y1, 1.4, -0.4, 0.4)


@pytest.mark.parametrize("irregular", [False, True])
def test_the_table_written_reads_back_equal_in_the_plc_unit_for_y1_and_y2(plc: EmulatedPlc, irregular: bool) -> None:
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is not None
    table = _table(irregular)
    report = bridge.write_correction(table)
    drives, export = controller_tables("twincat-nc", [DirectedTable(table)], ExportOptions(unit="mm"))
    assert report.count == export.count and report.unit == "mm"
    for drive in drives:
        axis = drive.drive.upper()
        stored = plc.handler.get(f"{GVL}.a{axis}Compensation")  # what the PLC holds, LREALs, mm
        n = len(drive.positions)
        assert stored[: 2 * n : 2] == (drive.positions * 1e3).tolist()
        assert stored[1 : 2 * n : 2] == (drive.corrections * 1e3).tolist()
        assert set(stored[2 * n:]) <= {0.0}
        parameter = f"{GVL}.st{axis}CompensationParameter"
        assert plc.handler.get(f"{parameter}.NoOfTableElements") == n
        assert plc.handler.get(f"{parameter}.MinPosition") == stored[0]
        assert plc.handler.get(f"{parameter}.MaxPosition") == stored[2 * n - 2]
        assert plc.handler.get(f"{parameter}.Direction") == 1  # WorkDirectionBoth
        assert plc.handler.get(f"{parameter}.Modulo") is False
    positions = np.array(plc.handler.get(f"{GVL}.aY1Compensation")[: 2 * report.count : 2])
    assert np.allclose(np.diff(positions), report.step)  # equidistant, as the function block needs
    if irregular:
        assert 0.0 < report.max_difference < 1e-6
    else:
        assert report.max_difference <= 0.5e-7 + 1e-15  # the rounding to 0.1 um only


@pytest.mark.parametrize("flag", ["bY1Moving", "bY2Moving", "bY1CompensationOn", "bY2CompensationOn"])
def test_a_write_while_an_axis_moves_or_its_compensation_is_on_is_refused_and_writes_nothing(
        plc: EmulatedPlc, flag: str) -> None:
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    _poll(bridge)
    plc.handler.set({f"{GVL}.{flag}": True})
    with pytest.raises(WriteRefused, match=f"{GVL}.{flag} = TRUE"):
        bridge.write_correction(_table(False))
    assert set(plc.handler.get(f"{GVL}.aY1Compensation")) == {0.0}
    assert set(plc.handler.get(f"{GVL}.aY2Compensation")) == {0.0}


def test_a_direction_dependent_correction_is_refused_with_the_way_to_load_it(plc: EmulatedPlc) -> None:
    """One compensation table per axis, for both directions: a correction per direction is not half written."""
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    _poll(bridge)
    up = _table(False)
    with pytest.raises(WriteRefused, match="export_table --format twincat-nc"):
        bridge.write_correction(DirectionalCorrection(up, CorrectionTable(up.positions, -up.y1, up.y1, 1.4, -0.4,
                                                                          0.4)))
    assert set(plc.handler.get(f"{GVL}.aY1Compensation")) == {0.0}


def test_a_table_larger_than_the_plc_array_is_refused() -> None:
    with running_plc(capacity=4) as plc:
        bridge = _bridge(plc.ip)
        _poll(bridge)
        with pytest.raises(ConfigurationError, match="holds? 4"):
            bridge.write_correction(_table(False))
        assert set(plc.handler.get(f"{GVL}.aY1Compensation")) == {0.0}


@pytest.mark.fault("results")
def test_the_server_stopped_and_restarted_is_reconnected_with_the_gap_reported_and_no_stamp_twice(
        plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip)
    stamps: list[int] = []
    ticks = 0

    def cycle(n: int) -> list[PollResult]:
        nonlocal ticks
        out = []
        for _ in range(n):
            ticks += 1_000_000  # a 1 ms PLC cycle between two reads
            _drive(plc, ticks, ticks * 1e-6, 0.0, 0.0)
            out.append(_poll(bridge))
        stamps.extend(r.sample.stamp_ns for r in out if r.sample is not None)
        return out

    assert all(r.sample is not None for r in cycle(5))
    plc.stop()
    lost = cycle(3)
    assert not bridge.connected and any("lost the PLC" in e.message for r in lost for e in r.events)
    assert bridge.status()[0] == "error"
    before = bridge.last_stamp_ns
    plc.start()
    results = _poll_until(bridge, lambda r: r.sample is not None)
    stamps.append(results[-1].sample.stamp_ns)  # type: ignore[union-attr]
    gap = results[-1].gap
    assert gap is not None and gap.reason == "link lost" and gap.start_ns == before
    assert gap.end_ns == results[-1].sample.stamp_ns  # type: ignore[union-attr]
    assert bridge.connections == 2 and bridge.status()[2]["last_gap_reason"] == "link lost"
    # The PLC's values did not change after the last sample read: no sample, not a stale one published as new.
    assert _poll(bridge).sample is None
    cycle(3)
    assert len(stamps) == len(set(stamps)) and stamps == sorted(stamps)


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("values", "message"), [
    ({"y2.position": "GVL_Flexgantry.fY2Pos"}, "parameter 'y2.position'.*'GVL_Flexgantry.fY2Pos'.*symbol not found"),
    ({"timestamp.symbol": "MAIN.nNoSuchClock"}, "parameter 'timestamp.symbol'.*symbol not found"),
])
def test_an_unknown_symbol_is_one_configuration_error_naming_the_parameter(
        plc: EmulatedPlc, values: dict[str, str], message: str) -> None:
    bridge = _bridge(plc.ip, **values)
    events = [e for _ in range(5) for e in _poll(bridge).events]
    assert len(events) == 1 and events[0].level == "error", events
    assert bridge.failed is not None
    assert re.search(message, str(bridge.failed)), bridge.failed
    assert bridge.status()[0] == "error" and not bridge.connected


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("symbol", "plc_type", "parameter", "expected"), [
    (f"{GVL}.fX3Position", "INT", "x3.position", "LREAL or REAL"),
    (f"{GVL}.nTimestamp", "UDINT", "timestamp.symbol", "ULINT or LINT"),
])
def test_a_symbol_of_the_wrong_type_is_one_configuration_error(symbol: str, plc_type: str, parameter: str,
                                                                expected: str) -> None:
    with running_plc() as plc:
        var = plc.handler.get_variable_by_name(symbol)
        del plc.handler._data[(var.index_group, var.index_offset)]
        plc.handler.declare(symbol, plc_type)
        bridge = _bridge(plc.ip)
        events = [e for _ in range(3) for e in _poll(bridge).events]
        assert len(events) == 1 and events[0].level == "error", events
        assert f"parameter '{parameter}'" in str(bridge.failed) and f"type {plc_type}" in str(bridge.failed)
        assert f"expected {expected}" in str(bridge.failed)


@pytest.mark.fault("network")
def test_an_unreachable_plc_is_one_error_then_retried_with_back_off() -> None:
    bridge = _bridge(f"127.0.0.1:{free_port()}")  # nothing listens there
    results = _poll_until(bridge, lambda r: bridge.retry_in_s >= 0.2, timeout=10.0)
    events = [e for r in results for e in r.events]
    errors = [e for e in events if e.level == "error"]
    assert len(errors) == 1 and "cannot reach the PLC" in errors[0].message and "retrying in" in errors[0].message
    assert len(events) >= 3 and bridge.failed is None and not bridge.connected  # retried, not given up
    assert bridge.status()[0] == "error" and "no link" in bridge.status()[1]


def test_invalid_parameters_are_refused_before_any_connection() -> None:
    with pytest.raises(ConfigurationError, match="'y1.position' is empty"):
        from_values(TwinCatBridgeParams, {"y1.position": ""})
    with pytest.raises(ConfigurationError, match="'retry.max'"):
        from_values(TwinCatBridgeParams, {"retry.initial": 5.0, "retry.max": 1.0})
    with pytest.raises(ConfigurationError, match="'timestamp.epoch'"):
        from_values(TwinCatBridgeParams, {"timestamp.epoch": "gps"})


def test_the_core_imports_without_pyads_and_says_how_to_get_it() -> None:
    code = ("import sys\nsys.modules['pyads'] = None\n"
            "from flexgantry_ros.core.io.pyads_client import PyadsClient\n"
            "from flexgantry_ros.core.io.ads_bridge import PlcConfigurationError\n"
            "try:\n    PyadsClient('1.2.3.4.1.1', '127.0.0.1', 851, 0.1).open()\n"
            "except PlcConfigurationError as exc:\n    print(exc)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "pip install 'flexgantry_ros[twincat]'" in done.stdout, done.stderr


def test_a_plc_whose_clock_stops_gives_no_samples_and_a_warning_after_stale_warning(plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip, stale_warning=0.2)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is not None
    results = _poll_until(bridge, lambda r: bool(r.events), timeout=5.0)
    assert all(r.sample is None for r in results)
    assert [e.level for e in results[-1].events] == ["warning"] and "has not advanced" in results[-1].events[0].message
    assert bridge.status()[0] == "warn" and bridge.connected
    _drive(plc, 2, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is not None and bridge.status()[0] == "ok"


@pytest.mark.fault("network")
def test_a_plc_not_in_run_is_not_connected_and_is_retried(plc: EmulatedPlc) -> None:
    from pyads import constants

    plc.handler.state = constants.ADSSTATE_STOP
    bridge = _bridge(plc.ip)
    first = _poll(bridge)
    assert not bridge.connected and bridge.failed is None
    assert "not in RUN (ADS state 6)" in first.events[0].message
    plc.handler.state = constants.ADSSTATE_RUN
    _drive(plc, 1, 0.0, 0.0, 0.0)
    assert _poll_until(bridge, lambda r: r.sample is not None)[-1].sample is not None


@pytest.mark.fault("arguments")
def test_a_symbol_removed_while_connected_is_a_lost_link_then_one_configuration_error(plc: EmulatedPlc) -> None:
    """A new PLC program without the symbol (an online change): the read fails, the reconnection finds it gone."""
    bridge = _bridge(plc.ip)
    _drive(plc, 1, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is not None
    var = plc.handler.get_variable_by_name(f"{GVL}.fY2Position")
    with plc.handler.lock:
        del plc.handler._data[(var.index_group, var.index_offset)]
    lost = _poll(bridge)
    assert not bridge.connected and "symbol not found" in lost.events[0].message
    results = _poll_until(bridge, lambda r: bridge.failed is not None)
    assert "parameter 'y2.position'" in str(bridge.failed) and "symbol not found" in str(bridge.failed)
    assert [e.level for r in results for e in r.events] == ["error"]


@pytest.mark.fault("results")
def test_a_value_that_is_not_finite_gives_no_sample_and_is_counted(plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip)
    _drive(plc, 1, float("nan"), 0.0, 0.0)
    assert _poll(bridge).sample is None and bridge.nonfinite_reads == 1
    assert bridge.status()[2]["nonfinite_reads"] == "1"
    _drive(plc, 2, 1.0, 0.0, 0.0)
    sample = _poll(bridge).sample
    assert sample is not None and sample.position["y1"] == 0.001


def _redeclare(plc: EmulatedPlc, symbol: str, plc_type: str) -> None:
    var = plc.handler.get_variable_by_name(symbol)
    with plc.handler.lock:
        del plc.handler._data[(var.index_group, var.index_offset)]
    plc.handler.declare(symbol, plc_type)


@pytest.mark.fault("stamps")
@pytest.mark.parametrize(("plc_type", "glitch", "why"), [
    ("ULINT", lambda ticks: ticks + 10**15, "after the receiver's clock"),  # one cycle 1e6 s ahead
    ("ULINT", lambda ticks: 2**64 - 1, "after the receiver's clock"),  # all ones
    ("LINT", lambda ticks: -1, "-1 ticks: the PLC's clock counts from zero"),  # all ones of a LINT
    ("ULINT", lambda ticks: ticks - 10**9, "older than the last published"),  # one cycle 1 s back
], ids=["ahead", "ulint_all_ones", "lint_all_ones", "back"])
def test_a_timestamp_glitch_is_refused_counted_and_the_next_good_cycle_is_published(
        plc_type: str, glitch: object, why: str) -> None:
    """A glitch never becomes the stamp later ones are compared with: before, one 1e6 s ahead was published and
    blocked the bridge until the PLC's clock reached it."""
    assert callable(glitch)
    with running_plc() as plc:
        if plc_type == "LINT":
            _redeclare(plc, f"{GVL}.nTimestamp", "LINT")
        bridge = _bridge(plc.ip)
        ticks = time.time_ns() - EPOCH_NS["dc"]  # a synchronised PLC's distributed-clock time
        _drive(plc, ticks, 1.0, 0.0, 0.0)
        first = _poll(bridge).sample
        assert first is not None
        _drive(plc, glitch(ticks + 1_000_000), 2.0, 0.0, 0.0)
        refused = [_poll(bridge), _poll(bridge)]  # the glitch read twice: counted twice, said once
        assert [r.sample for r in refused] == [None, None] and bridge.refused_stamps == 2
        events = [e for r in refused for e in r.events]
        assert [e.level for e in events] == ["warning"] and why in events[0].message, events
        level, message, values = bridge.status()
        assert level == "warn" and "refusing its timestamp" in message and why in values["last_refused_stamp"]
        assert values["refused_stamps"] == "2"
        _drive(plc, ticks + 2_000_000, 3.0, 0.0, 0.0)
        good = _poll(bridge)
        assert good.sample is not None and good.sample.stamp_ns == first.stamp_ns + 2_000_000
        assert good.sample.position["y1"] == 0.003 and good.gap is None
        assert [e.level for e in good.events] == ["info"] and "after 2 refused read(s)" in good.events[0].message
        level, _, values = bridge.status()
        assert level == "ok" and values["refused_stamps"] == "2"


@pytest.mark.fault("stamps")
def test_samples_missing_for_refused_stamps_are_a_gap_saying_so(plc: EmulatedPlc) -> None:
    bridge = _bridge(plc.ip)
    ticks = time.time_ns() - EPOCH_NS["dc"]
    _drive(plc, ticks, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is not None
    _drive(plc, 2**64 - 1, 0.0, 0.0, 0.0)
    assert _poll(bridge).sample is None
    _drive(plc, ticks + 200_000_000, 0.0, 0.0, 0.0)  # the PLC's stamps refused for longer than gap_report
    gap = _poll(bridge).gap
    assert gap is not None and gap.reason == "stamps refused" and gap.duration_s == 0.2

@pytest.mark.fault("stamps")
@pytest.mark.parametrize("glitched", ["the epoch's read", "the read after it"])
def test_with_first_sample_a_glitch_next_to_the_epochs_read_chooses_the_epoch_again(plc: EmulatedPlc,
                                                                                     glitched: str) -> None:
    """Before, a glitch at the first read set the epoch: every later stamp lay before the first, and none was
    published."""
    bridge = _bridge(plc.ip, **{"timestamp.epoch": "first_sample", "timestamp.unit": "us"})
    ticks = [1_000, 1_010, 1_020, 1_030]
    ticks[0 if glitched == "the epoch's read" else 1] = 2**64 - 1
    stamps = []
    for i, t in enumerate(ticks):
        _drive(plc, t, float(i), 0.0, 0.0)
        sample = bridge.poll(time.monotonic(), 50_000_000_000 + i * 10_000_000).sample
        stamps.append(None if sample is None else sample.stamp_ns)
    # The node's clock stamps the read the epoch is chosen at; the PLC's clock the reads after it. A glitch after
    # the epoch's read is chosen as the epoch (either could be wrong), and the next good read chooses it again.
    if glitched == "the epoch's read":
        assert stamps == [50_000_000_000, 50_010_000_000, 50_010_010_000, 50_010_020_000]
        assert bridge.refused_stamps == 1
    else:
        assert stamps == [50_000_000_000, 50_010_000_000, 50_020_000_000, 50_020_010_000]
        assert bridge.refused_stamps == 2
    assert bridge.status()[0] == "ok"


@pytest.mark.fault("arguments")
@pytest.mark.parametrize("ams_net_id", ["5.80.201.232.1", "5.80.201.232.1.1.1", "5.80.201.256.1.1", "5.80..232.1.1",
                                        "five.80.201.232.1.1", " 5.80.201.232.1.1", "5.80.201.232.1.-1", "",
                                        "5.80.201.232.1.\u0661"])
def test_a_malformed_ams_net_id_is_refused_in_one_line_saying_the_expected_form(ams_net_id: str) -> None:
    with pytest.raises(ConfigurationError) as info:
        from_values(TwinCatBridgeParams, {"ams_net_id": ams_net_id})
    assert str(info.value) == (f"parameter 'ams_net_id' = {ams_net_id!r} is invalid: expected six dot-separated "
                               "integers 0-255, like 5.80.201.232.1.1")
    for good in ("5.80.201.232.1.1", "0.0.0.0.0.0", "255.255.255.255.255.255"):
        assert from_values(TwinCatBridgeParams, {"ams_net_id": good}).ams_net_id == good
