"""The recorder process: every message of a run into one MCAP file (docs/design.md, the log).

Raw wire messages go byte for byte to `/zenoh/<key>` (msgpack, schema `swarm.<Type>`);
decoded ones also become Foxglove messages: `/tf`, `/robot_<k>/scan`, the three map grids
per robot, `/scene` and `/log`, and the explored fraction per robot and for the team
(`/robot_<k>/stats`, `/team/stats`, JSON). Log time is simulated time (t * dt), so a run's
log is the same whatever the machine's speed. The file is flushed at least once a
wall-clock second; a restarted recorder writes the next segment (`run.1.mcap`, ...).

The per-message work is kept small: a key's topic is looked up once, a message the views
do not read is not unpacked past its tick, a sense is checked only in what its scan needs,
each robot's grids are canvases that a snapshot updates tile by tile
(`swarm.core.snapshot.TileCanvas`), and the per-tick messages are serialised from cached
parts (`swarm.runlog.view_bytes`).

Without views (`views=False`, `swarm record --no-views`) only the wire channels, the
metadata and the attachment are written: everything that the summary, replay and the
experiments read. `derive_views` adds the Foxglove topics to such a log afterwards, exactly
as the recorder would have written them (`swarm log views`).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import foxglove
import msgpack
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.keys import Keys, Topics
from swarm.core.maps import LAYERS, beam_angles
from swarm.core.messages import (
    Event,
    FaultStep,
    MapSnapshot,
    Message,
    RunInfo,
    Sense,
    Status,
    Truth,
)
from swarm.core.metrics import TraceSectors
from swarm.core.settings import Settings
from swarm.core.snapshot import TileCanvas, decode_tile_blocks
from swarm.core.tiles import LAYER_DTYPES
from swarm.core.world import World, parse_world
from swarm.runlog import views as fg
from swarm.runlog.reader import BrokenLogError, check_segment, next_segment_path, segment_paths
from swarm.runlog.recover import RecoveryReport, recover
from swarm.runlog.view_bytes import ViewEncoder
from swarm.runlog.writer import RUN_METADATA, ChannelLog, RunWriter
from swarm.runtime.atomic import write_atomic
from swarm.runtime.live import LiveAddress, LiveServer

log = logging.getLogger("swarm.recorder")

SCHEMA_OF_KIND = {
    "sense": "swarm.Sense", "cmd": "swarm.Cmd",
    "share": "swarm.Share", "map": "swarm.MapSnapshot", "status": "swarm.Status",
    "busy": "swarm.Busy",
    "truth": "swarm.Truth", "events": "swarm.Event", "info": "swarm.RunInfo",
}
DECODERS: dict[str, type[Message]] = {
    "sense": Sense, "map": MapSnapshot, "status": Status, "truth": Truth, "events": Event,
    "info": RunInfo,
}
SCENE_WALLS_EVERY = 50  # ticks between repeats of the static scene (walls, sectors)
BATCH_S = 0.01  # [s] the recorder sleeps this long after each batch it writes
# the grids' field names and the values a cell holds where its layer has no tile
GRID_FIELDS = {"occupancy": "occupancy", "pheromone": "tau", "trace": "visited"}
GRID_FILL = {"occupancy": -1, "pheromone": np.nan, "trace": 0}
GRID_DTYPE = {"occupancy": np.dtype(np.int8), "pheromone": LAYER_DTYPES["pheromone"],
              "trace": LAYER_DTYPES["trace"]}
TEAM_STATS = "/team/stats"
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
MAX_ROUTES = 4096  # keys whose topic is remembered (a flood of made-up keys is not)
MAX_PENDING = 256  # snapshots whose explored fraction waits for their robot's start


def view_topics(robots: int) -> dict[str, type | dict]:
    """The Foxglove topics of a run of `robots` robots: topic -> protobuf class, or the
    JSON schema of a JSON topic."""
    topics: dict[str, type | dict] = {"/tf": FrameTransforms, "/scene": SceneUpdate,
                                      "/log": Log, TEAM_STATS: STATS_SCHEMA}
    for k in range(robots):
        topics[f"/robot_{k}/scan"] = LaserScan
        topics.update({f"/robot_{k}/{layer}": Grid for layer in LAYERS})
        topics[f"/robot_{k}/stats"] = STATS_SCHEMA
    return topics


def key_kind(stripped: str) -> str:
    """`robot/3/share/1` -> `share`; `world/truth` -> `truth`."""
    parts = stripped.split("/")
    if parts[0] == "robot" and len(parts) >= 3:
        return parts[2]
    return parts[-1]


class Route(NamedTuple):
    """Where a key's messages go: their raw topic, message kind and schema."""

    topic: str
    kind: str
    schema: str


