"""One seeded generator per scenario, with an independent child per noise source.

Adding a draw to one source (say, link dropouts) never shifts the others, because each source
has its own :class:`numpy.random.Generator` spawned from the scenario's seed.

The ``events`` stream (the within-episode noise events of :class:`~mas_rukf_env.config.EventsConfig`)
came later. It is spawned from the ``domain`` child, not from the root: the root's spawn counter
is what an unseeded env reset spawns its next episode from (``root.spawn(1)``), so a ninth child
of the root would have shifted every later unseeded episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SOURCES", "NoiseStreams", "make_streams"]

SOURCES = (
    "init",
    "domain",
    "process",
    "measurement",
    "meas_dropout",
    "link_dropout",
    "probe",
    "policy",
    "events",
    "timing",
)
# the sources spawned from the root seed, in this order (``events`` is a grandchild: see above)
_ROOT_SOURCES = SOURCES[:8]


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
    events: np.random.Generator
    timing: np.random.Generator


def make_streams(seed: int | np.random.SeedSequence | None) -> NoiseStreams:
    """Spawn one child generator per source from ``seed`` (``None`` draws fresh entropy)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    children = ss.spawn(len(_ROOT_SOURCES))
    # both grandchildren of ``domain``: spawning a second leaves the first (``events``) as it was
    events, timing = children[_ROOT_SOURCES.index("domain")].spawn(2)
    return NoiseStreams(*(np.random.Generator(np.random.PCG64(c)) for c in (*children, events, timing)))
