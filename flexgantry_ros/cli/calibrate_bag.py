"""Calibrate from a recorded bag: ``python -m flexgantry_ros.cli.calibrate_bag BAG``.

Usage::

    python -m flexgantry_ros.cli.calibrate_bag BAG [--config 1a | --params design.yaml] [--configuration LABEL]
        [--p1 P1 | --pivot-result FILE] [--allow-partial-pivot-result] [--correction-mode bidirectional|directional]
        [--calibration pivot_distance] [--calibration angular_correction] [--dwells phases|positions]
        [--dwell-profile step|sweep] [--output-dir DIR] [--no-files]

Reads the bag (the recorder's, the main job's ``--record``, or one recorded with ``ros2 bag record`` on the real
machine with the same topics) and runs the calibrations of `flexgantry_ros.core.io.bag_calibration.CALIBRATIONS`
on it with the design params file's parameters, through the same code as the online calibration node: for a
recorded run the result equals the one the node published, to the last digit. When the bag holds that online
result (``/calibration/result``), the command compares the two. Each result goes to a new YAML file in
``--output-dir`` (default ``./flexgantry_output/results``), named as the node names its files.

``pivot_distance`` fits d_G to every step experiment (Section 5.1). ``angular_correction`` evaluates every Y sweep
(Section 5.2): the ISO 230-2 statistics of the yaw per pass, before and after the correction, and the correction
table of the first pass, written as CSV and YAML beside the result and compared with the table the node published
(``/calibration/correction_table``). The table needs p1: ``--p1`` or ``--pivot-result`` (the node's ``p1`` and
``pivot_result_file`` parameters), else the params file's, else the bag's own Section 5.1 experiment before the
sweep; a Section 5.1 result (the file's, or the bag's own) is taken only when complete, or partial with
``--allow-partial-pivot-result`` (the node's ``allow_partial_pivot_result``: the Section 5.2 result is then partial
and says why); a ``--pivot-result`` that cannot be read or is not complete is a bad argument. ``--correction-mode
directional`` (the node's ``correction_mode``) builds a table per approach direction, as
an online calibration with that mode did. A bag holding experiments of one kind gives the other calibration no
result.

Dwells: from the trajectory generator's phase events (``/trajectory_generator/phase``), or, for a bag without
them (recorded from another controller), detected in the Y encoder positions (the node's ``dwells.*`` parameters,
`flexgantry_ros.core.calibration.dwell_detection`). A bag without phase events is calibrated from the positions
automatically, and the output says so; ``--dwells`` chooses (``positions`` ignores the phase events a bag holds),
``--dwell-profile`` says which experiment the positions show (``step``, Section 5.1, or ``sweep``, 5.2; default:
the params file's ``dwells.profile``).

A bag merged by ``import_laser`` states how far its laser stamps may lie from the readings' instants (the laser
PC's jitter); the calibration takes that for its ``yaw_stamp_uncertainty`` unless the params file sets it, and the
output says so.

A bag that cannot be read gives one line on stderr, ``error: <file>: <what is wrong>``, never a traceback; where
part of a damaged MCAP bag can be recovered (a recorder killed, a file cut short) the command calibrates what can be
read, warns, and marks the results as partial with its exit code.

Exit code:

- 0: every calibration succeeded on a complete bag;
- 1: a calibration failed, or the bag cannot be read or holds none of the data needed (one ``error:`` line), or a
  result file cannot be written;
- 2: bad arguments (a ``--pivot-result`` that cannot be read or is not complete among them), or a params file that
  cannot be used;
- 3: every calibration gave a result, but a partial one (the warnings and the result say why): from what could be
  salvaged of a damaged bag, from a bag whose recorder stopped writing early (a full disk), or a result that
  marks itself partial (``status: partial``: dwells without their samples, an experiment stopped, or, with the
  dwells from the positions, data that end before the experiment does).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from flexgantry_ros.cli.experiment import comparison_table, sweep_table
from flexgantry_ros.core.calibration.angular import read_pivot_result
from flexgantry_ros.core.calibration.dwell_detection import DWELL_SOURCES
from flexgantry_ros.core.calibration.params import CALIBRATION_NODE, CORRECTION_MODES, CalibrationParams
from flexgantry_ros.core.calibration.run import ANGULAR_EXPERIMENT, PIVOT_EXPERIMENT, correction_table_stem
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.files import write_new_yaml
from flexgantry_ros.core.interfaces import PHASE_TOPIC
from flexgantry_ros.core.io.bag_calibration import (
    CALIBRATIONS,
    BagReport,
    BagResult,
    calibrate_bag,
    has_phase_events,
)
from flexgantry_ros.core.io.bags import BagError
from flexgantry_ros.core.io.laser_import import STAMP_UNCERTAINTY_KEY, stated_stamp_uncertainty
from flexgantry_ros.core.io.params_files import load_params_files, params_file_problem
from flexgantry_ros.core.machine.correction import Correction, DirectionalCorrection, write_correction_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.parameters import node_parameters
from flexgantry_ros.core.protocols.schedule import PROFILES
from flexgantry_ros.processes import package_share

#: The calibration's parameter defaults (where a bag's params file does not set a value).
_DEFAULTS = CalibrationParams()


def _default_config_dir() -> Path:
    return package_share() / "config"


def compare_with_online(result: BagResult) -> str:
    """Whether the offline result equals the online one recorded in the bag, value by value (as published)."""
    if result.online is None:
        return "the bag holds no online result of this calibration to compare with"
    differ = [f"{key}: online {result.online.get(key)!r}, offline {value!r}"
              for key, value in result.document.items() if result.online.get(key) != str(value)]
    if not differ:
        return f"equal to the online result recorded in the bag: all {len(result.document)} values identical"
    return "DIFFERENT from the online result recorded in the bag:\n  " + "\n  ".join(differ)


def _kind(table: Correction) -> str:
    return ("a direction-dependent correction" if isinstance(table, DirectionalCorrection) else "a table") + \
        f" of {table.count} positions"


def compare_table_with_online(result: BagResult) -> str:
    """Whether the offline correction equals the one published online, value by value (bit for bit), in the
    message's layout (a table, or a table per direction)."""
    if result.online_table is None:
        return "the bag holds no online correction table of this sweep to compare with"
    if result.table is None:
        return f"no offline correction table to compare with the online one, {_kind(result.online_table)}"
    offline, online = result.table.to_flat(), result.online_table.to_flat()
    if offline.dims != online.dims:
        hint = ("; the online calibration ran with a table per direction: --correction-mode directional"
                if isinstance(result.online_table, DirectionalCorrection)
                and not isinstance(result.table, DirectionalCorrection) else "")
        return (f"correction table DIFFERENT from the online one: {_kind(result.table)} offline, "
                f"{_kind(result.online_table)} online{hint}")
    columns = offline.dims[1].label.split(",")
    differ = [f"row {i // len(columns)} {columns[i % len(columns)]}: online {b!r} m, offline {a!r} m"
              for i, (a, b) in enumerate(zip(offline.data, online.data, strict=True)) if a != b]
    if not differ:
        return (f"correction table equal to the online one recorded in the bag: all {len(offline.data)} values "
                "identical")
    return "correction table DIFFERENT from the online one recorded in the bag:\n  " + "\n  ".join(differ)


