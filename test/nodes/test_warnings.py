"""Warnings where a person would want one: a drive whose truth pivot distance is far from its configuration's design."""

from __future__ import annotations

from typing import Any

import pytest
from ros_harness import Ros, overrides

from flexgantry_ros.nodes.drive_emulator import DriveEmulatorNode

pytestmark = pytest.mark.fault("warnings")


class Log:
    def __init__(self) -> None:
        self.warnings: list[str] = []

    def warning(self, message: str, **_: Any) -> None:
        self.warnings.append(message)

    def info(self, message: str, **_: Any) -> None:
        pass

    error = info


@pytest.mark.parametrize(("truth", "warned"), [(10.0, True), (0.6, True), (0.7157867, False), (0.75, False)])
def test_truth_pivot_distance_far_from_the_design_is_warned(ros: Ros, monkeypatch: pytest.MonkeyPatch,
                                                            truth: float, warned: bool) -> None:
    log = Log()
    monkeypatch.setattr(DriveEmulatorNode, "get_logger", lambda self: log)
    ros.add(DriveEmulatorNode(context=ros.context, parameter_overrides=overrides(
        axis="y1", configuration="1a", truth__pivot_distance=truth)))
    far = [w for w in log.warnings if "truth.pivot_distance" in w]
    assert bool(far) == warned, log.warnings
    if warned:
        assert far == [f"the emulated machine's truth.pivot_distance {truth!r} m is {truth / 0.7096 - 1:+.0%} from "
                       "the design 0.7096 m (more than 10%): is it mistyped?"]
