"""`swarm ros2 bridge`: a run's robots as ROS 2 nodes over rmw_zenoh, on the run's Zenoh.

The bridge listens to the run's senses, map snapshots, truth and events, turns them into
ROS 2 messages (`swarm.ros2.translate`) and puts each on its rmw_zenoh key with the
attachment, after declaring the liveliness tokens of its nodes (one per robot, `/robot_k/
agent`, and `/swarm_bridge` for the clock and transforms) and of their publishers.

Transient-local topics (each robot's `map` and `pheromone`, `/tf_static`) go through a
zenoh-ext AdvancedPublisher with a cache of the last sample and publisher detection, as
rmw_zenoh declares them: a ROS 2 subscriber that joins later (RViz opened after the run
started) detects the publisher and queries its cache, so it gets the latest map at once.

It only subscribes to the run's keys and never puts on them: a run with a bridge is the
same run. Its publishers drop rather than block when a link is congested.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Event, RunInfo
from swarm.ros2 import rmw
from swarm.ros2.translate import Out, Topic, Translator

log = logging.getLogger(__name__)

ALIVE = "ros2-bridge"  # its liveliness suffix under the run's `alive/`: it is subscribed
HEARTBEAT_S = 0.5  # rmw_zenoh's sample-miss heartbeat of a reliable transient-local publisher


class _Publisher:
    """One ROS 2 publisher: its key, GID, token, Zenoh publisher and sequence number."""

    def __init__(self, z: zenoh.Session, topic: Topic, key: str, token_key: str):
        self.topic = topic
        self.key = key
        self.token_key = token_key
        self.gid = rmw.gid(token_key)
        self.seq = 0  # rmw_zenoh's first sample is number 1
        if topic.qos.transient_local:
            import zenoh.ext as zx

            self.pub: Any = zx.declare_advanced_publisher(
                z, key, cache=zx.CacheConfig(max_samples=topic.qos.depth),
                sample_miss_detection=zx.MissDetectionConfig(heartbeat=None,
                                                             sporadic_heartbeat=HEARTBEAT_S),
                publisher_detection=True)
        else:
            self.pub = z.declare_publisher(key)
        self.token = z.liveliness().declare_token(token_key)

    def put(self, data: bytes) -> None:
        self.seq += 1
        self.pub.put(data, attachment=rmw.attachment(self.seq, time.time_ns(), self.gid))

    def close(self) -> None:
        self.token.undeclare()
        self.pub.undeclare()


class Graph:
    """The bridge's ROS 2 graph: its nodes' tokens and a publisher per topic."""

    def __init__(self, z: zenoh.Session, topics: list[Topic], *, domain: int = 0,
                 distro: str = rmw.DEFAULT_DISTRO):
        self.domain = rmw.check_domain(domain)
        self.distro = rmw.check_distro(distro)
        self.zid = str(z.info.zid())
        self.nodes: dict[str, tuple[int, str, Any]] = {}  # namespace -> id, name, token
        self.publishers: dict[str, _Publisher] = {}
        next_id = 0
        try:
            for topic in topics:
                node = self.nodes.get(topic.node_namespace)
                if node is None:
                    key = rmw.node_token(self.domain, self.zid, next_id, topic.node_namespace,
                                         topic.node_name)
                    node = self.nodes[topic.node_namespace] = (
                        next_id, topic.node_name, z.liveliness().declare_token(key))
                    next_id += 1
                token = rmw.endpoint_token(self.domain, self.zid, node[0], next_id, rmw.PUBLISHER,
                                           topic.node_namespace, node[1], topic.name,
                                           topic.msgtype, topic.qos, self.distro)
                next_id += 1
                self.publishers[topic.name] = _Publisher(
                    z, topic, rmw.topic_key(self.domain, topic.name, topic.msgtype, self.distro),
                    token)
        except Exception:
            self.close()
            raise

    def publish(self, out: Out) -> None:
        self.publishers[out.topic].put(out.data)

    def close(self) -> None:
        for pub in self.publishers.values():
            pub.close()
        for _, _, token in self.nodes.values():
            token.undeclare()
        self.publishers, self.nodes = {}, {}


def bridge(conf: zenoh.Config, run_id: str, *, domain: int = 0,
           distro: str = rmw.DEFAULT_DISTRO, truth: bool = False, prefix: str = "",
           linger: float | None = None, info_timeout: float = 120.0,
           ready_file: Path | None = None) -> int:
    """Publish run `run_id` as ROS 2 topics until interrupted, or until `linger` [s] after
    the run's end (None: until interrupted, so that a late RViz still gets the last maps).

    `ready_file` gets JSON {"domain", "topics": [...], "zid"} once the graph is declared.
    Returns 0, or 1 when no world answered with the run's info within `info_timeout`.
    """
    from swarm.runtime.atomic import write_atomic
    from swarm.runtime.transport.mailbox import Mailbox
    from swarm.runtime.transport.presence import declare_token
    from swarm.runtime.transport.session import StopFlag, open_session

    rmw.check_domain(domain)
    rmw.check_distro(distro)
    keys = Keys(run_id)
    stop = StopFlag()
    tr = Translator(truth=truth, prefix=prefix)
    try:
        with open_session(conf) as z:
            box = Mailbox(z, [keys.prefix + "robot/*/sense", keys.prefix + "robot/*/map",
                              keys.prefix + "world/**"], capacity=1 << 16)
            alive = declare_token(z, keys.prefix, ALIVE)
            graph: Graph | None = None
            started, last_ask = time.monotonic(), 0.0
            ended_at: float | None = None

            def publish(outs: list[Out]) -> None:
                nonlocal graph
                if graph is None and tr.settings is not None:  # the run's size is known
                    graph = Graph(z, tr.topics(), domain=domain, distro=distro)
                    if ready_file is not None:
                        write_atomic(Path(ready_file), json.dumps({
                            "domain": domain, "zid": graph.zid,
                            "topics": sorted(graph.publishers)}).encode(), fsync=False)
                for out in outs:
                    if graph is not None:
                        graph.publish(out)

            try:
                while not stop.is_set():
                    now = time.monotonic()
                    if tr.settings is None and now - last_ask > 0.5:
                        last_ask = now
                        _ask_info(z, keys, tr)
                        if tr.settings is None and now - started > info_timeout:
                            log.error("no world answered %s within %.0f s", keys.info,
                                      info_timeout)
                            return 1
                    publish([])
                    if ended_at is not None and linger is not None and now - ended_at > linger:
                        break
                    item = box.get(timeout=0.1)
                    while item is not None:
                        key, payload = item
                        stripped = keys.strip(key)
                        if stripped == "world/events" and _is_end(payload):
                            ended_at = ended_at or time.monotonic()
                        publish(tr.handle(stripped, payload))
                        item = box.get(timeout=0) if not stop.is_set() else None
            finally:
                alive.undeclare()
                box.close()
                if graph is not None:
                    graph.close()
            if tr.rejected:
                log.warning("dropped messages by reason: %s", tr.rejected)
        return 0
    finally:
        stop.restore()


def _ask_info(z: zenoh.Session, keys: Keys, tr: Translator) -> None:
    for reply in z.get(keys.info, timeout=1.0):
        if reply.ok is not None:
            try:
                tr.set_info(RunInfo.decode(reply.ok.payload.to_bytes()))
            except MessageError as err:
                log.warning("bad run info: %s", err)


def _is_end(payload: bytes) -> bool:
    try:
        ev = Event.decode(payload)
    except MessageError:
        return False
    return ev.source == "world" and ev.kind in ("end", "stopped")
