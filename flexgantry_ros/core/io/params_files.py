"""ROS 2 params files, read as rcl reads them: ``/node: ros__parameters: {...}``, merged in command-line order.

`load_params_files` reads files into sections by node name; `flexgantry_ros.core.parameters.node_parameters` resolves
the values one node gets (wildcards such as ``/**`` included), which `flexgantry_ros.core.parameters.from_values`
turns into its typed parameters; `params_file_problem` says why a file given on a command line is not usable.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.files import (
    MAX_PARAMS_FILE_BYTES,
    BoundedLoader,
    FileRefusedError,
    YAMLRefusedError,
    load_yaml_bounded,
)

PathLike = str | os.PathLike[str]


class _ParamsLoader(BoundedLoader):
    """YAML as rcl reads a params file: ``1e-9`` (no decimal point) is a double, not the string YAML 1.1 makes it;
    no aliases (rcl refuses them), a bounded nesting (`flexgantry_ros.core.files.BoundedLoader`)."""


# Copy the resolver lists before adding to them: PyYAML's add_implicit_resolver would append to SafeLoader's own.
_ParamsLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"), list("-+0123456789")
)


def _flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted names (``design: {pivot_distance: x}`` is ``design.pivot_distance``)."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _sections(document: Mapping[str, Any], namespace: str, path: str) -> dict[str, dict[str, Any]]:
    """The ``ros__parameters`` sections of a params document by node name (nested keys are namespaces)."""
    found: dict[str, dict[str, Any]] = {}
    for key, value in document.items():
        name = f"{namespace}/{str(key).strip('/')}"
        if not isinstance(value, Mapping):
            raise ConfigurationError(f"{path}: entry {name!r} must be a mapping with 'ros__parameters', got {value!r}")
        if "ros__parameters" in value:
            params = value["ros__parameters"]
            if not isinstance(params, Mapping):
                raise ConfigurationError(f"{path}: {name}/ros__parameters must be a mapping, got {params!r}")
            found.setdefault(name, {}).update(_flatten(params))
        else:
            for inner, params in _sections(value, name, path).items():
                found.setdefault(inner, {}).update(params)
    return found


def load_params_files(paths: Sequence[PathLike]) -> dict[str, dict[str, Any]]:
    """Read ROS 2 params files, merged as one node's ``--params-file`` arguments are.

    Parameters
    ----------
    paths : sequence of path-like
        Params files (``/node_fqn: ros__parameters: {...}``), in command-line order.

    Returns
    -------
    dict
        ``{node name: {parameter name: value}}`` with node names as written (wildcards such as ``/**`` kept, a
        leading ``/`` added, nested keys joined as namespaces), ordered by first appearance, and nested parameter
        dicts flattened to dotted names. A parameter set again for the same node name in a later file replaces the
        earlier value. Resolve the values for one node with `node_parameters`.

    Raises
    ------
    ConfigurationError
        A file is not a mapping of node names to ``ros__parameters`` mappings.
    OSError
        A file cannot be read; `flexgantry_ros.core.files.FileRefusedError` for one that is not a regular file
        or is larger than `flexgantry_ros.core.files.MAX_PARAMS_FILE_BYTES`.
    UnicodeDecodeError, yaml.YAMLError
        A file is not UTF-8 YAML, or has anchors, aliases or too deep a nesting
        (`flexgantry_ros.core.files.YAMLRefusedError`).
    """
    merged: dict[str, dict[str, Any]] = {}
    for path in paths:
        document = load_yaml_bounded(path, MAX_PARAMS_FILE_BYTES, "params file", _ParamsLoader)
        if document is None:
            continue
        if not isinstance(document, Mapping):
            raise ConfigurationError(
                f"{path}: a params file must map node names to 'ros__parameters', got {type(document).__name__}"
            )
        for name, params in _sections(document, "", os.fspath(path)).items():
            merged.setdefault(name, {}).update(params)
    return merged


def params_file_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` is not a usable ROS 2 params file (one line), or None when it is.

    Checks what rcl needs before it parses the file itself: the path exists and is a readable regular file of at
    most `flexgantry_ros.core.files.MAX_PARAMS_FILE_BYTES` (a FIFO is refused, never waited for), its text is
    UTF-8, it is YAML without anchors or aliases (rcl refuses aliases; expanded, they can take all memory) and
    without a nesting deeper than `flexgantry_ros.core.files.MAX_YAML_DEPTH`, and the YAML has the params layout:
    node names (``/**`` and ``*`` allowed, nested keys as namespaces) mapping to ``ros__parameters`` mappings
    (`load_params_files`). An empty file is usable, as rcl reads it. rcl
    still parses a file that passes, and stays the authority on it.
    """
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
