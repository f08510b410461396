"""The calibration's sample selection: the same samples however the streams are interleaved and batched, equal to
a one-pass selection over the whole record, and the parameters' checks."""

from __future__ import annotations

import bisect
import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot import PivotSampleSelector, SampleRejected, pivot_result, readings_expected
from flexgantry_ros.core.calibration.run import CalibrationRun
from flexgantry_ros.core.interfaces import GANTRY_JOINTS
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.protocols.schedule import PhaseEvent
from flexgantry_ros.core.timeseries import MAX_STAMP_LEAD_NS, StampedSeries, seconds_to_ns

S = 1_000_000_000
PARAMS = CalibrationParams(configuration="synthetic", settling_time=0.5, max_encoder_gap=0.1)


def schedule(levels: list[float]) -> list[PhaseEvent]:
    """hold 0.5 s, then a 1.5 s dwell at each x_rel level (m) with 0.5 s moves between, then done."""
    count = 2 * len(levels) + 1
    events = [PhaseEvent("hold", 0, S // 2, 0, count=count)]
    t = S // 2
    for i, level in enumerate(levels):
        if i:
            events.append(PhaseEvent("move", t, t + S // 2, len(events), i, 0, level, count))
            t += S // 2
        events.append(PhaseEvent("dwell", t, t + 3 * S // 2, len(events), i, 0, level, count))
        t += 3 * S // 2
    events.append(PhaseEvent("done", t, t, len(events), count=count))
    return events


def x_rel_knots(events: list[PhaseEvent]) -> tuple[list[int], list[float]]:
    """x_rel (m) of the synthetic machine as knots (stamps ns, values): held in dwells, linear in moves."""
    knots_t, knots_x = [0], [0.0]
    for e in events:
        if e.kind == "dwell":
            knots_t += [e.start_ns, e.end_ns]
            knots_x += [e.x_rel_target, e.x_rel_target]
    return knots_t, knots_x


@dataclass
class Streams:
    events: list[PhaseEvent]
    encoders: dict[str, tuple[np.ndarray, np.ndarray]]  # axis: stamps ns, positions m
    yaw: tuple[np.ndarray, np.ndarray]  # stamps ns, rad


def streams(seed: int = 3, loss: float = 0.12) -> Streams:
    """Encoders every 50 ms with a share ``loss`` of samples lost (gaps beyond max_encoder_gap), yaw every 100 ms,
    odd stamps."""
    rng = np.random.default_rng(seed)
    events = schedule([0.0, 5e-5, 1e-4, 1.5e-4, 1e-4, 5e-5])
    end = events[-1].start_ns + S // 2
    knots_t, knots_x = x_rel_knots(events)
    encoders = {}
    for axis, sign in (("y1", 0.5), ("y2", -0.5)):
        t = np.arange(50_000_000, end, 50_000_000) + int(rng.integers(0, 3_000_000))
        t = t[rng.random(len(t)) >= loss]  # lost samples
        encoders[axis] = (t, 1e-3 + sign * np.interp(t, knots_t, knots_x) + rng.normal(0.0, 2e-8, len(t)))
    t = np.arange(100_000_000, end, 100_000_000)
    return Streams(events, encoders, (t, np.interp(t, knots_t, knots_x) / 0.7158 + 1e-5
                                      + rng.normal(0.0, 3e-7, len(t))))


def one_pass(data: Streams, params: CalibrationParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The selection over the whole record at once (what core/simulation/pivot_experiment.py computed before the
    selector)."""
    starts = [e.start_ns for e in data.events]
    stamps, phi = data.yaw
    phases = [data.events[bisect.bisect_right(starts, int(t)) - 1] for t in stamps]
    admitted = np.array([p.admits(int(t), seconds_to_ns(params.settling_time)) for p, t in zip(phases, stamps,
                                                                                                  strict=True)])
    x = []
    for axis in ("y1", "y2"):
        series = StampedSeries(1)
        for t, v in zip(*data.encoders[axis], strict=True):
            series.append(int(t), (float(v),))
        x.append(series.interpolate(stamps, seconds_to_ns(params.max_encoder_gap))[:, 0])
    keep = admitted & np.isfinite(x[0]) & np.isfinite(x[1])
    return stamps[keep], (x[0] - x[1])[keep], phi[keep], int(np.count_nonzero(admitted & ~keep))


def messages(data: Streams, rng: np.random.Generator) -> Iterator[tuple[str, object]]:
    """Every input in a random interleaving that keeps each stream in stamp order."""
    queues: list[list[tuple[str, object]]] = [[("phase", e) for e in data.events],
                                              [("yaw", s) for s in zip(*data.yaw, strict=True)]]
    for axis, (t, x) in data.encoders.items():
        queues.append([(axis, s) for s in zip(t, x, strict=True)])
    while any(queues):
        open_queues = [q for q in queues if q]
        yield open_queues[int(rng.integers(len(open_queues)))].pop(0)


def feed(selector: PivotSampleSelector | CalibrationRun, kind: str, item: object) -> None:
    """Hand one input to a selector, or to the calibration run that feeds one (the same methods)."""
    if kind == "phase":
        assert isinstance(item, PhaseEvent)
        selector.add_phase_fields(item.to_fields())
    elif kind == "yaw":
        t, v = item  # type: ignore[misc]
        selector.add_yaw(int(t), float(v))
    else:
        t, v = item  # type: ignore[misc]
        selector.add_joint_state(kind, int(t), [kind], [float(v)], [0.0], [0.0])


@pytest.mark.parametrize("order_seed", [0, 1, 2])
def test_the_selection_does_not_depend_on_arrival_order_and_equals_the_one_pass(order_seed: int) -> None:
    data = streams()
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    rng = np.random.default_rng(order_seed)
    for kind, item in messages(data, rng):
        feed(selector, kind, item)
        if rng.random() < 0.3:  # process after some messages only, as a node does per burst
            selector.process(phases_live=True, encoders_live=True)
    selector.process(phases_live=False, encoders_live=False)
    stamps, x_rel, phi, missing = one_pass(data, PARAMS)
    samples = selector.samples
    assert missing > 0 and len(stamps) > 50  # the data exercise both outcomes
    np.testing.assert_array_equal(samples.stamps_ns, stamps)
    np.testing.assert_array_equal(samples.x_rel, x_rel)  # to the last bit
    np.testing.assert_array_equal(samples.phi, phi)
    assert selector.samples_without_encoder_data == missing
    assert selector.complete(yaw_live=True)


def test_a_sample_waits_while_its_data_can_still_arrive() -> None:
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    for event in schedule([0.0, 1e-4, 2e-4]):
        selector.add_phase_fields(event.to_fields())
    selector.add_yaw(S, 1e-5)  # in the first dwell's window, but no encoder data yet
    assert selector.process(phases_live=True, encoders_live=True) == S
    assert selector.samples.stamps_ns.size == 0 and selector.samples_without_encoder_data == 0
    # Once no encoder data can come, it is decided: counted, not used.
    assert selector.process(phases_live=True, encoders_live=False) is None
    assert selector.samples_without_encoder_data == 1


def test_a_sample_past_the_last_phase_waits_for_the_next_phase() -> None:
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    hold = PhaseEvent("hold", 0, S // 2, 0, count=3)
    selector.add_phase_fields(hold.to_fields())
    selector.add_yaw(S, 1e-5)
    assert selector.process(phases_live=True, encoders_live=True) == S
    assert selector.process(phases_live=False, encoders_live=True) is None


def test_the_opening_hold_of_a_new_experiment_restarts_the_selection() -> None:
    data = streams()
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    for kind, item in messages(data, np.random.default_rng(0)):
        feed(selector, kind, item)
    selector.process(phases_live=False, encoders_live=False)
    assert selector.samples.stamps_ns.size
    assert selector.add_phase_fields(PhaseEvent("hold", 20 * S, 21 * S, 0, count=3).to_fields())
    assert selector.samples.stamps_ns.size == 0 and selector.done is None


@pytest.mark.fault("results")
@pytest.mark.parametrize(("call", "match"), [
    (lambda s: s.add_yaw(S, float("nan")), "non-finite yaw"),
    (lambda s: (s.add_yaw(S, 0.0), s.add_yaw(S, 1e-6)), "other values: two sources disagree"),
    (lambda s: (s.add_yaw(S, 0.0), s.add_yaw(S - 1, 0.0)), "older than the newest"),
    (lambda s: s.add_yaw(S + MAX_STAMP_LEAD_NS + 1, 0.0, received_ns=S), "after the receiver's clock"),
    (lambda s: s.add_encoder("y1", S + MAX_STAMP_LEAD_NS + 1, 0.0, received_ns=S), "after the receiver's clock"),
    (lambda s: s.add_joint_state("y1", S, ["y1", "z9"], [0.0, 0.0], [], []), "unknown joint"),
    (lambda s: s.add_joint_state("y1", S, ["y1"], [0.0, 1.0], [], []), "1 names but 2 positions"),
    (lambda s: s.add_phase_fields({"kind": "dwell"}), "lacks field"),
    (lambda s: [s.add_phase_fields(PhaseEvent("move", t, t, i).to_fields()) for i, t in ((1, S), (2, 0))],
     "does not follow event 1"),
    (lambda s: [s.add_phase_fields(PhaseEvent("move", S, S, i, count=5).to_fields()) for i in (2, 1)],
     "does not follow event 2"),
    (lambda s: [s.add_phase_fields(PhaseEvent(k, S, S, i, count=c).to_fields())
                for k, i, c in (("move", 1, 5), ("done", 2, 3))], "does not follow event 1"),
    (lambda s: s.add_phase_fields(PhaseEvent("done", S, S, 2, count=5).to_fields()), "done event has index 2"),
])
def test_bad_inputs_are_rejected_with_the_reason(call: object, match: str) -> None:
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    with pytest.raises(SampleRejected, match=match):
        call(selector)  # type: ignore[operator]


def test_a_stamp_up_to_the_allowed_lead_is_taken() -> None:
    """The boundary of the lead check: a stamp MAX_STAMP_LEAD_NS after the receiver's clock is taken, later refused."""
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    selector.add_yaw(S + MAX_STAMP_LEAD_NS, 0.0, received_ns=S)
    selector.add_encoder("y1", S + MAX_STAMP_LEAD_NS, 0.0, received_ns=S)
    with pytest.raises(SampleRejected, match="after the receiver's clock"):
        selector.add_yaw(S + MAX_STAMP_LEAD_NS + 2, 0.0, received_ns=S + 1)


def run_selector(data: Streams, skip: Callable[[str, object], bool] = lambda kind, item: False,
                 again: bool = False, params: CalibrationParams = PARAMS) -> PivotSampleSelector:
    """A selector fed with ``data`` (items for which ``skip`` is true left out; with ``again``, every item twice)."""
    selector = PivotSampleSelector(params, GANTRY_JOINTS)
    for kind, item in messages(data, np.random.default_rng(0)):
        if not skip(kind, item):
            for _ in range(2 if again else 1):
                feed(selector, kind, item)
    selector.process(phases_live=False, encoders_live=False)
    return selector


def test_a_whole_record_gives_a_complete_result() -> None:
    data = streams(loss=0.0)
    result = pivot_result(run_selector(data), {})
    dwells = [e for e in data.events if e.kind == "dwell"]
    assert result.status == "complete" and result.document["missing"] == []
    # Each 1.5 s dwell less 0.5 s settling holds 10 readings of the 0.1 s laser.
    assert result.document["samples_expected"] == 10 * len(dwells) == result.document["samples_used"]


@pytest.mark.fault("results")
def test_lost_encoder_samples_make_the_result_partial() -> None:
    result = pivot_result(run_selector(streams()), {})
    assert result.status == "partial" and result.document["samples_without_encoder_data"] > 0
    assert any("had no encoder samples of both Y drives" in m for m in result.document["missing"])


@pytest.mark.fault("results")
def test_a_record_received_twice_gives_the_same_samples_and_says_so() -> None:
    data = streams(loss=0.0)
    once, twice = run_selector(data), run_selector(data, again=True)
    np.testing.assert_array_equal(once.samples.phi, twice.samples.phi)
    assert pivot_result(twice, {}).status == "complete"
    assert twice.duplicates["yaw"] == len(data.yaw[0]) and twice.duplicates["phase"] == len(data.events)


@pytest.mark.fault("results")
def test_lost_laser_samples_make_the_result_partial_and_say_where() -> None:
    data = streams(loss=0.0)
    dwell = next(e for e in data.events if e.kind == "dwell" and e.dwell_index == 2)
    lost = lambda kind, item: kind == "yaw" and dwell.start_ns <= int(item[0]) < dwell.end_ns  # type: ignore[index]  # noqa: E731
    result = pivot_result(run_selector(data, lost), {})
    assert result.fit is not None and result.status == "partial"
    assert result.document["dwells_short"] == {2: [0, 10]}
    assert any("1 of 6 dwells lack samples (10 of 60" in m for m in result.document["missing"])


def test_a_window_holds_at_least_the_readings_expected_whatever_the_jitter_within_its_bound() -> None:
    """Readings every T stamped within ±u of their instants, a window [0, W): at least floor((W − 2u) / T) of them
    in it, for any W, u < T/2 and phase of the grid, and for some jitter exactly that many; u = 0: floor(W / T)."""
    rng = np.random.default_rng(0)
    period = 100_000_000
    tight = 0
    for _ in range(3000):
        window, u = int(rng.integers(0, 40 * period)), int(rng.integers(0, period // 2))
        phase = int(rng.integers(period))
        instants = phase + np.arange(-2, window // period + 3) * period
        expected = readings_expected(window, period, u)
        assert readings_expected(window, period) == window // period
        assert expected == max((window - 2 * u) // period, 0)
        # Random jitter within the bound, and the worst: every reading pushed out of the window's nearer edge.
        for jitter in (rng.integers(-u, u + 1, len(instants)), np.where(instants < window / 2, -u, u)):
            stamps = instants + jitter
            count = int(np.count_nonzero((stamps >= 0) & (stamps < window)))
            assert count >= expected, (window, u, phase)
            tight += count == expected
    assert tight > 100


@pytest.mark.fault("stamps")
def test_jittered_stamps_keep_every_dwell_whole_and_a_dwell_that_lost_readings_short() -> None:
    """Issue 25: yaw stamps jittered by up to ±5 ms move a reading across a window's edge, so a dwell of 10
    readings (a 1 s window, the readings on its edges) holds 9, 10 or 11. With the jitter stated
    (``yaw_stamp_uncertainty``) a dwell is whole with floor((1 s − 10 ms) / 0.1 s) = 9: the result is complete, where
    without it (the rule for stamps on the axes' clock, main's for every stream) dwells that lost an edge reading
    are dropped whole. A dwell that lost the first half of its window stays short, the result partial."""
    data = streams(loss=0.0)
    t, phi = data.yaw
    jittered = dataclasses.replace(data, yaw=(t + np.random.default_rng(0).integers(-5_000_000, 5_000_001, len(t)),
                                              phi))
    stated = dataclasses.replace(PARAMS, yaw_stamp_uncertainty=0.005)
    whole = pivot_result(run_selector(jittered, params=stated), {})
    assert whole.status == "complete" and whole.document["missing"] == []
    assert whole.document["samples_expected"] == 9 * 6
    counts = np.bincount(run_selector(jittered, params=stated).samples.dwell_index)
    assert set(counts.tolist()) == {9, 10, 11}
    assert whole.document["samples_used"] == int(counts.sum()) == whole.document["n_samples"]
    unstated = pivot_result(run_selector(jittered), {})
    assert unstated.status == "partial" and unstated.document["dwells_short"] == {
        int(k): [9, 10] for k in np.flatnonzero(counts == 9)}
    dwell = next(e for e in data.events if e.kind == "dwell" and e.dwell_index == 2)
    window = dwell.start_ns + S // 2
    lost = lambda kind, item: kind == "yaw" and window <= int(item[0]) < window + S // 2  # type: ignore[index]  # noqa: E731
    interrupted = pivot_result(run_selector(jittered, lost, params=stated), {})
    assert interrupted.status == "partial" and list(interrupted.document["dwells_short"]) == [2]
    assert interrupted.document["dwells_short"][2][0] < 9


@pytest.mark.fault("results")
def test_a_lost_phase_event_or_a_missing_done_makes_the_result_partial() -> None:
    data = streams(loss=0.0)
    no_move = pivot_result(run_selector(data, lambda kind, item: kind == "phase" and item.index == 3), {})  # type: ignore[attr-defined]
    assert no_move.status == "partial" and no_move.document["missing_phase_events"] == [3]
    unfinished = pivot_result(run_selector(data, lambda kind, item: kind == "phase" and item.kind == "done"), {})  # type: ignore[attr-defined]
    assert unfinished.status == "partial" and "no done event" in unfinished.document["missing"][0]


@pytest.mark.fault("foreign")
@pytest.mark.parametrize("decided", [False, True])
def test_a_conflicting_sample_makes_the_result_partial(decided: bool) -> None:
    """A second reading of one stamp with another value, whether the first was decided already or not."""
    data = streams(loss=0.0)
    selector = run_selector(data)
    kept = selector.samples
    t, v = (int(kept.stamps_ns[5]), float(kept.phi[5])) if decided else (int(data.yaw[0][-1]) + S, 0.0)
    if not decided:
        selector.add_yaw(t, v)
    selector.add_yaw(t, v)  # unchanged: ignored
    with pytest.raises(SampleRejected, match="two sources disagree"):
        selector.add_yaw(t, v + 1e-6)
    result = pivot_result(selector, {})
    assert result.status == "partial" and selector.completeness().conflicts == {"yaw": 1}


@pytest.mark.fault("results")
def test_the_result_document_of_too_few_samples_says_why() -> None:
    result = pivot_result(PivotSampleSelector(PARAMS, GANTRY_JOINTS), {"/x": 2})
    assert result.fit is None and result.error is not None and "at least 3 samples" in result.error
    assert result.document["dropped_messages"] == {"/x": 2} and result.document["error"] == result.error
    assert result.status == "error"


@pytest.mark.fault("arguments")
@pytest.mark.parametrize(("values", "match"), [
    ({"settling_time": 1}, r"'settling_time' of /calibration = 1 is invalid: expected a float"),
    ({"p1": -1.0}, r"'p1' of /calibration = -1.0 is invalid: outside its allowed range \[0.0, 100.0\] rad/m"),
    ({"min_runs": 1}, r"'min_runs' of /calibration = 1 is invalid: outside its allowed range \[2, 1000\]"),
    ({"output_dir": " "}, r"^parameter 'output_dir' is empty: expected the directory of the result files"),
    ({"yaw_stamp_uncertainty": 0.05}, r"^parameter 'yaw_stamp_uncertainty' = 0.05 s is invalid: expected less than "
                                      r"half of yaw_period = 0.1 s"),
])
def test_invalid_parameters_are_refused_with_the_reason(values: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        from_values(CalibrationParams, values, "/calibration")


@pytest.mark.fault("protections")
@pytest.mark.parametrize("stop_first", [False, True])
def test_a_stop_cuts_the_experiment_at_its_instant_whenever_it_arrives(stop_first: bool) -> None:
    """Samples and phases from the stop on never happened, whether the stop came before they were decided or
    after; the dwell it cut is left out, the result is partial and says why."""
    data = streams(loss=0.0)
    dwell = next(e for e in data.events if e.kind == "dwell" and e.dwell_index == 3)
    stop_ns = dwell.start_ns + S  # in the middle of dwell 3's window
    last = next(e for e in data.events if e.start_ns > stop_ns)
    stop = PhaseEvent("stopped", stop_ns, stop_ns, last.index + 1, count=last.count, reason="y1 tripped: test")
    selector = PivotSampleSelector(PARAMS, GANTRY_JOINTS)
    events = [e for e in data.events if e.index <= last.index]
    for event in events:
        selector.add_phase_fields(event.to_fields())
    if stop_first:
        selector.add_phase_fields(stop.to_fields())
    for kind, item in messages(Streams([], data.encoders, data.yaw), np.random.default_rng(1)):
        feed(selector, kind, item)
    selector.process(phases_live=True, encoders_live=False)
    if not stop_first:
        selector.add_phase_fields(stop.to_fields())
    selector.process(phases_live=True, encoders_live=False)
    assert selector.complete(yaw_live=True)
    result = pivot_result(selector, {})
    assert result.status == "partial" and result.fit is not None
    assert result.document["dwells_excluded"] == [3] and result.document["n_dwells"] == 3  # dwells 0, 1, 2
    assert int(selector.samples.stamps_ns.max()) < stop_ns
    assert "the testbench stopped at" in result.document["missing"][0] and "y1 tripped: test" in \
        result.document["missing"][0]
    assert result.document["missing_phase_events"] == []
    assert result.document["n_samples"] == 3 * 10
