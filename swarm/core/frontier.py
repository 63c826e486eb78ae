"""Nearest-frontier exploration (Yamauchi 1997; explore_lite's strategy), with no pheromone.

The robot plans on its own occupancy grid (log-odds: < 0 free, > 0 occupied, 0 unknown),
shares merged in, to the nearest *reachable* frontier: a free cell beside unknown space.
1. Unknown space is the unknown cells after a 3 x 3 opening, so that the one-cell gaps a
   scan leaves between diverging beams are not frontiers; frontier regions smaller than
   MIN_FRONTIER cells are dropped.
2. Occupied cells are inflated by the robot radius plus one cell (a square of that
   half-width); the robot plans over the free cells outside that (and, to get away from a wall it is close to, over the free
   cells around its own).
3. Dijkstra from the robot's cell over the 8-connected passable cells (step 1 or sqrt 2):
   the goal is the frontier cell with the shortest path, not the nearest in a straight
   line, and the path is the predecessor chain back to the robot.
The robot heads for the path cell LOOKAHEAD cells ahead of the one nearest to it; the turn
A* is that bearing in the body frame, within [-90, +90] deg like IAS-SS's, and the
`steering` setting applies to it. It plans again every REPLAN_EVERY ticks, or once
REPLAN_MIN ticks have passed when the goal is reached, no longer a frontier, or its path
is blocked. With no frontier left it steers by IAS-SS, and looks again every
RECHECK_EVERY ticks (a merged map may bring new frontiers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.strategy import IasSteering, View

MIN_FRONTIER = 5  # [cells] smallest frontier region worth a trip
LOOKAHEAD = 8  # [cells] how far along the path the robot aims
REPLAN_EVERY = 10  # [ticks] longest a plan is followed
REPLAN_MIN = 3  # [ticks] shortest gap between two plans
RECHECK_EVERY = 50  # [ticks] how often a robot steering by IAS-SS looks for frontiers again
REACHED = 3.0  # [cells] this near the goal, it is reached
NEAR = 120.0  # [cells] the first, bounded search for a frontier
STEPS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))  # (dy, dx)
STEP_COST = np.hypot(*np.array(STEPS, dtype=np.float64).T)  # [cells]


@dataclass(frozen=True)
class FrontierPlan:
    """A goal and the path to it, in the map's global cell indices (ix, iy)."""

    goal: tuple[int, int]
    path: np.ndarray  # (n, 2) int64 cells from the robot's to the goal
    length: float  # [cells] the path's length


