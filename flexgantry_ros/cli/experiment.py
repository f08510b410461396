"""The main job: the paper's experiments on the emulated testbench, all nodes as separate processes.

Starts sim_clock, trajectory_generator, three drive_emulator (y1, y2, x3), laser_interferometer and calibration
the way ``ros2 run`` starts them, over DDS on this machine only, and shows the progress. Section 5.1: the step
profile; prints the identified parameters beside the paper's Table 2. Section 5.2 (with the p1 just identified,
or ``--p1``/``--pivot-result``): the Y sweep measured, the correction table computed and applied, the sweep
measured again (``config/sweep.yaml``), once with the paper's bidirectional table and once with a table per
approach direction (``--correction``: beyond the paper); prints the ISO 230-2 statistics before and after and writes
a figure in the manner of the paper's Fig. 9, the corrections side by side, beside the last result file
(``results/angular_correction_<configuration>_<UTC time>.png``). With ``--record`` a recorder node
writes every topic of each run to a new bag. Run ``flexgantry-experiment --help`` (or ``python -m
flexgantry_ros.cli.experiment --help``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from flexgantry_ros.bringup.experiment import (
    EXIT_PARTIAL,
    PartialResultError,
    RunOptions,
    RunResult,
    run,
    run_sweep,
    suite_of,
)
from flexgantry_ros.core.calibration.angular import read_pivot_result
from flexgantry_ros.core.calibration.iso230 import Iso230Result
from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.clock import SimClockParams
from flexgantry_ros.core.errors import CalibrationError, ConfigurationError
from flexgantry_ros.core.files import directory_problem
from flexgantry_ros.core.io.bags import new_bag_path
from flexgantry_ros.core.io.params_files import load_params_files, params_file_problem
from flexgantry_ros.core.paper import CONFIGURATIONS, TABLE2
from flexgantry_ros.core.parameters import node_parameters, specs
from flexgantry_ros.core.testbench import (
    DEFAULT_OUTPUT_DIR,
    FAST_PACING,
    PACED_PACING,
    SWEEP_FILE,
    ClockOptions,
    configuration_files,
)
from flexgantry_ros.core.validation import pivot_distance_warning
from flexgantry_ros.processes import (
    interrupted,
    package_share,
    raise_on_stop_signals,
)


def comparison_table(configuration: str, result: dict[str, Any], truth_d: float | None) -> str:
    """The identified parameters beside the paper's Table 2 (and the emulated machine's truth, if known)."""
    r = {k: float(v) for k, v in result.items() if k.endswith(("_m", "_rad", "_rad_per_m", "_fraction"))
         and _is_float(v)}
    paper = TABLE2.get(configuration)
    rows = [
        ("gradient p1 (rad/m)", paper.p1 if paper else None, r.get("p1_rad_per_m"), r.get("p1_stderr_rad_per_m"),
         1.0, "{:.5f}", 1 / truth_d if truth_d else None),
        ("phi_max (1e-3 rad)", paper.phi_max if paper else None, r.get("phi_max_rad"), None, 1e3, "{:.4f}", None),
        ("mean error (1e-6 rad)", paper.mean_error if paper else None, r.get("residual_mean_abs_rad"), None, 1e6,
         "{:.3f}", None),
        ("identified d_G (mm)", paper.pivot_distance if paper else None, r.get("pivot_distance_m"),
         r.get("pivot_distance_stderr_m"), 1e3, "{:.2f}", truth_d),
        ("(d_G - design)/design (%)", paper.deviation if paper else None, r.get("deviation_fraction"),
         _ratio(r.get("pivot_distance_stderr_m"), r.get("design_pivot_distance_m")), 1e2, "{:+.3f}", None),
    ]
    out = [f"Configuration {configuration}: identified parameters beside the paper's Table 2",
           f"{'quantity':28s}{'paper':>10s}{'this run':>12s}{'std err':>10s}{'truth':>10s}"]
    for name, p, v, se, scale, fmt, truth in rows:
        cells = [("" if x is None else fmt.format(x * scale)) for x in (p, v, se, truth)]
        if se is not None:
            cells[2] = fmt.replace("+", "").format(se * scale)
        out.append(f"{name:28s}{cells[0]:>10s}{cells[1]:>12s}{cells[2]:>10s}{cells[3]:>10s}")
    if "pivot_distance_ci_low_m" in r:
        out.append(f"{'confidence interval d_G (mm)':28s}{'':10s}  [{r['pivot_distance_ci_low_m'] * 1e3:.2f}, "
                   f"{r['pivot_distance_ci_high_m'] * 1e3:.2f}]")
    out.append(f"{result.get('n_samples', '?')} samples in {result.get('n_dwells', '?')} dwells "
               f"({result.get('samples_expected', '?')} expected): result {result.get('status', '?')}")
    return "\n".join(out)


#: The ISO 230-2 quantities of the Section 5.2 summary: label, key of the result's pass documents.
SWEEP_ROWS = (
    ("range of the mean yaw M", "range_M_rad"),
    ("reversal B (max |B_i|)", "axis_reversal_B_rad"),
    ("mean reversal B", "mean_reversal_B_rad"),
    ("repeatability R", "repeatability_R_rad"),
    ("systematic deviation E", "systematic_E_rad"),
    ("accuracy A", "accuracy_A_rad"),
)


def sweep_table(configuration: str, document: dict[str, Any]) -> str:
    """The Section 5.2 result: the ISO 230-2 statistics of the yaw before and after the correction."""
    before, after = document.get("pass_0", {}), document.get("pass_1", {})
    mode = document.get("table_direction_mode", "bidirectional")
    out = [f"Configuration {configuration}: yaw over the Y travel (ISO 230-2), before and after the {mode} correction",
           f"{'quantity (1e-6 rad)':30s}{'before':>10s}{'after':>10s}{'after/before':>14s}"]
    for label, key in SWEEP_ROWS:
        b, a = before.get(key), after.get(key)
        cells = [("" if v is None else f"{v * 1e6:.3f}") for v in (b, a)]
        ratio = f"{a / b:.3f}" if a is not None and b else ""
        out.append(f"{label:30s}{cells[0]:>10s}{cells[1]:>10s}{ratio:>14s}")
    out.append(f"{len(before.get('positions_m', []))} targets, p1 = {document.get('p1_rad_per_m', float('nan')):.5f} "
               f"rad/m ({document.get('p1_source', '?')}), correction up to "
               f"{document.get('table_max_correction_m', float('nan')) * 1e6:.2f} um per drive")
    out.append(f"{document.get('samples_used', '?')} of {document.get('samples_expected', '?')} expected samples: "
               f"result {document.get('status', '?')}")
    return "\n".join(out)


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else a / b


def _is_float(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def truth_pivot_distance(truth: Path | None) -> float | None:
    """The emulated machine's effective d_G from a truth params file, if it has one."""
    if truth is None:
        return None
    value = node_parameters(load_params_files([truth]), "/laser_interferometer").get("truth.pivot_distance")
    return None if value is None else float(value)


