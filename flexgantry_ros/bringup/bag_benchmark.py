"""Benchmark of bag recording and offline calibration (doc/user_guide.md "Bags").

1. What recording every topic costs: the Section 5.1 protocol of a configuration as fast as the machine allows,
   without and with ``--record``, in interleaved pairs (plain, recorded; recorded, plain; …) so that a change of
   the machine's load hits both alike; reports each run's ratio to real time and the overhead of recording.
2. How long the offline calibration of a one-hour recording takes: the main job runs the protocol with as many
   repetitions as make at least an hour of machine time and records it (a real recording of the suite, every
   topic at its rate); then `flexgantry_ros.core.io.bag_calibration.calibrate_bag` reads it, timed, and its result is
   compared with the online one::

    python -m flexgantry_ros.bringup.bag_benchmark [--config 1a] [--pairs 3] [--skip-pairs] [--skip-hour]

Exit code: 0 when the results agree (every run of the pairs the same d_G, the offline calibration the online
result in every value); 1 when they do not, with one ``error:`` line on stderr saying which; 2 bad arguments.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from flexgantry_ros.bringup.benchmark import exit_code, machine
from flexgantry_ros.bringup.experiment import RunOptions, RunResult, run
from flexgantry_ros.bringup.soak import repetitions_for, soak_design
from flexgantry_ros.core.io.bag_calibration import PivotDistanceFromBag, calibrate_bag
from flexgantry_ros.core.io.params_files import load_params_files
from flexgantry_ros.core.paper import CONFIGURATIONS
from flexgantry_ros.core.testbench import configuration_files
from flexgantry_ros.processes import package_share, raise_on_stop_signals

HOUR_S = 3600.0


def _ratio(result: RunResult) -> float:
    return result.sim_time / result.wall_time


def recording_pairs(base: dict[str, object], pairs: int, output_dir: Path) -> list[tuple[RunResult, RunResult]]:
    """``pairs`` (plain, recorded) runs, alternating which of the two goes first."""
    out = []
    for i in range(pairs):
        order = ("plain", "recorded") if i % 2 == 0 else ("recorded", "plain")
        runs: dict[str, RunResult] = {}
        for kind in order:
            record = output_dir / f"pair{i}_bag" if kind == "recorded" else None
            runs[kind] = run(RunOptions(**base, record=record))  # type: ignore[arg-type]
            r = runs[kind]
            print(f"  pair {i + 1} {kind:8s}: {r.sim_time:.1f} s in {r.wall_time:.2f} s = {_ratio(r):.1f}x real "
                  f"time, CPU {sum(r.cpu_seconds.values()):.1f} s"
                  + (f" (recorder {r.cpu_seconds.get('recorder', 0.0):.1f} s)" if kind == "recorded" else ""),
                  flush=True)
        out.append((runs["plain"], runs["recorded"]))
    return out


def hour_design(design: Path, path: Path) -> tuple[Path, float]:
    """``design`` with as many repetitions of the profile as make at least an hour; returns it and its duration."""
    repetitions, duration = repetitions_for(design, HOUR_S)
    return soak_design(design, repetitions, path), duration


@dataclass(frozen=True)
class RecordingOverhead:
    """What recording cost over the pairs: the median ratios to real time, plain and recorded, the fraction of the
    speed recording costs (from the medians, and per pair), and whether every run identified the same d_G."""

    plain: float
    recorded: float
    cost: float
    per_pair: tuple[float, ...]
    same_result: bool

    def line(self) -> str:
        return (f"median {self.plain:.1f}x plain, {self.recorded:.1f}x recorded: recording costs "
                f"{100 * self.cost:.1f} % of the speed (per pair: "
                f"{', '.join(f'{100 * c:+.1f} %' for c in self.per_pair)}); same d_G in every run: "
                f"{'yes' if self.same_result else 'NO'}")


def recording_overhead(pairs: Sequence[tuple[RunResult, RunResult]]) -> RecordingOverhead:
    """`RecordingOverhead` of (plain, recorded) runs."""
    plain = [_ratio(p) for p, _ in pairs]
    recorded = [_ratio(r) for _, r in pairs]
    return RecordingOverhead(
        statistics.median(plain), statistics.median(recorded),
        1 - statistics.median(recorded) / statistics.median(plain),
        tuple(1.0 - r / p for p, r in zip(plain, recorded, strict=True)),
        len({run.result["pivot_distance_m"] for pair in pairs for run in pair}) == 1)


def offline_disagreement(offline: Mapping[str, object], online: Mapping[str, object]) -> str | None:
    """The keys in which the offline calibration's result document differs from the online one (the online one's
    values are the strings of /calibration/result; its ``_``-keys and ``result_file`` are the runner's), None if in
    none."""
    online = {k: v for k, v in online.items() if not k.startswith("_") and k != "result_file"}
    offline = {k: str(v) for k, v in offline.items()}
    differ = sorted(k for k in offline.keys() | online.keys() if offline.get(k) != online.get(k))
    if not differ:
        return None
    return f"the offline calibration of the one-hour recording differs from the online result in {', '.join(differ)}"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line (exit code 2 and one error line for a bad one, before any process starts)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="1a", choices=CONFIGURATIONS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pairs", type=int, default=3, help="interleaved pairs of plain and recorded runs (>= 1)")
    parser.add_argument("--skip-pairs", action="store_true", help="no recording-overhead runs")
    parser.add_argument("--skip-hour", action="store_true", help="no one-hour recording")
    parser.add_argument("--output-dir", type=Path, default=Path("flexgantry_benchmark"))
    a = parser.parse_args(argv)
    if a.pairs < 1 and not a.skip_pairs:
        parser.error(f"--pairs {a.pairs}: expected at least 1 (or --skip-pairs)")
    return a


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    raise_on_stop_signals()
    config = package_share() / "config"
    design, truth = configuration_files(config, a.config)
    a.output_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bags_", dir=a.output_dir))
    base: dict[str, object] = dict(design=design, truth=truth, configuration=a.config, seed=a.seed,
                                   output_dir=work, progress=False)
    print(f"machine: {machine()}")
    print(f"command: python -m flexgantry_ros.bringup.bag_benchmark {' '.join(argv or sys.argv[1:])}".rstrip())
    found: list[str] = []
    if not a.skip_pairs:
        print(f"recording every topic, configuration {a.config}, {a.pairs} interleaved pairs:")
        overhead = recording_overhead(recording_pairs(base, a.pairs, work))
        print(f"  {overhead.line()}")
        if not overhead.same_result:
            found.append("the plain and recorded runs did not all identify the same d_G")
    if not a.skip_hour:
        long_design, duration = hour_design(design, work / f"{a.config}_hour.yaml")
        print(f"one-hour recording: {long_design.name}, {duration:.1f} s of machine time …", flush=True)
        hour = run(RunOptions(**{**base, "design": long_design, "timeout": 3600.0},  # type: ignore[arg-type]
                              record=work / "hour_bag"))
        bag = work / "hour_bag"
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(f"  recorded in {hour.wall_time:.1f} s of wall time ({_ratio(hour):.1f}x real time): {bag}, "
              f"{size / 1e6:.1f} MB")
        sections = load_params_files([long_design])
        started = time.perf_counter()
        report = calibrate_bag(bag, [lambda: PivotDistanceFromBag.from_sections(sections)])
        seconds = time.perf_counter() - started
        (result,) = report.results
        differ = offline_disagreement(result.document, hour.result)
        print(f"  offline calibration: {seconds:.2f} s for {report.messages:,} messages read; d_G = "
              f"{result.document.get('pivot_distance_m')} m from {result.document.get('n_samples')} samples; "
              f"equal to the online result: {'NO' if differ else 'yes'}")
        if differ:
            found.append(differ)
    return exit_code(found)


if __name__ == "__main__":
    sys.exit(main())
