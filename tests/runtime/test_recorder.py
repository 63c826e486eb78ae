"""The recorder: its Recorder (swarm/runlog/recording.py), fed a run's wire messages in this
process, writes each one raw to `/zenoh/<key>` at its simulated time and the Foxglove views
beside them; a wire-only log's views derived afterwards are the ones written live; the
process (swarm/runtime/recorder.py) repairs a killed writer's segments in place. One `net` test records a real short run.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest

from swarm.core.keys import Keys, Topics
from swarm.core.messages import (
    Cmd,
    Event,
    MapSnapshot,
    RobotTruth,
    RunInfo,
    Sense,
    Share,
    Status,
    Truth,
)
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.core.world import load_world
from swarm.runlog.reader import BrokenLogError, open_run
from swarm.runlog.recording import (
    SCHEMA_OF_KIND,
    Recorder,
    derive_views,
    head_tick,
    key_kind,
    unpacked_head_tick,
)
from swarm.runlog.view_modes import LIGHT, ViewOptions
from swarm.runlog.views import SCENE_WALLS_EVERY
from swarm.runlog.writer import RunWriter
from swarm.runtime.recorder import repair_segments

RUN = "rec-test"
S = Settings(robots=2, iterations=60, seed=1, log_every=5)
TICKS = 60
STARTS = {0: (2.0, 2.0, 0.0), 1: (3.0, 2.5, 1.0)}
FULL = ViewOptions("full")  # a robot's grids at each of its snapshots


def wire_run() -> list[tuple[str, bytes]]:
    """A made-up run's wire messages in the order a recorder gets them: the world's info and
    start, then per tick each robot's sense, cmd and (every log_every ticks) map snapshot
    and status, the tick's truth, and the world's end. Two real brains make the maps."""
    keys = Keys(RUN)
    out = [(keys.info, RunInfo(run_id=RUN, settings=S.to_dict(),
                               world=load_world(S.world).source, tick=0).encode()),
           (keys.events, Event(t=0, kind="start", robot=-1, source="world", reason="",
                               text="").encode())]
    brains = {k: RobotBrain(k, S) for k in (0, 1)}
    ranges = np.where(np.arange(S.laser_beams) % 9 == 0, 2.5, S.laser_range).astype(np.float32)
    for t in range(TICKS):
        for k, brain in brains.items():
            sense = Sense(t=t, robot=k, pose=(0.05 * t, 0.01 * t * k, 0.01 * t),
                          ranges=ranges, neighbours=(), collided=False, final=t == TICKS - 1)
            out.append((keys.sense(k), sense.encode()))
            brain.on_sense(sense)
            cmd = brain.on_shares([])
            out.append((keys.cmd(k), cmd.encode()))
            if brain.snapshot_due(t, t == TICKS - 1):
                out.append((keys.map(k), brain.snapshot(t).encode()))
                out.append((keys.status(k), Status(t=t, robot=k, counters={
                    "integrations": 0}).encode()))
        truth = Truth(t=t, robots=tuple(RobotTruth(k, x + 0.05 * t, y, th, True, 0, False)
                                        for k, (x, y, th) in STARTS.items()),
                      starts=tuple((k, *p) for k, p in STARTS.items()), links=((0, 1),))
        out.append((keys.truth, truth.encode()))
    out.append((keys.events, Event(t=TICKS - 1, kind="end", robot=-1, source="world",
                                   reason="", text=json.dumps({"stalled_ticks": 0})).encode()))
    return out


@pytest.fixture(scope="module")
def messages() -> list[tuple[str, bytes]]:
    return wire_run()


def record_to(path: Path, messages, views: ViewOptions | None = FULL,
              run_id: str = RUN) -> Recorder:
    """`messages` recorded into `path`, with full views unless `views` says otherwise."""
    with RunWriter(path) as w:
        rec = Recorder(w, Keys(run_id), views=views)
        for key, payload in messages:
            rec.handle(key, payload)
        rec.finish()
    return rec


def tick_of(payload: bytes) -> int:
    return msgpack.unpackb(payload, raw=False)["t"]


def proto_messages(path: Path) -> list[tuple[str, int, bytes]]:
    return [(topic, ns, msg.SerializeToString())
            for topic, ns, msg in open_run(path).iter_proto()]


# -- keys to topics -------------------------------------------------------------------------

@pytest.mark.unit
def test_key_kind_names_the_message_of_a_key():
    keys = Keys(RUN)
    kinds = {keys.strip(key): key_kind(keys.strip(key)) for key in (
        keys.sense(3), keys.cmd(3), keys.share(3, 1), keys.map(3), keys.status(3),
        keys.busy(3), keys.truth, keys.events, keys.info, keys.join)}
    assert kinds == {"robot/3/sense": "sense", "robot/3/cmd": "cmd", "robot/3/share/1": "share",
                     "robot/3/map": "map", "robot/3/status": "status", "robot/3/busy": "busy",
                     "world/truth": "truth", "world/events": "events", "world/info": "info",
                     "world/join": "join"}
    assert set(kinds.values()) - {"join"} == set(SCHEMA_OF_KIND)
    assert SCHEMA_OF_KIND == {  # the schema names the message's class
        "sense": "swarm.Sense", "cmd": "swarm.Cmd", "share": "swarm.Share",
        "map": "swarm.MapSnapshot", "status": "swarm.Status", "busy": "swarm.Busy",
        "truth": "swarm.Truth", "events": "swarm.Event", "info": "swarm.RunInfo"}


@pytest.mark.unit
def test_head_tick_reads_what_msgpack_reads(messages):
    """Every message of the wire begins {v, type, t}, which `head_tick` reads from its bytes;
    whatever else, cut or garbled, it reads as msgpack does."""
    import random

    payloads = [p for _, p in messages]
    for t in (0, 127, 128, 255, 256, 65535, 65536, 1 << 32, (1 << 64) - 1, -1, -32, -33,
              -129, -(1 << 63)):
        payloads += [msgpack.packb({"v": 2, "type": "cmd", "t": t, "robot": 1}),
                     msgpack.packb({"v": 300, "type": "x" * 40, "t": t})]
    payloads += [msgpack.packb(m) for m in ({"v": 2, "type": "c", "t": 1.5},
                                            {"v": 2, "type": "c", "t": True},
                                            {"t": 3, "v": 2}, {"v": 2, "type": "c"}, [1, 2])]
    share = next(p for k, p in messages if "/map" in k)
    payloads += [share[:n] for n in range(40)]
    rng = random.Random(5)
    for _ in range(3000):
        garbled = bytearray(share[:32])
        garbled[rng.randrange(32)] = rng.randrange(256)
        payloads.append(bytes(garbled))
    assert [head_tick(p) for p in payloads] == [unpacked_head_tick(p) for p in payloads]
    assert {head_tick(p) for p in payloads[:len(messages)]} >= set(range(TICKS))


# -- a run recorded in this process ---------------------------------------------------------

@pytest.mark.unit
def test_every_wire_message_is_logged_raw_at_its_simulated_time(messages, tmp_path):
    rec = record_to(tmp_path / "run.mcap", messages)
    assert rec.messages == len(messages) and rec.ended and not rec.rejected
    log = open_run(tmp_path / "run.mcap")
    raw = list(log.iter_raw())
    keys = Keys(RUN)
    # byte for byte, each on /zenoh/<key without the run prefix>; log time = t * dt
    want = sorted((Topics.raw(keys.strip(k)), tick_of(p) if "info" not in k else 0, p)
                  for k, p in messages)
    got = sorted((topic, int(round(ns / (S.dt * 1e9))), p) for topic, ns, p in raw)
    assert got == want
    assert all(ns == int(round(tick_of(p) * S.dt * 1e9)) for t, ns, p in raw
               if not t.endswith("/info"))
    channels = log.channels()
    for topic, (encoding, schema, _) in channels.items():
        if Topics.is_raw(topic):
            assert encoding == "msgpack"
            assert schema == SCHEMA_OF_KIND[key_kind(Topics.stripped_key(topic))], topic
    # the run's info became the log's metadata and its world file an attachment
    meta = log.metadata()
    assert meta["run_id"] == RUN and meta["robots"] == 2 and meta["seed"] == 1
    assert Settings.from_dict({k: v for k, v in meta.items() if k != "run_id"}) == S
    assert log.attachments()["world.toml"].decode() == load_world(S.world).source


@pytest.mark.unit
def test_the_views_are_foxglove_topics_per_robot(messages, tmp_path):
    record_to(tmp_path / "run.mcap", messages)
    log = open_run(tmp_path / "run.mcap")
    channels, counts = log.channels(), log.topics()
    for k in (0, 1):
        assert channels[f"/robot_{k}/scan"][:2] == ("protobuf", "foxglove.LaserScan")
        assert counts[f"/robot_{k}/scan"] == TICKS  # one per sense
        snapshots = sum(1 for t in range(TICKS) if (t + k) % S.log_every == 0 or t == TICKS - 1)
        for layer in ("occupancy", "pheromone", "trace"):
            assert channels[f"/robot_{k}/{layer}"][:2] == ("protobuf", "foxglove.Grid")
            assert counts[f"/robot_{k}/{layer}"] == snapshots, layer
    assert channels["/tf"][:2] == ("protobuf", "foxglove.FrameTransforms")
    assert channels["/scene"][:2] == ("protobuf", "foxglove.SceneUpdate")
    assert counts["/tf"] == counts["/scene"] == TICKS  # one per truth, not per robot
    assert counts["/log"] == 2  # the world's start and end events
    # a tick's /tf: each robot's estimate in its map frame, the frames in W, the truths
    _, tf = next((t, m) for topic, t, m in log.iter_proto("/tf") if t == 10 * 100_000_000)
    frames = {(x.parent_frame_id, x.child_frame_id) for x in tf.transforms}
    assert frames == {("robot_0/map", "robot_0"), ("robot_1/map", "robot_1"),
                      ("world", "robot_0/map"), ("world", "robot_1/map"),
                      ("world", "robot_0/truth"), ("world", "robot_1/truth")}
    est = next(x for x in tf.transforms if x.child_frame_id == "robot_0")
    assert est.translation.x == pytest.approx(0.05 * 10)
    # the walls go out with the scene every SCENE_WALLS_EVERY ticks only
    sizes = {t // 100_000_000: len(m.SerializeToString()) for _, t, m in log.iter_proto("/scene")}
    assert sizes[0] > 2 * sizes[1] and sizes[SCENE_WALLS_EVERY] > 2 * sizes[1]


def json_messages(path: Path, topic: str) -> list[tuple[int, dict]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(m.log_time, json.loads(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.mark.unit
def test_the_explored_fraction_is_logged_at_each_snapshot(messages, tmp_path):
    """`/robot_<k>/stats` and `/team/stats` carry the explored fraction that the summary
    computes from the same snapshots, at each snapshot's time."""
    from swarm.core import metrics
    from swarm.core.geometry import Pose2D
    from swarm.core.snapshot import TileMap, decode_tiles

    record_to(tmp_path / "run.mcap", messages)
    log = open_run(tmp_path / "run.mcap")
    channels = log.channels()
    world = load_world(S.world)
    sectors = []
    for k in (0, 1):
        assert channels[f"/robot_{k}/stats"] == ("json", "swarm.Stats", "jsonschema")
        got = json_messages(tmp_path / "run.mcap", f"/robot_{k}/stats")
        tm = TileMap(S.tile_cells, S.cell_size, S.rho)
        want = []
        for key, payload in messages:
            if key == Keys(RUN).map(k):
                snap = MapSnapshot.decode(payload)
                tm.apply(decode_tiles(snap.tiles, S.tile_cells, 1 << 26), snap.keyframe,
                         snap.map_time)
                trace, corner = tm.dense("trace")
                frac = metrics.explored_fraction(trace, corner, S.cell_size,
                                                 Pose2D(*STARTS[k]), world)
                want.append((int(round(snap.t * S.dt * 1e9)), {"tick": snap.t,
                                                               "explored": frac}))
        # one at each snapshot, also those that came before the first truth (which says
        # where k started): they waited for it
        assert got == want
        assert got[-1][1]["explored"] > 0
        sectors.append(metrics.explored_sectors(trace, corner, S.cell_size,
                                                Pose2D(*STARTS[k]), world))
    team = json_messages(tmp_path / "run.mcap", "/team/stats")
    assert team[-1][1]["explored"] == metrics.team_explored_fraction(sectors)
    assert [v["tick"] for _, v in team] == sorted(v["tick"] for _, v in team)


