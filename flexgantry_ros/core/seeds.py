"""One run seed, independent seeds for every noise source: the same run seed gives the same run.

The runner (`flexgantry_ros.core.testbench`) gives every node that draws noise its source's seed of the run seed;
a node started by hand without a ``seed`` takes the same seed of its ``testbench_seed`` (`node_seed`), so a by-hand
bring-up with the nodes' defaults reproduces the runner's run of seed 0.
"""

from __future__ import annotations

import numpy as np

#: The emulator's noise sources, in the order their seeds are drawn (do not reorder: results would change).
SOURCES = ("y1", "y2", "x3", "laser")

#: A node's ``seed`` at its default: its source's seed under the node's ``testbench_seed`` (`node_seed`).
FROM_TESTBENCH = -1


def source_seeds(seed: int) -> dict[str, int]:
    """Independent 31-bit seeds for each of ``SOURCES`` (numpy SeedSequence spawning) from one run seed."""
    children = np.random.SeedSequence(seed).spawn(len(SOURCES))
    return {name: int(c.generate_state(1)[0] & 0x7FFFFFFF) for name, c in zip(SOURCES, children, strict=True)}


def node_seed(seed: int, testbench_seed: int, source: str) -> int:
    """The seed a node draws the noise of ``source`` (one of ``SOURCES``) with: ``seed`` when given (>= 0), else
    (`FROM_TESTBENCH`) the source's seed of the run seed ``testbench_seed``, as the runner gives it."""
    if seed != FROM_TESTBENCH:
        return seed
    if source not in SOURCES:
        raise ValueError(f"no noise source {source!r}: expected one of {SOURCES}")
    return source_seeds(testbench_seed)[source]
