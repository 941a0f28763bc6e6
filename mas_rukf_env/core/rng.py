"""One seeded generator per scenario, with an independent child per noise source.

Adding a draw to one source (say, link dropouts) never shifts the others, because each source
has its own :class:`numpy.random.Generator` spawned from the scenario's seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SOURCES", "NoiseStreams", "make_streams"]

SOURCES = ("init", "domain", "process", "measurement", "meas_dropout", "link_dropout", "probe", "policy")


@dataclass
class NoiseStreams:
    """Independent generators for each noise source of one scenario."""

    init: np.random.Generator
    domain: np.random.Generator
    process: np.random.Generator
    measurement: np.random.Generator
    meas_dropout: np.random.Generator
    link_dropout: np.random.Generator
    probe: np.random.Generator
    policy: np.random.Generator


def make_streams(seed: int | np.random.SeedSequence | None) -> NoiseStreams:
    """Spawn one child generator per source from ``seed`` (``None`` draws fresh entropy)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    children = ss.spawn(len(SOURCES))
    return NoiseStreams(*(np.random.Generator(np.random.PCG64(c)) for c in children))