def summary(result: BagResult) -> str:
    """What is printed for one result."""
    lines = [f"warning: {w}" for w in result.warnings]
    if result.error is not None:
        lines.append(f"{result.calibration}: calibration failed: {result.error}")
        if result.calibration == ANGULAR_EXPERIMENT and result.document.get("p1_source") == "none":
            lines.append("to give p1: --p1 P1 (rad/m) or --pivot-result FILE (a Section 5.1 result file), or record "
                         "the Section 5.1 experiment before the sweep")
    if result.calibration == PIVOT_EXPERIMENT and result.error is None:
        lines.append(comparison_table(result.document["configuration"], result.document, None))
    elif result.calibration == ANGULAR_EXPERIMENT and "pass_0" in result.document:
        lines.append(sweep_table(result.document["configuration"], result.document))
    elif result.error is None:
        lines += [f"{k}: {v}" for k, v in result.document.items()]
    lines.append(compare_with_online(result))
    if result.online is not None and result.document.get("dwell_source") == "positions":
        lines.append("(the online result used the phase events; dwells detected from the positions leave out the "
                     "standstills the data begin with and end in: doc/user_guide.md \"On the real machine\")")
    if result.calibration == ANGULAR_EXPERIMENT:
        lines.append(compare_table_with_online(result))
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="calibrate_bag", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="the bag directory")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--config", choices=CONFIGURATIONS, default="1a",
                        help="paper configuration whose installed design params file is used (default 1a)")
    source.add_argument("--params", type=Path, help="your own design params file (the calibration node's)")
    parser.add_argument("--configuration", metavar="LABEL",
                        help="configuration label of the result (default: the params file's 'configuration'; the "
                             "main job sets the --params file's stem)")
    p1 = parser.add_mutually_exclusive_group()
    p1.add_argument("--p1", type=float, help="angular_correction: the identified slope dphi/dx_rel that converts the "
                    "yaw into the correction, rad/m (the node's p1 parameter)")
    p1.add_argument("--pivot-result", type=Path, metavar="FILE", help="angular_correction: a Section 5.1 result "
                    "file to take p1 from (the node's pivot_result_file parameter)")
    parser.add_argument("--allow-partial-pivot-result", action="store_true",
                        help="angular_correction: take p1 from a partial Section 5.1 result (the --pivot-result file's "
                             "or the bag's own); the Section 5.2 result is then partial (the node's "
                             "allow_partial_pivot_result)")
    parser.add_argument("--correction-mode", choices=CORRECTION_MODES,
                        help="angular_correction: bidirectional (the paper's table) or directional (a table per "
                             "approach direction); default: the params file's (the node's correction_mode)")
    parser.add_argument("--calibration", action="append", choices=sorted(CALIBRATIONS),
                        help="calibration to run (repeatable; default: all)")
    parser.add_argument("--dwells", choices=DWELL_SOURCES, help="where the dwells come from: the phase events, or "
                        "detected in the encoder positions (default: the params file's dwells.source, positions for "
                        "a bag without phase events)")
    parser.add_argument("--dwell-profile", choices=PROFILES, help="--dwells positions: the experiment the positions "
                        "show (default: the params file's dwells.profile)")
    parser.add_argument("--output-dir", type=Path, default=Path("flexgantry_output") / "results",
                        help="where the result files go (default ./flexgantry_output/results)")
    parser.add_argument("--no-files", action="store_true", help="print the results only")
    args = parser.parse_args(argv)
    # The main job's and the nodes' check: a FIFO, a device, aliases or too deep a nesting are refused in one line.
    problem = None if args.params is None else params_file_problem(args.params)
    if problem is not None:
        parser.error(f"--params {args.params}: {problem}")
    if args.p1 is not None and not (math.isfinite(args.p1) and args.p1 > 0.0):
        parser.error(f"--p1 = {args.p1}: expected a slope > 0 rad/m")
    if args.pivot_result is not None:
        if not args.pivot_result.is_file():
            parser.error(f"--pivot-result: no such file {args.pivot_result}")
        try:
            read_pivot_result(args.pivot_result, args.allow_partial_pivot_result)
        except CalibrationError as exc:
            parser.error(f"--pivot-result: {exc}")
    return args


