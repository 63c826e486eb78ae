"""The distributed runtime: real processes over Zenoh on loopback, real MCAP files."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader

from swarm.core.messages import MapSnapshot, Share, Truth
from swarm.core.snapshot import decode_tiles
from swarm.runlog.reader import open_run
from swarm.runlog.summary import comparable, summarize
from swarm.runlog.views import grid_to_array
from tests.conftest import ROOT, swarm_cmd

pytestmark = pytest.mark.net

BASE = ("--world", "rooms1", "--robots", "3", "--iterations", "260", "--seed", "3")

DESIGN_TOPICS = {"/tf", "/scene", "/log"} | {
    f"/robot_{k}/{t}" for k in range(3) for t in ("occupancy", "pheromone", "trace", "scan")
}


def truth_by_tick(log) -> dict[int, Truth]:
    return {m.t: m for m in (Truth.decode(p) for _, _, p in
                             log.iter_raw(topics=["/zenoh/world/truth"]))}


@pytest.mark.parametrize("exchange", ["radio", "paper"])
def test_processes_are_separate_and_share_only_in_range(swarm_run, exchange):
    """Shares go robot to robot on `robot/<k>/share/<j>` only within the radius; with the
    radio exchange a tick's broadcast is the same bytes on each of those keys, names only
    robots in range, and is counted once in the bytes sent."""
    out, summary = swarm_run(*BASE, *(() if exchange == "radio" else ("--set", "exchange=paper")))
    procs = json.loads((out / "processes.json").read_text())
    pids = procs["children"]
    assert set(pids) >= {"router", "recorder", "world", "robot-0", "robot-1", "robot-2"}
    assert len(set(pids.values())) == len(pids), "every part runs in its own OS process"
    assert procs["launcher"] not in pids.values()
    log = open_run(out)
    truth = truth_by_tick(log)
    radius = summary["config"]["radius"]
    shares = 0
    blobs: dict[tuple[int, int], list[bytes]] = {}  # (sender, tick) -> its shares' tiles
    for topic, _ns, payload in log.iter_raw():
        if "/share/" not in topic:
            continue
        share = Share.decode(payload)
        shares += 1
        assert topic == f"/zenoh/robot/{share.sender}/share/{share.to}"
        pos = {r.robot: (r.x, r.y) for r in truth[share.t].robots}
        assert math.dist(pos[share.sender], pos[share.to]) <= radius + 1e-9
        assert share.t >= summary["config"]["itbegin_threshold"]
        blobs.setdefault((share.sender, share.t), []).append(share.tiles)
        if exchange == "radio":
            groups, _ = msgpack.unpackb(zstandard.ZstdDecompressor().decompress(share.tiles))
            for j in {j for g in groups for j in g}:
                assert j != share.sender
                assert math.dist(pos[share.sender], pos[j]) <= radius + 1e-9
    assert shares > 0, "robots starting together must have shared"
    assert sum(r["integrations"] for r in summary["robots"].values()) == shares
    sent = sum(r["bytes_sent"] for r in summary["robots"].values())
    if exchange == "radio":
        assert all(len(set(b)) == 1 for b in blobs.values()), "one broadcast a sender and tick"
        assert sent == sum(len(b[0]) for b in blobs.values())
        assert shares > len(blobs), "some broadcast went to two peers"
    else:
        assert sent == sum(len(t) for b in blobs.values() for t in b)


def test_radius_zero_means_no_integrations(swarm_run):
    _, summary = swarm_run(*BASE, "--radius", "0")
    assert all(r["integrations"] == 0 and r["shares_sent"] == 0
               for r in summary["robots"].values())


def test_robots_out_of_range_never_share(tmp_path, swarm_run):
    world = tmp_path / "apart.toml"
    world.write_text(
        'name = "apart"\nwidth = 30.0\nheight = 20.0\nsectors = [6, 4]\n'
        "start = [0.5, 0.5, 29.5, 19.5]\n"
        "walls = [[6.0, 0.0, 6.0, 20.0], [24.0, 0.0, 24.0, 20.0]]\n"
        "starts = [[3.0, 10.0, 0.0], [27.0, 10.0, 3.14]]\n")
    out, summary = swarm_run("--world", str(world), "--robots", "2", "--iterations", "220")
    assert all(r["integrations"] == 0 for r in summary["robots"].values())
    assert not [t for t in open_run(out).topics() if "/share/" in t]


def test_same_seed_same_run_different_seed_different_run(swarm_run):
    _, a = swarm_run(*BASE)
    _, b = swarm_run(*BASE, "--run-id", "again")
    assert comparable(a) == comparable(b)
    assert all(r["map_digest"] for r in a["robots"].values())
    _, c = swarm_run("--world", "rooms1", "--robots", "3", "--iterations", "260", "--seed", "4")
    assert [r["map_digest"] for r in a["robots"].values()] != \
        [r["map_digest"] for r in c["robots"].values()]


def test_merged_maps_match_ground_truth_and_cover_unvisited_sectors(swarm_run):
    _, summary = swarm_run(*BASE)
    gained = 0
    for r in summary["robots"].values():
        assert r["map_accuracy"] >= 0.95
        assert r["explored_fraction"] >= r["visited_fraction"]
        gained += r["explored_fraction"] > r["visited_fraction"]
    assert gained >= 1, "with integration on, a robot knows sectors it never visited"
    _, alone = swarm_run(*BASE, "--no-integration")
    for r in alone["robots"].values():
        assert r["explored_fraction"] == pytest.approx(r["visited_fraction"])


def test_mcap_has_every_topic_and_grids_decode(swarm_run):
    out, summary = swarm_run(*BASE)
    log = open_run(out)
    topics = set(log.topics())
    assert DESIGN_TOPICS <= topics
    assert {"/zenoh/world/truth", "/zenoh/world/events", "/zenoh/robot/0/sense",
            "/zenoh/robot/0/cmd", "/zenoh/robot/0/map"} <= topics
    channels = log.channels()
    assert channels["/robot_0/occupancy"][:2] == ("protobuf", "foxglove.Grid")
    assert channels["/robot_0/scan"][:2] == ("protobuf", "foxglove.LaserScan")
    assert channels["/tf"][:2] == ("protobuf", "foxglove.FrameTransforms")
    assert channels["/scene"][:2] == ("protobuf", "foxglove.SceneUpdate")
    last = log.last_message("/robot_0/occupancy")
    assert last is not None
    arr, corner, cell, frame = grid_to_array(last[1])
    assert frame == "robot_0/map" and cell == pytest.approx(0.1)
    assert arr.dtype == np.int8 and arr.min() >= -1 and arr.max() <= 100 and (arr >= 0).any()
    meta = log.metadata()
    assert meta["seed"] == 3 and meta["robots"] == 3
    assert "world.toml" in log.attachments()
    with open(out / "run.mcap", "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == sum(log.topics().values())
    recomputed = summarize(out)
    assert comparable(recomputed) == comparable(summary)
    # the world held its session open until the recorder confirmed the end
    assert log.metadata("recorder")["ended"]
    assert "did not confirm" not in (out / "logs" / "world.log").read_text()


def test_wire_only_log_has_the_same_run_and_its_views_can_be_added(swarm_run, tmp_path):
    """--no-views, --no-checkpoints and trace-only snapshots between keyframes, as the
    experiments run, change nothing of the run nor of its figures."""
    out, summary = swarm_run(*BASE)
    bare_out, bare = swarm_run(*BASE, "--no-views", "--no-checkpoints",
                               "--set", "snapshot_layers=trace")
    assert comparable(bare) == comparable(summary), "the views change nothing of the run"
    assert bare["config"]["snapshot_layers"] == "trace"
    assert [r["map_digest"] for r in bare["robots"].values()] == \
        [r["map_digest"] for r in summary["robots"].values()]
    assert bare["curves"] == summary["curves"]
    assert any((out / "checkpoints").iterdir()) and not (bare_out / "checkpoints").exists()
    layers_of = {True: set(), False: set()}  # keyframe? -> layers its snapshots carried
    for _, _, payload in open_run(bare_out).iter_raw(topics=["/zenoh/robot/1/map"]):
        snap = MapSnapshot.decode(payload)
        layers_of[snap.keyframe] |= {t[0] for t in decode_tiles(snap.tiles, 32, 1 << 26)}
    assert layers_of == {True: {"occupancy", "pheromone", "trace"}, False: {"trace"}}
    log, bare_log = open_run(out), open_run(bare_out)
    assert all(t.startswith("/zenoh/") for t in bare_log.topics())
    assert bare_log.topics() == {t: n for t, n in log.topics().items() if t.startswith("/zenoh/")}
    assert bare_log.attachments() == log.attachments()
    assert (bare_out / "run.mcap").stat().st_size < 0.5 * (out / "run.mcap").stat().st_size
    said = subprocess.run(swarm_cmd("inspect", str(bare_out)), capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert said.returncode == 0 and "swarm log views" in said.stdout
    derived = tmp_path / "views.mcap"
    proc = subprocess.run(swarm_cmd("log", "views", str(bare_out), "-o", str(derived)),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    again = open_run(derived)
    assert again.topics() == log.topics()  # every Foxglove topic, as many messages
    for topic in ("/robot_1/occupancy", "/robot_2/pheromone", "/robot_0/trace"):
        a = grid_to_array(log.last_message(topic)[1])
        b = grid_to_array(again.last_message(topic)[1])
        assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]
    assert again.metadata() == bare_log.metadata()
    assert comparable(summarize(derived)) == comparable(bare)
    refused = subprocess.run(swarm_cmd("log", "views", str(bare_out), "-o", str(derived)),
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert refused.returncode == 2 and "exists" in refused.stderr


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_ctrl_c_leaves_no_process_and_a_readable_log(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(swarm_cmd("run", "--robots", "3", "--iterations", "100000",
                                      "--out", str(out), "--quiet"), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "processes.json").exists() and (out / "run.mcap").exists() \
                    and (out / "run.mcap").stat().st_size > 200_000:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the run did not get going")
        pids = json.loads((out / "processes.json").read_text())["children"]
        # while it runs: no agent maps OpenSSL's libcrypto (3.3 MB resident that numpy.random
        # would bring in through hashlib; `swarm agent` keeps hashlib on its built-ins)
        crypto = [name for name in ("robot-0", "robot-1", "robot-2")
                  if "libcrypto" in Path(f"/proc/{pids[name]}/maps").read_text()]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()[-2000:]
    deadline = time.monotonic() + 30  # the launcher reaps its children: ends a hung test only
    while (left := [n for n, pid in pids.items() if _alive(pid)]) and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, f"{left} outlived the run"
    assert not crypto, f"{crypto} map libcrypto"
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages()) > 100
    summary = json.loads((out / "summary.json").read_text())
    assert 0 < summary["iterations"] < 100000


def test_an_earlier_run_in_out_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "run"
    args = ("run", "--robots", "1", "--iterations", "20", "--out", str(out), "--quiet")
    first = subprocess.run(swarm_cmd(*args, "--run-id", "first"), cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr[-2000:]
    again = subprocess.run(swarm_cmd(*args, "--run-id", "second"), cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 2
    assert "holds an earlier run" in again.stderr and "--overwrite" in again.stderr
    assert json.loads((out / "summary.json").read_text())["run_id"] == "first"
    over = subprocess.run(swarm_cmd(*args, "--run-id", "second", "--overwrite"), cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert over.returncode == 0, over.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run_id"] == "second" and summary["iterations"] == 20
    assert sorted(p.name for p in out.glob("run*.mcap")) == ["run.mcap"]  # one segment
    assert not list((out / "checkpoints").glob("first-*"))