#: ROS_DOMAIN_ID values Fast DDS can open ports for with its default port mapping (7400 + 250 * id + offsets must
#: stay below 65536); ROS 2's "Domain ID" concept page calls 0..101 safe everywhere and up to 232 possible on Linux.
DOMAIN_ID_RANGE = (0, 232)


def _numeric_problem(a: argparse.Namespace) -> str | None:
    """What is wrong with the numeric options (one line), or None: each is checked here, not by a node later."""
    # The clock options go to the sim_clock, whose parameter schema has their ranges.
    clock = {spec.name: spec for spec in specs(SimClockParams)}
    if a.seed < 0:
        return f"--seed = {a.seed}: expected an integer >= 0"
    for name in ("rate", "clock_step", "lag"):
        value, spec = getattr(a, name), clock[name]
        assert spec.low is not None and spec.high is not None
        if not (math.isfinite(value) and spec.low <= value <= spec.high):
            unit = "" if spec.unit in ("", "1") else f" {spec.unit}"
            option = "--" + name.replace("_", "-")
            return f"{option} = {value}: expected a value in [{spec.low:g}, {spec.high:g}]{unit} ({spec.description})"
    if a.lag < a.clock_step:
        return (f"--lag = {a.lag} s must be >= --clock-step = {a.clock_step} s (the clock must be allowed one step "
                "ahead)")
    if not (math.isfinite(a.timeout) and a.timeout > 0):
        return f"--timeout = {a.timeout}: expected a finite number of wall seconds > 0"
    if not (math.isfinite(a.stall_timeout) and a.stall_timeout > 0):
        return f"--stall-timeout = {a.stall_timeout}: expected a finite number of wall seconds > 0"
    low, high = DOMAIN_ID_RANGE
    if a.domain_id is not None and not low <= a.domain_id <= high:
        return (f"--domain-id = {a.domain_id}: expected a ROS_DOMAIN_ID in {low}..{high} (0..101 is safe on every "
                "platform; up to 232 on Linux)")
    env = os.environ.get("ROS_DOMAIN_ID")
    if a.domain_id is None and env is not None and not (env.strip().isdigit() and low <= int(env) <= high):
        return f"ROS_DOMAIN_ID = {env!r} in the environment: expected an integer in {low}..{high}, or use --domain-id"
    return None


