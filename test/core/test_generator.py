"""The setpoint generator: passes back to back, a pass waiting for its table, corrections applied to the Y drives."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import CorrectionTable
from flexgantry_ros.core.machine.joints import max_x_rel
from flexgantry_ros.core.parameters import defaults, from_values, specs
from flexgantry_ros.core.protocols.generator import (
    SetpointBatch,
    SetpointGenerator,
    TrajectoryGenerator,
    TrajectoryGeneratorParams,
)
from flexgantry_ros.core.protocols.sweep import SweepParams, plan_sweep
from flexgantry_ros.core.protocols.trajectory import (
    StepProfileParams,
    Trajectory,
    Waypoint,
    plan_point_to_point,
    plan_step_profile,
)

GRID_NS = 100_000_000
SWEEP = SweepParams(start=-0.1, interval=0.05, count=5, repetitions=2, dwell=1.0, grid=0.1)


def sweep_plan() -> Trajectory:
    return plan_sweep(SWEEP).trajectory


def table(offset: float = 2e-6) -> CorrectionTable:
    positions = np.array([-0.2, 0.0, 0.2])
    x_rel = np.array([offset, -offset, offset])
    return CorrectionTable(positions, 0.5 * x_rel, -0.5 * x_rel, 1.4)


def grid(start_ns: int, end_ns: int) -> np.ndarray:
    return np.arange(start_ns, end_ns + 1, GRID_NS, dtype=np.int64)


def test_one_pass_without_table_is_the_plan_itself() -> None:
    plan = plan_step_profile(StepProfileParams(grid=0.1))
    generator = SetpointGenerator(plan, 5 * GRID_NS)
    stamps = grid(5 * GRID_NS, generator.end_ns + 10 * GRID_NS)
    positions, velocities = generator.setpoints(stamps)
    expected = plan.evaluate((stamps - 5 * GRID_NS) / 1e9)
    assert_allclose(positions, expected[0], rtol=0, atol=0)
    assert_allclose(velocities, expected[1], rtol=0, atol=0)
    assert generator.publishable_until() is None
    assert [e.kind for e in generator.events][0] == "hold" and generator.events[-1].kind == "done"


def test_two_passes_repeat_the_plan_and_number_their_phases_on() -> None:
    plan = sweep_plan()
    generator = SetpointGenerator(plan, 0, "sweep", passes=2)
    first, second = generator.boundaries_ns
    assert second == plan.end_ns and generator.end_ns == 2 * plan.end_ns
    stamps = grid(0, first + plan.end_ns)
    positions, _ = generator.setpoints(stamps)
    in_first = stamps <= second
    again = positions[:, stamps > second]
    assert_allclose(again, positions[:, in_first][:, 1 : 1 + again.shape[1]], rtol=0, atol=1e-15)
    events = generator.events
    assert [e.index for e in events] == list(range(len(events)))
    boundary = next(e for e in events if e.pass_index == 1)
    assert boundary.kind == "hold" and boundary.start_ns == second and boundary.index > 0
    # Target dwells are numbered on over both passes; an overrun's hold has no dwell number.
    dwells = [e for e in events if e.kind == "dwell" and e.target_index >= 0]
    assert [e.dwell_index for e in dwells] == list(range(len(dwells)))
    assert all(e.dwell_index == -1 for e in events if e.kind == "dwell" and e.target_index < 0)
    assert {(e.target_index, e.direction, e.repetition) for e in dwells if e.pass_index == 0} == {
        (t, d, r) for t in range(5) for d in (-1, 1) for r in range(2)}


def test_a_pass_waits_for_a_table_received_after_its_boundary() -> None:
    plan = sweep_plan()
    generator = SetpointGenerator(plan, 0, "sweep", passes=2, wait_for_table=True)
    boundary = generator.boundaries_ns[1]
    assert generator.publishable_until() == boundary
    # A table that was there before the boundary was published (e.g. a latched one of an earlier run) is not it.
    assert generator.accept_table(table()) is None
    generator.mark_published(boundary)
    assert generator.accept_table(table()) == 1
    assert generator.publishable_until() is None
    assert generator.accept_table(table(5e-6)) is None  # the pass has its table


def test_the_table_corrects_the_y_drives_half_and_half_from_its_pass_on() -> None:
    plan = sweep_plan()
    generator = SetpointGenerator(plan, 0, "sweep", passes=2, wait_for_table=True)
    generator.mark_published(generator.boundaries_ns[1])
    correction = table()
    generator.accept_table(correction)
    plain = SetpointGenerator(plan, 0, "sweep", passes=2)
    stamps = grid(0, generator.end_ns)
    corrected, corrected_v = generator.setpoints(stamps)
    uncorrected, uncorrected_v = plain.setpoints(stamps)
    first = stamps <= generator.boundaries_ns[1]
    assert_allclose(corrected[:, first], uncorrected[:, first], rtol=0, atol=0)
    x_lin = 0.5 * (uncorrected[0] + uncorrected[1])
    c1, c2 = correction.interpolate(x_lin)
    assert_allclose(corrected[0, ~first] - uncorrected[0, ~first], c1[~first], rtol=0, atol=1e-15)
    assert_allclose(corrected[1, ~first] - uncorrected[1, ~first], c2[~first], rtol=0, atol=1e-15)
    assert np.any(np.abs(c1[~first]) > 0.5e-6)
    assert_allclose(corrected[2], uncorrected[2], rtol=0, atol=0)
    # The velocity feed-forward follows the corrected positions (their derivative along the plan).
    moving = ~first & (np.abs(uncorrected_v[0]) > 1e-3)
    assert np.any(corrected_v[0, moving] != uncorrected_v[0, moving])


def test_a_table_given_from_the_start_corrects_every_pass_without_one_of_its_own() -> None:
    plan = sweep_plan()
    generator = SetpointGenerator(plan, 0, "sweep", passes=2, table=table())
    assert generator.publishable_until() is None
    positions, _ = generator.setpoints(grid(0, generator.end_ns))
    plain, _ = SetpointGenerator(plan, 0, "sweep", passes=2).setpoints(grid(0, generator.end_ns))
    c1, _ = table().interpolate(0.5 * (plain[0] + plain[1]))
    assert_allclose(positions[0] - plain[0], c1, rtol=0, atol=1e-15)
    assert np.count_nonzero(np.abs(c1) > 0.5e-6) > len(c1) // 4


def test_passes_need_a_plan_that_ends_where_it_starts() -> None:
    one_way = plan_point_to_point(np.zeros(3), [Waypoint(target=np.array([0.01, 0.01, 0.0]), dwell=1.0)], 0.01,
                                  0.1, 0.1, 1.0)
    with pytest.raises(ValueError, match="end where it starts"):
        SetpointGenerator(one_way, 0, passes=2)
    with pytest.raises(ValueError, match="passes"):
        SetpointGenerator(sweep_plan(), 0, passes=0)


@pytest.mark.fault("files")
def test_table_beyond_the_bound_is_refused_and_the_pass_keeps_waiting() -> None:
    generator = SetpointGenerator(sweep_plan(), 0, "sweep", passes=2, wait_for_table=True, max_x_rel=1e-5)
    generator.mark_published(generator.boundaries_ns[1])
    with pytest.raises(ConfigurationError, match="beyond the bound 1e-05 m"):
        generator.accept_table(table(offset=2e-5))
    assert generator.table(1) is None
    assert generator.publishable_until() == generator.boundaries_ns[1]
    assert generator.accept_table(table(offset=2e-6)) == 1


@pytest.mark.fault("files")
def test_initial_table_beyond_the_fallback_bound_is_refused() -> None:
    with pytest.raises(ConfigurationError, match=r"\|y1 - y2\| = 2.0 m"):
        SetpointGenerator(sweep_plan(), 0, "sweep", table=table(offset=2.0))


# -- the trajectory_generator's behaviour (TrajectoryGenerator) --------------------------------------------------------
#: The node's parameters for `SWEEP`, two passes.
SWEEP_NODE = TrajectoryGeneratorParams(profile="sweep", sweep_start=-0.1, sweep_interval=0.05, sweep_count=5,
                                       repetitions=2, dwell=1.0, grid=0.1, max_velocity=SWEEP.max_velocity,
                                       max_acceleration=SWEEP.max_acceleration, sweep_passes=2)


def published(batches: list[SetpointBatch]) -> tuple[np.ndarray, np.ndarray, list[tuple[int, str, int]]]:
    """Stamps and positions of the setpoints in ``batches``, and the order of everything published:
    (setpoint stamp, "setpoint", -1) or (start, kind, index) of each event."""
    order: list[tuple[int, str, int]] = []
    for batch in batches:
        for item in batch.in_order():
            order.append((int(batch.stamps_ns[item]), "setpoint", -1) if isinstance(item, int)
                         else (item.start_ns, item.kind, item.index))
    stamps = np.concatenate([b.stamps_ns for b in batches])
    return stamps, np.concatenate([b.positions for b in batches], axis=1), order


def test_the_node_parameters_are_the_plans_with_their_defaults() -> None:
    names = [spec.name for spec in specs(TrajectoryGeneratorParams)]
    assert "x_rel_step" in names and "step" not in names
    assert {"sweep.start", "sweep.passes", "joints.allowable_stress"} <= set(names)
    p = TrajectoryGeneratorParams()
    assert p.step_profile() == StepProfileParams()
    shared = {f.name for f in dataclasses.fields(StepProfileParams)} & {f.name for f in dataclasses.fields(SweepParams)}
    assert dataclasses.replace(p.sweep(), max_velocity=SweepParams.max_velocity,
                               max_acceleration=SweepParams.max_acceleration) == SweepParams()
    assert all(getattr(p.sweep(), name) == getattr(StepProfileParams(), name) for name in shared)
    assert defaults(TrajectoryGeneratorParams)["x_rel_step"] == StepProfileParams().x_rel_step


def test_setpoints_from_the_first_grid_point_with_each_event_before_the_first_setpoint_it_covers() -> None:
    generator = TrajectoryGenerator(SWEEP_NODE, 3 * GRID_NS + 1)
    assert generator.t0_ns == 4 * GRID_NS
    batches = [generator.catch_up(t) for t in range(0, generator.end_ns + 20 * GRID_NS, 7 * GRID_NS + 3)]
    stamps, positions, order = published(batches)
    assert_array_equal(stamps[: generator.setpoints.boundaries_ns[1] // GRID_NS - 3],
                       np.arange(4, generator.setpoints.boundaries_ns[1] // GRID_NS + 1) * GRID_NS)
    # Every event is published once, in order, right before the first setpoint at or after its start.
    events = [item for item in order if item[1] != "setpoint"]
    first_pass = [e for e in generator.events if e.start_ns <= stamps[-1]]
    assert events == [(e.start_ns, e.kind, e.index) for e in first_pass]
    setpoints_before = [max((s for s, kind, _ in order[:k] if kind == "setpoint"), default=-1)
                        for k, item in enumerate(order) if item[1] != "setpoint"]
    setpoints_after = [next(s for s, kind, _ in order[k:] if kind == "setpoint")
                       for k, item in enumerate(order) if item[1] != "setpoint"]
    assert all(b < e[0] == a for b, e, a in zip(setpoints_before, events, setpoints_after, strict=True))
    # The same as one catch-up, and as the setpoint generator on the same stamps.
    once = TrajectoryGenerator(SWEEP_NODE, 3 * GRID_NS + 1)
    again = published([once.catch_up(generator.end_ns + 20 * GRID_NS)])
    assert_array_equal(again[0], stamps)
    assert_array_equal(again[1], positions)
    assert again[2] == order
    assert_array_equal(positions, SetpointGenerator(SWEEP_NODE.plan(), 4 * GRID_NS, "sweep", 2).setpoints(stamps)[0])


def test_the_second_pass_waits_for_its_table_and_runs_with_it() -> None:
    generator = TrajectoryGenerator(SWEEP_NODE, 0)
    boundary = generator.setpoints.boundaries_ns[1]
    first = generator.catch_up(generator.end_ns)
    assert first.stamps_ns[-1] == boundary and not first.waiting_for_table
    waiting = generator.catch_up(generator.end_ns)
    assert not len(waiting.stamps_ns) and waiting.waiting_for_table
    assert not generator.catch_up(generator.end_ns).waiting_for_table  # said once
    assert generator.accept_table(table()) == 1
    second = generator.catch_up(generator.end_ns)
    assert second.stamps_ns[0] == boundary + GRID_NS and second.stamps_ns[-1] == generator.end_ns
    uncorrected = SetpointGenerator(SWEEP_NODE.plan(), 0, "sweep", 2).setpoints(second.stamps_ns)[0]
    assert_allclose(second.positions[2], uncorrected[2], rtol=0, atol=0)
    assert np.abs(second.positions[0] - second.positions[1] - (uncorrected[0] - uncorrected[1])).max() > 1e-6


def test_a_stop_holds_the_last_setpoint_and_ends_the_events() -> None:
    params = TrajectoryGeneratorParams(grid=0.1, repetitions=1)
    generator = TrajectoryGenerator(params, 0)
    before = generator.catch_up(15 * GRID_NS)
    stop = generator.stop(None, "stop requested")
    assert stop is not None and stop.announce_now and stop.event.start_ns == 15 * GRID_NS
    assert stop.event.index == before.events[-1].index + 1 and stop.event.kind == "stopped"
    after = generator.catch_up(40 * GRID_NS)
    assert not after.events
    assert_array_equal(after.positions, np.repeat(before.positions[:, -1:], len(after.stamps_ns), axis=1))
    assert generator.stop(None, "again") is None
    # A trip after the last setpoint given: its event comes with the setpoints that reach it.
    tripped = TrajectoryGenerator(params, 0)
    tripped.catch_up(15 * GRID_NS)
    trip = tripped.stop(17 * GRID_NS, "y2 tripped")
    assert trip is not None and not trip.announce_now
    later = tripped.catch_up(20 * GRID_NS)
    assert later.stamps_ns[1] == 17 * GRID_NS  # announced before the setpoint at the trip
    assert [e.kind for e in later.events] == ["stopped"] and later.announce_before == (1,)


@pytest.mark.fault("protections")
def test_a_trip_before_the_end_stops_the_experiment_after_done_was_announced() -> None:
    """The generator publishes ahead of the drives (a sim clock's step at a time): a trip they report before the
    plan's end stops the experiment though ``done`` is out; it used to be ignored, the result complete."""
    params = TrajectoryGeneratorParams(grid=0.1, repetitions=1)
    generator = TrajectoryGenerator(params, 0)
    ahead = generator.catch_up(generator.end_ns + 10 * GRID_NS)
    assert ahead.events[-1].kind == "done"
    at = generator.end_ns - 30 * GRID_NS
    stop = generator.stop(at, "y1 tripped: skew")
    assert stop is not None and stop.announce_now
    assert (stop.event.kind, stop.event.start_ns, stop.event.reason) == ("stopped", at, "y1 tripped: skew")
    assert stop.event.index == ahead.events[-1].index + 1 and generator.events[-2:] == [ahead.events[-1], stop.event]
    after = generator.catch_up(generator.end_ns + 20 * GRID_NS)
    assert not after.events
    assert_array_equal(after.positions, np.repeat(ahead.positions[:, -1:], len(after.stamps_ns), axis=1))
    # At or after the plan's end nothing is left to stop: the experiment is over as planned.
    ended = TrajectoryGenerator(params, 0)
    ended.catch_up(ended.end_ns + 10 * GRID_NS)
    assert ended.stop(ended.end_ns, "y1 tripped: skew") is None and ended.events[-1].kind == "done"
    assert ended.stop(None, "stop requested (~/stop)") is None


@pytest.mark.fault("protections")
def test_the_events_that_end_a_pass_wait_for_the_drives_and_a_trip_before_them_replaces_them() -> None:
    """Followed drives (their newest encoder stamp): the second pass's opening hold and done go out only once the
    drives have run to their start, so a trip the drives report first stops the experiment before them."""
    generator = TrajectoryGenerator(SWEEP_NODE, 0)
    boundary = generator.setpoints.boundaries_ns[1]
    first = generator.catch_up(generator.end_ns, drives_ns=boundary - GRID_NS)
    assert first.stamps_ns[-1] == boundary and first.events[-1].kind != "hold"
    (hold,) = generator.catch_up(generator.end_ns, drives_ns=boundary).events  # no setpoints: the hold alone
    assert (hold.kind, hold.pass_index, hold.start_ns) == ("hold", 1, boundary)
    generator.accept_table(table())
    second = generator.catch_up(generator.end_ns + 5 * GRID_NS, drives_ns=generator.end_ns - GRID_NS)
    assert second.events[-1].kind != "done"
    at = generator.end_ns - 20 * GRID_NS
    stop = generator.stop(at, "y2 tripped: following error")
    assert stop is not None and stop.announce_now and stop.event.index == stop.event.count - 1  # where done was
    assert not generator.catch_up(generator.end_ns + 6 * GRID_NS, drives_ns=generator.end_ns).events
    assert [e.kind for e in generator.events].count("done") == 0 and generator.events[-1].start_ns == at
    # Without drives followed (the simulations), done goes out with the setpoints that reach the end.
    unfollowed = TrajectoryGenerator(TrajectoryGeneratorParams(grid=0.1, repetitions=1), 0)
    assert unfollowed.catch_up(unfollowed.end_ns).events[-1].kind == "done"


def test_a_profile_beyond_the_skew_limit_is_refused() -> None:
    limit = max_x_rel("2b")
    TrajectoryGenerator(TrajectoryGeneratorParams(configuration="2b"), 0)
    with pytest.raises(ConfigurationError, match="exceeds the skew limit of the joints of configuration 2b"):
        TrajectoryGenerator(TrajectoryGeneratorParams(profile="sweep", sweep_x_rel=-1.01 * limit,
                                                      configuration="2b"), 0)


def test_a_bad_correction_file_is_refused_with_the_reason_and_the_run_is_uncorrected(tmp_path: Path) -> None:
    path = tmp_path / "table.txt"
    path.write_text("0,0,0\n")
    generator = TrajectoryGenerator(from_values(TrajectoryGeneratorParams, {"correction_file": str(path)}), 0)
    assert generator.table is None
    assert generator.table_problem is not None and "'correction_file'" in generator.table_problem
    assert "expected a .csv or .yaml file" in generator.table_problem
