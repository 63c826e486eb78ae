"""`swarm log export RUN --ros2 -o DIR`: a logged run as a rosbag2 folder.

The folder is what `ros2 bag record -s mcap` writes: `metadata.yaml` (rosbag2 format
version 9) beside one MCAP file whose channels carry CDR messages with `ros2msg` schemas,
the topics the bridge publishes (`swarm.ros2.translate`), stamped in simulated time. The
latched topics (maps, `/tf_static`) are offered as transient local, so that `ros2 bag play`
republishes them that way. rosbags writes both files.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from swarm.core.keys import Topics
from swarm.ros2 import msgs
from swarm.ros2.translate import Topic, Translator
from swarm.runlog.reader import RunLog

# the wire channels the ROS 2 topics come from
SOURCES = ("world/info", "world/truth")
SOURCE_LEAVES = ("sense", "map")


@dataclass(frozen=True)
class ExportReport:
    path: Path
    counts: dict[str, int]  # ROS 2 topic -> messages
    rejected: dict[str, int]  # wire messages dropped, by reason

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _qos(topic: Topic):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    q = topic.qos
    forever = QosTime(sec=9223372036, nsec=854775807)  # rmw's infinite duration
    return Qos(history=QosHistory(q.history), depth=q.depth,
               reliability=QosReliability(q.reliability), durability=QosDurability(q.durability),
               deadline=forever, lifespan=forever, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=forever, avoid_ros_namespace_conventions=False)


def _wanted(topic: str) -> bool:
    if not Topics.is_raw(topic):
        return False
    key = Topics.stripped_key(topic)
    return key in SOURCES or any(Topics.is_robot_channel(topic, leaf) for leaf in SOURCE_LEAVES)


def export_rosbag(log: RunLog, out: Path, *, truth: bool = False,
                  prefix: str = "") -> ExportReport:
    """Write the rosbag2 folder `out` (which must not exist) from the log's wire channels.

    Raises:
        ValueError: `out` exists, or the log holds no run info (no settings to read it by).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    out = Path(out)
    if out.exists():
        raise ValueError(f"-o {out}: exists already; rosbag2 writes a new folder")
    tr = Translator(truth=truth, prefix=prefix)
    topics = [t for t in log.topics() if _wanted(t)]
    counts: dict[str, int] = {}
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    connections: dict[str, object] = {}
    try:
        _write(writer, log, topics, tr, connections, counts)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # no half a bag that looks like one
        raise
    return ExportReport(out, counts, dict(tr.rejected))


def _write(writer, log: RunLog, topics: list[str], tr: Translator, connections: dict,
           counts: dict[str, int]) -> None:
    with writer:
        for topic, _ns, payload in log.iter_raw(topics=topics):
            for item in tr.handle(Topics.stripped_key(topic), payload):
                conn = connections.get(item.topic)
                if conn is None:
                    spec = next(t for t in tr.topics() if t.name == item.topic)
                    conn = connections[item.topic] = writer.add_connection(
                        item.topic, item.msgtype, typestore=msgs.typestore(),
                        offered_qos_profiles=[_qos(spec)])
                writer.write(conn, item.stamp_ns, item.data)
                counts[item.topic] = counts.get(item.topic, 0) + 1
        if tr.settings is None:
            raise ValueError("the log holds no world/info message: no settings to read its "
                             "senses and maps by")
