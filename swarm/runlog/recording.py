"""A run's wire messages into MCAP records (docs/design.md, the log).

Each wire message goes byte for byte to `/zenoh/<key>` (msgpack, schema `swarm.<Type>`);
the decoded ones also become the run's Foxglove views (`swarm.runlog.views`). Log time is
simulated time (t * dt), so a run's log is the same whatever the machine's speed.

The per-message work is kept small: a key's topic is looked up once, a message the views
do not read is not unpacked past its tick, and a sense is checked only in what its scan
needs. Without views (`views=None`) only the wire channels, the metadata and the
attachment are written: everything that the summary, replay and the experiments read.
`derive_views` adds the Foxglove topics to such a log afterwards, exactly as the recorder
would have written them (`swarm log views`), light or full (`swarm.runlog.view_modes`).
"""

from __future__ import annotations

import json
import logging
import struct
import time
from pathlib import Path
from typing import NamedTuple

import msgpack

from swarm.core.errors import MessageError
from swarm.core.keys import Keys, Topics
from swarm.core.messages import Event, MapSnapshot, Message, RunInfo, Sense, Status, Truth
from swarm.core.settings import Settings
from swarm.core.world import World, parse_world
from swarm.runlog.reader import open_run
from swarm.runlog.view_modes import CHUNK_COMPRESSION, LIGHT, ViewOptions
from swarm.runlog.views import Scan, Views
from swarm.runlog.writer import RUN_METADATA, ChannelLog, RunWriter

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
MAX_ROUTES = 4096  # keys whose topic is remembered (a flood of made-up keys is not)


ROBOTS_RUN = "ros2_robots"  # the metadata record of a run without a world (ROS 2 robots)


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


# the msgpack int encodings after the 0xcc..0xd3 markers (u8..u64, i8..i64)
_INTS = {0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q", 0xD0: ">b", 0xD1: ">h", 0xD2: ">i",
         0xD3: ">q"}


def _usual_head_tick(p: bytes) -> int | None:
    """`head_tick` of a payload that begins as every message of the wire does,
    {"v": <small int>, "type": <short str>, "t": <int>, ...}, read from its bytes; None for
    any other beginning."""
    if len(p) < 13 or not 0x83 <= p[0] <= 0x8F or p[1:3] != b"\xa1v" or p[3] >= 0x80 \
            or p[4:9] != b"\xa4type" or not 0xA0 <= p[9] <= 0xBF:
        return None
    i = 10 + p[9] - 0xA0
    if p[i:i + 2] != b"\xa1t" or len(p) <= i + 2:
        return None
    c = p[i + 2]
    if c < 0x80:
        return c
    if c >= 0xE0:
        return c - 0x100
    fmt = _INTS.get(c)
    if fmt is None or len(p) < i + 3 + struct.calcsize(fmt):
        return None
    return int(struct.unpack_from(fmt, p, i + 3)[0])


def head_tick(payload: bytes) -> int | None:
    """The `t` of a msgpack map, read without unpacking the fields after it (a share's
    tiles); None when there is none."""
    t = _usual_head_tick(payload)
    return t if t is not None else unpacked_head_tick(payload)


def unpacked_head_tick(payload: bytes) -> int | None:
    """`head_tick` as msgpack reads it: the first `t` among a map's first eight keys, its
    value only if an int."""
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