#: Exit codes (module docstring).
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_PARTIAL = 0, 1, 2, 3


def _error(exc: BaseException) -> str:
    """One line for stderr."""
    return "error: " + " ".join(str(exc).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (see module docstring)."""
    args = parse_args(argv)
    try:
        return _calibrate(args)
    except ConfigurationError as exc:
        print(_error(exc), file=sys.stderr)
        return EXIT_USAGE
    except (BagError, FileNotFoundError, OSError) as exc:
        print(_error(exc), file=sys.stderr)
        return EXIT_FAILED


def _calibrate(args: argparse.Namespace) -> int:
    design = args.params if args.params is not None else _default_config_dir() / f"{args.config}.yaml"
    notes: list[str] = []
    stated = stated_stamp_uncertainty(args.bag)
    try:
        sections = load_params_files([design])
        if args.configuration is not None:
            sections["/**"] = {**sections.get("/**", {}), "configuration": args.configuration}
        if args.p1 is not None:
            sections[CALIBRATION_NODE] = {**sections.get(CALIBRATION_NODE, {}), "p1": args.p1}
        elif args.pivot_result is not None:
            # The node takes a p1 > 0 before the file: the file given here replaces the params file's p1.
            sections[CALIBRATION_NODE] = {**sections.get(CALIBRATION_NODE, {}), "p1": 0.0,
                                          "pivot_result_file": str(args.pivot_result)}
        calibration = sections.setdefault(CALIBRATION_NODE, {})
        given = node_parameters(sections, CALIBRATION_NODE)
        if args.allow_partial_pivot_result:
            calibration["allow_partial_pivot_result"] = True
        if args.correction_mode is not None:
            calibration["correction_mode"] = args.correction_mode
        if stated is not None and STAMP_UNCERTAINTY_KEY not in given:
            calibration[STAMP_UNCERTAINTY_KEY] = stated
            notes.append(f"{STAMP_UNCERTAINTY_KEY} {stated:.6f} s, as the bag states it (import_laser: the laser "
                         "PC's stamps)")
        if args.dwells is not None:
            calibration["dwells.source"] = args.dwells
        elif has_phase_events(args.bag) is False and given.get("dwells.source", _DEFAULTS.dwell_source) == "phases":
            calibration["dwells.source"] = "positions"
            notes.append(f"the bag has no phase events ({PHASE_TOPIC}): the dwells are detected in the encoder "
                         "positions (dwells.source positions, profile "
                         f"{args.dwell_profile or given.get('dwells.profile', _DEFAULTS.dwell_profile)})")
        if args.dwell_profile is not None:
            calibration["dwells.profile"] = args.dwell_profile
        # In the registry's order, the pivot distance first: a bag without the inputs gets its error, as ever.
        names = args.calibration or list(CALIBRATIONS)
        makers = [lambda name=name: CALIBRATIONS[name](sections) for name in names]
        for make in makers:
            make()  # a parameter of the wrong type is reported before the bag is read
    except ConfigurationError:
        raise
    except (OSError, yaml.YAMLError, ValueError) as exc:  # unreadable, not YAML, not UTF-8
        raise ConfigurationError(f"cannot use the params file {design}: {exc}") from exc
    report = calibrate_bag(args.bag, makers)
    print(f"{args.bag}: {report.messages} messages read, parameters from {design}")
    for note in notes:
        print(f"note: {note}")
    for name in names:
        if not any(r.calibration == name for r in report.results):
            print(f"{name}: no result, the bag holds no experiment this calibration evaluates")
    for result in report.results:
        print(summary(result))
        if not args.no_files:
            path = write_new_yaml(args.output_dir, result.stem, result.document)
            print(f"result written to {path}")
            if result.table is not None:
                stem = correction_table_stem(str(result.document["configuration"]), result.table)
                csv_path, yaml_path = write_correction_files(args.output_dir, stem, result.table)
                print(f"correction table written to {csv_path} and {yaml_path}")
    return exit_code(report)


def exit_code(report: BagReport) -> int:
    """The exit code of a calibration report (module docstring)."""
    if not report.results or any(r.error is not None for r in report.results):
        return EXIT_FAILED
    if report.partial or any(r.document.get("status") == "partial" for r in report.results):
        return EXIT_PARTIAL
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
