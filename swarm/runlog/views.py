"""A run's Foxglove views, derived from its decoded wire messages (docs/design.md, the log).

`Views` writes `/tf`, `/robot_<k>/scan`, the three map grids per robot, `/scene` and
`/log`, and the explored fraction per robot and for the team (`/robot_<k>/stats`,
`/team/stats`, JSON) on a `ChannelLog`. It is pure but for that log: the recorder process,
`swarm log views` and `swarm replay --serve` all derive their views here, through
`swarm.runlog.recording.Recorder`. Each robot's grids are canvases that a snapshot updates
tile by tile (`swarm.core.snapshot.TileCanvas`), and every message is serialised by
`swarm.runlog.view_bytes.ViewEncoder`.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import chain
from typing import Any, NamedTuple

import foxglove
import numpy as np

from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.keys import Topics
from swarm.core.maps import LAYERS, beam_angles
from swarm.core.messages import Event, MapSnapshot, Truth
from swarm.core.metrics import TraceSectors
from swarm.core.settings import MAX_ROBOTS, Settings
from swarm.core.snapshot import TileCanvas, decode_tile_blocks
from swarm.core.tiles import LAYER_DTYPES
from swarm.core.world import World
from swarm.runlog.view_bytes import GRID_TYPES, SCHEMAS, ViewEncoder
from swarm.runlog.view_modes import LIGHT, ViewOptions
from swarm.runlog.writer import ChannelLog

SCENE_WALLS_EVERY = 50  # ticks between repeats of the static scene (walls, sectors)
# the grids' field names and the values a cell holds where its layer has no tile
GRID_FIELDS = {"occupancy": "occupancy", "pheromone": "tau", "trace": "visited"}
GRID_FILL = {"occupancy": -1, "pheromone": np.nan, "trace": 0}
GRID_DTYPE = {"occupancy": np.dtype(np.int8), "pheromone": LAYER_DTYPES["pheromone"],
              "trace": LAYER_DTYPES["trace"]}
# `/robot_<k>/stats` and `/team/stats`: the explored fraction (docs/design.md, the log) at
# each map snapshot, for Foxglove's plots
STATS_SCHEMA = {
    "title": "swarm.Stats", "type": "object",
    "properties": {
        "tick": {"type": "integer", "description": "the tick of the map snapshot"},
        "explored": {"type": "number", "description": "sectors touched by the trace layer "
                     "(the robot's, or any robot's for the team), over all sectors"},
    },
}
MAX_PENDING = 256  # snapshots whose explored fraction waits for their robot's start
EVENT_LEVELS = {"rejected": "WARNING", "death": "WARNING", "late": "WARNING"}  # else INFO


def view_topics(robots: int) -> dict[str, foxglove.Schema | dict[str, Any]]:
    """The Foxglove topics of a run of `robots` robots: topic -> protobuf schema, or the
    JSON schema of a JSON topic."""
    topics: dict[str, foxglove.Schema | dict[str, Any]] = {
        Topics.TF: SCHEMAS["FrameTransforms"], Topics.SCENE: SCHEMAS["SceneUpdate"],
        Topics.LOG: SCHEMAS["Log"], Topics.TEAM_STATS: STATS_SCHEMA}
    for k in range(robots):
        topics[Topics.robot_view(k, "scan")] = SCHEMAS["LaserScan"]
        topics.update({Topics.robot_view(k, layer): SCHEMAS["Grid"] for layer in LAYERS})
        topics[Topics.robot_view(k, "stats")] = STATS_SCHEMA
    return topics


def occupancy_percent(logodds: np.ndarray) -> np.ndarray:
    """Log-odds -> int8 occupancy percent (ROS convention): -1 unknown (l == 0), else 0..100."""
    l_odds = np.asarray(logodds, dtype=np.float32)  # what the maps hold: no float64 pass
    p = np.clip(l_odds, -50.0, 50.0)
    np.negative(p, out=p)
    np.exp(p, out=p)
    p += 1.0
    np.divide(100.0, p, out=p)
    np.rint(p, out=p)
    np.clip(p, 0, 100, out=p)
    out = p.astype(np.int8)
    out[l_odds == 0.0] = -1
    return out


def tau_uint8(tau: np.ndarray) -> np.ndarray:
    """float32 tau (NaN unknown) -> the uint8 of light views: 0 unknown, else tau in 1/255
    steps, round(255 tau), at least 1 (a known cell never reads as unknown)."""
    v = np.multiply(tau, np.float32(255.0), dtype=np.float32)
    np.rint(v, out=v)
    np.clip(v, 1.0, 255.0, out=v)  # NaN stays NaN
    np.nan_to_num(v, copy=False, nan=0.0)
    return v.astype(np.uint8)


_DTYPE_OF: dict[int, np.dtype] = {number: dtype for dtype, number in GRID_TYPES.items()}


def grid_to_array(msg: Any) -> tuple[np.ndarray, tuple[float, float], float, str]:
    """A decoded foxglove.Grid of one layer, as the views write it, back to (array[iy, ix],
    origin_xy, cell_size, frame_id), exactly."""
    if len(msg.fields) != 1 or msg.fields[0].offset != 0:
        raise ValueError("grid_to_array reads single-field grids (one layer at offset 0)")
    dtype = _DTYPE_OF.get(msg.fields[0].type)
    if dtype is None:
        raise ValueError(f"grid field type {msg.fields[0].type} is not one the views log "
                         "(UINT8, INT8, FLOAT32)")
    width = msg.column_count
    if msg.cell_stride != dtype.itemsize or msg.row_stride != width * dtype.itemsize:
        raise ValueError(
            f"grid is not packed: cell_stride {msg.cell_stride}, row_stride {msg.row_stride}"
            f" for {width} columns of {dtype.itemsize} bytes")
    q = msg.pose.orientation
    if (q.x, q.y, q.z) != (0.0, 0.0, 0.0):
        raise ValueError("grid_to_array reads axis-aligned grids only (pose has a rotation)")
    if msg.cell_size.x != msg.cell_size.y:
        raise ValueError(f"grid cells are not square: {msg.cell_size.x} x {msg.cell_size.y}")
    if width == 0 or len(msg.data) % msg.row_stride:
        raise ValueError(f"grid data of {len(msg.data)} bytes is not whole rows of {width}")
    rows = len(msg.data) // msg.row_stride
    arr = np.frombuffer(msg.data, dtype=dtype).reshape(rows, width).copy()
    return arr, (msg.pose.position.x, msg.pose.position.y), msg.cell_size.x, msg.frame_id


def link_segments(msg: Truth) -> np.ndarray:
    """(n, 4) x0, y0, x1, y1 [m] of each radio link of a truth whose both robots it has
    (a robot listed twice is where it is listed last)."""
    if not msg.links:
        return np.empty((0, 4))
    row = {r.robot: i for i, r in enumerate(msg.robots)}
    row_of = np.full(MAX_ROBOTS, -1, dtype=np.int64)
    row_of[list(row)] = list(row.values())
    xy = np.array([(r.x, r.y) for r in msg.robots], dtype=np.float64).reshape(-1, 2)
    pairs = row_of[np.fromiter(chain.from_iterable(msg.links), dtype=np.int64,
                               count=2 * len(msg.links)).reshape(-1, 2)]
    pairs = pairs[(pairs >= 0).all(axis=1)]
    return np.concatenate((xy[pairs[:, 0]], xy[pairs[:, 1]]), axis=1)


class RobotNames(NamedTuple):
    """Robot k's view topics and frames, built once."""

    scan: str
    grids: dict[str, str]  # layer -> topic
    stats: str
    map_frame: str
    body_frame: str
    truth_frame: str

    @classmethod
    def of(cls, k: int) -> RobotNames:
        return cls(Topics.robot_view(k, "scan"),
                   {layer: Topics.robot_view(k, layer) for layer in LAYERS},
                   Topics.robot_view(k, "stats"), f"robot_{k}/map", f"robot_{k}",
                   f"robot_{k}/truth")


