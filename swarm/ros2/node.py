"""One ROS 2 node over rmw_zenoh on a Zenoh session: its publishers and subscriptions.

What the ROS 2 graph needs of a node that both publishes and subscribes: a node token, an
`MP` or `MS` token per endpoint (so that `ros2 topic list` and `ros2 node info` see them),
each sample put with its attachment, and samples taken only with one (rmw_zenoh's
subscribers drop those without, and so do these). Publishers are the bridge's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import zenoh

from swarm.ros2 import rmw
from swarm.ros2.bridge import _Publisher
from swarm.ros2.translate import Topic

log = logging.getLogger(__name__)

Handler = Callable[[bytes, int], None]  # payload, source timestamp [ns]


class Node:
    """A node `namespace/name` with the endpoints declared on it."""

    def __init__(self, z: zenoh.Session, namespace: str, name: str, *, domain: int = 0,
                 distro: str = rmw.DEFAULT_DISTRO, node_id: int = 0):
        self.z = z
        self.namespace = rmw.check_name(namespace, "namespace")
        self.name = name
        self.domain = rmw.check_domain(domain)
        self.distro = rmw.check_distro(distro)
        self.id = node_id
        self.zid = str(z.info.zid())
        self.token = z.liveliness().declare_token(
            rmw.node_token(self.domain, self.zid, node_id, namespace, name))
        self.next_id = node_id + 1
        self.publishers: dict[str, _Publisher] = {}
        self.subs: list[tuple[Any, Any]] = []
        self.unattached = 0  # samples dropped for want of an attachment

    def _token(self, kind: str, topic: str, msgtype: str, qos: rmw.QoS) -> str:
        key = rmw.endpoint_token(self.domain, self.zid, self.id, self.next_id, kind,
                                 self.namespace, self.name, topic, msgtype, qos, self.distro)
        self.next_id += 1
        return key

    def key(self, topic: str, msgtype: str) -> str:
        return rmw.topic_key(self.domain, topic, msgtype, self.distro)

    def publisher(self, topic: str, msgtype: str, qos: rmw.QoS) -> _Publisher:
        t = Topic(topic, msgtype, qos, self.namespace, self.name)
        pub = _Publisher(self.z, t, self.key(topic, msgtype),
                         self._token(rmw.PUBLISHER, topic, msgtype, qos))
        self.publishers[topic] = pub
        return pub

    def subscribe(self, topic: str, msgtype: str, qos: rmw.QoS, handler: Handler) -> None:
        """`handler(payload, source_ns)` on Zenoh's thread for each attached sample."""
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                att = sample.attachment
                if att is None:
                    raise ValueError("no attachment")
                _, source_ns, _ = rmw.parse_attachment(att.to_bytes())
            except ValueError:
                self.unattached += 1
                return
            try:
                handler(sample.payload.to_bytes(), source_ns)
            except Exception as exc:  # never raise out of a callback
                log.exception("handler of %s failed: %s", topic, exc)

        token = self.z.liveliness().declare_token(
            self._token(rmw.SUBSCRIPTION, topic, msgtype, qos))
        self.subs.append((self.z.declare_subscriber(self.key(topic, msgtype), on_sample),
                          token))

    def close(self) -> None:
        for sub, token in self.subs:
            sub.undeclare()
            token.undeclare()
        for pub in self.publishers.values():
            pub.close()
        self.token.undeclare()
        self.subs, self.publishers = [], {}
