"""The sim clock's pacing rule (core.clock): it starts only with every participant, never runs ahead of the slowest
by more than its lag, in whole steps, and not faster than its rate."""

from __future__ import annotations

from pathlib import Path

import pytest

from flexgantry_ros.core.clock import ClockPacer, SimClockParams
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.parameters import from_values, specs
from flexgantry_ros.core.testbench import (
    END_MARGIN_S,
    FAST_PACING,
    PARTICIPANTS,
    SWEEP_FILE,
    ClockOptions,
    configuration_files,
)
from flexgantry_ros.core.testbench import testbench as build_testbench
from flexgantry_ros.core.timeseries import MAX_STAMP_LEAD_NS, seconds_to_ns

S = 1_000_000_000  # ns


def test_by_default_it_waits_for_every_node_of_the_testbench() -> None:
    pacer = ClockPacer(SimClockParams())
    assert set(pacer.expected) == set(PARTICIPANTS) and len(PARTICIPANTS) == 6
    for k, name in enumerate(PARTICIPANTS[:-1]):
        pacer.report(name, 10 * S, wall=float(k))
        assert pacer.advance(wall=float(k)) is None and pacer.now_ns == 0
    assert pacer.missing == [PARTICIPANTS[-1]]
    pacer.report(PARTICIPANTS[-1], 0, wall=9.0)
    assert pacer.advance(wall=9.0) == int(0.5 * S)  # the slowest (0) plus the lag 0.5 s
    assert pacer.wall_start == 9.0


def test_any_participant_starts_the_clock_with_the_first_that_reports() -> None:
    pacer = ClockPacer(from_values(SimClockParams, {"participants": [""]}))
    pacer.report("/somebody", 0, wall=0.0)
    assert pacer.advance(wall=0.0) == int(0.5 * S)


def test_it_jumps_in_whole_steps_to_the_slowest_progress_plus_the_lag() -> None:
    pacer = ClockPacer(SimClockParams(clock_step=0.3, lag=1.0, participants=["/a", "/b"], start_time=1.0))
    pacer.report("/a", 5 * S, wall=0.0)
    pacer.report("/b", int(2.05 * S), wall=0.0)
    # allowed 3.05 s: from the start 1.0 s, six whole steps of 0.3 s
    assert pacer.advance(wall=0.0) == int(1.0 * S) + 6 * int(0.3 * S)
    assert pacer.advance(wall=1.0) is None  # nobody progressed
    pacer.report("/b", int(1.0 * S), wall=2.0)  # older than its newest: changes nothing
    assert pacer.progress["/b"] == int(2.05 * S)


def test_a_rate_and_an_end_time_hold_it_back() -> None:
    pacer = ClockPacer(SimClockParams(rate=2.0, clock_step=0.1, lag=0.5, participants=["/a"], end_time=3.0))
    pacer.report("/a", 100 * S, wall=10.0)
    assert pacer.advance(wall=10.0) is None  # started at wall 10 s: no sim time allowed yet
    assert pacer.advance(wall=10.5) == 1 * S  # 0.5 s of wall time at 2x
    assert pacer.advance(wall=20.0) == 3 * S  # the end time


def test_without_autostart_it_waits_for_start() -> None:
    pacer = ClockPacer(SimClockParams(participants=["/a"], autostart=False))
    pacer.report("/a", 0, wall=0.0)
    assert not pacer.ready() and pacer.advance(wall=0.0) is None
    pacer.start()
    assert pacer.advance(wall=0.0) == int(0.5 * S)


def test_a_participant_that_holds_the_clock_without_progress_is_named() -> None:
    pacer = ClockPacer(SimClockParams(participants=["/a", "/b"], stall_warning=5.0))
    pacer.report("/a", 10 * S, wall=0.0)
    pacer.report("/b", 0, wall=0.0)
    assert pacer.holding(wall=100.0) == []  # the clock has not started
    pacer.advance(wall=0.0)
    assert pacer.holding(wall=4.0) == []
    (held,) = pacer.holding(wall=6.0)
    assert (held.name, held.stamp_ns, held.stalled_s) == ("/b", 0, 6.0)


def test_a_lag_below_the_step_is_refused_naming_both() -> None:
    with pytest.raises(ConfigurationError, match=r"'lag' = 0.1 s must be >= 'clock_step' = 0.5 s"):
        from_values(SimClockParams, {"clock_step": 0.5, "lag": 0.1})


def test_the_largest_lag_and_the_fast_pacing_stay_below_the_stamp_lead() -> None:
    """A receiver's clock trails a sender's by at most the lag; a lag reaching MAX_STAMP_LEAD_NS would have honest
    samples refused (doc/faults.md "Stamps")."""
    lag = {spec.name: spec for spec in specs(SimClockParams)}["lag"]
    assert lag.high is not None and lag.high * S < MAX_STAMP_LEAD_NS
    assert FAST_PACING[1] * S < MAX_STAMP_LEAD_NS and FAST_PACING[1] >= FAST_PACING[0]
    assert ClockOptions.paced(0.0).lag == FAST_PACING[1]


def test_the_runner_stops_the_clock_on_the_first_whole_step_after_the_experiment() -> None:
    """`Testbench.end_time`: past the plan's end by at least the margin, on a whole step (a clock whose end lay a
    rounding below a step would stop a step short and stall the run); the launch file's suite has no end."""
    config = Path(__file__).resolve().parents[2] / "config"
    design, truth = configuration_files(config, "1a")
    cases = [(None, 0.0, None, 400.0), (None, 2.0, None, 400.0), (None, 0.0, 0.3, 399.6), (None, 0.0, 7.0, 406.0),
             (config / SWEEP_FILE, 0.0, None, 2060.0), (config / SWEEP_FILE, 2.0, None, 2049.0)]
    for sweep, rate, step, expected in cases:
        clock = ClockOptions.paced(rate, step)
        bench = build_testbench(design, truth, "1a", sweep_file=sweep, p1=1.4 if sweep else 0.0, clock=clock)
        assert "end_time" not in bench.node("sim_clock").overrides
        end = bench.end_time()
        assert end == expected
        plan_end = 2048.0 if sweep else 398.6
        assert end >= plan_end + END_MARGIN_S and seconds_to_ns(end) % seconds_to_ns(clock.clock_step) == 0
        until = build_testbench(design, truth, "1a", sweep_file=sweep, p1=1.4 if sweep else 0.0, clock=clock.until(end))
        assert until.node("sim_clock").overrides["end_time"] == end
        pacer = ClockPacer(from_values(SimClockParams, {k: v for k, v in until.node("sim_clock").overrides.items()
                                                        if k != "participants"} | {"participants": ["/a"]}))
        pacer.start()
        pacer.report("/a", 10 * seconds_to_ns(end), wall=0.0)
        for wall in (0.0, 1e9, 2e9):  # the start (at a rate, no sim time yet), then as far as it goes
            pacer.advance(wall=wall)
        assert pacer.now_ns == seconds_to_ns(end)  # the clock gets to the end, not a step short, and stays
