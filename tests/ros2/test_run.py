"""`swarm run --ros2`: an outside client that knows only rmw_zenoh's conventions sees the
robots as ROS 2 nodes, and the run is the same run as without the bridge."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import pytest
import zenoh
import zenoh.ext as zx

from swarm.ros2 import msgs, rmw
from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.session import open_session
from tests.conftest import ROOT, run_swarm, swarm_cmd, wait_listening

pytestmark = pytest.mark.net

# paced, so that the outside client meets the run while it goes
ARGS = ("--robots", "3", "--iterations", "300", "--seed", "11", "--realtime", "3")


class Client:
    """The outside ROS 2 side: liveliness tokens, one scan, the latched map."""

    def __init__(self, z: zenoh.Session):
        self.z = z
        self.lock = threading.Lock()
        self.scans: list[bytes] = []
        self.maps: list[bytes] = []
        self.subs: list = []

    def topics(self) -> dict[str, str]:
        """topic -> DDS type of every publisher's token on domain 0."""
        out = {}
        for reply in self.z.liveliness().get("@ros2_lv/0/**", timeout=2.0):
            if reply.ok is not None:
                token = rmw.parse_token(str(reply.ok.key_expr))
                if token.kind == rmw.PUBLISHER and token.topic and token.dds_type:
                    out[token.topic] = token.dds_type
        return out

    def listen(self, topics: dict[str, str]) -> None:
        """Subscribe from what the tokens said: the key is built from topic and type alone."""
        def key(topic: str) -> str:
            return f"0/{topic.strip('/')}/{topics[topic]}/*"

        def keep(into: list[bytes]):
            def on_sample(sample: zenoh.Sample) -> None:
                if sample.attachment is not None and len(sample.attachment.to_bytes()) == 33:
                    with self.lock:
                        into.append(sample.payload.to_bytes())
            return on_sample

        self.subs.append(self.z.declare_subscriber(key("/robot_0/scan"), keep(self.scans)))
        self.subs.append(zx.declare_advanced_subscriber(
            self.z, key("/robot_0/map"), keep(self.maps),
            history=zx.HistoryConfig(detect_late_publishers=True, max_samples=1),
            recovery=zx.RecoveryConfig(heartbeat=True), subscriber_detection=True))


def wait_for(what, proc: subprocess.Popen, timeout: float, why: str):
    deadline = time.monotonic() + timeout
    while not (got := what()):
        assert proc.poll() is None, f"swarm run ended first: {why}"
        assert time.monotonic() < deadline, why
        time.sleep(0.1)
    return got


def test_run_with_ros2_is_seen_by_an_outside_client_and_changes_nothing(tmp_path) -> None:
    endpoint = free_tcp_endpoint()
    out = tmp_path / "ros2"
    proc = subprocess.Popen(swarm_cmd("run", *ARGS, "--ros2", "--listen", endpoint, "--out",
                                      str(out), "--quiet"), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(endpoint, proc)
        conf = zenoh_config(mode="client", connect=[endpoint], connect_timeout_ms=-1)
        with open_session(conf) as z:
            client = Client(z)
            want = {f"/robot_{k}/{leaf}" for k in range(3)
                    for leaf in ("scan", "odom", "map", "pheromone")}
            topics = wait_for(lambda: (t := client.topics()) and want <= set(t) and t, proc,
                              120, "no robot topics in the ROS 2 graph")
            assert topics["/robot_1/scan"] == "sensor_msgs::msg::dds_::LaserScan_"
            assert topics["/robot_2/odom"] == "nav_msgs::msg::dds_::Odometry_"
            assert topics["/robot_0/map"] == topics["/robot_0/pheromone"] == \
                "nav_msgs::msg::dds_::OccupancyGrid_"
            assert {topics[t] for t in ("/clock", "/tf", "/tf_static")} == {
                "rosgraph_msgs::msg::dds_::Clock_", "tf2_msgs::msg::dds_::TFMessage_"}
            client.listen(topics)
            wait_for(lambda: client.scans and client.maps, proc, 120, "no scan or no map")
            with client.lock:
                scan = msgs.deserialize(client.scans[-1], msgs.LASER_SCAN)
                grid = msgs.deserialize(client.maps[-1], msgs.OCCUPANCY_GRID)
            for sub in client.subs:
                sub.undeclare()
        assert scan.header.frame_id == "robot_0/base_link" and len(scan.ranges) == 181
        assert grid.header.frame_id == "robot_0/map" and grid.info.width * grid.info.height == \
            len(grid.data) > 0
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    with_bridge = json.loads((out / "summary.json").read_text())
    without = run_swarm(tmp_path / "plain", *ARGS)
    digests = {k: r["map_digest"] for k, r in with_bridge["robots"].items()}
    assert all(digests.values())
    assert digests == {k: r["map_digest"] for k, r in without["robots"].items()}


def test_replay_with_ros2_publishes_the_logged_run(swarm_run) -> None:
    run, _ = swarm_run("--robots", "2", "--iterations", "60", "--seed", "3")
    endpoint = free_tcp_endpoint()
    proc = subprocess.Popen(swarm_cmd("replay", str(run), "--ros2", "--speed", "1", "--listen",
                                      endpoint, "--run-id", "replayed", "--quiet"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        conf = zenoh_config(mode="client", connect=[endpoint], connect_timeout_ms=-1)
        with open_session(conf) as z:
            client = Client(z)
            topics = wait_for(lambda: (t := client.topics()) and "/robot_0/map" in t and t, proc,
                              60, "no /robot_0/map in the ROS 2 graph")
            client.listen(topics)
            wait_for(lambda: len(client.scans) >= 5 and client.maps, proc, 60, "no scans or map")
            for sub in client.subs:
                sub.undeclare()
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err[-3000:]
        assert "as run replayed" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    scan = msgs.deserialize(client.scans[-1], msgs.LASER_SCAN)
    assert scan.header.frame_id == "robot_0/base_link"