class RobotGrids:
    """What the views keep of one robot's map: a canvas per layer (the grids they log)
    and the trace tiles with their sectors (its explored fraction)."""

    def __init__(self, s: Settings):
        keep = {"pheromone": 1.0 - s.rho}
        self.canvases = {layer: TileCanvas(s.tile_cells, s.cell_size, GRID_DTYPE[layer],
                                           GRID_FILL[layer], keep.get(layer, 1.0))
                         for layer in LAYERS}
        self.trace: dict[tuple[int, int], np.ndarray] = {}
        self.sectors = TraceSectors()

    def clear(self) -> None:
        for canvas in self.canvases.values():
            canvas.clear()
        self.trace = {}  # the sectors' cache sees the keyframe itself, and keeps what it can


# robot, tick, log time, keyframe, the trace tiles it sent, the trace layer after it
PendingStats = tuple[int, int, int, bool, set[tuple[int, int]], dict[tuple[int, int], np.ndarray]]
Scan = tuple[int, int, tuple[float, float, float], np.ndarray]  # `Sense.decode_scan`


class Views:
    """The Foxglove views of one run (its settings and world, None if its world did not
    parse), written on `log` as its messages come, as `options` say (light or full);
    `finish` once the run's messages are all in."""

    def __init__(self, log: ChannelLog, settings: Settings, world: World | None,
                 options: ViewOptions | None = None,
                 reject: Callable[[MessageError], None] | None = None):
        self.w = log
        self.settings = settings
        self.world = world
        self.options = options if options is not None else LIGHT
        self.every = self.options.interval(settings)
        self.reject = reject
        # robot -> the `every`-tick window of its last grids; -> its snapshots (with their
        # log times) whose grids wait for the next window or `finish`
        self._window: dict[int, int] = {}
        self._queued: dict[int, list[tuple[MapSnapshot, int]]] = {}
        ang = beam_angles(settings)
        self.enc = ViewEncoder(settings.cell_size, (float(ang[0]), float(ang[-1])))
        if world is not None:
            self.enc.set_static(world.all_walls, [world.sector_bounds(i)
                                                  for i in range(world.n_sectors)])
        self.grids: dict[int, RobotGrids] = {}
        self.starts: dict[int, Pose2D] = {}
        self.estimates: dict[int, tuple[int, float, float, float]] = {}  # k -> (t, pose)
        self._names: dict[int, RobotNames] = {}
        # snapshots whose explored fraction waits for the robot's start (`_stats`)
        self._pending: list[PendingStats] = []

    def declare(self) -> None:
        """Create every view channel of the run, so that a live client can subscribe from
        the start."""
        for topic, schema in view_topics(self.settings.robots).items():
            self.w.declare(topic, schema)

    def names(self, k: int) -> RobotNames:
        names = self._names.get(k)
        if names is None:
            names = self._names[k] = RobotNames.of(k)
        return names

    def sense(self, scan: Scan, ns: int) -> None:
        t, k, pose, ranges = scan
        self.w.write_proto(self.names(k).scan, SCHEMAS["LaserScan"],
                           self.enc.laser_scan(k, ranges, ns), ns)
        # the pose estimate goes out with the tick's truth, which the world sends after
        # every sense of the tick: one /tf message per tick instead of one per robot more
        self.estimates[k] = (t, *pose)

    def event(self, msg: Event, ns: int) -> None:
        self.w.write_proto(Topics.LOG, SCHEMAS["Log"], self.enc.log(
            f"[{msg.kind}] {msg.text}", ns, level=EVENT_LEVELS.get(msg.kind, "INFO"),
            name=msg.source), ns)

    def truth(self, msg: Truth, ns: int) -> None:
        for k, x, y, th in msg.starts:
            if k not in self.starts:
                self.starts[k] = Pose2D(x, y, th)
        if self._pending:
            self._flush_stats()
        names = self.names
        tfs = [(names(k).map_frame, names(k).body_frame, x, y, th)
               for k, (t, x, y, th) in sorted(self.estimates.items()) if t == msg.t]
        tfs += [("world", names(k).map_frame, x, y, th) for k, x, y, th in msg.starts]
        tfs += [("world", names(r.robot).truth_frame, r.x, r.y, r.theta) for r in msg.robots]
        self.w.write_proto(Topics.TF, SCHEMAS["FrameTransforms"],
                           self.enc.frame_transforms(tfs, ns), ns)
        radius = self.settings.robot_radius
        robots = [(r.robot, r.x, r.y, r.theta, radius, r.alive) for r in msg.robots]
        static = self.world is not None and msg.t % SCENE_WALLS_EVERY == 0
        links = link_segments(msg)
        self.w.write_proto(Topics.SCENE, SCHEMAS["SceneUpdate"], self.enc.scene_update(
            ns, static=static, robots=robots, links=links), ns)

    def map(self, msg: MapSnapshot, ns: int) -> None:
        """Robot k's grids and explored fraction after its snapshot: at once in full views;
        in light views with its first snapshot in each `every`-tick window and its final
        one, the snapshots between kept undecoded till then (those before a keyframe are
        dropped unread: it re-sends every tile).

        A snapshot whose tiles do not decode is left out (its error goes to `reject`, or
        is raised as MessageError without one)."""
        k = msg.robot
        queue = self._queued.setdefault(k, [])
        if msg.keyframe:
            queue.clear()
        queue.append((msg, ns))
        if self._grids_due(k, msg.t):
            self._apply(k)

    def finish(self) -> None:
        """The grids of each robot's snapshots that wait for their window (light views), so
        that a robot's last grids are its final map however the run ended."""
        for k in sorted(k for k, queue in self._queued.items() if queue):
            self._apply(k)

    def _grids_due(self, k: int, t: int) -> bool:
        """Robot k's grids go out with its first snapshot in each `every`-tick window, and
        with the run's final one."""
        if self.every is None or t >= self.settings.iterations - 1:
            return True
        window = t // self.every
        if self._window.get(k) == window:
            return False
        self._window[k] = window
        return True

    def _apply(self, k: int) -> None:
        """Robot k's queued snapshots into its canvases, in order; then its grids and its
        explored fraction, once."""
        s = self.settings
        queue, self._queued[k] = self._queued[k], []
        grids = self.grids.get(k)
        if grids is None:
            grids = self.grids[k] = RobotGrids(s)
        changed: set[tuple[int, int]] = set()
        applied: list[tuple[MapSnapshot, int]] = []
        for msg, ns in queue:
            try:
                blocks = decode_tile_blocks(msg.tiles, s.tile_cells, s.max_message_bytes)
            except MessageError as err:
                if self.reject is None:
                    raise
                self.reject(err)
                continue
            if msg.keyframe:
                grids.clear()
                changed = set()
            for layer, (txs, tys, vals) in blocks.items():
                grids.canvases[layer].put(txs, tys, occupancy_percent(vals)
                                          if layer == "occupancy" else vals, msg.map_time)
            trace = blocks.get("trace")
            if trace is not None:
                txs, tys, vals = trace
                for i, key in enumerate(zip(txs.tolist(), tys.tolist(), strict=True)):
                    grids.trace[key] = vals[i]
                    changed.add(key)
            applied.append((msg, ns))
        if not applied:
            return
        last, ns = applied[-1]
        self._write_grids(k, grids, last.map_time, ns)
        self._stats(k, grids, changed, any(m.keyframe for m, _ in applied), last.t, ns)

    def _write_grids(self, k: int, grids: RobotGrids, map_time: int, ns: int) -> None:
        names = self.names(k)
        light = self.options.light
        for layer, canvas in grids.canvases.items():
            arr, corner = canvas.dense(map_time)
            if arr.size:
                if light and layer == "pheromone":
                    arr = tau_uint8(arr)
                self.w.write_proto(names.grids[layer], SCHEMAS["Grid"], self.enc.grid(
                    arr, frame_id=names.map_frame, origin_xy=corner, ns=ns,
                    field_name=GRID_FIELDS[layer]), ns)

    def _stats(self, k: int, grids: RobotGrids, changed: set[tuple[int, int]],
               keyframe: bool, t: int, ns: int) -> None:
        """`/robot_<k>/stats` and `/team/stats` after robot k's snapshots of tick `t` and
        before, which sent the trace tiles `changed` (every tile: `keyframe`)."""
        if self.world is None:
            return
        # what robot k's explored fraction needs is its start, from the world's truth of the
        # same tick, which may come after the snapshot: then the figure waits for it, so that
        # every snapshot has one whatever the order of arrival
        now = k in self.starts and not self._pending
        self._pending.append((k, t, ns, keyframe, changed,
                              grids.trace if now else dict(grids.trace)))
        # a robot whose start never comes (not in the run) keeps only its latest few; its
        # first figure is computed from its whole trace layer anyway
        del self._pending[:-MAX_PENDING]
        self._flush_stats()

    def _flush_stats(self) -> None:
        s, world = self.settings, self.world
        if world is None:
            return
        waiting: list[PendingStats] = []
        for k, t, ns, keyframe, changed, tiles in self._pending:
            start = self.starts.get(k)
            if start is None or any(w[0] == k for w in waiting):
                waiting.append((k, t, ns, keyframe, changed, tiles))
                continue
            grids = self.grids[k]
            frac = grids.sectors.explored(tiles, s.tile_cells, s.cell_size, changed, keyframe,
                                          start, world)
            self.w.write_json(self.names(k).stats, STATS_SCHEMA, {"tick": t, "explored": frac},
                              ns)
            team = [g.sectors.sectors for g in self.grids.values()
                    if g.sectors.sectors is not None]
            self.w.write_json(Topics.TEAM_STATS, STATS_SCHEMA,
                              {"tick": t, "explored": float(np.logical_or.reduce(team).mean())},
                              ns)
        self._pending = waiting
