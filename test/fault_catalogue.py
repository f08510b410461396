"""The catalogue of hostile inputs and faults (issue 9): runs every test marked ``fault`` and prints, per class,
how many inputs were tried and how many were handled (the test asserting the clear outcome passed).

    .venv/bin/python test/fault_catalogue.py [pytest options]

A test is one input unless it says it tried more (``record_property("inputs", n)``, e.g. a fuzz test of 400
damaged bags). The classes are those of the issue's hostile-user report; a test names its class with
``@pytest.mark.fault("<class>")``. Exit code: pytest's.
"""

from __future__ import annotations

import collections
import sys
from pathlib import Path
from typing import Any

import pytest

#: The classes of the catalogue, in the order printed.
CLASSES = {
    "results": "silent wrong results (frozen nodes, stamps, lost data)",
    "foreign": "foreign data on the suite's topics, two runs on one domain",
    "processes": "signals, killed processes, shared memory",
    "network": "DDS confined to the loopback",
    "files": "malformed files: params, joints, tables, bags, output directories",
    "arguments": "parameters and command-line arguments",
    "floods": "floods of bad messages",
    "warnings": "what is accepted only with a warning",
    "protections": "the gantry's protections: skew, following error, beam, stop",
    "implausible": "numbers no machine could have: results, tables, units; results built on partial ones",
    "unbounded": "reads without bound: links to devices, FIFOs, YAML aliases and deep nesting",
    "stamps": "real stamps: a PLC's glitches, a PC clock's jitter",
}


class Catalogue:
    """A pytest plugin that counts the inputs of the ``fault`` tests by class and outcome."""

    def __init__(self) -> None:
        self.tried: collections.Counter[str] = collections.Counter()
        self.handled: collections.Counter[str] = collections.Counter()
        self.failed: list[str] = []

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_makereport(self, item: Any, call: Any) -> Any:
        outcome = yield
        report = outcome.get_result()
        if report.when != "call" and not (report.when == "setup" and report.failed):
            return
        marker = item.get_closest_marker("fault")
        if marker is None:
            return
        kind = marker.args[0]
        inputs = int(dict(report.user_properties).get("inputs", 1))
        self.tried[kind] += inputs
        if report.passed:
            self.handled[kind] += inputs
        else:
            self.failed.append(item.nodeid)

    def summary(self) -> str:
        width = max(len(text) for text in CLASSES.values())
        lines = [f"{'class':{width}s}  {'inputs tried':>12s}  {'handled':>8s}"]
        for kind, text in CLASSES.items():
            lines.append(f"{text:{width}s}  {self.tried[kind]:12d}  {self.handled[kind]:8d}")
        lines.append(f"{'all':{width}s}  {sum(self.tried.values()):12d}  {sum(self.handled.values()):8d}")
        lines += [f"not handled: {nodeid}" for nodeid in self.failed]
        return "\n".join(lines)


def main(argv: list[str]) -> int:
    catalogue = Catalogue()
    code = pytest.main(["-q", "-m", "fault", "-p", "no:cacheprovider", str(Path(__file__).parent), *argv],
                       plugins=[catalogue])
    print(catalogue.summary())
    return int(code)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