def plan_frontier(logodds: np.ndarray, origin_cell: tuple[int, int], start: tuple[int, int],
                  inflate: int, min_frontier: int = MIN_FRONTIER) -> FrontierPlan | None:
    """The nearest reachable frontier from cell `start` (global ix, iy) of the log-odds
    array `logodds[iy, ix]` whose [0, 0] is global cell `origin_cell`; None if none."""
    from scipy import ndimage
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    lo = np.asarray(logodds)
    known = lo != 0
    if not known.any():
        return None
    # crop to the known cells, with a border of unknown ones around them
    rows = np.flatnonzero(known.any(axis=1))
    cols = np.flatnonzero(known.any(axis=0))
    pad = 2
    lo = np.pad(lo[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1], pad)
    ox, oy = origin_cell[0] + cols[0] - pad, origin_cell[1] + rows[0] - pad
    sx, sy = start[0] - ox, start[1] - oy
    h, w = lo.shape
    if not (0 <= sx < w and 0 <= sy < h):
        return None
    free, occupied, unknown = lo < 0, lo > 0, lo == 0
    # 3 x 3 opening of the unknown cells (separable min and max filters: the border counts
    # as unknown, being unknown)
    wide = ndimage.maximum_filter(ndimage.minimum_filter(unknown, 3, mode="constant", cval=1),
                                  3, mode="constant", cval=0)
    beside = np.zeros_like(wide)  # 4-neighbours of the wide unknown cells
    beside[1:] |= wide[:-1]
    beside[:-1] |= wide[1:]
    beside[:, 1:] |= wide[:, :-1]
    beside[:, :-1] |= wide[:, 1:]
    frontier = free & beside
    # inflation by a square of half-width `inflate`: separable, and no thinner than a disc
    passable = free & ~ndimage.maximum_filter(occupied, 2 * inflate + 1, mode="constant",
                                              cval=0)
    r = inflate + 1
    near = (slice(max(sy - r, 0), sy + r + 1), slice(max(sx - r, 0), sx + r + 1))
    passable[near] |= free[near] & ~occupied[near]
    passable[sy, sx] = True
    frontier &= passable
    square = np.ones((3, 3), dtype=bool)
    labels, n = ndimage.label(frontier, square)
    if n == 0:
        return None
    sizes = np.bincount(labels.ravel())
    frontier &= sizes[labels] >= min_frontier
    # 8-connected graph of the passable cells, numbered row-major among themselves, built
    # as CSR rows directly (each cell's neighbours in a fixed order)
    node = np.full((h + 2, w + 2), -1, dtype=np.int64)
    cells = np.flatnonzero(passable)
    m = cells.size
    inner = node[1:-1, 1:-1]
    inner[passable] = np.arange(m)
    cy, cx = cells // w + 1, cells % w + 1
    nbr = np.stack([node[cy + dy, cx + dx] for dy, dx in STEPS], axis=1)  # (m, 8)
    ok = nbr >= 0
    indptr = np.concatenate([[0], np.cumsum(ok.sum(axis=1))])
    graph = csr_matrix((np.broadcast_to(STEP_COST, nbr.shape)[ok], nbr[ok], indptr),
                       shape=(m, m))
    s = int(inner[sy, sx])
    goal_mask = frontier.ravel()[cells]
    for limit in (NEAR, np.inf):  # most plans find a frontier near, for a fraction of the work
        dist, pred = dijkstra(graph, directed=True, indices=s, return_predecessors=True,
                              limit=limit)
        # a frontier the robot stands at is no goal: the one it faces away from is
        cand = np.flatnonzero(goal_mask & np.isfinite(dist) & (dist > REACHED))
        if cand.size:
            break
    else:
        return None
    goal = int(cand[np.argmin(dist[cand])])  # the first of the nearest, row-major
    chain = [goal]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    flat = cells[np.array(chain[::-1], dtype=np.int64)]
    path = np.stack([flat % w + ox, flat // w + oy], axis=1)
    return FrontierPlan((int(path[-1, 0]), int(path[-1, 1])), path, float(dist[goal]))


class FrontierStrategy:
    """`--strategy frontier`: follow a path to the nearest reachable frontier; IAS-SS when
    none is left. Its goal, path and counts are its state, and so the checkpoint's."""

    reads_occupancy = True

    def __init__(self) -> None:
        self.goal: tuple[int, int] | None = None
        self.path: np.ndarray | None = None  # (n, 2) global cells
        self.progress = 0  # index of the path cell last nearest to the robot
        self.planned_at: int | None = None  # tick of the last plan
        self.fallback = False  # no frontier at the last plan: IAS-SS steers
        # fallback_at, while IAS-SS steers: the tick since which no frontier was found
        self.stats: dict[str, int] = {"plans": 0, "fallback_ticks": 0}
        self.ias = IasSteering()

    def choose(self, view: View, rng: np.random.Generator) -> float:
        """The turn A* towards the planned path (planning again when due), or IAS-SS's
        turn while no frontier is left."""
        grid = view.maps.occupancy.grid
        c = grid.cell_size
        px, py = view.pose.x / c, view.pose.y / c  # [cells]
        if self._due(view, px, py):
            self._plan(view, (math.floor(px), math.floor(py)))
        if self.fallback or self.path is None:
            self.stats["fallback_ticks"] += 1
            return self.ias.choose(view, rng)
        return self._follow(view.pose, px, py)

    def _due(self, view: View, px: float, py: float) -> bool:
        if self.planned_at is None:
            return True
        age = view.t - self.planned_at
        if self.fallback:
            return age >= RECHECK_EVERY
        if age >= REPLAN_EVERY:
            return True
        if age < REPLAN_MIN:
            return False
        assert self.goal is not None and self.path is not None
        gx, gy = self.goal
        if math.hypot(gx + 0.5 - px, gy + 0.5 - py) <= REACHED:
            return True
        grid = view.maps.occupancy.grid
        ahead = self.path[self.progress:self.progress + 2 * LOOKAHEAD]
        blocked = bool((grid.get(ahead[:, 0], ahead[:, 1]) > 0).any())
        around = grid.get(np.array([gx + 1, gx - 1, gx, gx]), np.array([gy, gy, gy + 1, gy - 1]))
        return blocked or not bool((around == 0).any())

    def _plan(self, view: View, cell: tuple[int, int]) -> None:
        grid = view.maps.occupancy.grid
        s = view.settings
        inflate = math.ceil(s.robot_radius / s.cell_size) + 1
        plan = plan_frontier(grid.data, grid.origin_cell, cell, inflate)
        self.planned_at = view.t
        self.stats["plans"] += 1
        self.progress = 0
        if plan is None:
            self.goal, self.path = None, None
            if not self.fallback:
                self.stats.setdefault("fallback_at", view.t)
            self.fallback = True
            return
        if self.fallback:  # frontiers again (a merge, or a way out found): not out for good
            del self.stats["fallback_at"]
        self.goal, self.path, self.fallback = plan.goal, plan.path, False

    def _follow(self, pose: Pose2D, px: float, py: float) -> float:
        path = self.path
        assert path is not None
        window = path[self.progress:self.progress + 4 * LOOKAHEAD]
        d = np.hypot(window[:, 0] + 0.5 - px, window[:, 1] + 0.5 - py)
        self.progress += int(np.argmin(d))
        tx, ty = path[min(self.progress + LOOKAHEAD, len(path) - 1)]
        if math.hypot(tx + 0.5 - px, ty + 0.5 - py) < 0.5:
            return 0.0
        bearing = math.atan2(ty + 0.5 - py, tx + 0.5 - px)
        half = math.pi / 2
        return min(max(wrap_angle(bearing - pose.theta), -half), half)
