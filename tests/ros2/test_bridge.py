"""The bridge process on loopback: what a ROS 2 node over rmw_zenoh would see of a run.

A real router and a real `swarm ros2 bridge` process; the test plays the world (it answers
`world/info` and puts senses and map snapshots) and is the ROS 2 side with raw Zenoh: the
data keys, the attachments, the liveliness tokens, and a late subscriber's latched map the
way rmw_zenoh's transient-local subscription asks for it (an AdvancedSubscriber that
detects the publisher and queries its cache). The same checks run from a session of
eclipse-zenoh 1.6 (the line released rmw_zenoh builds use) when a venv of it is at
$SWARM_ZENOH16 (default /tmp/z16; `python3 -m venv /tmp/z16 && /tmp/z16/bin/pip install
'eclipse-zenoh>=1.6,<1.7'`), and are skipped otherwise.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarm.core.keys import Keys
from swarm.core.messages import MapSnapshot, RunInfo, Sense
from swarm.core.settings import Settings
from swarm.core.snapshot import encode_tiles
from swarm.core.tiles import Tile
from swarm.ros2 import msgs, rmw
from swarm.runtime.republish import start_router, stop_router
from swarm.runtime.transport.config import zenoh_config
from swarm.runtime.transport.session import open_session

pytestmark = pytest.mark.net

ROOT = Path(__file__).resolve().parents[2]
S = Settings(robots=2)
SCAN_KEY = rmw.topic_key(0, "/robot_0/scan", msgs.LASER_SCAN)
MAP_KEY = rmw.topic_key(0, "/robot_0/map", msgs.OCCUPANCY_GRID)
ZENOH16 = Path(os.environ.get("SWARM_ZENOH16", "/tmp/z16")) / "bin" / "python"


def wait_for(what, timeout: float, why: str):
    """Poll `what()` until truthy; the deadline only ends a hung test."""
    deadline = time.monotonic() + timeout
    while True:
        got = what()
        if got:
            return got
        assert time.monotonic() < deadline, why
        time.sleep(0.05)


class World:
    """The test's stand-in for the world server and the agents: info, senses, snapshots."""

    def __init__(self, z: zenoh.Session, run_id: str):
        self.z = z
        self.keys = Keys(run_id)
        info = RunInfo(run_id=run_id, settings=S.to_dict(), world="", tick=0).encode()
        self.q = z.declare_queryable(self.keys.info,
                                     lambda query: query.reply(self.keys.info, info))
        self.t = 0

    def sense(self) -> None:
        ranges = np.linspace(1.0, 3.0, S.laser_beams).astype(np.float32)
        for k in range(S.robots):
            self.z.put(self.keys.sense(k), Sense(t=self.t, robot=k, pose=(0.01 * self.t, 0.0, 0.0),
                                                 ranges=ranges, neighbours=(), collided=False,
                                                 final=False).encode())
        self.t += 1

    def snapshot(self, value: float) -> None:
        occ = np.full((S.tile_cells, S.tile_cells), value, dtype=np.float32)
        tiles = [Tile("occupancy", 0, 0, occ)]
        self.z.put(self.keys.map(0), MapSnapshot(t=self.t, robot=0, keyframe=True,
                                                 pose=(0.0, 0.0, 0.0), map_time=self.t,
                                                 tiles=encode_tiles(tiles), tile_count=1).encode())


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    proc, endpoint = start_router()
    try:
        yield endpoint
    finally:
        stop_router(proc)


