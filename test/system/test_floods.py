"""A flood of malformed messages: a drive drops them at microseconds each, reports them aggregated, and honours
SIGINT while the flood is still arriving (issue 9: 10,000 malformed JointStates stalled a drive for 36 s and SIGINT
was not honoured for 10 s)."""

from __future__ import annotations

import queue
import re
import signal
import subprocess
import threading
import time

import pytest
from process_helpers import end_process
from sensor_msgs.msg import JointState

from flexgantry_ros.nodes import qos
from flexgantry_ros.processes import ament_environment, package_executable

pytestmark = pytest.mark.fault("floods")

FLOOD = 10_000

#: SIGINT to exit. The node stops taking messages within one batch (MAX_BATCH = 1000, about 0.1 s here); the rest is
#: the process's own shutdown (finish, destroy, rclpy shutdown, interpreter exit: about 0.3 s on an idle machine),
#: and 2 s leave room for a loaded CI machine while the unbounded drain took 10 s and more.
SIGINT_EXIT_S = 2.0


def _lines(proc: subprocess.Popen[str], out: queue.Queue[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        out.put(line)


def _wait_for(lines: queue.Queue[str], seen: list[str], pattern: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.05)
        except queue.Empty:
            continue
        seen.append(line)
        if re.search(pattern, line):
            return line
    raise AssertionError(f"no line matching {pattern!r} within {timeout} s:\n{''.join(seen)}")


def test_sigint_is_honoured_under_a_flood_and_the_drops_are_counted(probe: tuple) -> None:
    node, executor = probe
    env = ament_environment()
    proc = subprocess.Popen([str(package_executable("drive_emulator", env)), "--ros-args", "-p", "axis:=y1"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            text=True)
    lines: queue.Queue[str] = queue.Queue()
    seen: list[str] = []
    threading.Thread(target=_lines, args=(proc, lines), daemon=True).start()
    publisher = node.create_publisher(JointState, "/setpoint", qos.COMMAND_STREAM)
    try:
        deadline = time.monotonic() + 20.0
        while publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the drive's /setpoint subscription was not discovered"
            assert proc.poll() is None, "".join(seen) + proc.stdout.read()  # type: ignore[union-attr]
            executor.spin_once(timeout_sec=0.05)
        bad = JointState(name=["y1", "y2"], position=[0.0])  # 2 names but 1 position
        for _ in range(FLOOD):
            publisher.publish(bad)
        _wait_for(lines, seen, r"dropped message on /setpoint \(1 so far\): 2 names but 1 positions", 20.0)
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        proc.wait(timeout=30.0)
        took = time.monotonic() - sent
    finally:
        node.destroy_publisher(publisher)
        end_process(proc)
    time.sleep(0.1)  # the reader thread hands over the rest of the output (the pipe is closed)
    while not lines.empty():
        seen.append(lines.get())
    output = "".join(seen)
    assert proc.returncode == 0, output
    assert took < SIGINT_EXIT_S, f"exit {took:.2f} s after SIGINT:\n{output}"
    counted = re.search(r"dropped \{'/setpoint': (\d+)\}", output)
    assert counted and int(counted.group(1)) >= 1, output
    # Aggregated: one line for the first drop, then one summary for the rest, with the reason and the count.
    summaries = re.findall(r"dropped (\d+) more messages on /setpoint \((\d+) so far\): (\d+) x 2 names but 1 "
                           r"positions", output)
    if int(counted.group(1)) > 1:
        assert summaries and int(summaries[-1][1]) == int(counted.group(1)), output
    assert len([line for line in output.splitlines() if "dropped" in line and "/setpoint" in line]) <= 3, output
    assert "Traceback" not in output

