"""Steering strategies behind one small interface (docs/design.md, strategies).

A strategy is an object with `choose(view, rng) -> float`: from the robot's maps, its pose,
its scan and its random stream it picks the turn A* [rad, body frame, counter-clockwise];
the brain then applies the wall reflex and the `steering` setting (jump or rate) to it, as
it does for IAS-SS. Built in: `ias-ss` (equations 1-2), `uniform` and `frontier`
(`swarm.core.frontier`); `--strategy package.module:Class` loads a researcher's own class,
built with no arguments in every agent process.

A strategy's attributes are part of the robot's checkpoint (pickled with the brain), so
whatever it plans survives a restart; a class whose attributes do not pickle provides
`__getstate__`/`__setstate__`. Its optional `stats` (name -> int) go out with the robot's
counters as `strategy.NAME`. `reads_occupancy = False` says the strategy never reads the
occupancy grid, so the brain may steer before the tick's scan is mapped (`steer_first`).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from swarm.core.geometry import Pose2D
from swarm.core.ias import choose_turn, sample_pheromone, uniform_turn
from swarm.core.maps import RobotMap
from swarm.core.settings import Settings, strategy_problem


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

    def choose(self, view: View, rng: np.random.Generator) -> float: ...


class IasSteering:
    """IAS-SS: A* drawn from the least-pheromone intervals (equations 1-2)."""

    reads_occupancy = False

    def choose(self, view: View, rng: np.random.Generator) -> float:
        pmap = view.maps.pheromone
        tau = sample_pheromone(pmap, view.maps.time, view.pose, view.ranges, view.beam_angles,
                               view.settings)
        return choose_turn(tau, rng, view.settings).angle


class UniformSteering:
    """The paper's baseline: A* drawn uniformly from the S intervals."""

    reads_occupancy = False

    def choose(self, view: View, rng: np.random.Generator) -> float:
        return uniform_turn(rng, view.settings).angle


def load_strategy(name: str) -> Strategy:
    """A fresh strategy object for the name (StrategyError: not built in, not importable,
    or not a class whose instances have `choose`)."""
    if name == "ias-ss":
        return IasSteering()
    if name == "uniform":
        return UniformSteering()
    if name == "frontier":
        from swarm.core.frontier import FrontierStrategy

        return FrontierStrategy()
    why = strategy_problem(name)
    if why is not None:
        raise StrategyError(why)
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # an ImportError, or whatever the module's own code raised
        raise StrategyError(f"cannot import module {module_name!r} ({type(exc).__name__}: "
                            f"{exc}); put it on PYTHONPATH or pip-install it, for every "
                            "agent's host") from None
    cls = getattr(module, attr, None)
    if not isinstance(cls, type):
        raise StrategyError(f"module {module_name!r} has no class {attr!r}")
    try:
        obj = cls()
    except Exception as exc:
        raise StrategyError(f"{name}() failed: {type(exc).__name__}: {exc}") from None
    if not callable(getattr(obj, "choose", None)):
        raise StrategyError(f"{name} has no method choose(view, rng)")
    return obj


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
