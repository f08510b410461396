"""The one check of a correction table before it reaches a machine: the generator, the PLC, a controller's file.

A `flexgantry_ros.core.machine.correction.CorrectionTable` is by construction finite, with at least two
strictly increasing positions (its constructor, which every file, message and calibration goes through).
`check_correction` adds what only the machine knows: the positions lie within the axis's travel
(`AXIS_TRAVEL`), the relative correction ``|y1 - y2|`` within the joints' skew limit (`joint_skew_limit`, or
`FALLBACK_MAX_X_REL` when the joints are not known) and the common correction ``|y1 + y2| / 2`` within
`MAX_COMMON_CORRECTION`. Interpolation between rows stays within the rows' values and clamping outside the table
holds the end rows, so checking the rows bounds every correction a machine is commanded.

`check_label` checks the text an export writes into a controller's file (configuration, source, time): one line of
printable text, and per format what its syntax needs (`LABEL_RULES`).

Used by the trajectory generator (`flexgantry_ros.core.protocols.generator`), the TwinCAT bridge's write
(`flexgantry_ros.core.io.ads_bridge.write_correction`) and every export
(`flexgantry_ros.core.calibration.exports`). Every error is one line naming the row (or label) and what was expected.
"""

from __future__ import annotations

import math
import unicodedata

import numpy as np

from flexgantry_ros.core.errors import ConfigurationError, JointModelError
from flexgantry_ros.core.machine.correction import Correction, CorrectionTable, DirectionalCorrection
from flexgantry_ros.core.machine.guideway import TRAVEL_MAX, TRAVEL_MIN
from flexgantry_ros.core.machine.joints import SPRING_STEEL_ALLOWABLE_STRESS, max_x_rel

AXIS_TRAVEL: tuple[float, float] = (TRAVEL_MIN, TRAVEL_MAX)
"""The Y axis's travel (m) a table's positions must lie in."""

FALLBACK_MAX_X_REL = 1e-3
"""Bound of a table's relative correction ``|y1 - y2|`` (m) when the machine's joints are not known.

With known joints the bound is their skew limit (`flexgantry_ros.core.machine.joints.max_x_rel`: 1.8 mm to 5.6 mm for
the sheet packages of Table 1). Without: 1 mm, above the paper's own largest skew (x_rel 0.8 mm, Section 5.1) and
below the skew limit of every configuration of Table 1 with sheet packages. A Section 5.2 table corrects a yaw of
microradians, a few micrometres (`flexgantry_ros.core.machine.correction.build_correction_table`); a table beyond
1 mm is a wrong table.
"""

MAX_COMMON_CORRECTION = 1e-3
"""Bound of a table's common correction ``|y1 + y2| / 2`` (m), a shift of both drives that the joints do not see;
the calibration's tables have none (``y2 = -y1``), and 1 mm is as far beyond any error a precision axis corrects."""

MAX_LABEL_LENGTH = 1024
"""Most characters of a label written into a controller's file (a source path of `PATH_MAX` 4096 bytes would not
be a comment a controller shows)."""

LABEL_RULES: dict[str, tuple[str, ...]] = {
    "twincat-nc": ("no comment delimiter",),
    "twincat-nc-csv": (),
    "sinumerik-cec": ("ascii",),
    "isg": ("ascii",),
}
"""What each export format asks of a label beyond one line of printable text: ``no comment delimiter`` (the label
stands in an IEC 61131-3 ``(* ... *)`` comment, which ``*)`` would end and ``(*`` would nest), ``ascii`` (printable
ASCII: assumed for the NC's text files, whose documented examples are ASCII)."""


def joint_skew_limit(configuration: str, allowable_stress: float = SPRING_STEEL_ALLOWABLE_STRESS
                     ) -> tuple[float | None, str]:
    """The skew limit bounding a profile and the correction tables, m, and a sentence that says which.

    Parameters
    ----------
    configuration : str
        A configuration of Table 1 (1a, 1b, 2a, 2b).
    allowable_stress : float
        Allowable stress of the joints' sheets, Pa.

    Returns
    -------
    limit : float or None
        `flexgantry_ros.core.machine.joints.max_x_rel`, m; None (the bound `FALLBACK_MAX_X_REL`) without a
        configuration (and no sentence) or for one outside Table 1.
    note : str
    """
    if not configuration:
        return None, ""
    try:
        limit = max_x_rel(configuration, allowable_stress=allowable_stress)
    except JointModelError as exc:
        return None, f"correction tables bounded by |y1 - y2| <= {FALLBACK_MAX_X_REL} m: {exc}"
    return limit, (f"correction tables bounded by the skew limit |y1 - y2| <= {limit * 1e3:.3f} mm of configuration "
                   f"{configuration}")


