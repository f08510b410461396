"""Checks of incoming samples, so that bad input is dropped with a reason instead of corrupting a model."""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Sequence

import yaml


def joint_state_problem(
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float],
    effort: Sequence[float],
    known_names: Collection[str],
) -> str | None:
    """Why a JointState sample must be dropped, or None when it is usable.

    Parameters
    ----------
    names : sequence of str
        Joint names of the sample.
    position, velocity, effort : sequence of float
        Per-joint values (m, m/s, N); velocity and effort may be empty (not reported), otherwise they must have
        one value per name, as sensor_msgs/JointState specifies.
    known_names : collection of str
        Joint names the receiver understands.
    """
    if not names:
        return "no joint names"
    if len(position) != len(names):
        return f"{len(names)} names but {len(position)} positions"
    for label, values in (("velocities", velocity), ("efforts", effort)):
        if len(values) not in (0, len(names)):
            return f"{len(names)} names but {len(values)} {label}"
    unknown = [n for n in names if n not in known_names]
    if unknown:
        return f"unknown joint name(s) {unknown}; expected some of {sorted(known_names)}"
    if len(set(names)) != len(names):
        return f"repeated joint names {list(names)}"
    for label, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        if any(not math.isfinite(v) for v in values):
            return f"non-finite {label} {list(values)}"
    return None


def params_file_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` is not a usable ROS 2 params file (one line), or None when it is.

    Checks what rcl needs before it parses the file itself: the path exists and is a readable regular file of at
    most `flexgantry_ros.core.io.files.MAX_PARAMS_FILE_BYTES` (a FIFO is refused, never waited for), its text is
    UTF-8, it is YAML without anchors or aliases (rcl refuses aliases; expanded, they can take all memory) and
    without a nesting deeper than `flexgantry_ros.core.io.files.MAX_YAML_DEPTH`, and the YAML has the params layout:
    node names (``/**`` and ``*`` allowed, nested keys as namespaces) mapping to ``ros__parameters`` mappings
    (`flexgantry_ros.core.io.params_files.load_params_files`). An empty file is usable, as rcl reads it. rcl
    still parses a file that passes, and stays the authority on it.
    """
    # Imported here: the experiment module imports modules that import this one.
    from flexgantry_ros.core.errors import ConfigurationError
    from flexgantry_ros.core.io.files import FileRefusedError, YAMLRefusedError
    from flexgantry_ros.core.io.params_files import load_params_files

    name = os.fspath(path)
    if not os.path.lexists(name):
        return "no such file"
    if os.path.isdir(name):
        return "is a directory, not a params file"
    if not os.path.exists(name):
        return "is a broken link"
    try:
        load_params_files([name])
    except FileRefusedError as error:
        return error.reason
    except UnicodeDecodeError as error:
        return f"not a UTF-8 text file ({error.reason} at byte {error.start})"
    except YAMLRefusedError as error:
        return str(error)
    except yaml.YAMLError as error:
        return f"not valid YAML: {' '.join(str(error).split())}"
    except ConfigurationError as error:
        return str(error).removeprefix(f"{name}: ")
    except OSError as error:
        return f"cannot be read: {error.strerror or error}"
    return None


#: Relative deviation of the emulated machine's pivot distance from the design beyond which a person would want a
#: warning: Table 2's identified d_G lie within a few percent of the design, so 10 % is a mistyped truth.
PIVOT_DISTANCE_WARN_FRACTION = 0.10


def pivot_distance_warning(truth: float, design: float) -> str | None:
    """A warning when the truth pivot distance (m) lies more than `PIVOT_DISTANCE_WARN_FRACTION` from the design
    (m), else None."""
    deviation = truth / design - 1.0
    if abs(deviation) <= PIVOT_DISTANCE_WARN_FRACTION:
        return None
    return (f"the emulated machine's truth.pivot_distance {truth!r} m is {deviation:+.0%} from the design "
            f"{design!r} m (more than {PIVOT_DISTANCE_WARN_FRACTION:.0%}): is it mistyped?")