@pytest.fixture(scope="module")
def run(router: str, tmp_path_factory) -> Iterator[tuple[World, zenoh.Session]]:
    """A bridge on run `ros2-<hex>`, its graph declared; the world's session."""
    run_id = f"ros2-{uuid.uuid4().hex[:8]}"
    ready = tmp_path_factory.mktemp("bridge") / "ready.json"
    log = (ready.parent / "bridge.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "swarm", "ros2", "bridge", "--run-id", run_id,
                             "--connect", router, "--ready-file", str(ready)], cwd=ROOT,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        with open_session(zenoh_config(mode="peer", connect=[router])) as z:
            world = World(z, run_id)
            wait_for(lambda: ready.exists() or proc.poll() is not None, 60,
                     "the bridge declared no graph")
            assert proc.poll() is None, (ready.parent / "bridge.log").read_text()
            yield world, z
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0, (ready.parent / "bridge.log").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def test_scans_carry_the_attachment_and_a_sequence_rising_by_one(run) -> None:
    world, z = run
    seen: list[tuple[str, bytes, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.append((str(sample.key_expr), sample.payload.to_bytes(),
                         sample.attachment.to_bytes() if sample.attachment else b""))

    sub = z.declare_subscriber("0/robot_0/scan/**", on_sample)
    try:
        def enough() -> bool:
            world.sense()
            time.sleep(0.02)
            return len(seen) >= 20

        wait_for(enough, 60, "no scans on 0/robot_0/scan/**")
    finally:
        sub.undeclare()
    with lock:
        got = list(seen)
    assert {key for key, _, _ in got} == {SCAN_KEY}
    assert all(len(att) == 33 for _, _, att in got)
    parsed = [rmw.parse_attachment(att) for _, _, att in got]
    seqs = [seq for seq, _, _ in parsed]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len({gid for _, _, gid in parsed}) == 1
    scan = msgs.deserialize(got[-1][1], msgs.LASER_SCAN)
    assert scan.header.frame_id == "robot_0/base_link" and len(scan.ranges) == S.laser_beams
    assert scan.ranges[0] == pytest.approx(1.0) and scan.ranges[-1] == pytest.approx(3.0)


def test_every_node_and_publisher_has_its_liveliness_token(run) -> None:
    _, z = run
    want = {"/clock", "/tf", "/tf_static"} | {
        f"/robot_{k}/{leaf}" for k in range(2) for leaf in ("scan", "odom", "map", "pheromone")}

    def tokens() -> list[rmw.Token]:
        return [rmw.parse_token(str(r.ok.key_expr))
                for r in z.liveliness().get("@ros2_lv/0/**", timeout=5.0) if r.ok is not None]

    # the tokens reach the router after the bridge declares them: ask until all are there
    got = wait_for(lambda: (ts := tokens()) and len(ts) >= len(want) + 3 and ts, 30,
                   "the bridge's tokens did not all show")
    nodes = {(t.namespace, t.node_name) for t in got if t.kind == rmw.NODE}
    assert nodes == {("/", "swarm_bridge"), ("/robot_0", "agent"), ("/robot_1", "agent")}
    pubs = {t.topic: t for t in got if t.kind == rmw.PUBLISHER}
    assert set(pubs) == want
    scan = pubs["/robot_0/scan"]
    assert (scan.dds_type, scan.type_hash) == ("sensor_msgs::msg::dds_::LaserScan_",
                                               rmw.type_hash(msgs.LASER_SCAN))
    assert pubs["/robot_0/map"].qos == rmw.QoS(durability=rmw.TRANSIENT_LOCAL, depth=1)
    assert len({t.zid for t in got}) == 1


def test_a_late_subscriber_gets_the_latest_map(run) -> None:
    world, z = run
    import zenoh.ext as zx

    maps: list[bytes] = []
    watch = z.declare_subscriber(MAP_KEY, lambda s: maps.append(s.payload.to_bytes()))
    world.snapshot(-5.0)
    world.snapshot(5.0)  # the latest: every cell occupied
    wait_for(lambda: len(maps) >= 2, 30, "the bridge published no two maps")
    watch.undeclare()
    got: list[bytes] = []
    # as rmw_zenoh subscribes a reliable transient-local topic of depth 1
    sub = zx.declare_advanced_subscriber(
        z, MAP_KEY, lambda s: got.append(s.payload.to_bytes()),
        history=zx.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zx.RecoveryConfig(heartbeat=True), subscriber_detection=True)
    try:
        wait_for(lambda: got, 30, "a late subscriber got no /robot_0/map")
    finally:
        sub.undeclare()
    assert len(got) == 1  # the cache holds the last map only
    grid = msgs.deserialize(got[0], msgs.OCCUPANCY_GRID)
    assert (grid.info.width, grid.info.height) == (S.tile_cells, S.tile_cells)
    assert set(grid.data.tolist()) == {99}


ZENOH16_CLIENT = r"""
import json, struct, sys, threading, time
import zenoh, zenoh.ext as zx
endpoint, scan_key, map_key = sys.argv[1:4]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
z = zenoh.open(conf)
seqs, maps = [], []
sub = z.declare_subscriber(scan_key, lambda s: seqs.append(
    struct.unpack_from("<q", s.attachment.to_bytes())[0] if s.attachment is not None
    and len(s.attachment.to_bytes()) == 33 else -1))
late = zx.declare_advanced_subscriber(z, map_key, lambda s: maps.append(len(s.payload.to_bytes())),
    history=zx.HistoryConfig(detect_late_publishers=True, max_samples=1),
    recovery=zx.RecoveryConfig(heartbeat=True), subscriber_detection=True)
tokens = [str(r.ok.key_expr) for r in z.liveliness().get("@ros2_lv/0/**", timeout=5.0)
          if r.ok is not None]
print(json.dumps({"version": zenoh.__version__ if hasattr(zenoh, "__version__") else "",
                  "ready": True}), flush=True)
deadline = time.monotonic() + 30
while (len(seqs) < 10 or not maps) and time.monotonic() < deadline:
    time.sleep(0.05)
print(json.dumps({"seqs": seqs, "maps": maps, "tokens": tokens}), flush=True)
late.undeclare(); sub.undeclare(); z.close()
"""


@pytest.mark.skipif(not ZENOH16.exists(), reason=f"no eclipse-zenoh 1.6 venv at {ZENOH16}")
def test_a_zenoh_1_6_session_receives_our_samples(run, router: str) -> None:
    world, _ = run
    world.snapshot(5.0)
    proc = subprocess.Popen([str(ZENOH16), "-c", ZENOH16_CLIENT, router, SCAN_KEY, MAP_KEY],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert json.loads(first)["ready"], proc.stderr.read() if proc.stderr else ""
        done: list[str] = []
        reader = threading.Thread(target=lambda: done.append(proc.stdout.readline()))  # type: ignore[union-attr]
        reader.start()

        def finished() -> bool:
            world.sense()
            time.sleep(0.02)
            return bool(done)

        wait_for(finished, 60, "the zenoh 1.6 client did not finish")
        reader.join()
        out = json.loads(done[0])
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seqs = out["seqs"]
    assert len(seqs) >= 10 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert out["maps"], "the 1.6 late subscriber got no map"
    assert any("/MP/%/%robot_0/agent/%robot_0%scan/" in t for t in out["tokens"])
