"""The world's physics and sensing: pymunk bodies, laser, odometry, rendezvous, truth.

`WorldSim` is the world server's state with no I/O: `sense(k)` builds robot k's `Sense`
for the current tick, `step(cmds)` drives every alive robot along its commanded heading
for dt simulated seconds and advances the tick. A robot with no command this tick (dead,
frozen or late) stands still; a dead robot stays in the space as an obstacle.
The laser samples at most `LASER_PERIOD` apart: an iteration longer than that scans
along the held command too, and the next sense carries those scans (its `sweep`).
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass

import numpy as np
import pymunk
from msgspec import UNSET

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.integration import IntegrationSchedule, plan_shares
from swarm.core.maps import beam_angles
from swarm.core.messages import Cmd, RobotTruth, Scan, Sense, Truth
from swarm.core.seeding import world_rng
from swarm.core.sensing import Odometry, radio_links, rendezvous
from swarm.core.settings import Settings
from swarm.core.world import World, ray_cast, start_poses

WALL = 1
ROBOT = 2
MAX_SUBSTEP = 0.025  # [m] robots move at most this far per physics substep
MAX_SUBTURN = 0.05  # [rad] an arc turn (turn_profile=arc) turns at most this per substep
WALL_RADIUS = 0.02  # [m] half thickness of a wall segment in the physics
LASER_PERIOD = 0.1  # [s] of simulated time between two scans at most (Stage's step)


def laser_scans(dt: float) -> int:
    """Scans per iteration of `dt` [s]: the sense's own, and the sweep's along the command."""
    return max(1, math.ceil(dt / LASER_PERIOD - 1e-9))


@dataclass
class RobotBody:
    id: int
    body: pymunk.Body
    shape: pymunk.Circle
    start: Pose2D
    odometry: Odometry
    alive: bool = True
    collided: bool = False
    collisions: int = 0


class WorldSim:
    """Physics and sensing of one run; deterministic for a given seed and command stream."""

    def __init__(self, settings: Settings, world: World):
        self.settings = settings
        self.world = world
        self.rng = world_rng(settings.seed)
        self.t = 0
        self.angles = beam_angles(settings)
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        for x0, y0, x1, y1 in world.all_walls:
            seg = pymunk.Segment(self.space.static_body, (x0, y0), (x1, y1), WALL_RADIUS)
            seg.collision_type = WALL
            seg.friction = 0.0
            self.space.add(seg)
        self.space.on_collision(ROBOT, None, begin=self._on_contact)
        starts = start_poses(world, settings.robots, settings.robot_radius, self.rng)
        self.robots: dict[int, RobotBody] = {}
        for k, p in enumerate(starts):
            body = pymunk.Body(1.0, float("inf"))
            body.position = (p.x, p.y)
            body.angle = p.theta
            shape = pymunk.Circle(body, settings.robot_radius)
            shape.collision_type = ROBOT
            shape.friction = 0.0
            shape.robot_id = k
            self.space.add(body, shape)
            self.robots[k] = RobotBody(k, body, shape, p, Odometry(p))
            self.robots[k].odometry.update(p)
        self.walls = world.all_walls
        self._poses: tuple[int, dict[int, Pose2D]] | None = None  # (tick, poses) cache
        # per robot, the scans of the last step along its command: the next sense's sweep
        self.sweeps: dict[int, list[Scan]] = {}
        # Algorithm 1's share schedule, one per robot, owned here (docs/design.md, the tick)
        self.schedules = {k: IntegrationSchedule.from_settings(settings) for k in self.robots}

    # -- contacts ---------------------------------------------------------------------
    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        for shape in arbiter.shapes:
            k = getattr(shape, "robot_id", None)
            if k is not None and not self.robots[k].collided:
                self.robots[k].collided = True
                self.robots[k].collisions += 1

    # -- state ------------------------------------------------------------------------
    def true_pose(self, k: int) -> Pose2D:
        b = self.robots[k].body
        return Pose2D(float(b.position.x), float(b.position.y), wrap_angle(float(b.angle)))

    def alive(self) -> set[int]:
        return {k for k, r in self.robots.items() if r.alive}

    def set_alive(self, k: int, alive: bool) -> None:
        """A dead robot halts where it is and stays as an obstacle."""
        r = self.robots[k]
        r.alive = alive
        if not alive:
            r.body.velocity = (0.0, 0.0)

    # -- sensing ----------------------------------------------------------------------
    def scan(self, k: int, poses: dict[int, Pose2D] | None = None) -> np.ndarray:
        """Laser ranges [m] (float32) of robot k, other robots included as discs.

        `poses`: every robot's true pose this tick, when the caller has them already
        (reading a pymunk body's pose is slow enough to matter at 20 robots).
        """
        if poses is None:
            poses = self.poses()
        p = poses[k]
        circles = np.array([[poses[j].x, poses[j].y, self.settings.robot_radius]
                            for j in sorted(self.robots) if j != k]).reshape(-1, 3)
        n = self.angles.size
        ranges = ray_cast(self.walls, np.tile([p.x, p.y], (n, 1)), p.theta + self.angles,
                          self.settings.laser_range, circles if circles.size else None)
        if self.settings.noise and self.settings.range_noise > 0:
            ranges = ranges + self.rng.normal(0.0, self.settings.range_noise, n)
        return np.clip(ranges, 0.0, self.settings.laser_range).astype(np.float32)

    def poses(self) -> dict[int, Pose2D]:
        """Every robot's true pose at the current tick (read from pymunk once per tick)."""
        if self._poses is None or self._poses[0] != self.t:
            self._poses = (self.t, {k: self.true_pose(k) for k in self.robots})
        return self._poses[1]

    def sense_all(self) -> dict[int, Sense]:
        """Every alive robot's `Sense` for the current tick (noise drawn in id order)."""
        poses = self.poses()
        alive = self.alive()
        noisy = self.settings.noise
        nbs = rendezvous(poses, alive, self.settings.radius, self.rng if noisy else None,
                         self.settings.range_noise, self.settings.bearing_noise)
        final = self.t >= self.settings.iterations - 1
        if self.settings.integration:
            plan = plan_shares(self.t, nbs, self.schedules, self.settings.radius)
            share_to, await_from = plan.share_to, plan.await_from
        else:
            share_to = await_from = {}
        out = {}
        for k in sorted(alive):
            r = self.robots[k]
            e = r.odometry.estimate
            sweep = self.sweeps.get(k)
            out[k] = Sense(t=self.t, robot=k, pose=(e.x, e.y, e.theta),
                           ranges=self.scan(k, poses), neighbours=nbs[k], collided=r.collided,
                           final=final, share_to=share_to.get(k, ()),
                           await_from=await_from.get(k, ()),
                           sweep=tuple(sweep) if sweep else UNSET)
        return out

    def truth(self) -> Truth:
        poses = self.poses()
        alive = self.alive()
        sectors = self.world.sector_of(np.array([[p.x, p.y] for p in poses.values()]))
        robots = tuple(RobotTruth(k, p.x, p.y, p.theta, k in alive, int(sec),
                                  self.robots[k].collided)
                       for (k, p), sec in zip(poses.items(), sectors, strict=True))
        starts = tuple((k, r.start.x, r.start.y, r.start.theta) for k, r in self.robots.items())
        links = tuple(radio_links(poses, alive, self.settings.radius))
        return Truth(t=self.t, robots=robots, starts=starts, links=links)

    # -- motion -----------------------------------------------------------------------
    def step(self, cmds: dict[int, Cmd], speeds: dict[int, float] | None = None) -> None:
        """Drive each commanded robot for dt (at `speeds[k]`, default `speed`); others
        stand still. Then tick t+1."""
        s = self.settings
        speed = {k: s.speed if speeds is None else speeds.get(k, s.speed) for k in self.robots}
        for r in self.robots.values():
            r.collided = False
        velocity: dict[int, tuple[float, float]] = {}
        turns: dict[int, float] = {}
        for k, r in self.robots.items():
            cmd = cmds.get(k)
            if cmd is None or not r.alive or cmd.still:
                velocity[k] = (0.0, 0.0)
                continue
            # the command is a heading in the robot's own frame: turn by its difference to
            # the odometry heading, so that odometry drift is the robot's own problem
            turn = wrap_angle(cmd.heading - r.odometry.estimate.theta)
            if s.turn_profile == "arc":
                turns[k] = turn
            else:
                r.body.angle = wrap_angle(float(r.body.angle) + turn)
            velocity[k] = (speed[k] * math.cos(r.body.angle), speed[k] * math.sin(r.body.angle))
        substeps = max(1, math.ceil(s.speed * s.dt / MAX_SUBSTEP))
        if turns:  # spread each turn over the substeps, heading updated at each one's middle
            substeps = max(substeps, math.ceil(max(abs(v) for v in turns.values()) / MAX_SUBTURN))
        scans = laser_scans(s.dt)
        substeps = scans * math.ceil(substeps / scans)  # whole substeps between two scans
        per = substeps // scans
        h = s.dt / substeps
        noise = s.odom_noise if s.noise else 0.0
        # the robots that hold a command (moving or standing still for a merge) keep scanning
        sweeping = [k for k in sorted(self.robots) if scans > 1 and self.robots[k].alive
                    and cmds.get(k) is not None]
        self.sweeps = {}
        touched = {k: r.collisions for k, r in self.robots.items()}
        for i in range(substeps):
            for k, r in self.robots.items():
                if k in turns:
                    a = float(r.body.angle) + turns[k] / substeps * (0.5 if i == 0 else 1.0)
                    r.body.angle = wrap_angle(a)
                    velocity[k] = (speed[k] * math.cos(a), speed[k] * math.sin(a))
                if s.contact == "stop" and r.collisions > touched[k]:
                    velocity[k] = (0.0, 0.0)  # stalled for the rest of the iteration
                r.body.velocity = velocity[k]
                r.body.angular_velocity = 0.0
            self.space.step(h)
            if sweeping and (i + 1) % per == 0 and i + 1 < substeps:
                self._sweep(sweeping, noise)
        for k, r in self.robots.items():
            if k in turns:  # the last half substep of the turn
                r.body.angle = wrap_angle(float(r.body.angle) + turns[k] / substeps * 0.5)
        poses = {}
        for k, r in self.robots.items():
            r.body.velocity = (0.0, 0.0)
            poses[k] = self.true_pose(k)
            r.odometry.update(poses[k], self.rng if noise > 0 else None, noise)
        self.t += 1
        self._poses = (self.t, poses)

    def _sweep(self, robots: list[int], noise: float) -> None:
        """A scan of each of `robots` in the middle of a step, at its odometry pose then."""
        poses = {k: self.true_pose(k) for k in self.robots}
        for k in robots:
            r = self.robots[k]
            e = r.odometry.update(poses[k], self.rng if noise > 0 else None, noise)
            self.sweeps.setdefault(k, []).append(
                Scan(pose=(e.x, e.y, e.theta), ranges=self.scan(k, poses)))

    # -- checkpoints ------------------------------------------------------------------
    def checkpoint(self) -> bytes:
        """Tick, bodies, odometry and RNG state, to resume after a restart."""
        state = {
            "t": self.t,
            "rng": self.rng.bit_generator.state,
            "robots": {k: {"pos": tuple(r.body.position), "angle": float(r.body.angle),
                           "odometry": (r.odometry.estimate, r.odometry.last_true),
                           "alive": r.alive, "collisions": r.collisions}
                       for k, r in self.robots.items()},
            "schedules": {k: dict(sc.last) for k, sc in self.schedules.items()},
        }
        if self.sweeps:  # the next sense's sweep
            state["sweeps"] = {k: [(sc.pose, sc.ranges) for sc in v]
                               for k, v in self.sweeps.items()}
        return pickle.dumps({"version": 1, "state": state})

    def restore(self, blob: bytes) -> None:
        data = pickle.loads(blob)
        if not isinstance(data, dict) or data.get("version") != 1:
            raise ValueError("not a swarm-map world checkpoint (version 1)")
        st = data["state"]
        self._poses = None
        self.t = st["t"]
        self.rng.bit_generator.state = st["rng"]
        for k, rs in st["robots"].items():
            r = self.robots[k]
            r.body.position = rs["pos"]
            r.body.angle = rs["angle"]
            r.odometry.estimate, r.odometry.last_true = rs["odometry"]
            r.alive = rs["alive"]
            r.collisions = rs["collisions"]
            self.space.reindex_shapes_for_body(r.body)
        for k, last in st.get("schedules", {}).items():
            self.schedules[k].last = dict(last)
        self.sweeps = {k: [Scan(pose=pose, ranges=ranges) for pose, ranges in v]
                       for k, v in st.get("sweeps", {}).items()}
