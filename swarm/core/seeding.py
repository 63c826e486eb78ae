"""One root `numpy.random.SeedSequence` per run; a child stream per process.

Each process builds its own child from (seed, stream, index) alone, so the world server
and every agent, on any machine, draw the same numbers for the same seed.
"""

from __future__ import annotations

import numpy as np

WORLD_STREAM = 0
ROBOT_STREAM = 1
EXPERIMENT_STREAM = 2
FAULT_STREAM = 3  # which robots a seeded fault plan (`--faults kill:K@T`) picks


def seed_sequence(seed: int, stream: int, index: int = 0) -> np.random.SeedSequence:
    """The child SeedSequence of a run's seed for one stream and index."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(stream, index))


def world_rng(seed: int) -> np.random.Generator:
    """The world server's random stream of a run."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, WORLD_STREAM)))


def robot_rng(seed: int, robot: int) -> np.random.Generator:
    """Robot `robot`'s own random stream of a run."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, ROBOT_STREAM, robot)))


def fault_rng(seed: int) -> np.random.Generator:
    """The stream that picks a seeded fault plan's robots."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, FAULT_STREAM)))