def head_tick(payload: bytes) -> int | None:
    """The `t` of a msgpack map, read without unpacking the fields after it (a share's
    tiles); None when there is none."""
    try:
        unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(payload), 1))
        unpacker.feed(payload)
        for _ in range(min(unpacker.read_map_header(), 8)):
            if unpacker.unpack() == "t":
                t = unpacker.unpack()
                return t if type(t) is int else None
            unpacker.skip()
    except Exception:  # msgpack raises several unrelated types
        return None
    return None


# robot, tick, log time, keyframe, the trace tiles it sent, the trace layer after it
PendingStats = tuple[int, int, int, bool, set[tuple[int, int]], dict[tuple[int, int], np.ndarray]]


class RobotGrids:
    """What the recorder keeps of one robot's map: a canvas per layer (the grids it logs)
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


class Recorder:
    """Turns the run's messages into MCAP records; no I/O but the writer.

    `views=False`: the wire channels only (no Foxglove topics are built).
    """

    def __init__(self, writer: ChannelLog, keys: Keys, views: bool = True):
        self.w = writer
        self.keys = keys
        self.views = views
        self.settings: Settings | None = None
        self.world: World | None = None
        self.enc: ViewEncoder | None = None
        self.grids: dict[int, RobotGrids] = {}
        self.starts: dict[int, Pose2D] = {}
        self.estimates: dict[int, tuple[int, float, float, float]] = {}  # k -> (t, pose)
        self.dt = 0.1
        self.last_ns = 0
        self.ended = False
        self.started_wall: float | None = None
        self.ended_wall: float | None = None
        self.messages = 0
        self.rejected: dict[str, int] = {}
        self._routes: dict[str, Route] = {}
        # snapshots whose explored fraction waits for the robot's start (`_stats`)
        self._pending: list[PendingStats] = []
        self._frames: dict[int, tuple[str, str, str]] = {}  # k -> map frame, body, truth

    def stamp(self, t: int) -> int:
        return int(round(t * self.dt * 1e9))

    def set_info(self, info: RunInfo) -> None:
        if self.settings is not None:
            return
        try:
            settings = Settings.from_dict(info.settings)
        except ValueError as err:  # a forged or foreign info: counted, never fatal
            self.rejected["settings"] = self.rejected.get("settings", 0) + 1
            log.warning("run info with bad settings: %s", err)
            return
        self.settings = settings
        self.dt = settings.dt
        try:
            self.world = parse_world(info.world, "world.toml")
        except ValueError:
            self.world = None
        ang = beam_angles(settings)
        self.enc = ViewEncoder(settings.cell_size, (float(ang[0]), float(ang[-1])))
        if self.world is not None:
            self.enc.set_static(self.world.all_walls, [self.world.sector_bounds(i) for i in
                                                       range(self.world.n_sectors)])
        meta = dict(settings.to_dict())
        meta["run_id"] = info.run_id
        self.w.start(meta)
        self.w.attach("world.toml", info.world.encode(), "application/toml")
        if self.views:
            for topic, kind in view_topics(settings.robots).items():
                if isinstance(kind, dict):
                    self.w.declare(topic, json_schema=kind)
                else:
                    self.w.declare(topic, kind)

    def _route(self, stripped: str) -> Route:
        route = self._routes.get(stripped)
        if route is None:
            kind = key_kind(stripped)
            route = Route(Topics.raw(stripped), kind, SCHEMA_OF_KIND.get(kind, "swarm.Unknown"))
            if len(self._routes) < MAX_ROUTES:
                self._routes[stripped] = route
        return route

    def _frames_of(self, k: int) -> tuple[str, str, str]:
        names = self._frames.get(k)
        if names is None:
            names = self._frames[k] = (f"robot_{k}/map", f"robot_{k}", f"robot_{k}/truth")
        return names

    def handle(self, key: str, payload: bytes) -> None:
        """Log one wire message raw, then as Foxglove messages when it decodes."""
        self.handle_stripped(self.keys.strip(key), payload)

    def handle_stripped(self, stripped: str, payload: bytes) -> None:
        """`handle` for a key without the run's prefix (`robot/3/cmd`)."""
        topic, kind, schema = self._route(stripped)
        self.messages += 1
        msg: Message | None = None
        scan: tuple[int, int, tuple[float, float, float], np.ndarray] | None = None
        # without views only the run's info and its start and end matter (so the
        # `undecodable` figure in the metadata counts those alone; every receiver still
        # counts its own)
        decoder = DECODERS.get(kind) if self.views or kind in ("info", "events") else None
        try:
            if decoder is Sense:
                scan = Sense.decode_scan(payload)  # the scan is all the views read of it
            elif decoder is not None:
                msg = decoder.decode(payload)
        except MessageError as err:
            self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
        if isinstance(msg, RunInfo):
            if self.settings is None and msg.run_id == self.keys.run_id:
                self.set_info(msg)  # the world's put at start (or a late query's answer)
            t: int | None = msg.tick
        elif msg is not None:
            t = getattr(msg, "t", None)
        elif scan is not None:
            t = scan[0]
        else:
            t = head_tick(payload)  # the tick of any other message, without trusting it further
        ns = self.stamp(t) if isinstance(t, int) and 0 <= t < 1 << 40 else self.last_ns
        if ns > self.last_ns:
            self.last_ns = ns
        self.w.write_raw(topic, schema, payload, ns)
        if scan is not None:
            self._sense(scan, ns)
        if msg is None:
            return
        if isinstance(msg, Event):
            if msg.source == "world" and msg.kind == "start":
                self.started_wall = time.monotonic()
            if msg.source == "world" and msg.kind in ("end", "stopped"):
                self.ended = True
                self.ended_wall = time.monotonic()
        if not self.views:
            return
        if isinstance(msg, Truth):
            self._truth(msg, ns)
        elif isinstance(msg, MapSnapshot) and self.keys.robot_of(stripped) == msg.robot:
            self._map(msg, ns)
        elif isinstance(msg, Event):
            level = {"rejected": "WARNING", "death": "WARNING", "late": "WARNING"}.get(msg.kind,
                                                                                     "INFO")
            self.w.write_proto("/log", fg.log(f"[{msg.kind}] {msg.text}", stamp_ns=ns,
                                              level=level, name=msg.source), ns)

    def _sense(self, scan: tuple[int, int, tuple[float, float, float], np.ndarray],
               ns: int) -> None:
        t, k, pose, ranges = scan
        if self.enc is not None:
            self.w.write_encoded(f"/robot_{k}/scan", LaserScan,
                                 self.enc.laser_scan(k, ranges, ns), ns)
        # the pose estimate goes out with the tick's truth, which the world sends after
        # every sense of the tick: one /tf message per tick instead of one per robot more
        self.estimates[k] = (t, *pose)

    def _truth(self, msg: Truth, ns: int) -> None:
        enc = self.enc
        for k, x, y, th in msg.starts:
            if k not in self.starts:
                self.starts[k] = Pose2D(x, y, th)
        if self._pending:
            self._flush_stats()
        if enc is None:
            return
        frames = self._frames_of
        tfs = [(frames(k)[0], frames(k)[1], x, y, th)
               for k, (t, x, y, th) in sorted(self.estimates.items()) if t == msg.t]
        tfs += [("world", frames(k)[0], x, y, th) for k, x, y, th in msg.starts]
        tfs += [("world", frames(r.robot)[2], r.x, r.y, r.theta) for r in msg.robots]
        self.w.write_encoded("/tf", FrameTransforms, enc.frame_transforms(tfs, ns), ns)
        pos = {r.robot: (r.x, r.y) for r in msg.robots}
        radius = self.settings.robot_radius if self.settings else 0.22
        robots = [(r.robot, r.x, r.y, r.theta, radius, r.alive) for r in msg.robots]
        links = [(*pos[i], *pos[j]) for i, j in msg.links if i in pos and j in pos]
        static = self.world is not None and msg.t % SCENE_WALLS_EVERY == 0
        self.w.write_encoded("/scene", SceneUpdate, enc.scene_update(
            ns, static=static, robots=robots, links=links), ns)

    def _map(self, msg: MapSnapshot, ns: int) -> None:
        s, enc = self.settings, self.enc
        if s is None or enc is None:
            return
        k = msg.robot
        try:
            blocks = decode_tile_blocks(msg.tiles, s.tile_cells, s.max_message_bytes)
        except MessageError as err:
            self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
            return
        grids = self.grids.get(k)
        if grids is None:
            grids = self.grids[k] = RobotGrids(s)
        if msg.keyframe:
            grids.clear()
        for layer, (txs, tys, vals) in blocks.items():
            grids.canvases[layer].put(txs, tys, fg.occupancy_percent(vals)
                                      if layer == "occupancy" else vals, msg.map_time)
        frame = self._frames_of(k)[0]
        for layer, canvas in grids.canvases.items():
            arr, corner = canvas.dense(msg.map_time)
            if arr.size:
                self.w.write_encoded(f"/robot_{k}/{layer}", Grid, enc.grid(
                    arr, frame_id=frame, origin_xy=corner, ns=ns,
                    field_name=GRID_FIELDS[layer]), ns)
        self._stats(k, grids, blocks.get("trace"), msg, ns)

    def _stats(self, k: int, grids: RobotGrids,
               trace: tuple[np.ndarray, np.ndarray, np.ndarray] | None, msg: MapSnapshot,
               ns: int) -> None:
        """`/robot_<k>/stats` and `/team/stats` after robot k's snapshot."""
        changed: set[tuple[int, int]] = set()
        if trace is not None:
            txs, tys, vals = trace
            for i, key in enumerate(zip(txs.tolist(), tys.tolist(), strict=True)):
                grids.trace[key] = vals[i]
                changed.add(key)
        if self.world is None:
            return
        # what robot k's explored fraction needs is its start, from the world's truth of the
        # same tick, which may come after the snapshot: then the figure waits for it, so that
        # every snapshot has one whatever the order of arrival
        now = k in self.starts and not self._pending
        self._pending.append((k, msg.t, ns, msg.keyframe, changed,
                              grids.trace if now else dict(grids.trace)))
        # a robot whose start never comes (not in the run) keeps only its latest few; its
        # first figure is computed from its whole trace layer anyway
        del self._pending[:-MAX_PENDING]
        self._flush_stats()

    def _flush_stats(self) -> None:
        s, world = self.settings, self.world
        if s is None or world is None:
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
            self.w.write_json(f"/robot_{k}/stats", STATS_SCHEMA, {"tick": t, "explored": frac},
                              ns)
            team = [g.sectors.sectors for g in self.grids.values()
                    if g.sectors.sectors is not None]
            self.w.write_json(TEAM_STATS, STATS_SCHEMA,
                              {"tick": t, "explored": float(np.logical_or.reduce(team).mean())},
                              ns)
        self._pending = waiting


