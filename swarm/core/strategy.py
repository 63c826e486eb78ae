"""Steering strategies behind one small interface (docs/design.md, strategies).

A strategy is an object with `choose(view, rng) -> float`: from the robot's maps, its pose,
its scan and its random stream it picks the turn A* [rad, body frame, counter-clockwise];
the brain then applies the wall reflex and the `steering` setting (jump or rate) to it, as
it does for IAS-SS. This module is the interface and the two strategies of the paper
(`ias-ss`, equations 1-2, and `uniform`); `swarm.core.strategy_registry` resolves a name to
a strategy object: those two, `frontier` (`swarm.core.frontier`) or a researcher's own
`package.module:Class`, built with no arguments in every agent process.

A strategy's attributes are part of the robot's checkpoint (pickled with the brain), so
whatever it plans survives a restart; a class whose attributes do not pickle provides
`__getstate__`/`__setstate__`. Its optional `stats` (name -> int) go out with the robot's
counters as `strategy.NAME`. `reads_occupancy = False` says the strategy never reads the
occupancy grid, so the brain may steer before the tick's scan is mapped (`steer_first`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from swarm.core.geometry import Pose2D
from swarm.core.ias import choose_turn, sample_pheromone, uniform_turn
from swarm.core.maps import RobotMap
from swarm.core.settings import Settings


class StrategyError(ValueError):
    """A strategy name that is neither built in nor an importable `package.module:Class`."""


@dataclass(frozen=True)
class View:
    """What a strategy sees at one tick: all in the robot's own map frame M_k."""

    t: int  # the tick
    robot: int  # the robot's id
    maps: RobotMap  # occupancy (log-odds, 0 unknown), pheromone, trace; shares merged in
    pose: Pose2D  # odometry pose [m, m, rad]
    ranges: np.ndarray  # laser ranges [m], one per beam
    beam_angles: np.ndarray  # body-frame angle of each beam [rad]
    settings: Settings


@runtime_checkable
class Strategy(Protocol):
    """The interface: the turn A* [rad, body frame] for this tick."""

    def choose(self, view: View, rng: np.random.Generator) -> float:
        """The turn A* [rad, body frame, counter-clockwise] for this tick, from the view
        and the robot's own random stream."""


class IasSteering:
    """IAS-SS: A* drawn from the least-pheromone intervals (equations 1-2)."""

    reads_occupancy = False

    def choose(self, view: View, rng: np.random.Generator) -> float:
        """A* from the least-pheromone intervals of the beams (equations 1-2)."""
        pmap = view.maps.pheromone
        tau = sample_pheromone(pmap, view.maps.time, view.pose, view.ranges, view.beam_angles,
                               view.settings)
        return choose_turn(tau, rng, view.settings).angle


class UniformSteering:
    """The paper's baseline: A* drawn uniformly from the S intervals."""

    reads_occupancy = False

    def choose(self, view: View, rng: np.random.Generator) -> float:
        """A* drawn uniformly from the S intervals."""
        return uniform_turn(rng, view.settings).angle


def reads_occupancy(strategy: Strategy) -> bool:
    """Whether the strategy reads the occupancy grid (a plugin does unless it says not)."""
    return bool(getattr(strategy, "reads_occupancy", True))


def checked_turn(strategy: Strategy, view: View, rng: np.random.Generator) -> float:
    """The strategy's A*, refused when it is no finite number."""
    turn = strategy.choose(view, rng)
    try:
        value = float(turn)
    except (TypeError, ValueError):
        raise StrategyError(f"{type(strategy).__name__}.choose returned {turn!r}, "
                            "not an angle") from None
    if not math.isfinite(value):
        raise StrategyError(f"{type(strategy).__name__}.choose returned {value!r}")
    return value