class Recorder:
    """Turns the run's messages into MCAP records; no I/O but the log's channels.

    `views`: the Foxglove topics to build (None: none, the wire channels only); `finish`
    once the run's messages are all in.
    """

    def __init__(self, writer: ChannelLog, keys: Keys,
                 views: ViewOptions | None = LIGHT):
        self.w = writer
        self.keys = keys
        self.view_options = views
        self.views = views is not None
        self.settings: Settings | None = None
        self.world: World | None = None
        self.derived: Views | None = None  # once the run's info came, with views
        self.dt = 0.1
        self.last_ns = 0
        self.ended = False
        self.started_wall: float | None = None
        self.ended_wall: float | None = None
        self.messages = 0
        self.rejected: dict[str, int] = {}
        # a run without a world: the robots whose last tick's sense is in (None otherwise)
        self.finished: set[int] | None = None
        self._routes: dict[str, Route] = {}

    def stamp(self, t: int) -> int:
        return int(round(t * self.dt * 1e9))

    def _reject(self, err: MessageError) -> None:
        self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1

    def set_info(self, info: RunInfo) -> None:
        """Take the run's settings and world from its info (the first one only), and start
        the log with them."""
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
        meta = dict(settings.to_dict())
        meta["run_id"] = info.run_id
        self.w.start(meta)
        self.w.attach("world.toml", info.world.encode(), "application/toml")
        self._start_views(settings, self.world)

    def _start_views(self, settings: Settings, world: World | None) -> None:
        if self.view_options is not None:
            self.derived = Views(self.w, settings, world, self.view_options, self._reject)
            self.derived.declare()

    def finish(self) -> None:
        """The views' last grids (`Views.finish`); the run's messages are all in."""
        if self.derived is not None:
            self.derived.finish()

    def set_robots_run(self, settings: Settings) -> None:
        """Start the log of a run without a world server (ROS 2 robots, docs/ros2.md) with
        `settings`: no world, so no truth; the `ros2_robots` record says so."""
        self.settings, self.dt = settings, settings.dt
        self.finished = set()
        self.w.start({**settings.to_dict(), "run_id": self.keys.run_id})
        self.w.add_metadata(ROBOTS_RUN, {"world": "none", "ground_truth": "none"})
        self._start_views(settings, None)

    def _route(self, stripped: str) -> Route:
        route = self._routes.get(stripped)
        if route is None:
            kind = key_kind(stripped)
            route = Route(Topics.raw(stripped), kind, SCHEMA_OF_KIND.get(kind, "swarm.Unknown"))
            if len(self._routes) < MAX_ROUTES:
                self._routes[stripped] = route
        return route

    def handle(self, key: str, payload: bytes) -> None:
        """Log one wire message raw, then as Foxglove messages when it decodes."""
        self.handle_stripped(self.keys.strip(key), payload)

    def handle_stripped(self, stripped: str, payload: bytes) -> None:
        """`handle` for a key without the run's prefix (`robot/3/cmd`)."""
        topic, kind, schema = self._route(stripped)
        self.messages += 1
        msg: Message | None = None
        scan: Scan | None = None
        # without views only the run's info and its start and end matter (so the
        # `undecodable` figure in the metadata counts those alone; every receiver still
        # counts its own)
        # a run without a world also reads each sense's `final`: the run ends with them
        finals = self.finished is not None and kind == "sense"
        decoder = DECODERS.get(kind) if self.views or finals or kind in ("info", "events") \
            else None
        try:
            if finals:
                sense = Sense.decode(payload)
                if sense.final and self.finished is not None:
                    self.finished.add(sense.robot)
                scan = sense.t, sense.robot, sense.pose, sense.ranges
            elif decoder is Sense:
                scan = Sense.decode_scan(payload)  # the scan is all the views read of it
            elif decoder is not None:
                msg = decoder.decode(payload)
        except MessageError as err:
            self._reject(err)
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
        if isinstance(msg, Event) and msg.source == "world":
            if msg.kind == "start":
                self.started_wall = time.monotonic()
            elif msg.kind in ("end", "stopped"):
                self.ended = True
                self.ended_wall = time.monotonic()
        views = self.derived
        if views is None:
            return
        if scan is not None:
            views.sense(scan, ns)
        elif isinstance(msg, Truth):
            views.truth(msg, ns)
        elif isinstance(msg, MapSnapshot) and self.keys.robot_of(stripped) == msg.robot:
            views.map(msg, ns)
        elif isinstance(msg, Event):
            views.event(msg, ns)


def derive_views(source: Path, out: Path, views: ViewOptions = LIGHT) -> int:
    """Write a copy of a logged run (file or directory, all its segments) with the Foxglove
    topics `views`, from its wire channels, as the recorder writes them live; returns the
    number of wire messages. The copy's `recorder` metadata says where it came from."""
    run = open_run(source)
    # a recorder that never heard the world writes no `run` metadata: the missing info below
    # is then what to report
    meta = run.metadata() if RUN_METADATA in run.metadata_names() else {}
    keys = Keys(str(meta.get("run_id", "derived")))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with RunWriter(out, compression=CHUNK_COMPRESSION[views.mode]) as writer:
        rec = Recorder(writer, keys, views=views)
        for topic, _ns, payload in run.iter_raw():
            if Topics.is_raw(topic):
                rec.handle_stripped(Topics.stripped_key(topic), payload)
        if rec.settings is None:
            raise ValueError(f"{source}: no world/info message, so no settings to derive "
                             "the views from")
        rec.finish()
        writer.add_metadata("recorder", {"messages": rec.messages, "views": views.mode,
                                         "view_every": views.interval(rec.settings),
                                         "derived_from": str(source),
                                         "undecodable": json.dumps(rec.rejected)})
    return rec.messages
