"""Import a laser PC's export into a bag of the axes: ``python -m flexgantry_ros.cli.import_laser AXES_BAG CSV``.

Usage::

    python -m flexgantry_ros.cli.import_laser AXES_BAG LASER_CSV [--output BAG] [--config 1a | --params design.yaml]
        [--time-column C] [--yaw-column C] [--delimiter D] [--decimal {.,,}] [--header-rows N]
        [--time-format {s,ms,us,ns,iso}] [--yaw-unit UNIT] [--min-overlap F] [--stamp-uncertainty S]
        [--offset S | [--offset-range LOW HIGH] [--max-uncertainty S] [--model {auto,step,sweep}] [--knot-spacing M]]

On the real machine the laser interferometer is read by its own PC, whose clock differs from the axes'. The command
reads the laser's time-stamped export (`flexgantry_ros.core.io.laser_import.read_laser_csv`: the columns by number
or header name, the delimiter, decimal mark, header lines, time format and yaw unit as given), estimates the offset
between the two clocks from the data (`flexgantry_ros.core.calibration.clock_offset.estimate_clock_offset`:
``--model step``, the yaw follows x_rel = y1 − y2 of the encoders over the Section 5.1 step profile; ``--model
sweep``, it follows p1·x_rel plus a curve of x_lin = (y1 + y2)/2 per direction of motion over a Section 5.2 sweep
of both passes; ``auto``, the default, takes the sweep model when x_lin's range exceeds 10 times x_rel's), prints
it with its uncertainty and the model used, and writes a new bag (default: beside the axes' bag,
``<name>_laser``): the axes' bag's messages as they are, plus ``/laser_interferometer/yaw`` stamped on the axes'
clock, laser stamp + offset. ``--offset`` gives the offset instead of estimating it; it is refused when the records
do not overlap at it over ``--min-overlap`` of the shorter one with at least 20 readings on encoder data (the message
gives the overlap found and needed). Encoder readings recorded twice (the same stamp and position) or late are left
out, as the calibration leaves them out, and counted in the first line printed; two readings of an axis with one
stamp and different positions, or a non-finite one, are refused.
The laser PC's stamps jitter: how far they lie from the readings' instants is estimated from the export's
intervals (`flexgantry_ros.core.calibration.clock_offset.estimate_stamp_uncertainty`; ``--stamp-uncertainty``
states it instead), printed, and written into the new bag's ``metadata.yaml``, where the calibration takes it for
its ``yaw_stamp_uncertainty``: a dwell whose window lost a reading at an edge to the jitter stays whole.
Calibrate the new bag with ``python -m flexgantry_ros.cli.calibrate_bag``.

The yaw read and the x_rel it is paired with must imply a d_G a machine of the design can have (the design file's
``design.pivot_distance`` and ``plausibility.max_deviation``, of ``--config`` or ``--params`` as for calibrate_bag):
a step experiment's export read in the wrong unit (µrad read as rad gives 1e-6 times the design) is refused, and
the message names the ``--yaw-unit`` that fits.

The offset is refused when the data do not determine it (the records do not overlap, the yaw does not follow the
model, several offsets fit about equally well, or every offset searched about as well, as for a sweep of one pass,
the uncertainty is above ``--max-uncertainty``); the message says why and what would help.

Exit code: 0 the bag is written; 2 bad arguments, an export or bag that cannot be read (one ``error:`` line naming
the file and, for the export, the line), an offset refused, or a yaw that implies no plausible d_G.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from flexgantry_ros.core.calibration.clock_offset import (
    MODEL_FORMULAS,
    MODELS,
    ClockOffset,
    ClockOffsetOptions,
    OffsetUndetermined,
    check_offset,
    estimate_clock_offset,
    estimate_stamp_uncertainty,
)
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CalibrationParams
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.io.bags import BagError, new_bag_path
from flexgantry_ros.core.io.laser_import import (
    TIME_FORMATS,
    YAW_UNITS,
    LaserCsvFormat,
    axes_record,
    merge_laser_into_bag,
    read_laser_csv,
    yaw_unit_problem,
)
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.timeseries import NS_PER_S
from flexgantry_ros.processes import package_share

#: Exit codes (module docstring).
EXIT_OK, EXIT_REFUSED = 0, 2


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="import_laser", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="the bag of the axes (/y1/joint_states, /y2/joint_states, ...)")
    parser.add_argument("csv", type=Path, help="the laser's export")
    parser.add_argument("--output", type=Path, help="the new bag (must not exist; default <bag>_laser beside it)")
    design = parser.add_mutually_exclusive_group()
    design.add_argument("--config", choices=CONFIGURATIONS, default="1a",
                        help="paper configuration whose installed design params file gives the d_G the data must "
                             "imply (default 1a)")
    design.add_argument("--params", type=Path, help="your own design params file (the calibration node's)")
    default = LaserCsvFormat()
    parser.add_argument("--time-column", default=default.time_column,
                        help="column of the time: a 1-based number or a header name (default 1)")
    parser.add_argument("--yaw-column", default=default.yaw_column,
                        help="column of the yaw: a 1-based number or a header name (default 2)")
    parser.add_argument("--delimiter", default=default.delimiter, help="field separator (default ','; 'tab' for a tab)")
    parser.add_argument("--decimal", default=default.decimal, choices=(".", ","), help="decimal mark (default '.')")
    parser.add_argument("--header-rows", type=int, default=default.header_rows,
                        help="lines before the first reading, the last holding the column names (default 1)")
    parser.add_argument("--time-format", default=default.time_format, choices=sorted(TIME_FORMATS),
                        help="numbers of s, ms, us or ns, or ISO-8601 date-times, naive ones UTC (default s)")
    parser.add_argument("--yaw-unit", default=default.yaw_unit, choices=sorted(YAW_UNITS),
                        help="unit of the yaw column (default rad)")
    parser.add_argument("--offset", type=float, metavar="S",
                        help="the clock offset, s (laser stamp + offset = axes stamp): not estimated")
    options = ClockOffsetOptions()
    parser.add_argument("--offset-range", type=float, nargs=2, metavar=("LOW", "HIGH"),
                        help="search the offset in [LOW, HIGH] s only (default: every offset at which the records "
                             "overlap enough)")
    parser.add_argument("--min-overlap", type=float, default=options.min_overlap,
                        help="least fraction of the shorter record the two must share, at the offset given or at "
                             "every one searched (default %(default)s)")
    parser.add_argument("--max-uncertainty", type=float, metavar="S",
                        help="refuse an offset less certain than this, s (default: half the readings' interval)")
    parser.add_argument("--model", default=options.model, choices=MODELS,
                        help="step: φ = p1·x_rel + p0 (Section 5.1); sweep: φ = p1·x_rel + g_d(x_lin), a curve of "
                             "x_lin per direction of motion (Section 5.2); auto: sweep when x_lin's range exceeds "
                             "10 times x_rel's (default %(default)s)")
    parser.add_argument("--knot-spacing", type=float, default=options.knot_spacing, metavar="M",
                        help="the sweep model's curves: cubic B-spline knots every M m of x_lin (default "
                             "%(default)s)")
    parser.add_argument("--stamp-uncertainty", type=float, metavar="S",
                        help="how far the export's stamps may lie from the readings' instants, s, stated in the new "
                             "bag for the calibration (default: estimated from the export's intervals)")
    args = parser.parse_args(argv)
    if args.stamp_uncertainty is not None and not (math.isfinite(args.stamp_uncertainty)
                                                   and args.stamp_uncertainty >= 0.0):
        parser.error(f"--stamp-uncertainty = {args.stamp_uncertainty}: expected a number of s >= 0")
    if args.offset is not None and not math.isfinite(args.offset):
        parser.error(f"--offset = {args.offset}: expected a finite number of s")
    if args.offset is not None and args.offset_range is not None:
        parser.error("--offset gives the offset, --offset-range searches for it: give one of them")
    if args.delimiter == "tab":
        args.delimiter = "\t"
    if args.params is not None and not args.params.is_file():
        parser.error(f"--params: no such file {args.params}")
    return args


def design_params(args: argparse.Namespace) -> CalibrationParams:
    """The calibration's parameters of the design file (``--params``, else ``--config``'s installed one)."""
    if args.params is not None:
        path = args.params
    else:
        path = package_share() / "config" / f"{args.config}.yaml"
    try:
        sections = load_params_files([path])
    except (OSError, ValueError, yaml.YAMLError) as exc:  # unreadable, not UTF-8, not YAML
        raise ConfigurationError(f"cannot use the params file {path}: {exc}") from exc
    return from_values(CalibrationParams, node_parameters(sections, CALIBRATION_NODE), CALIBRATION_NODE)


def _error(exc: BaseException) -> str:
    """One line for stderr."""
    return "error: " + " ".join(str(exc).split())


def describe(estimate: ClockOffset) -> str:
    """What is printed for an estimated offset."""
    p1 = estimate.coefficients[0]
    lines = [
        f"clock offset: {estimate.offset:+.6f} s ± {estimate.uncertainty:.6f} s (1 sigma; laser stamp + offset = "
        f"axes stamp)",
        f"  statistical ± {estimate.statistical:.6f} s, interpolation between encoder samples ± "
        f"{estimate.interpolation:.6f} s",
        f"  from {estimate.readings} readings (interval {estimate.sample_period:.4f} s), the records sharing "
        f"{estimate.overlap:.1%} of the shorter one; offsets searched {estimate.searched[0]:+.3f} to "
        f"{estimate.searched[1]:+.3f} s",
        f"  model: {estimate.model} (φ = {MODEL_FORMULAS[estimate.model]})",
        f"  fit: p1 = {p1:.6g} rad/m, explains {estimate.explained:.6%} "
        f"of the yaw's variance, residual rms {estimate.residual_rms:.3g} rad",
    ]
    if estimate.runner_up is not None:
        lines.append(f"  next best offset {estimate.runner_up:+.4f} s: unexplained fraction of the yaw's variance "
                     f"{estimate.runner_up_ratio:.3g} times the estimate's")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (see module docstring)."""
    args = parse_args(argv)
    try:
        fmt = LaserCsvFormat(time_column=args.time_column, yaw_column=args.yaw_column, delimiter=args.delimiter,
                             decimal=args.decimal, header_rows=args.header_rows, time_format=args.time_format,
                             yaw_unit=args.yaw_unit)
        options = ClockOffsetOptions(
            min_overlap=args.min_overlap, max_uncertainty=args.max_uncertainty, model=args.model,
            knot_spacing=args.knot_spacing,
            offset_range=None if args.offset_range is None else (args.offset_range[0], args.offset_range[1]))
        design = design_params(args)
        laser = read_laser_csv(args.csv, fmt)
        axes = axes_record(args.bag)
        print(f"{args.csv}: {len(laser.stamps_ns)} readings; {args.bag}: {len(axes.stamps_ns[0])} and "
              f"{len(axes.stamps_ns[1])} encoder readings of y1 and y2"
              + (f" ({axes.left_out} recorded twice or late, left out as the calibration does)"
                 if axes.left_out else ""))
        if args.offset is not None:
            offset_ns = int(round(args.offset * NS_PER_S))
            overlap, readings = check_offset(laser.stamps_ns, laser.yaw, axes, offset_ns, options)
            print(f"clock offset: {args.offset:+.6f} s as given (laser stamp + offset = axes stamp); the records "
                  f"share {overlap:.1%} of the shorter one, {readings} readings on encoder data")
        else:
            estimate = estimate_clock_offset(laser.stamps_ns, laser.yaw, axes, options)
            offset_ns = estimate.offset_ns
            print(describe(estimate))
        problem = yaw_unit_problem(laser, axes, offset_ns, fmt.yaw_unit, design)
        if problem is not None:
            raise ConfigurationError(problem)
        if args.stamp_uncertainty is not None:
            uncertainty = args.stamp_uncertainty
            how = "as given"
        else:
            uncertainty = estimate_stamp_uncertainty(laser.stamps_ns)
            how = "the largest deviation of an interval between readings from a whole number of their median one"
        print(f"stamp uncertainty: ± {uncertainty:.6f} s ({how}); stated in the new bag for the calibration "
              "(yaw_stamp_uncertainty)")
        out = args.output if args.output is not None else new_bag_path(args.bag.parent, f"{args.bag.name}_laser")
        written = merge_laser_into_bag(args.bag, laser, offset_ns, out, stamp_uncertainty=uncertainty)
    except (ConfigurationError, OffsetUndetermined, BagError, FileExistsError, OSError) as exc:
        print(_error(exc), file=sys.stderr)
        return EXIT_REFUSED
    print(f"{written} readings written on /laser_interferometer/yaw with the axes' messages to {out}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
