"""A steering strategy of one's own: `swarm run --strategy open_space:LongestRange`."""

import numpy as np


class LongestRange:
    """Turn towards the beam that sees farthest (a random one among the near-farthest)."""

    reads_occupancy = False  # the scan alone: the brain may steer before it maps the scan

    def __init__(self) -> None:
        self.stats = {"turns": 0, "open": 0}  # sent with the counters as strategy.NAME

    def choose(self, view, rng: np.random.Generator) -> float:
        """The turn A* [rad, body frame]; the `steering` setting then applies to it."""
        far = np.flatnonzero(view.ranges >= view.ranges.max() - 0.5)
        self.stats["turns"] += 1
        self.stats["open"] += int(view.ranges.max() >= view.settings.laser_range)
        beam = int(rng.choice(far))
        return float(np.clip(view.beam_angles[beam], -np.pi / 2, np.pi / 2))