def _truth_warning(design: Path, emulated: Sequence[Path]) -> str | None:
    """A warning when the emulated machine's pivot distance lies far from the design the calibration is given."""
    truth = node_parameters(load_params_files(emulated), "/laser_interferometer").get("truth.pivot_distance")
    design_d = node_parameters(load_params_files([design]), "/calibration").get("design.pivot_distance")
    if not (_is_float(truth) and _is_float(design_d)) or not float(design_d) > 0:
        return None
    return pivot_distance_warning(float(truth), float(design_d))


#: ``--correction``: the Section 5.2 runs, by the calibration's correction_mode, in order.
CORRECTIONS = {"bidirectional": ("bidirectional",), "directional": ("directional",),
               "both": ("bidirectional", "directional")}


def parse_args(argv: Sequence[str] | None) -> tuple[RunOptions, list[str], Path, float | None, Path | None,
                                                     tuple[str, ...]]:
    """The run's options, the sections to run, the sweep file, p1 or a result file to take it from, and the
    Section 5.2 runs' correction modes."""
    parser = argparse.ArgumentParser(prog="flexgantry-experiment", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="1a", choices=CONFIGURATIONS,
                        help="paper configuration whose installed params files are used (default 1a)")
    parser.add_argument("--params", type=Path, help="your own design params file (replaces the configuration's)")
    parser.add_argument("--truth", type=Path, help="your own emulated-machine truth params file")
    parser.add_argument("--machine", type=Path, action="append", default=[], metavar="FILE",
                        help="a further params file of the emulated machine, read by the drives and the laser after "
                             "the truth file (repeatable), e.g. the installed config/monolithic.yaml")
    parser.add_argument("--seed", type=int, default=0, help="run seed; the same seed gives the same result")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="real-time factor of the sim clock; 0 (default) runs as fast as the machine allows")
    parser.add_argument("--clock-step", type=float,
                        help=f"sim clock step in s (default {FAST_PACING[0]} with --rate 0, else {PACED_PACING[0]})")
    parser.add_argument("--lag", type=float,
                        help=f"how far (s) the sim clock may run ahead of the slowest node (default {FAST_PACING[1]} "
                             f"with --rate 0, else {PACED_PACING[1]})")
    parser.add_argument("--output-dir", type=Path, default=DEFAULT_OUTPUT_DIR,
                        help="where result files and logs go (default ./flexgantry_output)")
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    parser.add_argument("--stall-timeout", type=float, default=60.0,
                        help="end the run with an error when no node has made progress for this many wall seconds "
                             "(a frozen node makes the run wait until then; default 60)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or a random one)")
    parser.add_argument("--no-progress", action="store_true", help="do not show the progress display")
    parser.add_argument("--record", nargs="?", const="", type=str, metavar="BAG",
                        help="record every topic to a new bag directory BAG (default: "
                             "<output-dir>/bags/<configuration>_seed<seed>_<UTC time>); never overwrites one")
    parser.add_argument("--record-storage", choices=("mcap", "sqlite3"), default="mcap",
                        help="storage of the recording (default mcap, as Jazzy's ros2 bag)")
    parser.add_argument("--section", choices=("5.1", "5.2", "both"), default="both",
                        help="the pivot-distance experiment (5.1), the angular correction (5.2, needs p1: from a "
                             "5.1 run, --p1 or --pivot-result), or 5.1 then 5.2 with its p1 (default)")
    parser.add_argument("--sweep", type=Path, help="Section 5.2: your own sweep params file (default the installed "
                                                   "config/sweep.yaml)")
    parser.add_argument("--correction", choices=tuple(CORRECTIONS), default="both",
                        help="Section 5.2: correct with the paper's bidirectional table, with a table per approach "
                             "direction (beyond the paper), or both, one run after the other, drawn side by side "
                             "(default)")
    p1 = parser.add_mutually_exclusive_group()
    p1.add_argument("--p1", type=float, help="Section 5.2 alone: the identified slope dphi/dx_rel, rad/m")
    p1.add_argument("--pivot-result", type=Path, help="Section 5.2 alone: a Section 5.1 result file to take p1 from "
                                                      "(complete, or partial with --allow-partial-pivot-result)")
    parser.add_argument("--allow-partial-pivot-result", action="store_true",
                        help="Section 5.2: take p1 from a partial Section 5.1 result (the --pivot-result file's); "
                             "the Section 5.2 result is then partial and says why")
    a = parser.parse_args(argv)
    if a.section == "5.2" and a.p1 is None and a.pivot_result is None:
        parser.error("--section 5.2 needs p1: give --p1 or --pivot-result (or run both sections)")
    p1_high = next(spec.high for spec in specs(CalibrationParams) if spec.name == "p1")
    if a.p1 is not None and not (math.isfinite(a.p1) and 0 < a.p1 <= p1_high):
        parser.error(f"--p1 = {a.p1}: expected a finite slope in (0, {p1_high:g}] rad/m (the calibration's p1)")
    pacing = ClockOptions.paced(a.rate, a.clock_step, a.lag)
    a.clock_step, a.lag = pacing.clock_step, pacing.lag
    problem = _numeric_problem(a)
    if problem is not None:
        parser.error(problem)
    for option, path in (("--params", a.params), ("--truth", a.truth), ("--sweep", a.sweep),
                         ("--pivot-result", a.pivot_result), *(("--machine", m) for m in a.machine)):
        if option == "--pivot-result" and path is not None and not path.is_file():
            parser.error(f"{option}: no such file {path}")
        # A FIFO or a link to a device is refused here, never waited for or read (params_file_problem).
        problem = None if path is None or option == "--pivot-result" else params_file_problem(path)
        if problem is not None:
            parser.error(f"{option} {path}: {problem}")
    p1_value = a.p1
    if a.pivot_result is not None:
        try:
            p1_value = read_pivot_result(a.pivot_result, a.allow_partial_pivot_result).p1
        except CalibrationError as exc:
            parser.error(f"--pivot-result: {exc}")
    problem = directory_problem(a.output_dir)
    if problem is not None:
        parser.error(f"--output-dir: {problem}")
    config_dir = package_share() / "config"
    design, installed_truth = configuration_files(config_dir, a.config)
    design = a.params or design
    truth = a.truth or (None if a.params else installed_truth)
    warning = _truth_warning(design, [*([truth] if truth else []), *a.machine])
    if warning is not None:
        print(f"{parser.prog}: warning: {warning}", file=sys.stderr)
    label = a.config if a.params is None else a.params.stem
    record = None
    if a.record is not None:
        if a.record and Path(a.record).exists():
            parser.error(f"--record: {a.record} exists already; a recording never overwrites one")
        record = Path(a.record) if a.record else new_bag_path(
            a.output_dir / "bags", f"{label}_seed{a.seed}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    opts = RunOptions(design=design, truth=truth, configuration=label, seed=a.seed, rate=a.rate,
                      clock_step=a.clock_step, lag=a.lag, output_dir=a.output_dir, timeout=a.timeout,
                      stall_timeout=a.stall_timeout, domain_id=a.domain_id,
                      progress=not a.no_progress, record=record, record_storage=a.record_storage,
                      machine_files=tuple(a.machine),
                      # The calibration reads the file itself, so that its result says what the file lacks.
                      pivot_result=a.pivot_result.resolve() if a.section == "5.2" and a.pivot_result else None,
                      allow_partial_pivot_result=a.allow_partial_pivot_result)
    sections = ["5.1", "5.2"] if a.section == "both" else [a.section]
    sweep_file = a.sweep or config_dir / SWEEP_FILE
    # Each section's suite is built now, and with it the trajectory generator's plan, which checks the design's
    # profile (a NaN dwell, an x_lin beyond the travel): a bad value is a bad argument, not a run that fails.
    for section in sections:
        sweep = dataclasses.replace(opts, sweep_file=sweep_file, p1=p1_value or 0.0) if section == "5.2" else opts
        try:
            suite_of(sweep)
        except ConfigurationError as exc:
            files = " + ".join(str(f) for f in (design, *((sweep_file,) if section == "5.2" else ())))
            parser.error(f"{files}: {' '.join(str(exc).split())}")
    return opts, sections, sweep_file, p1_value, a.pivot_result, CORRECTIONS[a.correction]


