"""DDS confined to the loopback: no process of the suite holds a socket on any address but 127.0.0.1.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone leaves every process with sockets on 0.0.0.0 and on the network
card's address; the suite's entry points apply its Fast DDS profile (config/fastdds_loopback.xml) instead, and
discovery on this machine still works (the run gets under way). Sockets are read from /proc.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from suite_processes import inet_sockets, start_mid_run

from flexgantry_ros.processes import (
    LOOPBACK_PROFILE,
    PROFILES_ENV,
    ament_environment,
    confine_dds,
    loopback_profile,
    package_executable,
)

pytestmark = pytest.mark.fault("network")

LOOPBACK = {"127.0.0.1", "::1"}


def _off_loopback(pid: int) -> list[tuple[str, str, int]]:
    sockets = inet_sockets(pid)
    assert sockets, f"process {pid} holds no socket: the test would see none off the loopback"
    return [s for s in sockets if s[1] not in LOOPBACK]


def test_every_process_of_a_run_listens_on_the_loopback_only(tmp_path: Path) -> None:
    run = start_mid_run(tmp_path)
    try:
        off = {pid: _off_loopback(pid) for pid in [run.proc.pid, *run.children]}
        assert off == dict.fromkeys(off, []), off
        run.proc.send_signal(signal.SIGINT)
        run.proc.communicate(timeout=15.0)
    finally:
        run.end()


def test_a_node_started_as_ros2_run_does_applies_the_profile_itself(tmp_path: Path) -> None:
    """Nothing set but the ament prefix: the node's own start (default_ros_environment) confines it."""
    env = ament_environment()
    for key in (PROFILES_ENV, "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env.pop(key, None)
    log = tmp_path / "sim_clock.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(package_executable("sim_clock", env)), "--ros-args", "-p", "autostart:=false"],
                                env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20.0
        # Logged once the node (and so its DDS participant) exists.
        while "waiting for" not in log.read_text(errors="replace"):
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        assert _off_loopback(proc.pid) == []
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10.0) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_in_process_nodes_of_the_tests_use_the_profile_too() -> None:
    assert Path(os.environ[PROFILES_ENV]).name == LOOPBACK_PROFILE
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("loopback_probe", context=context)
        try:
            assert _off_loopback(os.getpid()) == []
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_the_profile_is_installed_in_share() -> None:
    profile = loopback_profile()
    assert profile is not None and profile.read_bytes() == (Path(__file__).resolve().parents[2] / "config" /
                                                          LOOPBACK_PROFILE).read_bytes()


RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


@pytest.mark.parametrize("given", [{}, {RANGE: ""}, {RANGE: "LOCALHOST"}], ids=["unset", "empty", "LOCALHOST"])
def test_the_profile_replaces_localhost_discovery(given: dict[str, str]) -> None:
    env = dict(given)
    confine_dds(env, Path("/p.xml"))
    assert env == {PROFILES_ENV: "/p.xml", RANGE: "SYSTEM_DEFAULT"}
    confine_dds(env, Path("/p.xml"))
    assert env == {PROFILES_ENV: "/p.xml", RANGE: "SYSTEM_DEFAULT"}


@pytest.mark.parametrize("given", [{PROFILES_ENV: "/mine.xml"}, {RANGE: "SUBNET"}, {RANGE: "OFF"},
                                   {"ROS_STATIC_PEERS": "192.168.0.7"}],
                         ids=["own profile", "SUBNET", "OFF", "static peers"])
def test_a_users_own_choice_is_kept(given: dict[str, str]) -> None:
    env = dict(given)
    confine_dds(env, Path("/p.xml"))
    assert env == {RANGE: "LOCALHOST", **given}


def test_without_the_profile_discovery_stays_localhost() -> None:
    env: dict[str, str] = {}
    confine_dds(env, None)
    assert env == {RANGE: "LOCALHOST"}
