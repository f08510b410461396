"""Seed sweep: how reliably the emulated Section 5.1 experiment reproduces the paper's Table 2.

Runs the ROS-free emulation (`flexgantry_ros.core.simulation.pivot_experiment.simulate_pivot_experiment`, which
identifies the same d̄_G as the node suite) for many run seeds per configuration and prints, per configuration and Table
2 quantity, the fraction of seeds within the tolerance of
`flexgantry_ros.core.simulation.pivot_experiment.table2_checks`, then d̄_G minus the emulated machine's truth in
standard errors of each fit (mean ≈ 0 and std ≈ 1 when the fit's standard error is honest) and how often the fit's
confidence interval covers the truth. No ROS is needed::

    python -m flexgantry_ros.cli.seed_sweep --seeds 200 [--config 1a 1b] [--workers 2]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.simulation.pivot_experiment import Table2Check, simulate_pivot_experiment, table2_checks
from flexgantry_ros.processes import package_share

#: How each Table 2 quantity is printed: label, scale from SI, number format.
_COLUMNS = {
    "p1": ("p1 (rad/m)", 1.0, "{:.5f}"),
    "phi_max": ("phi_max (1e-3 rad)", 1e3, "{:.5f}"),
    "mean_error": ("mean error (1e-6 rad)", 1e6, "{:.4f}"),
    "pivot_distance": ("d_G (mm)", 1e3, "{:.4f}"),
    "deviation": ("deviation (%)", 1e2, "{:+.5f}"),
}


@dataclass(frozen=True)
class SeedOutcome:
    """One run of the sweep.

    Attributes
    ----------
    seed : int
    checks : tuple of Table2Check
        The run beside Table 2.
    z : float
        ``(d̄_G - truth) / SE(d̄_G)``.
    covered : bool
        Whether the fit's confidence interval of d_G holds the truth.
    confidence : float
        Level of that interval.
    truth : float
        The emulated machine's d_G, m.
    wall_time : float
        Wall time of the run, s.
    """

    seed: int
    checks: tuple[Table2Check, ...]
    z: float
    covered: bool
    confidence: float
    truth: float
    wall_time: float


def run_seed(task: tuple[str, Path, int]) -> SeedOutcome:
    """Emulate configuration ``task[0]`` from the files in ``task[1]`` with run seed ``task[2]``."""
    configuration, config_dir, seed = task
    result = simulate_pivot_experiment(
        config_dir / f"{configuration}.yaml", config_dir / f"{configuration}_truth.yaml", seed
    )
    fit, truth = result.fit, result.truth_pivot_distance
    low, high = fit.pivot_distance_ci
    return SeedOutcome(
        seed=seed,
        checks=table2_checks(fit, configuration),
        z=(fit.pivot_distance - truth) / fit.pivot_distance_stderr,
        covered=low <= truth <= high,
        confidence=fit.confidence,
        truth=truth,
        wall_time=result.wall_time,
    )


def sweep(
    configurations: Sequence[str], seeds: Sequence[int], config_dir: Path, workers: int
) -> dict[str, list[SeedOutcome]]:
    """Run every configuration for every seed on ``workers`` processes; outcomes by configuration, in seed order."""
    tasks = [(c, config_dir, s) for c in configurations for s in seeds]
    outcomes: dict[str, list[SeedOutcome]] = {c: [] for c in configurations}
    started = time.monotonic()
    with multiprocessing.Pool(workers) as pool:
        for done, outcome in enumerate(pool.imap(run_seed, tasks, chunksize=4), start=1):
            outcomes[tasks[done - 1][0]].append(outcome)
            if done % 50 == 0 or done == len(tasks):
                print(f"{done}/{len(tasks)} runs, {time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)
    return outcomes


def summary(configuration: str, outcomes: Sequence[SeedOutcome]) -> str:
    """The table of one configuration (see module docstring)."""
    n = len(outcomes)
    title = (
        f"Configuration {configuration}: {n} seeds ({outcomes[0].seed}..{outcomes[-1].seed}), truth d_G = "
        f"{outcomes[0].truth * 1e3:.4f} mm, {np.mean([o.wall_time for o in outcomes]):.2f} s per run"
    )
    lines = [title, f"  {'quantity':24s}{'paper':>10s}{'mean':>12s}{'std':>11s}{'tolerance':>24s}{'within':>9s}"]
    for k, name in enumerate(c.quantity for c in outcomes[0].checks):
        label, scale, fmt = _COLUMNS[name]
        checks = [o.checks[k] for o in outcomes]
        values = np.array([c.value for c in checks]) * scale
        if name == "mean_error":
            tolerance = f"[{checks[0].low * scale:.2f}, {checks[0].high * scale:.2f}]"
        else:
            half_widths = [(c.high - c.low) / 2 * scale for c in checks]
            tolerance = "±" + fmt.format(float(np.median(half_widths))).lstrip("+") + " (median)"
        within = sum(c.within for c in checks) / n
        lines.append(
            f"  {label:24s}{fmt.format(checks[0].paper * scale):>10s}{fmt.format(values.mean()):>12s}"
            f"{fmt.format(values.std(ddof=1)).lstrip('+'):>11s}{tolerance:>24s}{within:>9.1%}"
        )
    all_within = sum(all(c.within for c in o.checks) for o in outcomes) / n
    z = np.array([o.z for o in outcomes])
    coverage = sum(o.covered for o in outcomes) / n
    failing = [o.seed for o in outcomes if not all(c.within for c in o.checks)]
    calibration = (
        f"  (d_G - truth)/SE: mean {z.mean():+.3f} (its SE {z.std(ddof=1) / math.sqrt(n):.3f}), std "
        f"{z.std(ddof=1):.3f}; the {outcomes[0].confidence:.0%} CI covers the truth for {coverage:.1%} "
        "of seeds"
    )
    lines += [
        f"  {'all five':24s}{'':>66s}{all_within:>9.1%}",
        calibration,
        f"  seeds outside a tolerance: {failing if failing else 'none'}",
    ]
    return "\n".join(lines)


def _default_config_dir() -> Path:
    return package_share() / "config"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="seed_sweep", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=200, help="number of run seeds per configuration (default 200)")
    parser.add_argument("--first-seed", type=int, default=0, help="first run seed (default 0)")
    parser.add_argument(
        "--config",
        nargs="+",
        default=list(CONFIGURATIONS),
        choices=CONFIGURATIONS,
        help="configurations to sweep (default all)",
    )
    parser.add_argument(
        "--config-dir",
        type=Path,
        help="directory of <cfg>.yaml and <cfg>_truth.yaml (default: the installed package's)",
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    a = parser.parse_args(argv)
    if a.seeds < 2 or a.workers < 1:
        parser.error("--seeds must be >= 2 and --workers >= 1")
    try:
        config_dir = a.config_dir or _default_config_dir()
    except FileNotFoundError as exc:
        parser.error(f"{exc}; or pass --config-dir")
    for c in a.config:
        for path in (config_dir / f"{c}.yaml", config_dir / f"{c}_truth.yaml"):
            if not path.is_file():
                parser.error(f"no such file {path}")
    outcomes = sweep(a.config, range(a.first_seed, a.first_seed + a.seeds), config_dir, a.workers)
    print("\n\n".join(summary(c, outcomes[c]) for c in a.config))
    return 0


if __name__ == "__main__":
    sys.exit(main())