def _report_run(outcome: RunResult, opts: RunOptions) -> None:
    ratio = outcome.sim_time / outcome.wall_time if outcome.wall_time > 0 else float("nan")
    print(f"{outcome.sim_time:.1f} s of machine time in {outcome.wall_time:.1f} s of wall time "
          f"({ratio:.1f}x real time; the clock's first step {outcome.start_wait:.1f} s after its start); result and "
          f"logs in {opts.output_dir}")
    if outcome.bag is not None:
        print(f"recorded to {outcome.bag}")


#: Panel titles of the figure, by correction mode.
CORRECTION_LABELS = {"bidirectional": "after the bidirectional table (paper)",
                     "directional": "after the direction-dependent tables"}


def sweep_figure(opts: RunOptions, runs: Mapping[str, tuple[RunResult, dict[str, Any]]]) -> Path:
    """The Fig. 9-like figure of the Section 5.2 runs (by correction mode, in order): the first run's uncorrected
    pass, then each run's corrected pass; beside the last run's result file, named like it (a figure of an earlier
    run is never replaced)."""
    # matplotlib only when a figure is drawn: the command line starts without it.
    from flexgantry_ros.cli.figure import plot_correction

    documents = [document for _, document in runs.values()]
    panels = [("before correction", Iso230Result.from_dict(documents[0]["pass_0"]))] if "pass_0" in documents[0] else []
    panels += [(CORRECTION_LABELS[mode], Iso230Result.from_dict(document["pass_1"]))
               for mode, (_, document) in runs.items() if "pass_1" in document]
    last, _ = list(runs.values())[-1]
    figure = Path(last.result["result_file"]).with_suffix(".png")
    plot_correction(figure, f"Configuration {opts.configuration}: yaw of the X slide over the Y travel "
                            f"(emulated, seed {opts.seed})", panels)
    return figure


