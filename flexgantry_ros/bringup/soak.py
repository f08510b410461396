"""Memory over a long run: the Section 5.1 step profile repeated for hours of machine time, all nodes as separate
processes with the recorder on, each process's resident memory sampled (issue 13, doc/speed.md "Speed")::

    python -m flexgantry_ros.bringup.soak [--config 1a] [--hours 10] [--period 5] [--output-dir DIR] [--no-record]
    python -m flexgantry_ros.bringup.soak --summarize DIR/memory.csv

The experiment is the configuration's step profile with ``repetitions`` raised until it lasts at least ``--hours``
of machine time (a design params file written beside the results, the only change). While the main job's runner
(`flexgantry_ros.bringup.experiment.run`) runs it, every ``--period`` seconds of wall time the resident set size
(``VmRSS`` of ``/proc/<pid>/status``) of each of the runner's processes (the ids its process groups give it) is
written to ``memory.csv`` with the wall and the machine time. At the end: ``memory.png`` (each process's RSS over
machine time), and per process the RSS after the first tenth of the run, at the end, and the growth per hour of
machine time in between (a bounded history shows as a flat line after the start; a leak as a slope). Exit codes
as the main job's: 0 a complete result, 3 a partial one (the memory figures are written all the same), 1 an error.
``--summarize`` prints the table and writes the figure of an earlier run's ``memory.csv`` (beside it), without
running anything.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from flexgantry_ros.bringup.experiment import EXIT_PARTIAL, PartialResultError, RunOptions, run
from flexgantry_ros.core.files import MAX_PARAMS_FILE_BYTES, MAX_SOAK_LOG_BYTES, load_yaml_bounded, read_text_bounded
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.parameters import from_values, node_parameters
from flexgantry_ros.core.protocols.generator import TrajectoryGenerator, TrajectoryGeneratorParams
from flexgantry_ros.core.simulation.pivot_experiment import TRAJECTORY_NODE
from flexgantry_ros.core.testbench import NODES, RECORDER, SIM_CLOCK, configuration_files
from flexgantry_ros.processes import package_share, raise_on_stop_signals


def repetitions_for(design: Path, seconds: float) -> tuple[int, float]:
    """The fewest repetitions of the design's step profile that last at least ``seconds`` of machine time, and the
    machine time they last, s."""
    values = node_parameters(load_params_files([design]), TRAJECTORY_NODE)

    def duration(repetitions: int) -> float:
        params = from_values(TrajectoryGeneratorParams, {**values, "repetitions": repetitions}, TRAJECTORY_NODE)
        generator = TrajectoryGenerator(params, 0)
        return (generator.end_ns - generator.t0_ns) / 1e9

    one = duration(1)
    n = max(1, math.ceil(seconds / one))
    while duration(n) < seconds:
        n += 1
    return n, duration(n)


def soak_design(design: Path, repetitions: int, out: Path) -> Path:
    """The design params file with the trajectory generator's ``repetitions`` replaced, written to ``out``."""
    sections = load_yaml_bounded(design, MAX_PARAMS_FILE_BYTES, "params file")
    node = sections.setdefault(TRAJECTORY_NODE, {}).setdefault("ros__parameters", {})
    node["repetitions"] = repetitions
    out.write_text(yaml.safe_dump(sections, sort_keys=False), encoding="utf-8")
    return out


