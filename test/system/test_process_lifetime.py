"""Whatever ends the main job, no node outlives it and no Fast DDS shared-memory file of the run is left.

The runner stops the run in order on SIGINT, SIGTERM and SIGHUP and exits with 128 + the signal number. Killed
(SIGKILL), it cannot: its children then get SIGTERM from the kernel (the parent-death signal), stop in order by
themselves and remove what the runner left in /dev/shm. A node killed ends the run with a clear error, and the
runner removes the node's files. Each test catches a run of the short profile at real time while its clock runs.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest
from suite_processes import Run, alive, left_unused, marked, shm_files_of, start_mid_run, wait_until_gone

from flexgantry_ros.nodes.base import SHUTDOWN_ACK_S

pytestmark = pytest.mark.fault("processes")

#: How long the runner's orderly stop may take: the nodes hand over their last messages (at most SHUTDOWN_ACK_S)
#: and exit within the group's SIGINT wait; the group's stop never takes more than 9 s (SIGINT 5 s, SIGTERM 2 s,
#: SIGKILL 2 s), and the runner then exits.
STOP_BOUND_S = 15.0

#: How long children whose runner was killed may take to stop by themselves: the same orderly stop.
ORPHAN_BOUND_S = SHUTDOWN_ACK_S + 5.0


def _stderr_within(run: Run, bound: float) -> str:
    """What the main job printed on stderr, once it has exited within ``bound`` s (else fail, with the nodes' logs)."""
    try:
        return run.proc.communicate(timeout=bound)[1]
    except subprocess.TimeoutExpired:
        logs = "".join(f"\n--- {label}:\n{text[-800:]}" for label, text in sorted(run.logs().items()))
        pytest.fail(f"the main job did not exit within {bound} s{logs}")


def _assert_stopped_in_order(run: Run) -> None:
    """Every node finished: it logged its message counts, which it does on its way out after a stop request."""
    logs = run.logs()
    assert len(logs) == len(run.children), sorted(logs)
    for label, text in logs.items():
        assert "message counts:" in text, f"{label} did not stop in order:\n{text[-2000:]}"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_a_stop_signal_stops_the_run_and_every_node(tmp_path: Path, sig: signal.Signals) -> None:
    run = start_mid_run(tmp_path)
    try:
        shm = shm_files_of([run.proc.pid, *run.children])
        assert shm, "the run's processes hold no shared-memory file: the test would not see one left"
        run.proc.send_signal(sig)
        stderr = _stderr_within(run, STOP_BOUND_S)
        assert run.proc.returncode == 128 + sig, stderr
        assert f"interrupted by {sig.name}" in stderr
        assert "Traceback" not in stderr, stderr
        # The runner waits for its children: none is left once it has exited.
        assert [p for p in run.children if alive(p)] == []
        assert marked(run.proc.pid) == []
        _assert_stopped_in_order(run)
        assert left_unused(shm) == []
    finally:
        run.end()


def test_the_nodes_stop_by_themselves_when_the_main_job_is_killed(tmp_path: Path) -> None:
    run = start_mid_run(tmp_path)
    try:
        shm = shm_files_of([run.proc.pid, *run.children])
        runner_shm = shm_files_of([run.proc.pid])
        assert runner_shm, "the runner holds no shared-memory file: the test would not see one left"
        run.proc.send_signal(signal.SIGKILL)
        run.proc.wait(timeout=5.0)
        assert wait_until_gone(run.children, ORPHAN_BOUND_S) == []
        assert marked(run.proc.pid) == []
        _assert_stopped_in_order(run)
        # The runner's own files included: the orphaned nodes remove them.
        assert left_unused(shm) == []
    finally:
        run.end()


def test_a_killed_node_ends_the_run_with_an_error_and_leaves_nothing_in_shm(tmp_path: Path) -> None:
    run = start_mid_run(tmp_path)
    try:
        y1 = run.child("__ns:=/y1")
        y1_shm = shm_files_of([y1])
        assert y1_shm, "the drive holds no shared-memory file: the test would not see one left"
        shm = shm_files_of([run.proc.pid, *run.children])
        os.kill(y1, signal.SIGKILL)
        stderr = _stderr_within(run, STOP_BOUND_S)
        assert run.proc.returncode == 1, stderr
        assert "error: y1 exited with code -9" in stderr
        assert "Traceback" not in stderr, stderr
        assert [p for p in run.children if alive(p)] == []
        assert marked(run.proc.pid) == []
        assert left_unused(shm) == []
    finally:
        run.end()
