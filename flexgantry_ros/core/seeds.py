"""One run seed, independent seeds for every noise source: the same run seed gives the same run."""

from __future__ import annotations

import numpy as np

#: The emulator's noise sources, in the order their seeds are drawn (do not reorder: results would change).
SOURCES = ("y1", "y2", "x3", "laser")


def source_seeds(seed: int) -> dict[str, int]:
    """Independent 31-bit seeds for each of ``SOURCES`` (numpy SeedSequence spawning) from one run seed."""
    children = np.random.SeedSequence(seed).spawn(len(SOURCES))
    return {name: int(c.generate_state(1)[0] & 0x7FFFFFFF) for name, c in zip(SOURCES, children, strict=True)}
