"""IAS-SS steering (paper equations 1-2, docs/design.md, maps) and the uniform strategy.

Per iteration a robot samples the pheromone in S equal angle intervals over [-90, +90] deg
of its heading, at distance R_D or at the laser hit when an obstacle is nearer; U is the
30 % of intervals with the least pheromone, V 10 % drawn uniformly from the rest, and the
turn A* is drawn with P(s) = (1 - tau_s) / sum over U u V of (1 - tau). The heading then
moves by gamma * A*.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from swarm.core import kernels
from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.maps import PheromoneMap, beam_step
from swarm.core.settings import Settings


def interval_angles(intervals: int) -> np.ndarray:
    """Centre angle [rad] of each of S equal intervals over [-pi/2, +pi/2]."""
    width = math.pi / intervals
    return -math.pi / 2 + (np.arange(intervals) + 0.5) * width


@functools.lru_cache(maxsize=8)
def _centres(intervals: int) -> tuple[float, ...]:
    return tuple(float(a) for a in interval_angles(intervals))


def draw_index(p: np.ndarray, rng: np.random.Generator) -> int:
    """An index drawn with probabilities `p` (non-negative, summing to 1): the same draw,
    from the same one uniform number, as `rng.choice(p.size, p=p)`, without its checks of
    `p` (tested), which cost more than the draw."""
    cdf = p.cumsum()
    cdf /= cdf[-1]
    return int(cdf.searchsorted(rng.random(), side="right"))


@functools.lru_cache(maxsize=8)
def _arcs(intervals: int, arc_samples: int, a0: float, da: float, beams: int
          ) -> tuple[np.ndarray, np.ndarray]:
    """The S x K body-frame angles of the arc points and the beam nearest each."""
    width = math.pi / intervals
    offsets = ((np.arange(arc_samples) + 0.5) / arc_samples - 0.5) * width
    ang = interval_angles(intervals)[:, None] + offsets[None, :]
    beam = np.clip(np.rint((ang - a0) / da).astype(np.int64), 0, beams - 1)
    ang.setflags(write=False)
    beam.setflags(write=False)
    return ang, beam


def sample_points(pose: Pose2D, ranges: np.ndarray, beam_angles: np.ndarray,
                  settings: Settings) -> np.ndarray:
    """Points (S, K, 2) in the map frame at which each interval's pheromone is read.

    K points spread evenly over each interval's arc, at R_D or at the laser's hit distance
    along the nearest beam when that is nearer.
    """
    s = settings
    ranges = read_ranges(ranges, s)
    ang, beam = _arcs(s.intervals, s.arc_samples, *beam_step(beam_angles), len(beam_angles))
    rng = np.clip(np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=s.laser_range),
                  0.0, s.laser_range)
    dist = np.minimum(rng[beam], s.sense_radius)
    world_ang = pose.theta + ang
    pts = np.empty(ang.shape + (2,))
    pts[..., 0] = pose.x + dist * np.cos(world_ang)
    pts[..., 1] = pose.y + dist * np.sin(world_ang)
    return pts


def read_ranges(ranges: np.ndarray, settings: Settings) -> np.ndarray:
    """The ranges the read points are placed by (`read_point`): the laser's own ('hit'),
    shortened by `read_margin` where the beam hit something ('margin'), or all at the
    laser's maximum so that every point lies at R_D ('rd')."""
    s = settings
    if s.read_point == "hit":
        return ranges
    r = np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=s.laser_range)
    if s.read_point == "rd":
        return np.full_like(r, s.laser_range)
    hit = r < s.laser_range - 1e-9
    return np.where(hit, np.maximum(r - s.read_margin, 0.0), r)


