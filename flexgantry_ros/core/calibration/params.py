"""The calibration's parameters, declared once: the calibration node's ROS parameters, the ROS-free simulations'
and the bag calibration's (all build `CalibrationParams` from the same params files, `flexgantry_ros.core.parameters`).

The calibration sees only design values and measurements: none of these is a truth of the emulated machine.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flexgantry_ros.core.calibration.dwell_detection import DWELL_SOURCES, protocol_dwells
from flexgantry_ros.core.calibration.exports import FORMATS
from flexgantry_ros.core.calibration.pivot_fit import (
    DEFAULT_CONFIDENCE,
    DEFAULT_DISTINCT_TOLERANCE,
    DEFAULT_MIN_DISTINCT,
)
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.laser import LaserParams
from flexgantry_ros.core.paper import TABLE1
from flexgantry_ros.core.parameters import from_values, node_parameters, param
from flexgantry_ros.core.protocols.schedule import PROFILES

#: The Section 5.2 corrections the calibration can build (`CalibrationParams.correction_mode`).
CORRECTION_MODES = ("bidirectional", "directional")

#: Fully qualified name of the calibration node, whose params-file section the calibration reads.
CALIBRATION_NODE = "/calibration"


@dataclass(frozen=True)
class CalibrationParams:
    """The calibration's parameters (paper Sections 5.1 and 5.2), under the calibration node's ROS names.

    Attributes
    ----------
    configuration : str
        Label of the machine configuration, copied into the results and their file names.
    design_pivot_distance : float
        Design pivot distance d_G, m (Table 1); the identified one is compared with it.
    design_pivot_offset : float
        Design pivot offset l_G, m (Table 1), copied into the result.
    settling_time : float
        Samples earlier than this after the start of a dwell are excluded, s.
    confidence : float
        Confidence level of the interval for d_G, in (0, 1).
    min_distinct_levels : int
        Fewest distinct x_rel levels a fit needs.
    distinct_tolerance : float
        x_rel values closer than this count as one level, m.
    max_encoder_gap : float
        Encoder samples bracketing a laser sample may be at most this far apart, s.
    yaw_period : float
        Interval of the laser's readings, s: a dwell's window of length W must give at least
        floor((W - 2 u) / period) samples (u: `yaw_stamp_uncertainty`), or the result is partial. 0: unknown (only
        dwells without any sample count as missing).
    yaw_stamp_uncertainty : float
        How far a laser reading's stamp may lie from the instant it was taken (less one offset common to all), s:
        0 for readings stamped on the axes' clock (the emulated laser, the sim clock); a laser PC's jittering clock
        states it (`flexgantry_ros.cli.import_laser` writes its estimate into the merged bag). Less than half of
        `yaw_period`: stamps further off could trade places.
    yaw_noise : float
        The laser's stated short-term noise of one reading (its data sheet, the design file's
        ``/laser_interferometer noise_std``), rad; 0: unknown (the residuals are not checked).
    max_deviation : float
        A d_G further than this fraction from `design_pivot_distance` is an error, not a result
        (`flexgantry_ros.core.calibration.plausibility`).
    max_residual_ratio : float
        A fit whose mean absolute residual exceeds this many times `yaw_noise` is an error, not a result.
    output_dir : str
        Directory of the result files (never overwritten); not empty.
    p1 : float
        Section 5.2: identified slope dphi/dx_rel that converts the yaw into the correction, rad/m; 0: take it
        from `pivot_result_file`, else from the calibration's own Section 5.1 fit.
    pivot_result_file : str
        Section 5.2: a Section 5.1 result file of the calibration to take p1 from ("" for none).
    allow_partial_pivot_result : bool
        Section 5.2: take p1 from a partial Section 5.1 result (`pivot_result_file`, or the calibration's own fit);
        the Section 5.2 result is then partial and says why. Without it only a complete one is taken.
    min_runs : int
        Section 5.2: fewest runs per target and direction (ISO 230-2 asks for 5).
    correction_mode : str
        Section 5.2: ``bidirectional``, the paper's one table for both directions of motion; ``directional``, a
        table per approach direction (`flexgantry_ros.core.machine.correction.DirectionalCorrection`, beyond
        the paper), published and written as one correction with both.
    export_formats : tuple of str
        Section 5.2: controller formats (`flexgantry_ros.core.calibration.exports.FORMATS`) the correction table is
        also written in, beside its CSV and YAML files, with the formats' default options; ``("",)`` (ROS cannot
        type an empty list): none.
    dwell_source : str
        One of `DWELL_SOURCES`: the dwells from the trajectory generator's phase events, or detected in the Y
        drives' encoder positions (`flexgantry_ros.core.calibration.dwell_detection`, for data of another
        controller); the ``dwell_*`` parameters below apply to ``positions`` only.
    dwell_profile : str
        The experiment the positions show: the Section 5.1 step profile or the Section 5.2 sweep.
    dwell_min_time : float
        Shortest standstill of both Y drives that is a dwell, s; more than `settling_time`.
    dwell_position_tolerance : float
        Largest spread (max − min) of one drive's positions during a standstill, m.
    dwell_level_tolerance : float
        Dwells whose x_rel (step) or x_lin (sweep) lie closer than this are one level or target, m; a sweep
        dwell's approach and departure are motions beyond it.
    dwell_sweep_runs : int
        Runs per pass of a sweep (0: the data hold one pass).
    dwell_expected : int
        Dwells an experiment has, as detected (without the standstills the data begin and end in; a sweep's target
        dwells), when known: another number found makes the result partial; 0: not known. `calibration_params`
        derives it from the design file's step profile when the file does not set it.
    """

    configuration: str = param("", "label of the machine configuration (e.g. 1a), used in the result")
    design_pivot_distance: float = param(TABLE1["1a"].pivot_distance, "DESIGN: pivot distance d_G (Table 1)", "m",
                                         0.01, 10.0, name="design.pivot_distance")
    design_pivot_offset: float = param(0.0, "DESIGN: pivot offset l_G (Table 1)", "m", -10.0, 10.0,
                                       name="design.pivot_offset")
    settling_time: float = param(0.5, "samples earlier than this after the start of a dwell are excluded", "s",
                                 0.0, 1000.0)
    confidence: float = param(DEFAULT_CONFIDENCE, "confidence level of the interval for d_G", "1", 0.5, 0.9999)
    min_distinct_levels: int = param(DEFAULT_MIN_DISTINCT, "fewest distinct x_rel levels a fit needs", "", 2,
                                     100000)
    distinct_tolerance: float = param(DEFAULT_DISTINCT_TOLERANCE, "x_rel values closer than this count as one "
                                      "level", "m", 1.0e-12, 1.0e-3)
    max_encoder_gap: float = param(0.1, "encoder samples bracketing a laser sample may be at most this far apart; "
                                   "a laser sample without such samples is not used (and counted)", "s", 1.0e-6,
                                   10.0)
    yaw_period: float = param(0.1, "interval of the laser's readings: each dwell window of length W must give at "
                              "least floor((W - 2 yaw_stamp_uncertainty) / yaw_period) samples, or the result is "
                              "partial; 0: unknown (only dwells without any sample count as missing)", "s", 0.0, 10.0)
    yaw_stamp_uncertainty: float = param(0.0, "how far a laser reading's stamp may lie from the instant it was taken "
                                         "(less an offset common to all): 0 on the axes' clock; a laser PC's "
                                         "jitter (import_laser states it in the merged bag); less than half of "
                                         "yaw_period", "s", 0.0, 1.0)
    yaw_noise: float = param(LaserParams.noise_std, "the laser's stated short-term noise of one reading (its data "
                             "sheet): a fit's mean absolute residual may be at most plausibility.max_residual_ratio "
                             "times it; 0: unknown (not checked)", "rad", 0.0, 1.0e-3)
    # Table 2's identified d_G lie within 1 % of the design, and the emulator warns of a truth more than 10 % from
    # it as mistyped (PIVOT_DISTANCE_WARN_FRACTION). The bound is wider, 25 %: a machine the emulator runs without a
    # truth file (1a's design d_G) under design 1b (18 % off) still gives its d_G, while a yaw read in another
    # unit (factors of 1e3 to 1e6) does not.
    max_deviation: float = param(0.25, "a d_G further than this fraction from design.pivot_distance is an error, not "
                                 "a result", "1", 1.0e-3, 10.0, name="plausibility.max_deviation")
    # Table 2's mean errors are 1.9 to 3.3 times the design files' 0.25 urad noise (the structural yaw the
    # encoders do not see adds to it); a yaw in the wrong unit or readings off their encoder samples give far more.
    max_residual_ratio: float = param(20.0, "a fit whose mean absolute residual exceeds this many times yaw_noise is "
                                      "an error, not a result", "1", 1.0, 1.0e6,
                                      name="plausibility.max_residual_ratio")
    output_dir: str = param("~/.ros/flexgantry_ros/results", "directory of the result files (never overwritten)")
    p1: float = param(0.0, "sweep: identified slope dphi/dx_rel that converts the yaw into the correction; 0: take "
                      "it from pivot_result_file or this node's own Section 5.1 fit", "rad/m", 0.0, 100.0)
    pivot_result_file: str = param("", "sweep: a Section 5.1 result file of this node to take p1 from (its status must "
                                   "be complete, or partial with allow_partial_pivot_result)")
    allow_partial_pivot_result: bool = param(False, "sweep: take p1 from a partial Section 5.1 result (the file or "
                                             "this node's own fit); the Section 5.2 result is then partial and says "
                                             "why")
    min_runs: int = param(2, "sweep: fewest runs per target and direction (ISO 230-2 asks for 5)", "", 2, 1000)
    correction_mode: str = param("bidirectional", "sweep: bidirectional (the paper's one table for both directions) "
                                 "or directional (a table per approach direction, beyond the paper)",
                                 choices=CORRECTION_MODES)
    export_formats: tuple[str, ...] = param(("",), "sweep: controller formats the correction table is also written "
                                            f"in ({', '.join(FORMATS)}); [''] (ROS cannot type an empty list): none")

    dwell_source: str = param("phases", "where the dwells come from: the trajectory generator's phase events, or "
                              "detected in the Y drives' encoder positions (data without phase events)",
                              choices=DWELL_SOURCES, name="dwells.source")
    dwell_profile: str = param("step", "dwells.source positions: the experiment the positions show (step: Section "
                               "5.1, sweep: Section 5.2)", choices=PROFILES, name="dwells.profile")
    dwell_min_time: float = param(1.0, "dwells.source positions: shortest standstill of both Y drives that is a "
                                  "dwell; more than settling_time", "s", 0.01, 1000.0, name="dwells.min_time")
    dwell_position_tolerance: float = param(1.0e-6, "dwells.source positions: largest spread (max - min) of one "
                                            "drive's encoder positions during a standstill", "m", 1.0e-10, 1.0e-3,
                                            name="dwells.position_tolerance")
    dwell_level_tolerance: float = param(1.0e-5, "dwells.source positions: dwells closer than this in x_rel (step) "
                                         "or x_lin (sweep) are one level or target; a sweep dwell's approach and "
                                         "departure are motions beyond it", "m", 1.0e-9, 0.1,
                                         name="dwells.level_tolerance")
    dwell_sweep_runs: int = param(0, "dwells.source positions, sweep: runs per pass (the next run begins the next "
                                  "pass); 0: one pass", "", 0, 1000, name="dwells.sweep_runs")
    dwell_expected: int = param(0, "dwells.source positions: dwells an experiment has, as detected (without the "
                                "standstills the data begin and end in; a sweep's target dwells): another number "
                                "found makes the result partial; 0: not known", "", 0, 20001,
                                name="dwells.expected")

    def __post_init__(self) -> None:
        if self.dwell_source == "positions" and self.dwell_min_time <= self.settling_time:
            raise ConfigurationError(f"parameter 'dwells.min_time' = {self.dwell_min_time!r} s is invalid: expected "
                                     f"more than settling_time = {self.settling_time!r} s, else a dwell that short "
                                     "gives no sample")
        if self.dwell_source == "positions" and self.dwell_level_tolerance <= self.dwell_position_tolerance:
            raise ConfigurationError(f"parameter 'dwells.level_tolerance' = {self.dwell_level_tolerance!r} m is "
                                     "invalid: expected more than dwells.position_tolerance = "
                                     f"{self.dwell_position_tolerance!r} m, else an overshoot within a standstill "
                                     "could turn a sweep dwell's approach")
        if self.yaw_period > 0.0 and not self.yaw_stamp_uncertainty < self.yaw_period / 2:
            raise ConfigurationError(f"parameter 'yaw_stamp_uncertainty' = {self.yaw_stamp_uncertainty!r} s is "
                                     f"invalid: expected less than half of yaw_period = {self.yaw_period!r} s, else "
                                     "two readings' stamps could trade places and a dwell's readings cannot be "
                                     "counted")
        if not self.output_dir.strip():
            raise ConfigurationError("parameter 'output_dir' is empty: expected the directory of the result files")
        unknown = [name for name in self.export_formats if name and name not in FORMATS]
        if unknown:
            raise ConfigurationError(f"parameter 'export_formats' = {list(self.export_formats)!r} is invalid: "
                                     f"{unknown!r} unknown; expected names of {', '.join(FORMATS)}, or ['']")

    @property
    def exports(self) -> tuple[str, ...]:
        """The export formats asked for (`export_formats` without the empty placeholder)."""
        return tuple(name for name in self.export_formats if name)


def calibration_params(sections: Mapping[str, Mapping[str, Any]]) -> CalibrationParams:
    """The calibration's parameters from params-file sections (`load_params_files`): its own section's, and, with
    dwells from the positions of a step profile and ``dwells.expected`` not set, the dwells the design file's
    protocol has as detected (`protocol_dwells`: 95 for the paper's step profile), so that data cut inside a dwell,
    or a result asked for early, are partial.

    Raises
    ------
    ConfigurationError
        A parameter is invalid, or the protocol cannot be planned.
    """
    values = node_parameters(sections, CALIBRATION_NODE)
    params = from_values(CalibrationParams, values, CALIBRATION_NODE)
    if params.dwell_source != "positions" or params.dwell_profile != "step" or "dwells.expected" in values:
        return params
    expected = protocol_dwells(sections)
    return dataclasses.replace(params, dwell_expected=expected) if expected else params
