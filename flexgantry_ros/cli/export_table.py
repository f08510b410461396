"""A correction table for a motion controller: ``ros2 run flexgantry_ros export_table TABLE --format FMT`` (or
``python -m flexgantry_ros.cli.export_table``).

Reads a table file the calibration wrote (``.csv`` or ``.yaml``, paper Section 5.2; a direction-dependent correction's
file gives each direction's tables, marked with their direction) and writes it, as new files
next to earlier ones (never over them), in one of the controllers' formats
(`flexgantry_ros.core.calibration.exports`: what each format is, which documentation it was checked against, and
what is assumed): ``twincat-nc`` (Tc2_MC2 ``MC_TableBasedPositionCompensation`` PLC declaration), ``twincat-nc-csv``,
``sinumerik-cec`` (``%_N_NC_CEC_INI``), ``isg`` (TwinCAT CNC ``kw.ssfk`` list). Prints the files written and by
how much the exported (equidistant, rounded) table differs from the measured one at the measured positions.

Before anything is written the table is checked as before it reaches any machine
(`flexgantry_ros.core.machine.table_check`): positions within the axis's travel, ``|y1 - y2|`` within the joints'
skew limit of the configuration when it is one of Table 1 (else 1 mm), and the labels written into the file (the
configuration, the source path) one line of what the format's syntax takes.

Exit codes: 0 written; 2 bad input (a file that is not a valid table, a table no machine may get, too many points,
an unknown axis name, a label the format cannot hold, a file that cannot be written), with one line ``error: ...`` on
stderr and no file written.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from flexgantry_ros.core.calibration.exports import (
    DEFAULT_RESOLUTION,
    FORMATS,
    UNIT_SCALE,
    ExportOptions,
    Provenance,
    directed_tables,
    export_table,
)
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.files import ResultFileError
from flexgantry_ros.core.machine.correction import read_correction_csv, read_correction_yaml


def _configuration(path: Path) -> str:
    """The configuration in a calibration's table file name ``correction_table_<configuration>[_directional]_<UTC
    time>``."""
    match = re.fullmatch(r"correction_table_(.+?)(?:_directional)?_\d{8}T\d{6}Z(?:_\d+)?", path.stem)
    return match.group(1) if match else ""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (module docstring)."""
    parser = argparse.ArgumentParser(prog="export_table", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("table", type=Path, help="a correction table file of the calibration (.csv or .yaml)")
    parser.add_argument("--format", required=True, choices=FORMATS)
    parser.add_argument("--out", type=Path, help="directory of the exported files (default: the table's)")
    parser.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION, metavar="M",
                        help="increment positions and values are rounded to, m (default 1e-7, 0.1 um)")
    parser.add_argument("--max-points", type=int, metavar="N", help="largest number of points (default: the "
                        "controller's documented one)")
    parser.add_argument("--unit", choices=sorted(UNIT_SCALE), default="mm", help="TwinCAT NC axis unit")
    parser.add_argument("--y1-axis", default="Y1", help="output axis name of the y1 drive")
    parser.add_argument("--y2-axis", default="Y2", help="output axis name of the y2 drive")
    parser.add_argument("--input-axis", default="AX1", help="SINUMERIK input axis (the Y position axis)")
    parser.add_argument("--y1-logical-axis", type=int, default=2, help="ISG logical axis number of the y1 drive")
    parser.add_argument("--y2-logical-axis", type=int, default=3, help="ISG logical axis number of the y2 drive")
    parser.add_argument("--configuration", help="configuration label for the files' comment, and whose joints' skew "
                        "limit bounds the table (default: from the table's file name)")
    a = parser.parse_args(argv)
    try:
        suffix = a.table.suffix.lower()
        if suffix not in (".csv", ".yaml", ".yml"):
            raise ConfigurationError(f"{a.table}: expected a .csv or .yaml table file of the calibration")
        table = read_correction_csv(a.table) if suffix == ".csv" else read_correction_yaml(a.table)
        options = ExportOptions(resolution=a.resolution, max_points=a.max_points, unit=a.unit,
                                axes=(a.y1_axis, a.y2_axis), input_axis=a.input_axis,
                                logical_axes=(a.y1_logical_axis, a.y2_logical_axis))
        configuration = _configuration(a.table) if a.configuration is None else a.configuration
        report = export_table(a.out if a.out is not None else a.table.parent, a.table.stem, a.format,
                              directed_tables(table), options, Provenance(configuration, str(a.table)))
    except (ConfigurationError, ResultFileError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    for path in report.paths:
        print(path)
    print(f"{report.count} points every {report.step * 1e3:.6g} mm from {report.start * 1e3:.6g} mm; largest "
          f"difference from the measured table at its positions {report.max_difference * 1e6:.3g} um")
    return 0


if __name__ == "__main__":
    sys.exit(main())