#: The name each process gets in ``memory.csv``: the node it runs, with its namespace (``y1/drive_emulator``), by the
#: runner's label.
PROCESS_NAMES = {role.label: role.fqn.lstrip("/") for role in (*NODES, SIM_CLOCK, RECORDER)}


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass
class MemorySampler:
    """Samples the runner's child processes' RSS every ``period`` s of wall time into ``path`` (CSV)."""

    path: Path
    period: float
    started: float = field(default_factory=time.monotonic)
    rows: list[Sample] = field(default_factory=list)
    _next: float = 0.0

    def __call__(self, machine_time: float, pids: Mapping[str, int]) -> None:
        """A sample of the processes ``pids`` (by the runner's label, `ProcessGroup.pids`), if ``period`` is up."""
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period
        for label, pid in pids.items():
            rss = _rss_kib(pid)
            if rss is not None:  # None: it ended since
                self.rows.append((now - self.started, machine_time, PROCESS_NAMES.get(label, label), rss))

    def write(self) -> None:
        with self.path.open("w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(COLUMNS)
            writer.writerows(self.rows)


#: One memory sample: wall time (s since the start), machine time (s), process, resident memory (KiB).
Sample = tuple[float, float, str, int]

#: The columns of ``memory.csv``.
COLUMNS = ("wall_s", "machine_s", "process", "rss_kib")


def read_samples(path: Path) -> list[Sample]:
    """The samples of a ``memory.csv`` as `MemorySampler` writes it (ValueError naming the line if one is not)."""
    with io.StringIO(read_text_bounded(path, MAX_SOAK_LOG_BYTES, "memory.csv"), newline="") as f:
        reader = csv.reader(f)
        if tuple(next(reader, ())) != COLUMNS:
            raise ValueError(f"{path}: expected the header {','.join(COLUMNS)}")
        rows = []
        for number, row in enumerate(reader, start=2):
            try:
                wall, machine, process, rss = row
                rows.append((float(wall), float(machine), process, int(rss)))
            except ValueError:
                raise ValueError(f"{path}:{number}: expected wall_s,machine_s,process,rss_kib, got {row}") from None
    return rows


@dataclass(frozen=True)
class Growth:
    """One process's memory over the run: RSS after the first tenth of the machine time and at the end (MiB), and
    the slope in between (MiB per hour of machine time, least squares)."""

    process: str
    early_mib: float
    end_mib: float
    peak_mib: float
    slope_mib_per_h: float


def growth(rows: Sequence[Sample]) -> list[Growth]:
    """`Growth` of every process in the samples."""
    import numpy as np

    out = []
    end = max(r[1] for r in rows)
    for process in sorted({r[2] for r in rows}):
        mine = [(r[1], r[3] / 1024.0) for r in rows if r[2] == process and r[1] >= 0.1 * end]
        if len(mine) < 2:
            continue
        t, m = (np.array(c) for c in zip(*mine, strict=True))
        slope = float(np.polyfit(t / 3600.0, m, 1)[0]) if np.ptp(t) > 0 else 0.0
        peak = max(r[3] for r in rows if r[2] == process) / 1024.0
        out.append(Growth(process, float(m[0]), float(m[-1]), peak, slope))
    return out


def plot(rows: Sequence[Sample], path: Path, title: str) -> None:
    """Each process's RSS over machine time (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(9, 4.8))
    for process in sorted({r[2] for r in rows}):
        mine = [(r[1] / 3600.0, r[3] / 1024.0) for r in rows if r[2] == process]
        axis.plot(*zip(*mine, strict=True), label=process, linewidth=1.2)
    axis.set_xlabel("machine time (h)")
    axis.set_ylabel("resident memory (MiB)")
    axis.set_ylim(bottom=0)
    axis.grid(True, linewidth=0.3)
    axis.legend(fontsize=8, loc="lower right", ncol=2)
    axis.set_title(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def summary_lines(rows: Sequence[Sample]) -> list[str]:
    """The table of every process's memory (`growth`): after the first tenth, at the end, peak, growth per hour."""
    lines = [f"{'process':32s}{'after 10 % (MiB)':>18s}{'end (MiB)':>12s}{'peak (MiB)':>12s}{'MiB/h':>9s}"]
    lines += [f"{g.process:32s}{g.early_mib:18.1f}{g.end_mib:12.1f}{g.peak_mib:12.1f}{g.slope_mib_per_h:9.2f}"
              for g in growth(rows)]
    return lines


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line (exit code 2 and one error line for a bad one)."""
    parser = argparse.ArgumentParser(prog="soak", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="1a", choices=CONFIGURATIONS, help="paper configuration (default 1a)")
    parser.add_argument("--hours", type=float, default=10.0, help="machine time to run at least, h (default 10)")
    parser.add_argument("--period", type=float, default=5.0, help="sampling period, s of wall time (default 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output-dir", type=Path, default=Path("flexgantry_output") / "soak")
    parser.add_argument("--no-record", action="store_true", help="without the recorder")
    parser.add_argument("--domain-id", type=int)
    parser.add_argument("--summarize", type=Path, metavar="CSV",
                        help="only summarize an earlier run's memory.csv (table and figure), run nothing")
    a = parser.parse_args(argv)
    if not (math.isfinite(a.hours) and a.hours > 0) or not (math.isfinite(a.period) and a.period > 0):
        parser.error("--hours and --period must be > 0")
    return a


def summarize(path: Path) -> int:
    """``--summarize``: the table of ``path`` printed, its figure ``memory.png`` written beside it."""
    try:
        rows = read_samples(path)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not rows:
        print(f"error: {path} holds no samples", file=sys.stderr)
        return 1
    plot(rows, path.with_name("memory.png"), f"{path}: resident memory over "
         f"{max(r[1] for r in rows) / 3600.0:.1f} h of machine time")
    print("\n".join(summary_lines(rows)))
    print(f"figure {path.with_name('memory.png')}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    if a.summarize is not None:
        return summarize(a.summarize)
    raise_on_stop_signals()
    a.output_dir.mkdir(parents=True, exist_ok=True)
    design, truth = configuration_files(package_share() / "config", a.config)
    repetitions, machine = repetitions_for(design, a.hours * 3600.0)
    soak_file = soak_design(design, repetitions, a.output_dir / f"soak_{a.config}.yaml")
    print(f"{a.config}: the step profile {repetitions} times, {machine / 3600.0:.2f} h of machine time "
          f"({soak_file}); sampling every {a.period} s")
    sampler = MemorySampler(a.output_dir / "memory.csv", a.period)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    opts = RunOptions(design=soak_file, truth=truth, configuration=a.config, seed=a.seed, output_dir=a.output_dir,
                      timeout=10 * 24 * 3600.0, progress=False, domain_id=a.domain_id,
                      record=None if a.no_record else a.output_dir / f"bag_{stamp}")
    partial = None
    try:
        outcome = run(opts, monitor=sampler)
    except PartialResultError as exc:
        # The memory was sampled all the same; the result's status is said, and the exit code is the main job's.
        outcome, partial = exc.outcome, str(exc)
    except (RuntimeError, FileExistsError) as exc:
        sampler.write()
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sampler.write()
    if not sampler.rows:
        print(f"error: no process of the run was sampled ({sampler.path} holds no samples)", file=sys.stderr)
        return 1
    d_g = float(outcome.result.get("pivot_distance_m", "nan"))
    print(f"{outcome.sim_time:.0f} s of machine time in {outcome.wall_time:.0f} s of wall time "
          f"({outcome.sim_time / outcome.wall_time:.1f}x); d_G = {d_g * 1e3:.3f} mm from "
          f"{outcome.result.get('n_samples', '?')} samples ({outcome.result.get('status', '?')})")
    plot(sampler.rows, a.output_dir / "memory.png",
         f"Configuration {a.config}: resident memory over {outcome.sim_time / 3600.0:.1f} h of machine time")
    print("\n".join(summary_lines(sampler.rows)))
    print(f"samples {sampler.path}, figure {a.output_dir / 'memory.png'}")
    if partial is not None:
        print(f"PARTIAL: {partial}", file=sys.stderr)
        return EXIT_PARTIAL
    return 0


if __name__ == "__main__":
    sys.exit(main())
