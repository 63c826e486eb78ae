"""Watching a run live (swarm/runtime/live.py): a real `swarm run --live` and real WebSocket
clients (the `websockets` package) speaking the Foxglove protocol the SDK's server offers.
The address parsing and its refusals are unit tests; the rest runs real processes."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from foxglove_schemas_protobuf.Grid_pb2 import Grid

from swarm.runlog.reader import open_run
from swarm.runlog.summary import comparable
from swarm.runlog.views import grid_to_array, view_topics
from swarm.runtime.live import LiveAddress, LiveError, check_exposure, parse_address
from tests.conftest import ROOT, swarm_cmd

SUBPROTOCOL = "foxglove.sdk.v1"
SCHEMAS = {"/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate",
           "/log": "foxglove.Log", "/robot_0/scan": "foxglove.LaserScan",
           "/robot_0/occupancy": "foxglove.Grid", "/robot_0/pheromone": "foxglove.Grid",
           "/robot_0/trace": "foxglove.Grid", "/robot_1/occupancy": "foxglove.Grid"}
RUN_ARGS = ("--robots", "2", "--iterations", "60", "--seed", "4")


# -- the address --------------------------------------------------------------------------

@pytest.mark.unit
def test_live_addresses_parse_and_bad_ones_name_the_flag():
    assert parse_address("8765") == LiveAddress("127.0.0.1", 8765)
    assert parse_address("0") == LiveAddress("127.0.0.1", 0)
    assert parse_address("0.0.0.0:9000") == LiveAddress("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == LiveAddress("::1", 9000)
    assert str(parse_address("[::1]:9000")) == "[::1]:9000"
    for bad in ("70000", "-1", "x", "host:", ":80", "::1:80", "[::1", "1.2.3.4:65536"):
        with pytest.raises(LiveError, match="--serve"):
            parse_address(bad, "--serve")


@pytest.mark.unit
def test_a_non_loopback_host_warns_and_is_refused_beside_tls_unless_insecure():
    assert check_exposure(LiveAddress("127.0.0.1", 0), tls=True, insecure=False) is None
    assert check_exposure(LiveAddress("localhost", 0), tls=True, insecure=False) is None
    wide = LiveAddress("0.0.0.0", 8765)
    assert "unauthenticated" in check_exposure(wide, tls=False, insecure=False)
    with pytest.raises(LiveError, match="--live-insecure"):
        check_exposure(wide, tls=True, insecure=False)
    assert "unauthenticated" in check_exposure(wide, tls=True, insecure=True)


@pytest.mark.proc
def test_bad_live_values_exit_2_naming_the_flag(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        for args, words in (
                (["run", "--live", "65536"], "--live"),
                (["run", "--live", "nope"], "--live"),
                (["run", "--live-insecure"], "--live-insecure"),
                (["record", "--run-id", "x", "--out", str(tmp_path), "--live", "1.5"], "--live"),
                (["record", "--run-id", "x", "--out", str(tmp_path), "--zenoh-config",
                  str(ROOT / "deploy/secure/client.json5"), "--live", "0.0.0.0:0"],
                 "--live-insecure"),
                (["record", "--run-id", "x", "--out", str(tmp_path), "--live", str(port)],
                 f"--live: cannot serve on 127.0.0.1:{port}"),
                (["run", "--robots", "1", "--out", str(tmp_path / "r"), "--live", str(port)],
                 f"--live: cannot serve on 127.0.0.1:{port}"),
                (["run", "--live", "no.such.host.invalid:0"], "--live: cannot serve on")):
            proc = subprocess.run(swarm_cmd(*args), capture_output=True, text=True, timeout=60,
                                  cwd=ROOT)
            assert proc.returncode == 2, (args, proc.stderr)
            assert words in proc.stderr, (args, proc.stderr)
    finally:
        taken.close()


# -- the Foxglove layout -----------------------------------------------------------------------

LAYOUT = ROOT / "docs" / "foxglove" / "layout.json"


def layout_topics() -> set[str]:
    """Every topic a panel of docs/foxglove/layout.json shows."""
    config = json.loads(LAYOUT.read_text())["configById"]
    topics = set()
    for panel in config.values():
        topics |= set(panel.get("topics", {}))
        topics |= {p["value"].split(".")[0] for p in panel.get("paths", [])}
        if "topicToRender" in panel:
            topics.add(panel["topicToRender"])
    return topics


@pytest.mark.unit
def test_the_layout_is_a_tree_of_its_panels():
    layout = json.loads(LAYOUT.read_text())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    panels = leaves(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == {"3D", "Plot", "RosOut"}
    world = layout["configById"]["3D!world"]
    assert world["followTf"] == "world" and "/scene" in world["topics"]
    assert {"/robot_0/occupancy", "/robot_0/pheromone", "/team/stats", "/log"} <= layout_topics()


# -- a client -------------------------------------------------------------------------------

class Client:
    """A Foxglove WebSocket client: the channels the server advertises, what it said."""

    def __init__(self, ws):
        self.ws = ws
        self.channels: dict[int, dict] = {}  # channel id -> its advertisement
        self.server_info: dict | None = None
        self.status: list[dict] = []
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.got: dict[str, list[tuple[int, bytes]]] = {}  # topic -> (log time, payload)

    @classmethod
    async def connect(cls, url: str, **kw) -> Client:
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, **kw)
        assert ws.subprotocol == SUBPROTOCOL
        return cls(ws)

    def topic_id(self, topic: str) -> int | None:
        return next((i for i, c in self.channels.items() if c["topic"] == topic), None)

    async def subscribe(self, channel_ids) -> None:
        subs = []
        for cid in channel_ids:
            sid = len(self.subs) + 1
            self.subs[sid] = cid
            subs.append({"id": sid, "channelId": cid})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def handle(self, m, subscribe_all: bool = False) -> None:
        if isinstance(m, bytes):
            assert m[0] == 1  # message data: op, subscription id, log time, payload
            sid, log_time = struct.unpack_from("<IQ", m, 1)
            topic = self.channels[self.subs[sid]]["topic"]
            self.got.setdefault(topic, []).append((log_time, m[13:]))
            return
        op = json.loads(m)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            new = [c["id"] for c in op["channels"] if c["id"] not in self.channels]
            self.channels.update({c["id"]: c for c in op["channels"]})
            if subscribe_all and new:
                await self.subscribe(new)
        elif op["op"] == "status":
            self.status.append(op)
            missing = op["message"].removeprefix("Unknown channel ID: ")
            # a channel advertised a moment before the server takes subscriptions to it
            if subscribe_all and missing.isdigit() and int(missing) in self.channels:
                await asyncio.sleep(0.05)
                await self.subscribe([int(missing)])

    async def read(self, until=None, timeout: float = 120.0, subscribe_all=False) -> None:
        """Read until `until(self)` holds or the server closes the connection."""
        deadline = time.monotonic() + timeout
        try:
            while until is None or not until(self):
                m = await asyncio.wait_for(self.ws.recv(), max(0.1, deadline - time.monotonic()))
                await self.handle(m, subscribe_all)
        except websockets.ConnectionClosed:
            pass


def start_live_run(out: Path, *args: str) -> tuple[subprocess.Popen, str]:
    """`swarm run --live 0 ...` in the background; its process and the URL it serves."""
    proc = subprocess.Popen(swarm_cmd("run", "--out", str(out), "--quiet", "--live", "0",
                                      *args), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ready = out / "recorder.ready"
    deadline = time.monotonic() + 60
    while not (ready.exists() and ready.read_text()):
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "the recorder did not start"
        time.sleep(0.02)
    return proc, json.loads(ready.read_text())["live"]


def finish(proc: subprocess.Popen) -> tuple[str, str]:
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err[-3000:]
    return out, err


def start_replay(out: Path, *args: str) -> tuple[subprocess.Popen, str]:
    """`swarm replay OUT --serve 0 ...` in the background; its process and the URL it
    announces."""
    proc = subprocess.Popen(swarm_cmd("replay", str(out), "--serve", "0", *args), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while True:
        line = proc.stderr.readline()
        assert line, proc.communicate()[1]
        if line.startswith("live: "):
            return proc, line.split()[1]


# -- live runs -------------------------------------------------------------------------------

@pytest.mark.net
def test_a_live_run_serves_the_logs_topics_and_its_last_grid(tmp_path, swarm_run):
    out = tmp_path / "live"
    proc, url = start_live_run(out, *RUN_ARGS, "--realtime", "3")
    assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")

    async def watch() -> Client:
        client = await Client.connect(url)
        await client.read(subscribe_all=True)  # until the recorder stops serving
        return client

    client = asyncio.run(watch())
    _, err = finish(proc)
    assert f"live at {url}" in err  # the run says where to look
    assert client.server_info is not None and client.server_info["op"] == "serverInfo"
    advertised = {c["topic"]: c for c in client.channels.values()}
    assert not [t for t in advertised if t.startswith("/zenoh/")]
    for topic, schema in SCHEMAS.items():
        assert advertised[topic]["schemaName"] == schema, topic
        assert advertised[topic]["encoding"] == "protobuf"
    log = open_run(out)
    channels = log.channels()
    assert set(advertised) == {t for t in channels if not t.startswith("/zenoh/")}
    # what came over the socket is what the file holds, at the same log times
    got = client.got["/robot_0/occupancy"]
    last_ns, last_grid = log.last_message("/robot_0/occupancy")
    assert got[-1][0] == last_ns
    received = Grid()
    received.ParseFromString(got[-1][1])  # the log's reader has a class of its own for it
    assert received.SerializeToString() == last_grid.SerializeToString()
    arr, origin, _, frame = grid_to_array(received)
    assert frame == "robot_0/map" and arr.dtype == np.int8 and (arr >= 0).any()
    # the light views, as in the file: τ as uint8, a robot's grids at its keyframes
    tau = Grid()
    tau.ParseFromString(client.got["/robot_0/pheromone"][-1][1])
    assert grid_to_array(tau)[0].dtype == np.uint8
    assert log.topics()["/robot_0/occupancy"] == 2  # its first snapshot and its last
    assert [t for t, _ in client.got["/tf"]] == sorted(t for t, _ in client.got["/tf"])
    # serving changes nothing in the run
    _, plain = swarm_run(*RUN_ARGS)
    live = json.loads((out / "summary.json").read_text())
    assert comparable(live) == comparable(plain)
    assert [r["map_digest"] for r in live["robots"].values()] == \
        [r["map_digest"] for r in plain["robots"].values()]


@pytest.mark.net
def test_bad_stalled_and_vanishing_clients_do_not_stop_the_run(tmp_path):
    """Garbage, a stalled and a vanished client: the run ends whole, a new client is served;
    and the topics of docs/foxglove/layout.json (3 robots) are all served and logged."""
    out = tmp_path / "rough"
    proc, url = start_live_run(out, "--robots", "3", "--iterations", "150", "--realtime", "4")

    async def rough() -> Client:
        # garbage, and a subscription to a channel that does not exist: errors, the
        # connection stays usable or is dropped
        bad = await Client.connect(url)
        await bad.read(until=lambda c: c.server_info is not None)
        await bad.ws.send("this is not json")
        await bad.ws.send(b"\xff\x00 garbage")
        await bad.subscribe([99999])
        await bad.read(until=lambda c: len(c.status) >= 3, timeout=20)
        assert all(s["level"] == 2 for s in bad.status), bad.status
        assert any("99999" in s["message"] for s in bad.status), bad.status
        # one that subscribes to everything and then stops reading
        stalled = await Client.connect(url, max_queue=1)
        await stalled.read(until=lambda c: c.topic_id("/robot_0/pheromone") is not None,
                           subscribe_all=True, timeout=60)
        # one that goes away without closing
        gone = await Client.connect(url)
        await gone.read(until=lambda c: c.topic_id("/tf") is not None, subscribe_all=True)
        gone.ws.transport.abort()
        # the run goes on, and a new client is served
        fresh = await Client.connect(url)
        await fresh.read(until=lambda c: len(c.got.get("/tf", [])) >= 20, subscribe_all=True,
                         timeout=60)
        await bad.ws.close()
        return fresh

    fresh = asyncio.run(rough())
    finish(proc)
    times = [t for t, _ in fresh.got["/tf"]]
    assert times == sorted(times) and len(times) >= 20
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 150
    # a 3-robot run has every topic the layout shows, live and in the file
    served = {c["topic"] for c in fresh.channels.values()}
    logged = set(open_run(out).channels())
    assert layout_topics() <= served and layout_topics() <= logged, layout_topics() - served


@pytest.mark.net
def test_serve_plays_a_logged_run_in_order(swarm_run):
    """`swarm replay RUN --serve`: the log's views, drawn again from its wire channels, in
    log-time order, once a client subscribes."""
    out, _ = swarm_run(*RUN_ARGS)
    proc, url = start_replay(out, "--speed", "4")
    try:
        async def watch() -> Client:
            client = await Client.connect(url)
            # every topic is there before the first message: a client can subscribe to it
            await client.read(until=lambda c: {ch["topic"] for ch in c.channels.values()}
                              >= set(view_topics(2)), timeout=30)
            await client.subscribe([client.topic_id("/tf"), client.topic_id("/robot_0/occupancy")])
            await client.read()
            return client

        client = asyncio.run(watch())
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert stdout.startswith("played ") and url in stdout
    log = open_run(out)
    want = [(t, m.SerializeToString()) for _, t, m in log.iter_proto("/tf")]
    got = []
    tf_class = type(log.last_message("/tf")[1])  # the class the log's reader decodes with
    for t, data in client.got["/tf"]:
        msg = tf_class()
        msg.ParseFromString(data)
        got.append((t, msg.SerializeToString()))
    assert got == want  # every one, in order
    grids = [t for t, _ in client.got["/robot_0/occupancy"]]
    assert grids == [t for _, t, _ in log.iter_proto("/robot_0/occupancy")][-len(grids):]
    assert grids[-1] == log.last_message("/robot_0/occupancy")[0]


@pytest.mark.net
def test_a_client_that_leaves_a_replay_makes_no_error(swarm_run):
    """`swarm replay RUN --serve`: a client that subscribes, reads a little and leaves (its
    subscriptions end with it) costs the server nothing: the SDK calls back its listener,
    which answers, and no callback fails; the next client is served to the end."""
    out, _ = swarm_run(*RUN_ARGS)
    proc, url = start_replay(out, "--speed", "2")
    try:

        def advertised(c: Client) -> bool:  # every view topic: the server takes subscriptions
            return {ch["topic"] for ch in c.channels.values()} >= set(view_topics(2))

        async def visit() -> tuple[Client, Client]:
            brief = await Client.connect(url)
            await brief.read(until=advertised, timeout=30)
            await brief.subscribe([brief.topic_id("/tf")])
            await brief.read(until=lambda c: len(c.got.get("/tf", [])) >= 3, timeout=30)
            await brief.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
            await brief.ws.close()  # and leaves while the replay goes on
            stays = await Client.connect(url)
            await stays.read(until=advertised, timeout=30)
            await stays.subscribe([stays.topic_id("/tf")])
            await stays.read()
            return brief, stays

        brief, stays = asyncio.run(visit())
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert len(brief.got["/tf"]) >= 3 and stays.got["/tf"], "both clients were served"
    assert stays.got["/tf"][-1][0] == open_run(out).last_message("/tf")[0]
    assert "Callback failed" not in stderr and " ERROR " not in stderr, stderr
