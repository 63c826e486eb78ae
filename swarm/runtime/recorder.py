"""The recorder process: every message of a run into one MCAP file (docs/design.md, the log).

Raw wire messages go byte for byte to `/zenoh/<key>` (msgpack, schema `swarm.<Type>`);
decoded ones also become Foxglove messages: `/tf`, `/robot_<k>/scan`, the three map grids
per robot, `/scene` and `/log`. Log time is simulated time (t * dt), so a run's log is the
same whatever the machine's speed. The file is flushed at least once a wall-clock second;
a restarted recorder writes the next segment (`run.1.mcap`, ...).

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
from pathlib import Path

import msgpack
import numpy as np

from swarm.core.errors import MessageError
from swarm.core.maps import beam_angles
from swarm.core.messages import (
    Event,
    MapSnapshot,
    Message,
    RunInfo,
    Sense,
    Status,
    Truth,
)
from swarm.core.settings import Settings
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.core.world import World, parse_world
from swarm.runlog import views as fg
from swarm.runlog.reader import BrokenLogError, check_segment, next_segment_path, segment_paths
from swarm.runlog.recover import RecoveryReport, recover
from swarm.runlog.writer import RUN_METADATA, RunWriter
from swarm.runtime.atomic import write_atomic
from swarm.runtime.keys import Keys

log = logging.getLogger("swarm.recorder")

SCHEMA_OF_KIND = {
    "sense": "swarm.Sense", "cmd": "swarm.Cmd",
    "share": "swarm.Share", "map": "swarm.MapSnapshot", "status": "swarm.Status",
    "truth": "swarm.Truth", "events": "swarm.Event", "info": "swarm.RunInfo",
}
DECODERS: dict[str, type[Message]] = {
    "sense": Sense, "map": MapSnapshot, "status": Status, "truth": Truth, "events": Event,
    "info": RunInfo,
}
RAW_PREFIX = "/zenoh/"  # wire channels: RAW_PREFIX + the key without the run's prefix
SCENE_WALLS_EVERY = 50  # ticks between repeats of the static scene (walls, sectors)
BATCH_S = 0.01  # [s] the recorder sleeps this long after each batch it writes


def key_kind(stripped: str) -> str:
    """`robot/3/share/1` -> `share`; `world/truth` -> `truth`."""
    parts = stripped.split("/")
    if parts[0] == "robot" and len(parts) >= 3:
        return parts[2]
    return parts[-1]


class Recorder:
    """Turns the run's messages into MCAP records; no I/O but the writer."""

    def __init__(self, writer: RunWriter, keys: Keys, views: bool = True):
        self.w = writer
        self.keys = keys
        self.views = views  # False: the wire channels only (no Foxglove topics)
        self.settings: Settings | None = None
        self.world: World | None = None
        self.maps: dict[int, TileMap] = {}
        self.estimates: dict[int, tuple[int, float, float, float]] = {}  # k -> (t, pose)
        self.dt = 0.1
        self.last_ns = 0
        self.ended = False
        self.started_wall: float | None = None
        self.ended_wall: float | None = None
        self.messages = 0
        self.rejected: dict[str, int] = {}
        self._scan_span: tuple[Settings, float, float] | None = None  # laser's first, last angle

    def stamp(self, t: int) -> int:
        return int(round(t * self.dt * 1e9))

    def set_info(self, info: RunInfo) -> None:
        if self.settings is not None:
            return
        try:
            self.settings = Settings.from_dict(info.settings)
        except ValueError as err:  # a forged or foreign info: counted, never fatal
            self.rejected["settings"] = self.rejected.get("settings", 0) + 1
            log.warning("run info with bad settings: %s", err)
            return
        self.dt = self.settings.dt
        try:
            self.world = parse_world(info.world, "world.toml")
        except ValueError:
            self.world = None
        meta = dict(self.settings.to_dict())
        meta["run_id"] = info.run_id
        self.w.start(meta)
        self.w.attach("world.toml", info.world.encode(), "application/toml")

    def handle(self, key: str, payload: bytes) -> None:
        """Log one wire message raw, then as Foxglove messages when it decodes."""
        self.handle_stripped(self.keys.strip(key), payload)

    def handle_stripped(self, stripped: str, payload: bytes) -> None:
        """`handle` for a key without the run's prefix (`robot/3/cmd`)."""
        kind = key_kind(stripped)
        self.messages += 1
        decoder = DECODERS.get(kind)
        if not self.views and kind not in ("info", "events"):
            # only the run's info and its start and end matter then (so the `undecodable`
            # figure in the metadata counts those alone; every receiver still counts its own)
            decoder = None
        msg: Message | None = None
        if decoder is not None:
            try:
                msg = decoder.decode(payload)
            except MessageError as err:
                self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
        if isinstance(msg, RunInfo):
            if self.settings is None and msg.run_id == self.keys.run_id:
                self.set_info(msg)  # the world's put at start (or a late query's answer)
            t: int | None = msg.tick
        else:
            t = getattr(msg, "t", None)
        if t is None:
            try:  # the tick of any other message, without trusting it further
                head = msgpack.unpackb(payload, raw=False)
                t = head.get("t") if isinstance(head, dict) else None
            except Exception:
                t = None
        ns = self.stamp(t) if isinstance(t, int) and 0 <= t < 1 << 40 else self.last_ns
        self.last_ns = max(self.last_ns, ns)
        self.w.write_raw(RAW_PREFIX + stripped, SCHEMA_OF_KIND.get(kind, "swarm.Unknown"),
                         payload, ns)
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
        robot = self.keys.robot_of(stripped)
        if isinstance(msg, Sense):
            self._sense(msg, ns)
        elif isinstance(msg, Truth):
            self._truth(msg, ns)
        elif isinstance(msg, MapSnapshot) and robot == msg.robot:
            self._map(msg, ns)
        elif isinstance(msg, Event):
            level = {"rejected": "WARNING", "death": "WARNING", "late": "WARNING"}.get(msg.kind,
                                                                                     "INFO")
            self.w.write_proto("/log", fg.log(f"[{msg.kind}] {msg.text}", stamp_ns=ns,
                                                    level=level, name=msg.source), ns)

    def _sense(self, msg: Sense, ns: int) -> None:
        k = msg.robot
        s = self.settings
        if s is not None:
            if self._scan_span is None or self._scan_span[0] is not s:
                ang = beam_angles(s)
                self._scan_span = (s, float(ang[0]), float(ang[-1]))
            _, start, end = self._scan_span
            scan = fg.laser_scan(msg.ranges, frame_id=f"robot_{k}", stamp_ns=ns,
                                       start_angle=start, end_angle=end)
            self.w.write_proto(f"/robot_{k}/scan", scan, ns)
        # the pose estimate goes out with the tick's truth, which the world sends after
        # every sense of the tick: one /tf message per tick instead of one per robot more
        self.estimates[k] = (msg.t, *msg.pose)

    def _truth(self, msg: Truth, ns: int) -> None:
        tfs = [(f"robot_{k}/map", f"robot_{k}", x, y, th)
               for k, (t, x, y, th) in sorted(self.estimates.items()) if t == msg.t]
        tfs += [("world", f"robot_{k}/map", x, y, th) for k, x, y, th in msg.starts]
        tfs += [("world", f"robot_{r.robot}/truth", r.x, r.y, r.theta) for r in msg.robots]
        self.w.write_proto("/tf", fg.frame_transforms(tfs, ns), ns)
        pos = {r.robot: (r.x, r.y) for r in msg.robots}
        radius = self.settings.robot_radius if self.settings else 0.22
        robots = [(r.robot, r.x, r.y, r.theta, radius, r.alive) for r in msg.robots]
        links = [(*pos[i], *pos[j]) for i, j in msg.links if i in pos and j in pos]
        static = self.world is not None and msg.t % SCENE_WALLS_EVERY == 0
        walls = self.world.all_walls if static and self.world is not None else None
        sectors = ([self.world.sector_bounds(i) for i in range(self.world.n_sectors)]
                   if static and self.world is not None else ())
        self.w.write_proto("/scene", fg.scene_update(stamp_ns=ns, walls=walls,
                                                           sectors=sectors, robots=robots,
                                                           links=links), ns)

    def _map(self, msg: MapSnapshot, ns: int) -> None:
        s = self.settings
        if s is None:
            return
        k = msg.robot
        tm = self.maps.setdefault(k, TileMap(s.tile_cells, s.cell_size, s.rho))
        try:
            tiles = decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes)
        except MessageError as err:
            self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
            return
        tm.apply(tiles, msg.keyframe, msg.map_time)
        frame = f"robot_{k}/map"
        occ, corner = tm.dense("occupancy")
        if occ.size:
            self.w.write_proto(f"/robot_{k}/occupancy", fg.grid(
                fg.occupancy_percent(occ), frame_id=frame, origin_xy=corner,
                cell_size=s.cell_size, stamp_ns=ns, field_name="occupancy"), ns)
        ph, corner = tm.dense("pheromone")
        if ph.size:
            self.w.write_proto(f"/robot_{k}/pheromone", fg.grid(
                ph.astype(np.float32), frame_id=frame, origin_xy=corner, cell_size=s.cell_size,
                stamp_ns=ns, field_name="tau"), ns)
        tr, corner = tm.dense("trace")
        if tr.size:
            self.w.write_proto(f"/robot_{k}/trace", fg.grid(
                tr, frame_id=frame, origin_xy=corner, cell_size=s.cell_size, stamp_ns=ns,
                field_name="visited"), ns)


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
            if topic.startswith(RAW_PREFIX):
                rec.handle_stripped(topic[len(RAW_PREFIX):], payload)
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
           views: bool = True) -> int:
    """Record run `run_id` into `out` (a file path or a directory) until the run ends.

    `views=False` writes the wire channels only (see the module's doc).

    `ready_file` is written once the recorder listens, so that a launcher can hold the
    clock back until then (a run's first ticks are not lost to a slow start). After the
    world's `end`, it stops once no agent is left (each publishes its last snapshot and
    status before it goes) and `quiet_after_end` [s] passed without a message, or after
    `linger_after_end` [s] whatever agents remain.
    """
    from swarm.runtime.transport.mailbox import Mailbox
    from swarm.runtime.transport.presence import Presence, declare_token
    from swarm.runtime.transport.session import StopFlag, open_session

    stop = StopFlag()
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
    try:
        with open_session(conf) as z, RunWriter(path) as writer:
            rec = Recorder(writer, keys, views=views)
            # subscribe first: whoever sees the token may rely on being recorded
            # the recorder is where nothing may be lost: a deep queue for a slow disk or a
            # burst, and beyond it zenoh is held back rather than a message dropped
            box = Mailbox(z, keys.everything, capacity=1 << 20)
            presence = Presence(z, keys.prefix)
            token = declare_token(z, keys.prefix, "recorder")
            if ready_file is not None:
                write_atomic(Path(ready_file), path.name.encode())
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
        stop.restore()