def main(argv: Sequence[str] | None = None) -> int:
    raise_on_stop_signals()
    try:
        opts, sections, sweep_file, p1, _, corrections = parse_args(argv)
        if "5.1" in sections:
            print(f"Section 5.1 experiment, configuration {opts.configuration}, seed {opts.seed}: "
                  f"{opts.design}" + (f" + {opts.truth}" if opts.truth else ""))
            outcome = run(opts)
            print(comparison_table(opts.configuration, outcome.result, truth_pivot_distance(opts.truth)))
            _report_run(outcome, opts)
            p1 = float(outcome.result["p1_rad_per_m"])
        if "5.2" in sections:
            assert p1 is not None  # parse_args requires --p1 or --pivot-result, else 5.1 gave it
            runs: dict[str, tuple[RunResult, dict[str, Any]]] = {}
            for mode in corrections:
                print(f"\nSection 5.2 experiment, configuration {opts.configuration}, seed {opts.seed}, "
                      f"p1 = {p1:.6g} rad/m, {mode} correction: {sweep_file}")
                runs[mode] = outcome, document = run_sweep(opts, p1, sweep_file, mode)
                print(sweep_table(opts.configuration, document))
                _report_run(outcome, opts)
            print(f"figure {sweep_figure(opts, runs)}; the correction tables in the same folder")
    except PartialResultError as exc:
        if "pivot_distance_m" in exc.outcome.result:
            print(comparison_table(opts.configuration, exc.outcome.result, truth_pivot_distance(opts.truth)))
        print(f"PARTIAL: {exc}", file=sys.stderr)
        return EXIT_PARTIAL
    except (RuntimeError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        # The output directory failing after parse_args checked it (a file system made read-only, a full disk).
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        return interrupted(exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