@pytest.mark.unit
def test_without_views_only_the_wire_channels_are_written(messages, tmp_path):
    rec = record_to(tmp_path / "wire.mcap", messages, views=None)
    assert rec.ended and rec.messages == len(messages)
    log = open_run(tmp_path / "wire.mcap")
    assert all(Topics.is_raw(t) for t in log.topics())
    assert sum(log.topics().values()) == len(messages)
    assert log.metadata()["run_id"] == RUN


@pytest.mark.unit
def test_views_served_without_views_in_the_file(messages, tmp_path):
    """`--live --views none`: the recorder builds the Foxglove topics and logs them on the
    context (which a live server is a sink of), and the file keeps the wire channels only."""
    with RunWriter(tmp_path / "wire.mcap", views=False) as w:
        rec = Recorder(w, Keys(RUN), views=LIGHT)
        for key, payload in messages:
            rec.handle(key, payload)
        logged = dict(w.counts)
    log = open_run(tmp_path / "wire.mcap")
    assert all(Topics.is_raw(t) for t in log.topics())
    assert sum(log.topics().values()) == len(messages)
    assert logged["/tf"] == TICKS and logged["/robot_1/occupancy"] > 0
    assert log.metadata()["run_id"] == RUN and "world.toml" in log.attachments()


@pytest.mark.unit
def test_derived_views_are_the_live_ones(messages, tmp_path):
    """`swarm log views`: a wire-only log's Foxglove topics, derived afterwards, are the
    recorder's live ones, message for message and byte for byte."""
    record_to(tmp_path / "live.mcap", messages, views=LIGHT)
    record_to(tmp_path / "wire.mcap", messages, views=None)
    n = derive_views(tmp_path / "wire.mcap", tmp_path / "derived" / "run.mcap")
    assert n == len(messages)
    live, derived = open_run(tmp_path / "live.mcap"), open_run(tmp_path / "derived" / "run.mcap")
    assert derived.topics() == live.topics()
    assert proto_messages(tmp_path / "derived" / "run.mcap") == proto_messages(
        tmp_path / "live.mcap")
    assert list(derived.iter_raw()) == list(live.iter_raw())
    assert derived.metadata() == live.metadata()
    where = derived.metadata("recorder")
    assert where["derived_from"] == str(tmp_path / "wire.mcap") and where["views"] == "light"
    # a log with the run's metadata but not its info message: nothing to draw from
    with RunWriter(tmp_path / "no-info.mcap") as w:
        w.start(open_run(tmp_path / "wire.mcap").metadata())
        for key, payload in messages[1:]:
            w.write_raw(Topics.RAW_PREFIX + Keys(RUN).strip(key), "swarm.X", payload, 0)
    with pytest.raises(ValueError, match="no world/info message"):
        derive_views(tmp_path / "no-info.mcap", tmp_path / "x.mcap")


