"""The MCAP run log: round trips, segments, a real crash and its recovery, Foxglove schemas."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import msgpack
import numpy as np
import pytest
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from swarm.runlog.reader import BrokenLogError, next_segment_path, open_run, segment_paths
from swarm.runlog.recover import recover
from swarm.runlog.view_bytes import SCHEMAS, ViewEncoder
from swarm.runlog.views import grid_to_array, occupancy_percent
from swarm.runlog.writer import RunWriter, decode_metadata, encode_metadata

REPO = Path(__file__).resolve().parents[2]
ENC = ViewEncoder(0.1, (-1.0, 1.0))


def parsed(cls, data: bytes):
    msg = cls()
    msg.ParseFromString(data)
    return msg


def write_log(w: RunWriter, text: str, ns: int) -> None:
    w.write_proto("/log", SCHEMAS["Log"], ENC.log(text, ns), ns)

CONFIG = {
    "world": "rooms1",
    "robots": 4,
    "seed": 12345,
    "noise": False,
    "ias": {"rho": 0.05, "R_D": 1.5, "S": 360},
    "sizes": [0.1, 32],
    "tricky": "3",
    "also_tricky": "true",
    "quoted": '"x"',
    "empty": "",
}


def _grids() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    logodds = rng.normal(0.0, 3.0, size=(20, 30))
    logodds[rng.random((20, 30)) < 0.3] = 0.0
    return {
        "occupancy": occupancy_percent(logodds),
        "trace": (rng.random((11, 13)) < 0.4).astype(np.uint8),
        "pheromone": rng.random((200, 300), dtype=np.float32),
    }


def _write_sample(path: Path) -> dict[str, np.ndarray]:
    grids = _grids()
    with RunWriter(path) as w:
        w.start(CONFIG)
        w.attach("world.toml", b'name = "rooms1"\nwidth = 30.0\n', "application/toml")
        for k in range(3):
            w.write_raw("/zenoh/cmd/0", "swarm.Cmd", msgpack.packb({"tick": k}), 10 + k)
        for i, (layer, arr) in enumerate(grids.items()):
            data = ENC.grid(arr, frame_id="robot_0/map", origin_xy=(-1.25 * i, 0.75),
                            ns=100 + i, field_name=layer)
            w.write_proto(f"/robot_0/{layer}", SCHEMAS["Grid"], data, 100 + i)
    return grids


# --- the views' messages -----------------------------------------------------------------


@pytest.mark.unit
def test_occupancy_percent_follows_ros_convention() -> None:
    l_odds = np.array([0.0, 1e-9, -1e9, 1e9, math.log(3.0), -math.log(3.0)])
    assert occupancy_percent(l_odds).tolist() == [-1, 50, 0, 100, 75, 25]
    assert occupancy_percent(l_odds).dtype == np.int8


@pytest.mark.unit
@pytest.mark.parametrize("dtype", [np.int8, np.uint8, np.float32])
def test_grid_message_layout(dtype: type) -> None:
    arr = np.arange(12).reshape(3, 4).astype(dtype)
    msg = parsed(Grid, ViewEncoder(0.1, (0.0, 1.0)).grid(
        arr, frame_id="robot_2/map", origin_xy=(1.5, -2.0), ns=3_000_000_007,
        field_name="layer"))
    size = np.dtype(dtype).itemsize
    assert (msg.column_count, msg.row_stride, msg.cell_stride) == (4, 4 * size, size)
    assert (msg.cell_size.x, msg.cell_size.y) == (0.1, 0.1)
    assert (msg.pose.position.x, msg.pose.position.y, msg.pose.orientation.w) == (1.5, -2.0, 1.0)
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (3, 7)
    assert msg.fields[0].name == "layer" and msg.fields[0].offset == 0
    assert msg.data[:size] == arr[0, 0].tobytes()  # row 0 (lowest y) first
    back, origin, cell, frame = grid_to_array(msg)
    assert back.dtype == arr.dtype and np.array_equal(back, arr)
    assert (origin, cell, frame) == ((1.5, -2.0), 0.1, "robot_2/map")


@pytest.mark.unit
def test_grid_refuses_other_dtypes() -> None:
    with pytest.raises(ValueError, match="int8, uint8 or float32"):
        ENC.grid(np.zeros((2, 2)), frame_id="f", origin_xy=(0, 0), ns=0, field_name="x")


@pytest.mark.unit
def test_laser_scene_log() -> None:
    scan = parsed(LaserScan, ENC.laser_scan(0, np.array([1.0, 2.0, np.inf]), 5))
    assert list(scan.ranges)[:2] == [1.0, 2.0] and scan.frame_id == "robot_0"
    assert (scan.start_angle, scan.end_angle) == (-1.0, 1.0)
    enc = ViewEncoder(0.1, (-1.0, 1.0))
    enc.set_static(np.array([[0.0, 0.0, 5.0, 0.0]]), [(0, 0, 5, 5), (5, 0, 10, 5)])
    scene = parsed(SceneUpdate, enc.scene_update(
        9, static=True, robots=[(0, 1.0, 1.0, 0.0, 0.2, True), (3, 2.0, 1.0, 1.0, 0.2, False)],
        links=[(1.0, 1.0, 2.0, 1.0)]))
    ids = [e.id for e in scene.entities]
    assert ids == ["walls", "sectors", "robot_0", "robot_3", "links"]
    assert all(e.frame_id == "world" for e in scene.entities)
    assert len(scene.entities[1].lines[0].points) == 16
    assert len(scene.entities[4].lines[0].points) == 2
    assert scene.entities[3].cylinders[0].color.a == pytest.approx(0.6)  # a dead robot
    cleared = parsed(SceneUpdate, enc.scene_update(0, static=False, robots=[], links=[]))
    assert [(e.id, len(e.lines)) for e in cleared.entities] == [("links", 0)]
    entry = parsed(Log, ENC.log("robot 1 met robot 2", 11, level="warning"))
    assert entry.level == entry.WARNING and entry.name == "swarm"
    with pytest.raises(ValueError, match="level"):
        ENC.log("x", 0, level="loud")


# --- writing and reading -----------------------------------------------------------------


@pytest.mark.unit
def test_metadata_encoding_round_trips_exactly() -> None:
    encoded = encode_metadata(CONFIG)
    assert all(isinstance(v, str) for v in encoded.values())
    assert encoded["world"] == "rooms1"  # plain strings stay readable
    assert decode_metadata(encoded) == CONFIG


@pytest.mark.unit
def test_round_trip_grids_raw_metadata_attachments(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    grids = _write_sample(path)
    run = open_run(tmp_path)
    assert run.metadata() == CONFIG
    assert run.attachments() == {"world.toml": b'name = "rooms1"\nwidth = 30.0\n'}
    assert list(run.iter_raw()) == [
        ("/zenoh/cmd/0", 10 + k, msgpack.packb({"tick": k})) for k in range(3)
    ]
    got = {topic: msg for topic, _, msg in run.iter_proto()}
    for i, (layer, arr) in enumerate(grids.items()):
        back, origin, cell, frame = grid_to_array(got[f"/robot_0/{layer}"])
        assert back.dtype == arr.dtype and back.tobytes() == arr.tobytes()
        assert (origin, cell, frame) == ((-1.25 * i, 0.75), 0.1, "robot_0/map")
    assert run.topics() == {
        "/zenoh/cmd/0": 3, "/robot_0/occupancy": 1, "/robot_0/trace": 1, "/robot_0/pheromone": 1,
    }  # fmt: skip
    assert run.time_span() == (10, 102)
    assert run.last_message("/zenoh/cmd/0") == (12, msgpack.packb({"tick": 2}))
    t, last = run.last_message("/robot_0/trace")
    assert t == 101 and np.array_equal(grid_to_array(last)[0], grids["trace"])
    assert run.last_message("/nope") is None
    assert [t for _, t, _ in run.iter_raw("/zenoh/cmd/0", start_ns=11, end_ns=12)] == [11]
    assert list(run.iter_raw(topics=["/robot_0/trace"])) == []  # protobuf, not raw


@pytest.mark.unit
def test_chunks_are_zstd(tmp_path: Path) -> None:
    """The contract (docs/design.md, the log): every chunk is zstd, whole and checked."""
    import zlib

    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    path = tmp_path / "run.mcap"
    _write_sample(path)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    for c in chunks:
        raw = zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
        assert len(raw) == c.uncompressed_size and zlib.crc32(raw) == c.uncompressed_crc
    assert sum(c.uncompressed_size for c in chunks) > 200 * 300 * 4  # the pheromone grid


@pytest.mark.unit
def test_writer_counts_checks_and_closes_idempotently(tmp_path: Path) -> None:
    w = RunWriter(tmp_path / "run.mcap")
    try:
        w.write_raw("/a", "swarm.A", b"\x01", 1)
        w.write_raw("/a", "swarm.A", b"\x02", 2)
        write_log(w, "hi", 3)
        with pytest.raises(ValueError, match="carries"):
            w.write_raw("/a", "swarm.B", b"\x03", 4)
        assert w.counts == {"/a": 2, "/log": 1}
    finally:
        w.close()
    w.close()
    assert w.closed
    with pytest.raises(ValueError, match="closed"):
        w.write_raw("/a", "swarm.A", b"\x04", 5)
    assert open_run(tmp_path / "run.mcap").topics() == {"/a": 2, "/log": 1}


@pytest.mark.unit
def test_foxglove_schema_names_and_encodings(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    messages = {
        "/robot_0/occupancy": ("Grid", ENC.grid(np.zeros((2, 2), np.int8),
                                                frame_id="robot_0/map", origin_xy=(0, 0),
                                                ns=1, field_name="occupancy")),
        "/robot_0/scan": ("LaserScan", ENC.laser_scan(0, np.ones(5), 1)),
        "/tf": ("FrameTransforms", ENC.frame_transforms([("world", "robot_0", 0, 0, 0)], 1)),
        "/scene": ("SceneUpdate", ENC.scene_update(1, static=False,
                                                   robots=[(0, 0, 0, 0, 0.2, True)], links=[])),
        "/log": ("Log", ENC.log("start", 1)),
    }  # fmt: skip
    with RunWriter(path) as w:
        for topic, (kind, data) in messages.items():
            w.write_proto(topic, SCHEMAS[kind], data, 1)
        w.write_raw("/zenoh/sense/0", "swarm.Sense", b"\x80", 1)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    found = {
        c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                  summary.schemas[c.schema_id].encoding)
        for c in summary.channels.values()
    }  # fmt: skip
    assert found == {
        "/robot_0/occupancy": ("protobuf", "foxglove.Grid", "protobuf"),
        "/robot_0/scan": ("protobuf", "foxglove.LaserScan", "protobuf"),
        "/tf": ("protobuf", "foxglove.FrameTransforms", "protobuf"),
        "/scene": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        "/log": ("protobuf", "foxglove.Log", "protobuf"),
        "/zenoh/sense/0": ("msgpack", "swarm.Sense", ""),
    }
    decoded = {topic: msg for topic, _, msg in open_run(path).iter_proto()}
    assert decoded.keys() == messages.keys()
    classes = {"Grid": Grid, "LaserScan": LaserScan, "Log": Log, "SceneUpdate": SceneUpdate}
    for topic, (kind, data) in messages.items():  # the reader decodes with the file's schemas
        if kind in classes:
            assert decoded[topic].SerializeToString() == parsed(
                classes[kind], data).SerializeToString(), topic


# --- segments ----------------------------------------------------------------------------


@pytest.mark.unit
def test_segments_read_as_one_ordered_stream(tmp_path: Path) -> None:
    assert next_segment_path(tmp_path) == tmp_path / "run.mcap"
    for seg, times in enumerate([range(0, 20, 2), range(1, 20, 2)]):
        path = next_segment_path(tmp_path)
        assert path.name == ["run.mcap", "run.1.mcap"][seg]
        with RunWriter(path) as w:
            w.start({"segment": seg})
            for t in times:
                w.write_raw("/zenoh/tick", "swarm.Tick", msgpack.packb(t), t)
                write_log(w, f"t={t}", t)
    assert next_segment_path(tmp_path / "run.mcap").name == "run.2.mcap"
    assert [p.name for p in segment_paths(tmp_path)] == ["run.mcap", "run.1.mcap"]
    run = open_run(tmp_path / "run.mcap")
    assert [msgpack.unpackb(p) for _, _, p in run.iter_raw()] == list(range(20))
    assert [t for _, t, _ in run.iter_proto()] == list(range(20))
    assert run.topics() == {"/zenoh/tick": 20, "/log": 20}
    assert run.last_message("/log")[1].message == "t=19"
    assert run.metadata() == {"segment": 0}
    assert [t for _, t, _ in run.iter_raw(start_ns=5, end_ns=9)] == [5, 6, 7, 8]


# --- crashes -----------------------------------------------------------------------------

CHILD = textwrap.dedent(
    """
    import sys, time
    import msgpack
    from swarm.runlog.view_bytes import SCHEMAS, ViewEncoder
    from swarm.runlog.writer import RunWriter
    w = RunWriter(sys.argv[1], flush_interval_s=0.02)
    w.start({"world": "rooms1"})
    n = 0
    while True:
        w.write_raw("/zenoh/cmd/%d" % (n % 3), "swarm.Cmd", msgpack.packb({"n": n}), n)
        if n % 10 == 0:
            w.write_proto("/log", SCHEMAS["Log"], ViewEncoder.log("n=%d" % n, n), n)
        n += 1
        if w.maybe_flush():
            print(sum(w.counts.values()), flush=True)  # messages on disk
        time.sleep(0.0002)
    """
)


@pytest.mark.proc
def test_killed_writer_is_refused_then_recovered(tmp_path: Path) -> None:
    broken = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(broken)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout is not None
        flushed = [int(child.stdout.readline()) for _ in range(8)]
        child.send_signal(signal.SIGKILL)
        flushed += [int(line) for line in child.stdout.read().split()]
    finally:
        child.kill()
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    last_flushed = max(flushed)

    with pytest.raises(BrokenLogError) as err:
        open_run(broken)
    assert "swarm log recover" in str(err.value) and str(broken) in str(err.value)

    fixed = tmp_path / "fixed.mcap"
    report = recover(broken, fixed)
    with open(fixed, "rb") as f:
        messages = list(make_reader(f).iter_messages())
    assert len(messages) == report.kept >= last_flushed
    assert report.last_log_time_ns == max(m.log_time for _, _, m in messages)
    assert report.stopped_at
    run = open_run(fixed)
    assert run.metadata() == {"world": "rooms1"}
    raw = [msgpack.unpackb(p)["n"] for _, _, p in run.iter_raw()]
    assert raw == list(range(len(raw)))  # a gapless prefix


@pytest.mark.unit
def test_recover_every_truncation_point(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    with RunWriter(whole, chunk_size=2048) as w:
        w.start({"world": "empty"})
        for t in range(300):
            w.write_raw("/zenoh/tick", "swarm.Tick", msgpack.packb(t) * 20, t)
    data = whole.read_bytes()
    report = recover(whole, tmp_path / "same.mcap")
    assert report.kept == 300 and report.stopped_at.startswith("footer reached")
    kept_before = 0
    for cut in np.linspace(0, len(data) - 1, 25).astype(int):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        with pytest.raises(BrokenLogError, match="recover"):
            open_run(part)
        out = tmp_path / f"fixed{cut}.mcap"
        report = recover(part, out)
        with open(out, "rb") as f:
            times = [m.log_time for _, _, m in make_reader(f).iter_messages()]
        assert times == list(range(report.kept))
        assert report.kept >= kept_before
        kept_before = report.kept
    assert kept_before > 250


@pytest.mark.unit
def test_recover_leaves_the_mcap_library_as_it_is() -> None:
    import mcap.writer
    import zstandard

    import swarm.runlog.recover  # noqa: F401  (importing it must change nothing)

    assert mcap.writer.zstandard is zstandard