def check_correction(correction: Correction, max_x_rel: float | None = None,
                     travel: tuple[float, float] = AXIS_TRAVEL) -> None:
    """Refuse a table a machine must not get (module docstring).

    Parameters
    ----------
    correction : CorrectionTable or DirectionalCorrection
        A direction-dependent correction is checked table by table.
    max_x_rel : float, optional
        Largest relative correction ``|y1 - y2|``, m: the joints' skew limit (`joint_skew_limit`); default
        `FALLBACK_MAX_X_REL`.
    travel : tuple of float
        Ends of the axis's travel (min, max), m; default `AXIS_TRAVEL`.

    Raises
    ------
    ConfigurationError
        One line naming the first row beyond a bound (its position and value) and the bound, or an invalid bound.
    """
    limit = FALLBACK_MAX_X_REL if max_x_rel is None else float(max_x_rel)
    if not (math.isfinite(limit) and limit > 0.0):
        raise ConfigurationError(f"correction table bound max_x_rel = {max_x_rel!r} is invalid: expected a finite "
                                 "value > 0 m")
    low, high = (float(v) for v in travel)
    if not (math.isfinite(low) and math.isfinite(high) and high > low):
        raise ConfigurationError(f"travel {travel!r} is invalid: expected finite ends (min, max) in m, min < max")
    if isinstance(correction, DirectionalCorrection):
        for direction, table in zip(("positive", "negative"), correction.tables(), strict=True):
            _check_table(table, limit, max_x_rel is not None, (low, high), f"correction table ({direction} direction)")
    else:
        _check_table(correction, limit, max_x_rel is not None, (low, high), "correction table")


def _check_table(table: CorrectionTable, limit: float, joints_known: bool, travel: tuple[float, float],
                 owner: str) -> None:
    outside = (table.positions < travel[0]) | (table.positions > travel[1])
    if np.any(outside):
        row = int(np.argmax(outside))
        raise ConfigurationError(f"{owner} position = {float(table.positions[row])!r} m at row {row} is beyond the "
                                 f"axis's travel: expected positions within [{travel[0]!r}, {travel[1]!r}] m")
    for label, values, bound, which in (
        ("relative correction |y1 - y2|", np.abs(table.y1 - table.y2), limit,
         " (the joints' skew limit)" if joints_known else ""),
        ("common correction |y1 + y2| / 2", 0.5 * np.abs(table.y1 + table.y2), MAX_COMMON_CORRECTION, ""),
    ):
        beyond = values > bound
        if np.any(beyond):
            row = int(np.argmax(beyond))
            raise ConfigurationError(
                f"{owner} {label} = {float(values[row])!r} m at row {row} (position "
                f"{float(table.positions[row])!r} m) is beyond the bound {bound!r} m{which}")


def check_label(text: str, what: str, fmt: str) -> str:
    """``text`` if it can stand in a controller's file of format ``fmt`` as a label (module docstring).

    Parameters
    ----------
    text : str
        A configuration name, a source path, a time.
    what : str
        What it is, for the message ("configuration").
    fmt : str
        An export format (`LABEL_RULES`).

    Raises
    ------
    ConfigurationError
        One line naming the label, the first character not allowed and its position, and what was expected.
    """
    rules = LABEL_RULES[fmt]
    if len(text) > MAX_LABEL_LENGTH:
        raise ConfigurationError(f"{what} label of {len(text)} characters is invalid: expected at most "
                                 f"{MAX_LABEL_LENGTH}")
    ascii_only = "ascii" in rules
    for i, char in enumerate(text):
        # Categories C* (control, format, unassigned, private use, surrogate) and the line and paragraph separators:
        # anything that may end a line or hide in one.
        bad = unicodedata.category(char)[0] == "C" or unicodedata.category(char) in ("Zl", "Zp")
        if bad or (ascii_only and not " " <= char <= "~"):
            raise ConfigurationError(
                f"{what} label {text!r} is invalid: character {i} ({char!r}) is not allowed in a {fmt} file: expected "
                + ("one line of printable ASCII" if ascii_only else "one line of printable text"))
    if "no comment delimiter" in rules:
        for delimiter in ("(*", "*)"):
            if delimiter in text:
                raise ConfigurationError(
                    f"{what} label {text!r} is invalid: it holds {delimiter!r} at character {text.index(delimiter)}, "
                    f"which would end or nest the comment of a {fmt} file: expected no (* or *)")
    return text