class Receipts:
    """The tick of each robot's last status this process received, served on
    `recorder/receipt`: the world's clock has a planned victim killed only once the
    snapshot and status it put last are here (an agent puts its snapshot first, on the
    same route). Kept in zenoh's callbacks, so a recorder whose queue lags still answers."""

    def __init__(self, z: Any, keys: Keys):
        self.keys = keys
        self.latest: dict[int, int] = {}
        self._sub = z.declare_subscriber(keys.all_status, self._on_status)
        self._q = z.declare_queryable(keys.recorder_receipt, self._on_query)

    def _on_status(self, sample: Any) -> None:
        k = self.keys.robot_of(str(sample.key_expr))
        try:
            st = Status.decode(sample.payload.to_bytes(), sender=k)
        except MessageError:
            return  # the main loop logs and counts it
        if st.t > self.latest.get(st.robot, -1):
            self.latest[st.robot] = st.t

    def _on_query(self, query: Any) -> None:
        try:
            ask = FaultStep.decode(query.payload.to_bytes() if query.payload else b"")
            if ask.action != "receipt":
                raise MessageError("value", f"{ask.action} is not a receipt")
            have = self.latest.get(ask.robot, -1)
            query.reply(query.key_expr, FaultStep(t=have, robot=ask.robot, action="receipt",
                                                  ok=have >= ask.t).encode())
        except MessageError as err:
            log.warning("dropped a query on %s: %s", self.keys.strip(str(query.key_expr)), err)
            query.reply_err(f"receipt refused: {err}".encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("receipt handler failed: %s", exc)

    def close(self) -> None:
        self._q.undeclare()
        self._sub.undeclare()


def derive_views(source: Path, out: Path) -> int:
    """Write a copy of a logged run (file or directory, all its segments) with the Foxglove
    topics, from its wire channels, as the recorder writes them live; returns the number of
    wire messages. The copy's `recorder` metadata says where it came from."""
    from swarm.runlog.reader import open_run

    run = open_run(source)
    # a recorder that never heard the world writes no `run` metadata: the missing info below
    # is then what to report
    meta = run.metadata() if RUN_METADATA in run.metadata_names() else {}
    keys = Keys(str(meta.get("run_id", "derived")))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with RunWriter(out) as writer:
        rec = Recorder(writer, keys, views=True)
        for topic, _ns, payload in run.iter_raw():
            if Topics.is_raw(topic):
                rec.handle_stripped(Topics.stripped_key(topic), payload)
        if rec.settings is None:
            raise ValueError(f"{source}: no world/info message, so no settings to derive "
                             "the views from")
        writer.add_metadata("recorder", {"messages": rec.messages, "views": True,
                                         "derived_from": str(source),
                                         "undecodable": json.dumps(rec.rejected)})
    return rec.messages


def repair_segments(base: Path) -> list[tuple[Path, RecoveryReport]]:
    """Recover, in place, every segment of a run whose writer was killed.

    Each repaired file keeps every complete message up to its break; the original is
    replaced atomically only once the recovered copy is finished.
    """
    repaired = []
    for path in segment_paths(base):
        try:
            check_segment(path)
        except BrokenLogError:
            tmp = path.with_suffix(".recovering")
            report = recover(path, tmp)
            os.replace(tmp, path)
            repaired.append((path, report))
    return repaired


def record(conf, run_id: str, out: Path, *, quiet_after_end: float = 0.2,
           linger_after_end: float = 3.0,
           info_timeout: float = 120.0, ready_file: Path | None = None,
           views: bool = True, live: LiveAddress | None = None,
           announce: Callable[[str], None] | None = None) -> int:
    """Record run `run_id` into `out` (a file path or a directory) until the run ends.

    `views=False` writes the wire channels only (see the module's doc). `live` serves the
    Foxglove topics over the Foxglove WebSocket protocol as they are written (views or
    not: they stay out of the file then), and `announce` is told its address.

    `ready_file` is written once the recorder listens, so that a launcher can hold the
    clock back until then (a run's first ticks are not lost to a slow start); it holds JSON
    {"segment": the file's name, "live": the ws:// URL or null, "app_url": ...}. After the
    world's `end`, it stops once no agent is left (each publishes its last snapshot and
    status before it goes) and `quiet_after_end` [s] passed without a message, or after
    `linger_after_end` [s] whatever agents remain.
    """
    from swarm.runtime.transport.mailbox import Mailbox
    from swarm.runtime.transport.presence import Presence, declare_token
    from swarm.runtime.transport.session import StopFlag, open_session

    stop = StopFlag()
    server: LiveServer | None = None
    try:
        keys = Keys(run_id)
        out = Path(out)
        if out.suffix != ".mcap":
            out.mkdir(parents=True, exist_ok=True)
            out = out / "run.mcap"
        else:
            out.parent.mkdir(parents=True, exist_ok=True)
        for path, report in repair_segments(out):
            log.warning("repaired %s: kept %d messages, stopped at %s", path, report.kept,
                        report.stopped_at)
        path = next_segment_path(out) if out.exists() else out
        context = foxglove.Context()
        # the server first: an address it cannot serve on stops the recorder before it
        # opens a session or a file
        if live is not None:
            server = LiveServer(context, live, name=f"swarm-map {run_id}")
            if announce is not None:
                announce(server.describe())
        with open_session(conf) as z, RunWriter(path, views=views, context=context) as writer:
            rec = Recorder(writer, keys, views=views or server is not None)
            # subscribe first: whoever sees the token may rely on being recorded
            # the recorder is where nothing may be lost: a deep queue for a slow disk or a
            # burst, and beyond it zenoh is held back rather than a message dropped
            box = Mailbox(z, keys.everything, capacity=1 << 20)
            receipts = Receipts(z, keys)
            presence = Presence(z, keys.prefix)
            token = declare_token(z, keys.prefix, "recorder")
            if ready_file is not None:
                write_atomic(Path(ready_file), json.dumps({
                    "segment": path.name, "live": server.url if server else None,
                    "app_url": server.app_url if server else None}).encode())
            started = time.monotonic()
            last_ask = 0.0
            end_seen_at: float | None = None
            ended_token = None
            last_item_at = time.monotonic()
            try:
                while not stop.is_set():
                    if rec.settings is None and time.monotonic() - last_ask > 0.5:
                        last_ask = time.monotonic()
                        for reply in z.get(keys.info, timeout=1.0):
                            if reply.ok is not None:
                                try:
                                    rec.set_info(RunInfo.decode(reply.ok.payload.to_bytes()))
                                except MessageError as err:
                                    log.warning("bad run info: %s", err)
                        if rec.settings is None and time.monotonic() - started > info_timeout:
                            log.error("no world server answered %s within %.0f s", keys.info,
                                      info_timeout)
                    item = box.get(timeout=0.05)
                    if item is not None:
                        rec.handle(*item)
                        for extra in box.drain():
                            rec.handle(*extra)
                        # nothing waits on the log: let messages gather for a moment, so
                        # that the zenoh threads queue them without waking this thread
                        # for each one (a 5-robot tick sends a dozen)
                        time.sleep(BATCH_S)
                        if rec.ended and end_seen_at is None:
                            end_seen_at = time.monotonic()
                            ended_token = declare_token(z, keys.prefix, Keys.RECORDER_ENDED)
                        last_item_at = time.monotonic()
                    elif end_seen_at is not None:
                        now = time.monotonic()
                        agents = [a for a in presence.alive() if a.startswith("robot/")]
                        if (not agents and now - last_item_at > quiet_after_end) or \
                                now - end_seen_at > linger_after_end:
                            break
                    writer.maybe_flush()
                for extra in box.drain():
                    rec.handle(*extra)
            finally:
                box.close()
                receipts.close()
                presence.close()
                token.undeclare()
                if ended_token is not None:
                    ended_token.undeclare()
            wall = (round(rec.ended_wall - rec.started_wall, 3)
                    if rec.started_wall is not None and rec.ended_wall is not None else None)
            writer.add_metadata("recorder", {"messages": rec.messages, "wall_time_s": wall,
                                             "undecodable": json.dumps(rec.rejected),
                                             "segment": path.name,
                                             "ended": rec.ended, "views": views})
        return 0
    finally:
        if server is not None:
            server.stop()
        stop.restore()

