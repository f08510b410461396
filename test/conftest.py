"""Isolation of every test run: its own DDS domain, on this machine only, with its logs in a temporary folder.

Set at import time, before any test module imports rclpy or initialises a context, so that in-process nodes,
the runner's own node and every child process (which inherits the environment) see the same settings.
"""

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from flexgantry_ros.processes import LOOPBACK_PROFILE, confine_dds

# A domain of this pytest process (1..100): two runs started at the same time on one machine do not talk.
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
# Fast DDS multicasts discovery out of the network interface otherwise; here only loopback traffic is allowed: the
# suite's loopback profile (of this source tree), as every entry point of the suite applies it.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
confine_dds(os.environ, Path(__file__).resolve().parents[1] / "config" / LOOPBACK_PROFILE)
_LOG_DIR = tempfile.mkdtemp(prefix="flexgantry_test_ros_log_")
os.environ["ROS_LOG_DIR"] = _LOG_DIR


def pytest_report_header() -> str:
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']} "
            f"FASTRTPS_DEFAULT_PROFILES_FILE={os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')} ROS_LOG_DIR={_LOG_DIR}")


#: The three layers of the tests, one folder each (setup.cfg declares the markers): ``pytest -m core`` runs the
#: ROS-free layer alone, ``-m "not system"`` everything but the separate processes.
LAYERS = ("core", "nodes", "system")
_TESTS = Path(__file__).resolve().parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test with its layer, from the folder it is in; a ``fault`` test must name a class of the
    catalogue (a misspelt class would be counted nowhere)."""
    from fault_catalogue import CLASSES

    for item in items:
        for marker in item.iter_markers("fault"):
            if len(marker.args) != 1 or marker.args[0] not in CLASSES:
                raise pytest.UsageError(f"{item.nodeid}: fault{marker.args} names no class of "
                                        f"test/fault_catalogue.py ({', '.join(CLASSES)})")
        try:
            layer = item.path.resolve().relative_to(_TESTS).parts[0]
        except ValueError:  # a test outside test/ (not collected by the suite's own configuration)
            continue
        if layer in LAYERS:
            item.add_marker(layer)


def pytest_unconfigure() -> None:
    shutil.rmtree(_LOG_DIR, ignore_errors=True)
