"""Nearest-frontier exploration (swarm/core/frontier.py), the strategy interface
(swarm/core/strategy.py) and its registry (swarm/core/strategy_registry.py): the planner's
goal is the nearest *reachable* frontier, the strategy falls back to IAS-SS with no
frontier left, its goal and path are part of the robot's checkpoint, and every name the
settings accept resolves to a strategy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.frontier import FrontierStrategy, plan_frontier
from swarm.core.geometry import Pose2D
from swarm.core.maps import RobotMap, beam_angles
from swarm.core.messages import Sense
from swarm.core.robot import RobotBrain
from swarm.core.settings import STRATEGIES, Settings, SettingsError
from swarm.core.strategy import IasSteering, StrategyError, View
from swarm.core.strategy_registry import BUILT_IN, load_strategy

pytestmark = pytest.mark.unit

FREE, WALL = -1.0, 2.0


def corridor() -> np.ndarray:
    """log-odds [iy, ix], 70 x 60 cells: a known hall x 2..41, y 10..56 with walls along
    its top and bottom, unknown left, right and outside; a wall at x = 27 from the bottom
    up to y = 42 splits it, open above. Robot at (24, 20), just left of that wall."""
    lo = np.zeros((70, 60), dtype=np.float32)
    lo[10:57, 2:42] = FREE
    lo[9, 2:42] = WALL
    lo[57, 2:42] = WALL
    lo[9:43, 27] = WALL
    return lo


def test_the_goal_is_the_nearest_reachable_frontier_not_the_nearest_in_a_line():
    lo = corridor()
    start = (24, 20)
    plan = plan_frontier(lo, (0, 0), start, inflate=4)
    assert plan is not None
    # in a straight line the nearest frontier is the right edge (x = 41, 17 cells away,
    # behind the wall); the left edge (x = 2) is 22 cells away and has no wall between
    assert math.hypot(41 - start[0], 0) < math.hypot(2 - start[0], 0)
    gx, gy = plan.goal
    assert gx == 2, plan.goal  # the left edge
    assert plan.length == pytest.approx(22.0, abs=1.0)
    # the path runs from the robot to the goal through free cells only, in 8-steps
    path = plan.path
    assert tuple(path[0]) == start and tuple(path[-1]) == plan.goal
    assert (np.abs(np.diff(path, axis=0)).max(axis=1) == 1).all()
    assert (lo[path[:, 1], path[:, 0]] < 0).all()
    # with the left edge walled off too, the only frontier left is behind the wall: the
    # path goes round its end (above y = 42), not through it
    lo[10:57, 2] = WALL
    plan = plan_frontier(lo, (0, 0), start, inflate=4)
    assert plan is not None and plan.goal[0] == 41
    assert path_crosses_at(plan.path, 27).min() > 42
    assert plan.length > 2 * (42 - 20)


def path_crosses_at(path: np.ndarray, x: int) -> np.ndarray:
    return path[path[:, 0] == x, 1]


def test_the_plan_uses_global_cells_and_tiny_gaps_are_no_frontier():
    lo = corridor()
    lo[10:57, 2] = WALL  # the left edge walled off: only the right edge is a frontier
    shifted = plan_frontier(lo, (-100, 50), (-100 + 24, 50 + 20), inflate=4)
    plain = plan_frontier(lo, (0, 0), (24, 20), inflate=4)
    assert shifted is not None and plain is not None
    np.testing.assert_array_equal(shifted.path, plain.path + [-100, 50])
    # one unknown cell inside the known hall (a gap between two beams) is not a frontier
    lo[:, 41] = WALL
    lo[30, 10] = 0.0
    assert plan_frontier(lo, (0, 0), (24, 20), inflate=4) is None


def view_of(lo: np.ndarray, pose: Pose2D, t: int, s: Settings) -> View:
    maps = RobotMap(s)
    g = maps.occupancy.grid
    h, w = lo.shape
    g.ensure(0, 0, w - 1, h - 1)
    g.data[:h, :w] = lo
    ranges = np.full(s.laser_beams, s.laser_range, np.float32)
    return View(t=t, robot=0, maps=maps, pose=pose, ranges=ranges, beam_angles=beam_angles(s),
                settings=s)


def test_it_heads_for_the_goal_and_falls_back_to_ias_ss_with_no_frontier_left():
    s = Settings(strategy="frontier")
    c = s.cell_size
    pose = Pose2D(24.5 * c, 20.5 * c, 0.0)  # facing +x, the goal is behind (-x)
    st = FrontierStrategy()
    turn = st.choose(view_of(corridor(), pose, 0, s), np.random.default_rng(1))
    assert st.goal is not None and st.goal[0] == 2
    assert abs(turn) == pytest.approx(math.pi / 2)  # as far as A* turns: the goal is behind
    assert st.stats == {"plans": 1, "fallback_ticks": 0}
    # every frontier walled off: no goal, and the turn is IAS-SS's, drawn from the same rng
    closed = corridor()
    closed[10:57, 2] = WALL
    closed[10:57, 41] = WALL
    view = view_of(closed, pose, 10, s)
    got = st.choose(view, np.random.default_rng(7))
    assert got == IasSteering().choose(view, np.random.default_rng(7))
    assert st.goal is None and st.fallback
    assert st.stats == {"plans": 2, "fallback_ticks": 1, "fallback_at": 10}
    # it looks again only every RECHECK_EVERY ticks; frontiers found again (a merge
    # brought them) end the fallback, and fallback_at with it
    st.choose(view_of(corridor(), pose, 20, s), np.random.default_rng(7))
    assert st.fallback and st.stats["plans"] == 2
    st.choose(view_of(corridor(), pose, 60, s), np.random.default_rng(7))
    assert not st.fallback and st.goal is not None
    assert st.stats == {"plans": 3, "fallback_ticks": 2}


def sense(t: int, s: Settings) -> Sense:
    """A robot driving along +x in a 3 m wide corridor (walls at y = +-1.5 m)."""
    ang = beam_angles(s)
    with np.errstate(divide="ignore"):
        r = np.where(np.abs(np.sin(ang)) > 1e-6, 1.5 / np.abs(np.sin(ang)), s.laser_range)
    ranges = np.minimum(r, s.laser_range).astype(np.float32)
    return Sense(t=t, robot=0, pose=(0.05 * t, 0.0, 0.0), ranges=ranges, neighbours=(),
                 collided=False, final=False)


def test_goal_and_path_survive_a_checkpoint_bit_for_bit():
    s = Settings(robots=1, strategy="frontier", iterations=100)
    brain = RobotBrain(0, s)
    for t in range(14):
        brain.steer_first(sense(t, s))
        brain.settle()
    st = brain.strategy
    assert isinstance(st, FrontierStrategy) and st.goal is not None
    plans = st.stats["plans"]
    assert brain.counters.as_dict()["strategy.plans"] == plans >= 2
    resumed = RobotBrain.restore(brain.checkpoint())
    rs = resumed.strategy
    assert isinstance(rs, FrontierStrategy)
    assert (rs.goal, rs.planned_at, rs.progress) == (st.goal, st.planned_at, st.progress)
    np.testing.assert_array_equal(rs.path, st.path)
    for t in range(14, 30):  # both go on the same, through the next plans
        a = brain.steer_first(sense(t, s))
        b = resumed.steer_first(sense(t, s))
        brain.settle()
        resumed.settle()
        assert a == b
    assert brain.map.digest() == resumed.map.digest()
    np.testing.assert_array_equal(rs.path, st.path)
    assert rs.stats == st.stats and st.stats["plans"] > plans


@pytest.mark.parametrize("name", ["ias-ss", "uniform", "frontier", "mypkg.mod:Steer",
                                  "a:B", "pkg.sub_2.m:Class_1"])
def test_strategy_names_of_a_valid_form_are_accepted(name):
    assert Settings(strategy=name).strategy == name


@pytest.mark.parametrize("name", ["random", "", "pkg.mod", "pkg.mod:", ":Class",
                                  "pkg..mod:C", "pkg.mod:C.D", "1pkg:C", "pkg mod:C"])
def test_strategy_names_of_another_form_are_refused_naming_the_setting(name):
    with pytest.raises(SettingsError, match="setting 'strategy'"):
        Settings(strategy=name)
    with pytest.raises(SettingsError, match="strategy"):
        Settings().with_overrides([f"strategy={name}"])


def test_the_registry_builds_every_name_the_settings_accept():
    assert tuple(BUILT_IN) == STRATEGIES
    for name in STRATEGIES:
        assert callable(load_strategy(name).choose)
    assert load_strategy("ias-ss") is not load_strategy("ias-ss")  # a fresh object each


def test_loading_a_plugin_that_does_not_import_says_why():
    with pytest.raises(StrategyError, match="cannot import module 'no_such_pkg_xyz.mod'.*PYTHONPATH"):
        load_strategy("no_such_pkg_xyz.mod:Steer")
    with pytest.raises(StrategyError, match="no class 'Nope'"):
        load_strategy("swarm.core.strategy:Nope")
    with pytest.raises(StrategyError, match="no method choose"):
        load_strategy("swarm.core.settings:Settings")
    assert isinstance(load_strategy("swarm.core.frontier:FrontierStrategy"), FrontierStrategy)
