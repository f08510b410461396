"""The one check of a correction table before it reaches a machine (core/machine/table_check.py): the travel, the
joints' skew limit, the common correction, and the labels a controller's file holds. The paths that use it (the
generator, the bridge, the exports) have their own tests; these pin the rules and the one-line messages."""

import numpy as np
import pytest

from flexgantry_ros.core.calibration.exports import FORMATS
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import CorrectionTable, build_correction_table
from flexgantry_ros.core.machine.joints import max_x_rel
from flexgantry_ros.core.machine.table_check import (
    AXIS_TRAVEL,
    FALLBACK_MAX_X_REL,
    MAX_COMMON_CORRECTION,
    check_correction,
    check_label,
    joint_skew_limit,
)

P1 = 1.397  # rad/m (Table 2, 1a)


def small_table(y1: list[float], y2: list[float], positions: tuple[float, ...] = (-0.1, 0.0, 0.2),
                travel: float = 0.35) -> CorrectionTable:
    return CorrectionTable(np.array(positions), np.array(y1), np.array(y2), P1, -travel, travel)


@pytest.mark.fault("files")
def test_huge_corrections_are_refused_with_the_fallback_bound() -> None:
    """Issue 9: a table with +-1e6 m corrections was sent as setpoints."""
    table = small_table([0.0, 1e6, 0.0], [0.0, -1e6, 0.0])
    with pytest.raises(ConfigurationError, match=rf"^correction table relative correction \|y1 - y2\| = 2000000.0 m "
                                                 rf"at row 1 \(position 0.0 m\) is beyond the bound "
                                                 rf"{FALLBACK_MAX_X_REL!r} m$"):
        check_correction(table)


@pytest.mark.fault("protections")
def test_relative_bound_is_the_joints_skew_limit() -> None:
    limit = max_x_rel("1a")
    assert joint_skew_limit("1a")[0] == limit and joint_skew_limit("")[0] is None
    assert joint_skew_limit("9z")[0] is None  # outside Table 1: the fallback, said in the note
    half = 0.5 * limit
    # Just within: accepted; just beyond: refused, naming the skew limit.
    check_correction(small_table([0.0, 0.999 * half, 0.0], [0.0, -0.999 * half, 0.0]), limit)
    with pytest.raises(ConfigurationError, match=r"beyond the bound .* m \(the joints' skew limit\)$"):
        check_correction(small_table([0.0, 1.001 * half, 0.0], [0.0, -1.001 * half, 0.0]), limit)
    # The skew limit of 1a (5.6 mm) is above the fallback: the same table passes only with the configuration known.
    table = small_table([0.0, 1e-3, 0.0], [0.0, -1e-3, 0.0])
    check_correction(table, limit)
    with pytest.raises(ConfigurationError):
        check_correction(table)


@pytest.mark.fault("files")
def test_common_correction_is_bounded() -> None:
    table = small_table([0.0, 2e-3, 0.0], [0.0, 2e-3, 0.0])
    with pytest.raises(ConfigurationError, match=rf"\|y1 \+ y2\| / 2 = 0.002 m at row 1 .* {MAX_COMMON_CORRECTION!r}"):
        check_correction(table, 1.0)


@pytest.mark.fault("implausible")
def test_positions_beyond_the_axis_travel_are_refused_whatever_travel_the_table_states() -> None:
    """A file states its own travel; a table from one with travel +-1e7 m and positions up to 1e6 m is valid as a
    table, and no machine's."""
    table = small_table([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], positions=(-0.1, 0.0, 1e6), travel=1e7)
    with pytest.raises(ConfigurationError, match=rf"^correction table position = 1000000.0 m at row 2 is beyond the "
                                                 rf"axis's travel: expected positions within \[{AXIS_TRAVEL[0]!r}, "
                                                 rf"{AXIS_TRAVEL[1]!r}\] m$"):
        check_correction(table)
    check_correction(table, travel=(-2e6, 2e6))


def test_calibration_tables_are_far_within_the_bound() -> None:
    targets = np.linspace(-0.32, 0.32, 33)
    check_correction(build_correction_table(targets, 20e-6 * np.sin(targets * 10), P1))


@pytest.mark.fault("files")
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("label", ["1a\nG0 X100\nM30", "1a\rM30", "a\x00b", "1a\u2028M30", "tab\there", "\x1b[2J"])
def test_a_label_that_is_not_one_printable_line_is_refused_in_every_format(fmt: str, label: str) -> None:
    with pytest.raises(ConfigurationError) as caught:
        check_label(label, "configuration", fmt)
    message = str(caught.value)
    assert message.startswith(f"configuration label {label!r} is invalid: character ") and "\n" not in message
    assert message.endswith("expected one line of printable " + ("ASCII" if fmt in ("sinumerik-cec", "isg")
                                                                 else "text"))


@pytest.mark.fault("files")
def test_per_format_rules_comment_delimiters_and_ascii() -> None:
    for delimiter in ("*)", "(*"):
        with pytest.raises(ConfigurationError, match=r"would end or nest the comment of a twincat-nc file"):
            check_label(f"1a {delimiter} VAR_GLOBAL", "configuration", "twincat-nc")
    assert check_label("1a (*) x", "configuration", "twincat-nc-csv") == "1a (*) x"  # a CSV '#' comment line
    for fmt in ("sinumerik-cec", "isg"):
        with pytest.raises(ConfigurationError, match="printable ASCII"):
            check_label("/home/müller/table.csv", "source", fmt)
    assert check_label("/home/müller/table.csv", "source", "twincat-nc") == "/home/müller/table.csv"
    for fmt in FORMATS:
        assert check_label("1a", "configuration", fmt) == "1a"
        assert check_label("/tmp/results/correction_table_1a_20261225T111000Z.csv", "source", fmt)
        with pytest.raises(ConfigurationError, match="expected at most 1024"):
            check_label("x" * 1025, "source", fmt)
