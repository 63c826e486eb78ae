"""`swarm log export RUN --ros2 -o DIR` read back with rosbags and the mcap package."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from swarm.core.keys import Topics
from swarm.core.messages import MapSnapshot, Sense
from swarm.core.settings import Settings
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.runlog.reader import open_run
from swarm.runlog.views import occupancy_percent
from tests.conftest import ROOT, swarm_cmd

pytestmark = pytest.mark.net

STORE = get_typestore(Stores.ROS2_JAZZY)
ROBOTS = 2


@pytest.fixture(scope="module")
def exported(swarm_run, tmp_path_factory) -> tuple[Path, Path]:
    out, _ = swarm_run("--robots", str(ROBOTS), "--iterations", "60", "--seed", "3")
    bag = tmp_path_factory.mktemp("bag") / "run_bag"
    proc = subprocess.run(swarm_cmd("log", "export", str(out), "--ros2", "-o", str(bag)),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return out, bag


def wire_counts(out: Path) -> tuple[dict[str, int], dict[int, list[MapSnapshot]], Settings]:
    log = open_run(out)
    settings = Settings.from_dict({k: v for k, v in log.metadata().items() if k != "run_id"})
    counts: dict[str, int] = {}
    snaps: dict[int, list[MapSnapshot]] = {}
    for topic, _ns, payload in log.iter_raw():
        if Topics.is_robot_channel(topic, "sense"):
            t, k, _, _ = Sense.decode_scan(payload)
            counts[f"/robot_{k}/scan"] = counts.get(f"/robot_{k}/scan", 0) + 1
        elif Topics.is_robot_channel(topic, "map"):
            snap = MapSnapshot.decode(payload)
            snaps.setdefault(snap.robot, []).append(snap)
    return counts, snaps, settings


def test_the_bag_holds_every_topic_with_the_log_s_counts(exported) -> None:
    out, bag = exported
    counts, snaps, _ = wire_counts(out)
    with Reader(bag) as reader:
        got = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
    expect = {"/clock", "/tf", "/tf_static"} | {
        f"/robot_{k}/{leaf}" for k in range(ROBOTS) for leaf in ("scan", "odom", "map",
                                                                 "pheromone")}
    assert set(got) == expect
    for k in range(ROBOTS):
        assert got[f"/robot_{k}/scan"] == got[f"/robot_{k}/odom"] == counts[f"/robot_{k}/scan"]
        assert got[f"/robot_{k}/map"] == len(snaps[k])
    assert got["/clock"] == max(counts.values())  # one per tick
    assert types["/robot_0/map"] == "nav_msgs/msg/OccupancyGrid"
    assert types["/robot_0/scan"] == "sensor_msgs/msg/LaserScan"


def test_the_last_map_is_the_log_s_last_snapshot_state(exported) -> None:
    out, bag = exported
    _, snaps, s = wire_counts(out)
    for k in range(ROBOTS):
        tm = TileMap(s.tile_cells, s.cell_size, s.rho)  # the summary's own rebuild
        for snap in snaps[k]:
            tm.apply(decode_tiles(snap.tiles, s.tile_cells, s.max_message_bytes), snap.keyframe,
                     snap.map_time)
        expect, corner = tm.dense("occupancy")
        with Reader(bag) as reader:
            conns = [c for c in reader.connections if c.topic == f"/robot_{k}/map"]
            *_, (_, stamp, raw) = reader.messages(connections=conns)
        grid = STORE.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
        assert stamp == round(snaps[k][-1].t * s.dt * 1e9)
        assert (grid.info.height, grid.info.width) == expect.shape
        assert (grid.info.origin.position.x, grid.info.origin.position.y) == \
            pytest.approx(corner)
        assert (grid.data.reshape(expect.shape) == occupancy_percent(expect)).all()
        assert (grid.data >= 0).sum() > 100  # the robot mapped something


def test_the_folder_is_a_rosbag2_of_mcap_ros2msg_and_cdr(exported) -> None:
    _, bag = exported
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["storage_identifier"]) == (9, "mcap")
    (name,) = meta["relative_file_paths"]
    latched = {t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]
               if t["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"}
    assert latched == {"/tf_static"} | {f"/robot_{k}/{leaf}" for k in range(ROBOTS)
                                         for leaf in ("map", "pheromone")}
    with (bag / name).open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_an_existing_folder_is_refused_naming_the_flag(exported) -> None:
    out, bag = exported
    proc = subprocess.run(swarm_cmd("log", "export", str(out), "--ros2", "-o", str(bag)),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and "-o" in proc.stderr and "exists" in proc.stderr
