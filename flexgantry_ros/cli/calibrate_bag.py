"""Calibrate from a recorded bag: ``python -m flexgantry_ros.cli.calibrate_bag BAG``.

Usage::

    python -m flexgantry_ros.cli.calibrate_bag BAG [--config 1a | --params design.yaml] [--configuration LABEL]
        [--calibration pivot_distance] [--output-dir DIR] [--no-files]

Reads the bag (the recorder's, the main job's ``--record``, or one recorded with ``ros2 bag record`` on the real
machine with the same topics) and runs the calibrations of `flexgantry_ros.core.bag_calibration.CALIBRATIONS`
on it with the design params file's parameters, through the same code as the online calibration node: for a
recorded run the result equals the one the node published, to the last digit. When the bag holds that online
result (``/calibration/result``), the command compares the two. Each result goes to a new YAML file in
``--output-dir`` (default ``./flexgantry_output/results``), named as the node names its files.

A bag that cannot be read gives an error that says why, never a traceback; where part of a damaged MCAP bag can
be recovered (a recorder killed, a file cut short) the command calibrates what can be read and warns.

Exit code: 0 when every calibration succeeded, 1 when one failed or the bag cannot be used, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from flexgantry_ros.core.bag_calibration import CALIBRATIONS, BagResult, calibrate_bag
from flexgantry_ros.core.bags import BagError
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.experiment import load_params_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.results import write_new_yaml


def _default_config_dir() -> Path:
    from flexgantry_ros.bringup.processes import package_share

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


def summary(result: BagResult) -> str:
    """What is printed for one result."""
    from flexgantry_ros.bringup.experiment import comparison_table

    lines = [f"warning: {w}" for w in result.warnings]
    if result.error is not None:
        lines.append(f"{result.calibration}: calibration failed: {result.error}")
    elif result.calibration == "pivot_distance":
        lines.append(comparison_table(result.document["configuration"], result.document, None))
    else:
        lines += [f"{k}: {v}" for k, v in result.document.items()]
    lines.append(compare_with_online(result))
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
    parser.add_argument("--calibration", action="append", choices=sorted(CALIBRATIONS),
                        help="calibration to run (repeatable; default: all)")
    parser.add_argument("--output-dir", type=Path, default=Path("flexgantry_output") / "results",
                        help="where the result files go (default ./flexgantry_output/results)")
    parser.add_argument("--no-files", action="store_true", help="print the results only")
    args = parser.parse_args(argv)
    if args.params is not None and not args.params.is_file():
        parser.error(f"--params: no such file {args.params}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (see module docstring)."""
    args = parse_args(argv)
    try:
        design = args.params if args.params is not None else _default_config_dir() / f"{args.config}.yaml"
        sections = load_params_files([design])
        if args.configuration is not None:
            sections["/**"] = {**sections.get("/**", {}), "configuration": args.configuration}
        names = args.calibration or sorted(CALIBRATIONS)
        makers = [lambda name=name: CALIBRATIONS[name](sections) for name in names]
        for make in makers:
            make()  # a parameter of the wrong type is reported before the bag is read
        report = calibrate_bag(args.bag, makers)
    except (BagError, ConfigurationError, FileNotFoundError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.bag}: {report.messages} messages read, parameters from {design}")
    for result in report.results:
        print(summary(result))
        if not args.no_files:
            path = write_new_yaml(args.output_dir, result.stem, result.document)
            print(f"result written to {path}")
    return 0 if report.results and all(r.error is None for r in report.results) else 1


if __name__ == "__main__":
    sys.exit(main())
