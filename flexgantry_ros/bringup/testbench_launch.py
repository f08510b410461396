"""What ``launch/testbench.launch.py`` starts: its launch arguments and the testbench they select.

Free of rclpy and of ``launch`` itself, so that the arguments are checked and the nodes chosen in one tested place:
the launch file only turns `launch_testbench`'s nodes (`flexgantry_ros.core.testbench`, the description the runner
starts its processes from) into ``launch_ros.actions.Node`` actions. A launched testbench differs from the runner's
in one parameter only: the sim clock starts by itself once every node has reported (``autostart``), where the runner
starts it through ``~/start`` once it has seen every stream matched; the result is the same (doc/design.md "Time").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from flexgantry_ros.core.calibration.params import CORRECTION_MODES
from flexgantry_ros.core.clock import SimClockParams
from flexgantry_ros.core.paper import CONFIGURATIONS, TABLE2
from flexgantry_ros.core.parameters import from_values
from flexgantry_ros.core.testbench import (
    DEFAULT_OUTPUT_DIR,
    EXPERIMENTS,
    FAST_PACING,
    PACED_PACING,
    SWEEP_FILE,
    ClockOptions,
    Testbench,
    configuration_files,
    testbench,
)
from flexgantry_ros.processes import package_share


@dataclass(frozen=True)
class LaunchArgument:
    """One ``name:=value`` argument of the launch file (``ros2 launch flexgantry_ros testbench.launch.py -s``)."""

    name: str
    default: str
    description: str
    choices: tuple[str, ...] = ()


ARGUMENTS = (
    LaunchArgument("configuration", "1a", "the paper's configuration (Table 1) whose installed params files are used",
                   CONFIGURATIONS),
    LaunchArgument("experiment", "pivot", "pivot: Section 5.1, the step profile and the pivot distance d_G; sweep: "
                   "Section 5.2, the Y sweep measured, corrected and measured again (config/sweep.yaml)", EXPERIMENTS),
    LaunchArgument("seed", "0", "run seed: every noise source's seed is drawn from it; the same seed gives the same "
                   "result as flexgantry-experiment --seed"),
    LaunchArgument("p1", "", "sweep: the slope dphi/dx_rel (rad/m) the calibration converts the yaw with (default "
                   "the paper's Table 2 value of the configuration)"),
    LaunchArgument("correction_mode", "bidirectional", "sweep: bidirectional, the paper's one table for both "
                   "directions; directional, a table per approach direction (beyond the paper)", CORRECTION_MODES),
    LaunchArgument("machine", "", "further params files of the emulated machine, comma-separated, read by the drives "
                   "and the laser after the truth file; a bare name is one of the installed config/ (monolithic.yaml)"),
    LaunchArgument("output_dir", str(DEFAULT_OUTPUT_DIR), "the calibration writes its results into "
                   "<output_dir>/results"),
    LaunchArgument("rate", repr(ClockOptions.rate), "real-time factor of the sim clock; 0 runs as fast as the "
                   "machine allows"),
    LaunchArgument("clock_step", "", f"sim clock step, s (default {FAST_PACING[0]} with rate 0, else "
                   f"{PACED_PACING[0]})"),
    LaunchArgument("lag", "", f"how far (s) the sim clock may run ahead of the slowest node (default "
                   f"{FAST_PACING[1]} with rate 0, else {PACED_PACING[1]})"),
)


def number(values: Mapping[str, str], name: str) -> float:
    """Launch argument ``name`` of ``values`` as a finite number (ValueError, one line, if it is not one)."""
    try:
        value = float(values[name])
    except ValueError:
        raise ValueError(f"launch argument {name}:={values[name]!r}: expected a number") from None
    if not math.isfinite(value):
        raise ValueError(f"launch argument {name}:={values[name]!r}: expected a finite number")
    return value


def _seed(text: str) -> int:
    if not text.strip().isdigit():
        raise ValueError(f"launch argument seed:={text!r}: expected an integer >= 0")
    return int(text)


def params_file(name: str, text: str, config_dir: Path) -> Path:
    """The params file of launch argument ``name``: a path, or a bare name of one of the files in ``config_dir``."""
    path = Path(text) if Path(text).is_file() or "/" in text else config_dir / text
    if not path.is_file():
        raise ValueError(f"launch argument {name}: no such params file {path}")
    return path


def check_choices(arguments: Sequence[LaunchArgument], values: Mapping[str, str]) -> None:
    """Refuse a value of an argument with choices that is not one of them (ValueError, one line)."""
    for argument in arguments:
        if argument.choices and values[argument.name] not in argument.choices:
            raise ValueError(f"launch argument {argument.name}:={values[argument.name]!r}: expected one of "
                             f"{', '.join(argument.choices)}")


def launch_testbench(values: Mapping[str, str], config_dir: Path | None = None) -> Testbench:
    """The testbench the launch arguments ``values`` (by name, as text, every one of `ARGUMENTS`) select.

    ``config_dir``: the params files' folder, default the installed ``share/flexgantry_ros/config``.

    Raises
    ------
    ValueError
        An argument is invalid; the one-line message names it and what is allowed.
    """
    check_choices(ARGUMENTS, values)
    config_dir = config_dir or package_share() / "config"
    configuration = values["configuration"]
    sweep = values["experiment"] == "sweep"
    p1 = number(values, "p1") if values["p1"] else TABLE2[configuration].p1
    if sweep and not p1 > 0:
        raise ValueError(f"launch argument p1:={values['p1']!r}: expected a slope > 0 rad/m")
    # The clock's ranges and its lag >= clock_step, as the sim_clock would refuse them.
    rate = number(values, "rate")
    given = [number(values, name) if values[name] else None for name in ("clock_step", "lag")]
    pacing = ClockOptions.paced(rate, *given)
    clock = from_values(SimClockParams, {"rate": rate, "clock_step": pacing.clock_step, "lag": pacing.lag},
                        "the sim_clock")
    design, truth = configuration_files(config_dir, configuration)
    machine = tuple(params_file("machine", text.strip(), config_dir) for text in values["machine"].split(",")
                    if text.strip())
    return testbench(design, truth, configuration, _seed(values["seed"]),
                     sweep_file=config_dir / SWEEP_FILE if sweep else None, p1=p1 if sweep else 0.0,
                     correction_mode=values["correction_mode"],
                     machine_files=machine, output_dir=Path(values["output_dir"]),
                     clock=ClockOptions(clock.rate, clock.clock_step, clock.lag, autostart=True))
