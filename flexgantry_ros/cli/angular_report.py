"""Section 5.2 for every configuration: ``python -m flexgantry_ros.cli.angular_report``.

Runs, for each configuration of Table 1, the ROS-free simulation of Section 5.1 (for p1) and then of Section 5.2
(`flexgantry_ros.core.simulation.sweep_experiment`, which gives the node suite's numbers to the last digit, tested) and
prints a Markdown table of the ISO 230-2 statistics of the yaw before and after the correction, and how well the
calibration recovered the emulated machine's true yaw curve. ``--figures DIR`` also writes each configuration's
figure (`flexgantry_ros.cli.figure`). ``--directional`` (beyond the paper, issue 12) also runs each configuration
with the direction-dependent correction (a table per approach direction, `simulate_sweep_experiment`'s
``directional=True``) and prints the comparison instead: M, B, A and R before the correction, after the paper's
bidirectional table and after the direction-dependent tables; its figures get a third panel.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flexgantry_ros.core.machine.correction import DirectionalCorrection
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.simulation.pivot_experiment import simulate_pivot_experiment
from flexgantry_ros.core.simulation.sweep_experiment import SweepSimulationResult, simulate_sweep_experiment
from flexgantry_ros.processes import package_share

URAD = 1e6


def _sweep(config_dir: Path, name: str, seed: int) -> functools.partial[SweepSimulationResult]:
    """Section 5.2 of configuration ``name``, ready to run, with the p1 of its Section 5.1 simulation."""
    design, truth = config_dir / f"{name}.yaml", config_dir / f"{name}_truth.yaml"
    p1 = simulate_pivot_experiment(design, truth, seed).fit.p1
    return functools.partial(simulate_sweep_experiment, design, config_dir / "sweep.yaml", truth, p1, seed)


def run_all(config_dir: Path, configurations: Sequence[str], seed: int) -> dict[str, SweepSimulationResult]:
    """Section 5.1 then 5.2 of each configuration with one run seed."""
    return {name: _sweep(config_dir, name, seed)() for name in configurations}


def run_directional(config_dir: Path, configurations: Sequence[str],
                    seed: int) -> dict[str, tuple[SweepSimulationResult, SweepSimulationResult]]:
    """Each configuration with the bidirectional table and with the direction-dependent tables (one p1 for both)."""
    results = {}
    for name in configurations:
        sweep = _sweep(config_dir, name, seed)
        results[name] = (sweep(), sweep(directional=True))
    return results


def directional_table(results: dict[str, tuple[SweepSimulationResult, SweepSimulationResult]]) -> str:
    """The Markdown comparison: before / bidirectional table / direction-dependent tables, for M, B, A and R."""
    lines = ["| config | p1 (rad/m) | M (µrad) | B (µrad) | A (µrad) | R (µrad) | tables differ by (µm) |",
             "|---|---|---|---|---|---|---|"]
    for name, (bidirectional, directional) in results.items():
        before, after = (p.statistics for p in bidirectional.passes)
        both = directional.passes[1].statistics
        cells = [" / ".join(f"{getattr(s, key) * URAD:.2f}" for s in (before, after, both))
                 for key in ("range_mean", "axis_reversal", "accuracy", "axis_repeatability")]
        correction = directional.table
        step = correction.reversal_step()[0] if isinstance(correction, DirectionalCorrection) else float("nan")
        lines.append(f"| {name} | {bidirectional.p1:.5f} | " + " | ".join(cells) + f" | {step * 1e6:.2f} |")
    lines.append("")
    lines.append("Each cell: before correction / after the bidirectional table (the paper's) / after the "
                 "direction-dependent tables. Last column: the largest difference of a drive's correction between "
                 "the two tables, blended at rest in each reversal's overrun.")
    return "\n".join(lines)


def table(results: dict[str, SweepSimulationResult]) -> str:
    """The Markdown table of doc/results.md."""
    lines = ["| config | M before → after (µrad) | after/before | B before → after (µrad) | A before → after (µrad) "
             "| R after (µrad) | curve recovered within (µrad) |",
             "|---|---|---|---|---|---|---|"]
    for name, result in results.items():
        before, after = (p.statistics for p in result.passes)
        measured = before.mean - before.mean.mean()
        truth = result.true_curve - result.true_curve.mean()
        lines.append(
            f"| {name} | {before.range_mean * URAD:.2f} → {after.range_mean * URAD:.2f} "
            f"| {after.range_mean / before.range_mean:.3f} "
            f"| {before.axis_reversal * URAD:.2f} → {after.axis_reversal * URAD:.2f} "
            f"| {before.accuracy * URAD:.2f} → {after.accuracy * URAD:.2f} | {after.axis_repeatability * URAD:.2f} "
            f"| {np.max(np.abs(measured - truth)) * URAD:.3f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="angular_report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", nargs="+", choices=CONFIGURATIONS, default=list(CONFIGURATIONS))
    parser.add_argument("--config-dir", type=Path, help="directory of the params files (default: the installed)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figures", type=Path, metavar="DIR", help="also write each configuration's figure here")
    parser.add_argument("--directional", action="store_true",
                        help="compare with the direction-dependent correction (a table per approach direction)")
    a = parser.parse_args(argv)
    if a.config_dir is None:
        a.config_dir = package_share() / "config"
    if a.directional:
        return _report_directional(a.config_dir, a.config, a.seed, a.figures)
    results = run_all(a.config_dir, a.config, a.seed)
    print(table(results))
    if a.figures is not None:
        from flexgantry_ros.cli.figure import plot_correction

        a.figures.mkdir(parents=True, exist_ok=True)
        for name, result in results.items():
            plot_correction(a.figures / f"angular_correction_{name}.png",
                            f"Configuration {name}: yaw over the Y travel (emulated, seed {a.seed})",
                            [("before correction", result.passes[0].statistics),
                             ("after correction", result.passes[1].statistics)])
    return 0


def _report_directional(config_dir: Path, configurations: Sequence[str], seed: int, figures: Path | None) -> int:
    compared = run_directional(config_dir, configurations, seed)
    print(directional_table(compared))
    if figures is not None:
        from flexgantry_ros.cli.figure import plot_correction

        figures.mkdir(parents=True, exist_ok=True)
        for name, (bidirectional, directional) in compared.items():
            plot_correction(figures / f"angular_correction_directional_{name}.png",
                            f"Configuration {name}: yaw over the Y travel (emulated, seed {seed})",
                            [("before correction", bidirectional.passes[0].statistics),
                             ("bidirectional table (paper)", bidirectional.passes[1].statistics),
                             ("direction-dependent tables", directional.passes[1].statistics)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