@pytest.mark.unit
def test_views_of_a_log_that_never_got_the_runs_info_are_refused(messages, tmp_path):
    record_to(tmp_path / "no-info.mcap", messages[1:], views=None)
    with pytest.raises(ValueError, match="no world/info message"):
        derive_views(tmp_path / "no-info.mcap", tmp_path / "x.mcap")


@pytest.mark.unit
def test_bad_and_foreign_messages_are_logged_raw_and_counted(messages, tmp_path):
    keys = Keys(RUN)
    info, start = messages[0], messages[1]
    forged = [
        (keys.info, RunInfo(run_id="another-run", settings={"robots": 99}, world="x",
                            tick=0).encode()),  # another run's info: not this log's settings
        info, start,
        (keys.sense(0), b"\xc1 not msgpack"),
        (keys.truth, msgpack.packb({"v": 1, "type": "Truth", "t": 5})),  # fields missing
        # robot 1's key, robot 0's snapshot: raw only, never drawn as robot 1's map
        (keys.map(1), next(p for k, p in messages if k == keys.map(0))),
        (keys.share(0, 1), Share(t=3, sender=0, to=1, pose=(0.0, 0.0, 0.0), bearing=0.0,
                                 map_time=0, tiles=b"", tile_count=0, full_bytes=0, seq=0,
                                 base=-1, want_full=False).encode()),
        (keys.cmd(0), Cmd(t=4, robot=0, heading=0.1).encode()),
    ]
    rec = record_to(tmp_path / "run.mcap", forged)
    assert rec.settings is not None and rec.settings.robots == S.robots
    assert rec.messages == len(forged) and sum(rec.rejected.values()) >= 2
    log = open_run(tmp_path / "run.mcap")
    assert log.metadata()["run_id"] == RUN
    raw = {(t, p) for t, _, p in log.iter_raw()}
    assert {(Topics.raw(keys.strip(k)), p) for k, p in forged} == raw
    topics = log.topics()
    assert "/robot_1/occupancy" not in topics and "/robot_0/scan" not in topics
    assert topics[Topics.RAW_PREFIX + "robot/0/share/1"] == 1
    assert log.channels()[Topics.RAW_PREFIX + "robot/0/share/1"][1] == "swarm.Share"
    # an undecodable message is stamped at the latest time seen so far, never at zero
    cmd_ns = next(ns for t, ns, _ in log.iter_raw(Topics.RAW_PREFIX + "robot/0/cmd"))
    assert cmd_ns == int(round(4 * S.dt * 1e9))