def sample_pheromone(pmap: PheromoneMap, t: int, pose: Pose2D, ranges: np.ndarray,
                     beam_angles: np.ndarray, settings: Settings) -> np.ndarray:
    """Mean tau of each of the S intervals (step 1 of docs/design.md, maps): the points of
    `sample_points`, read and averaged in one compiled pass."""
    s = settings
    ranges = read_ranges(ranges, s)
    ang, beam = _arcs(s.intervals, s.arc_samples, *beam_step(beam_angles), len(beam_angles))
    grid = pmap.grid
    pmap.stamp.match_layout(grid)
    ox, oy = grid.origin_cell
    return kernels.sample_intervals(grid.data, pmap.stamp.data, ox, oy, grid.cell_size,
                                    pose.x, pose.y, pose.theta, ang, beam,
                                    np.asarray(ranges, dtype=np.float64), s.laser_range,
                                    s.sense_radius, t, pmap.table, pmap.keep, s.tau0)


@dataclass(frozen=True)
class Turn:
    """A steering decision: the chosen interval, its angle A* and the subsets."""

    index: int
    angle: float  # A* [rad], body frame
    u: np.ndarray  # interval indices in U
    v: np.ndarray  # interval indices in V
    p: np.ndarray  # probabilities over concat(u, v)


def subset_sizes(intervals: int, settings: Settings) -> tuple[int, int]:
    """|U| and |V| for S intervals (at least one in U)."""
    nu = max(1, int(round(settings.u_fraction * intervals)))
    nv = min(intervals - nu, int(round(settings.v_fraction * intervals)))
    return nu, nv


def choose_turn(tau: np.ndarray, rng: np.random.Generator, settings: Settings) -> Turn:
    """IAS-SS: draw A* from U u V with P(s) proportional to 1 - tau_s (equation 1), or
    take the most probable candidate (`choice`=argmax; the first on a tie)."""
    tau = np.asarray(tau, dtype=np.float64)
    n = tau.size
    nu, nv = subset_sizes(n, settings)
    order = np.argsort(tau, kind="stable")  # ties broken by interval index
    u = order[:nu]
    rest = np.sort(order[nu:])
    v = rng.choice(rest, size=nv, replace=False) if nv else rest[:0]
    cand = np.concatenate([u, v])
    weight = np.clip(1.0 - tau[cand], 0.0, None)
    total = weight.sum()
    p = weight / total if total > 0 else np.full(cand.size, 1.0 / cand.size)
    if settings.choice == "argmax":
        pick = int(cand[int(np.argmax(p))])
    else:
        pick = int(cand[draw_index(p, rng)])
    return Turn(pick, _centres(n)[pick], u, v, p)


def uniform_turn(rng: np.random.Generator, settings: Settings) -> Turn:
    """The uniform strategy: A* drawn uniformly from the S intervals."""
    n = settings.intervals
    pick = int(rng.integers(n))
    empty = np.zeros(0, dtype=np.intp)
    return Turn(pick, _centres(n)[pick], empty, empty, np.zeros(0))


def steer(heading: float, turn_angle: float, gamma: float) -> float:
    """Equation 2: theta(t) = theta(t-1) + gamma A*, wrapped to [-pi, pi)."""
    return wrap_angle(heading + gamma * turn_angle)


def turn_of(turn_angle: float, settings: Settings) -> float:
    """The heading change [rad] of one iteration for A* (`steering`)."""
    s = settings
    if s.steering == "rate":
        return s.gamma * turn_angle * s.dt
    return s.gamma * turn_angle


def reflex(ranges: np.ndarray, beam_angles: np.ndarray, settings: Settings) -> float | None:
    """The wall reflex's heading change [rad] this iteration, or None when no range in the
    front cone is below `reflex_distance`: a turn at `reflex_rate` towards the side whose
    mean range is longer (left on a tie)."""
    s = settings
    if s.reflex_distance <= 0:
        return None
    r = np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=s.laser_range)
    cone = np.abs(beam_angles) <= math.radians(s.reflex_cone)
    if not (r[cone] < s.reflex_distance).any():
        return None
    left = float(r[beam_angles > 0].mean())
    right = float(r[beam_angles < 0].mean())
    sign = 1.0 if left >= right else -1.0
    return sign * math.radians(s.reflex_rate) * s.dt