@pytest.mark.unit
def test_a_log_without_the_runs_info_has_no_settings(messages, tmp_path):
    rec = record_to(tmp_path / "run.mcap", messages, run_id="someone-else")
    assert rec.settings is None, "the info of another run id is not taken"
    assert rec.messages == len(messages)


# -- repair ---------------------------------------------------------------------------------

@pytest.mark.unit
def test_repair_segments_recovers_a_cut_segment_in_place(messages, tmp_path):
    base = tmp_path / "run.mcap"
    record_to(base, messages)
    record_to(tmp_path / "run.1.mcap", messages[:200], views=None)  # 200 messages
    whole = (tmp_path / "run.1.mcap").read_bytes()
    (tmp_path / "run.1.mcap").write_bytes(whole[: len(whole) * 2 // 3])
    before = base.read_bytes()
    with pytest.raises(BrokenLogError):
        open_run(tmp_path / "run.1.mcap")
    repaired = repair_segments(base)
    assert [p.name for p, _ in repaired] == ["run.1.mcap"]
    (_, report), = repaired
    assert 0 < report.kept < 200
    assert base.read_bytes() == before, "a whole segment is left as it was"
    kept = list(open_run(tmp_path / "run.1.mcap").iter_raw())
    assert len(kept) == report.kept
    assert not list(tmp_path.glob("*.recovering"))
    assert repair_segments(base) == []  # nothing left to repair: whole segments are kept
    run = open_run(tmp_path)  # both segments read as one run again
    assert sum(run.topics().values()) > len(messages)


# -- a real run ------------------------------------------------------------------------------

@pytest.mark.net
def test_a_real_runs_log_has_every_channel_of_the_recorder(swarm_run):
    out, summary = swarm_run("--robots", "2", "--iterations", "60", "--seed", "4")
    log = open_run(out)
    channels, counts = log.channels(), log.topics()
    want = {"/zenoh/world/info", Topics.WORLD_TRUTH, Topics.WORLD_EVENTS, "/tf", "/scene",
            "/log"}
    for k in (0, 1):
        want |= {f"/zenoh/robot/{k}/{kind}" for kind in ("sense", "cmd", "map", "status")}
        want |= {f"/robot_{k}/{v}" for v in ("scan", "occupancy", "pheromone", "trace")}
    assert want <= set(channels), want - set(channels)
    for topic, (encoding, schema, _) in channels.items():
        if Topics.is_raw(topic):
            assert encoding == "msgpack"
            assert schema == SCHEMA_OF_KIND[key_kind(Topics.stripped_key(topic))], topic
        elif topic.endswith("/stats"):
            assert (encoding, schema) == ("json", "swarm.Stats"), topic
        else:
            assert encoding == "protobuf" and schema.startswith("foxglove."), topic
    assert counts[Topics.WORLD_TRUTH] == counts["/tf"] == counts["/scene"] == 60
    assert counts["/zenoh/robot/0/sense"] == counts["/robot_0/scan"] == 60
    # log time is simulated time: truth t at t * dt
    truths = [(ns, tick_of(p)) for _, ns, p in log.iter_raw(Topics.WORLD_TRUTH)]
    assert [t for _, t in truths] == list(range(60))
    assert all(ns == int(round(t * 0.1 * 1e9)) for ns, t in truths)
    meta = log.metadata("recorder")
    wire = sum(n for t, n in counts.items() if Topics.is_raw(t))
    assert meta["messages"] == wire and meta["ended"] and meta["views"] == "light"
    assert meta["segment"] == "run.mcap" and json.loads(meta["undecodable"]) == {}
    assert summary["iterations"] == 60


class _Tokens:
    """The liveliness tokens a presence sees, set by the test."""

    def __init__(self) -> None:
        self.tokens: set[str] = set()

    def alive(self) -> set[str]:
        return set(self.tokens)


@pytest.mark.unit
def test_a_run_without_a_world_ends_when_each_robot_put_its_last_tick(messages, tmp_path):
    """robots_gone: False while an agent is left or one was never seen, None once all are
    gone but one stopped short (the recorder then waits for a restart), True once each
    robot's final sense is in."""
    from swarm.runtime.recorder import robots_gone

    with RunWriter(tmp_path / "run.mcap") as w:
        rec = Recorder(w, Keys(RUN), views=None)
        rec.set_robots_run(S)
        presence, seen = _Tokens(), set()
        presence.tokens = {"robot/0"}
        assert robots_gone(presence, seen, S, rec.finished) is False  # robot 1 never seen
        senses = [(k, p) for k, p in messages if k.endswith("/sense")]
        for key, payload in senses[:-2]:  # robot 0's and robot 1's last senses held back
            rec.handle(key, payload)
        presence.tokens = {"robot/1"}
        assert robots_gone(presence, seen, S, rec.finished) is False  # robot 1 is here
        presence.tokens = set()
        assert robots_gone(presence, seen, S, rec.finished) is None  # both stopped short
        rec.handle(*senses[-2])
        assert rec.finished == {0} and robots_gone(presence, seen, S, rec.finished) is None
        rec.handle(*senses[-1])
        assert robots_gone(presence, seen, S, rec.finished) is True
