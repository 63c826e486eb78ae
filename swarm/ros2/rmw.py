"""rmw_zenoh's wire formats, as pure functions: what makes a Zenoh sample a ROS 2 message.

Following ros2/rmw_zenoh's `docs/design.md` and `rmw_zenoh_cpp/src/detail/`
(`liveliness_utils.cpp`, `qos.cpp`, `attachment_helpers.cpp`) for Jazzy and later:

- a topic's data key is `<domain>/<fully qualified name without its outer slashes>/
  <DDS type name>/<type hash>`;
- every sample carries a 33-byte attachment: sequence number and source timestamp (int64
  little endian each), then the GID as zenoh-ext serialises a 16-byte array (its length,
  16, in one byte, then the bytes);
- every node and endpoint declares a liveliness token under `@ros2_lv/<domain>/...`; a
  publisher's GID is the XXH3-128 hash of its token, as rmw_zenoh derives it;
- a QoS profile is written into the token field by field, each only where it differs from
  rmw_zenoh's default (reliable, volatile, keep last 42, infinite durations, automatic).

Type hashes (REP-2016 RIHS01) come from `rosbags`' type store; Humble has none, and its
rmw_zenoh writes `TypeHashNotSupported` in their place.
"""

from __future__ import annotations

import functools
import re
import struct
from dataclasses import dataclass

from swarm.core.ros2_names import (  # noqa: F401 - rmw's names, kept where they were
    DEFAULT_DISTRO,
    DISTROS,
    check_distro,
    check_domain,
    check_name,
)
from swarm.core.ros2_names import NAME_TOKEN as _TOKEN

ADMIN_SPACE = "@ros2_lv"
HASH_NOT_SUPPORTED = "TypeHashNotSupported"

NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)

GID_BYTES = 16
ATTACHMENT_BYTES = 8 + 8 + 1 + GID_BYTES
_ATTACHMENT_HEAD = struct.Struct("<qqB")

# the ROS 2 name rules (design.ros2.org, topic and service names): tokens of letters,
# digits and underscores, not starting with a digit
_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(msg|srv)/([A-Z][A-Za-z0-9]*)$")

# rmw's enums (rmw/types.h), as qos_to_keyexpr writes them
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42


@dataclass(frozen=True)
class QoS:
    """The QoS fields the bridge sets; deadline, lifespan and liveliness stay default."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = DEFAULT_DEPTH

    def __post_init__(self) -> None:
        if self.reliability not in (RELIABLE, BEST_EFFORT):
            raise ValueError(f"reliability {self.reliability}: use 1 (reliable) or 2")
        if self.durability not in (TRANSIENT_LOCAL, VOLATILE):
            raise ValueError(f"durability {self.durability}: use 1 (transient local) or 2")
        if self.history not in (KEEP_LAST, KEEP_ALL):
            raise ValueError(f"history {self.history}: use 1 (keep last) or 2 (keep all)")
        if not 1 <= self.depth <= 1 << 31:
            raise ValueError(f"depth {self.depth}: at least 1")

    @property
    def transient_local(self) -> bool:
        return self.durability == TRANSIENT_LOCAL

    def keyexpr(self) -> str:
        """`qos_to_keyexpr`: `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`,
        a field left empty where it is rmw_zenoh's default."""
        def differ(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (f"{differ(self.reliability, RELIABLE)}:{differ(self.durability, VOLATILE)}:"
                f"{differ(self.history, KEEP_LAST)},{differ(self.depth, DEFAULT_DEPTH)}"
                ":,:,:,,")


def parse_qos(text: str) -> QoS:
    """Inverse of `QoS.keyexpr` for the fields it writes (the others must be default)."""
    parts = text.split(":")
    if len(parts) != 6 or parts[3:] != [",", ",", ",,"]:
        raise ValueError(f"QoS {text!r}: expected <rel>:<dur>:<hist>,<depth>:,:,:,,")
    hist, _, depth = parts[2].partition(",")
    try:
        return QoS(int(parts[0] or RELIABLE), int(parts[1] or VOLATILE), int(hist or KEEP_LAST),
                   int(depth or DEFAULT_DEPTH))
    except ValueError as exc:
        raise ValueError(f"QoS {text!r}: {exc}") from None


def check_type(msgtype: str) -> tuple[str, str, str]:
    """(package, msg or srv, Name) of `pkg/msg/Name`."""
    m = _TYPE.fullmatch(msgtype)
    if m is None:
        raise ValueError(f"type {msgtype!r}: expected package/msg/Name")
    return m.group(1), m.group(2), m.group(3)


def dds_type_name(msgtype: str) -> str:
    """`sensor_msgs/msg/LaserScan` -> `sensor_msgs::msg::dds_::LaserScan_` (the CDR name)."""
    pkg, kind, name = check_type(msgtype)
    return f"{pkg}::{kind}::dds_::{name}_"


@functools.cache
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@functools.cache
def type_hash(msgtype: str, distro: str = DEFAULT_DISTRO) -> str:
    """The type hash rmw_zenoh puts in keys and tokens: RIHS01 from rosbags' type store
    (the same in its Humble, Jazzy and Kilted stores for the types published here), or
    `TypeHashNotSupported` on Humble."""
    check_type(msgtype)
    if check_distro(distro) == "humble":
        return HASH_NOT_SUPPORTED
    return _typestore().hash_rihs01(msgtype)


def strip_slashes(name: str) -> str:
    """The name without one leading and one trailing '/' (rmw_zenoh's `strip_slashes`)."""
    start = 1 if name.startswith("/") else 0
    end = len(name) - 1 if name.endswith("/") and len(name) > start else len(name)
    return name[start:end]


def topic_key(domain: int, topic: str, msgtype: str, distro: str = DEFAULT_DISTRO) -> str:
    """The data key of topic `topic` (fully qualified) of type `pkg/msg/Name`."""
    check_name(topic, "topic")
    return (f"{check_domain(domain)}/{strip_slashes(topic)}/{dds_type_name(msgtype)}/"
            f"{type_hash(msgtype, distro)}")


def mangle(name: str) -> str:
    """A name as one key chunk: every '/' becomes '%' (so the root `/` is `%`)."""
    return name.replace("/", "%")


def demangle(chunk: str) -> str:
    return chunk.replace("%", "/")


def _entity(domain: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str,
            node_name: str, enclave: str) -> str:
    """The chunks every token starts with, up to the node's name."""
    check_name(namespace, "namespace")
    if not _TOKEN.fullmatch(node_name):
        raise ValueError(f"node name {node_name!r}: letters, digits and '_'")
    if not re.fullmatch(r"[0-9a-f]{1,32}", zid):
        raise ValueError(f"session id {zid!r}: the Zenoh id in hex")
    return (f"{ADMIN_SPACE}/{check_domain(domain)}/{zid}/{node_id}/{entity_id}/{kind}/"
            f"{mangle(enclave)}/{mangle(namespace)}/{node_name}")


def node_token(domain: int, zid: str, node_id: int, namespace: str, name: str,
               enclave: str = "/") -> str:
    """A node's liveliness token; its entity id is its node id."""
    return _entity(domain, zid, node_id, node_id, NODE, namespace, name, enclave)


def endpoint_token(domain: int, zid: str, node_id: int, entity_id: int, kind: str,
                   namespace: str, node_name: str, topic: str, msgtype: str, qos: QoS,
                   distro: str = DEFAULT_DISTRO, enclave: str = "/") -> str:
    """A publisher's (`MP`), subscription's (`MS`), ... liveliness token."""
    if kind not in ENTITY_KINDS or kind == NODE:
        raise ValueError(f"entity kind {kind!r}: one of MP, MS, SS, SC")
    head = _entity(domain, zid, node_id, entity_id, kind, namespace, node_name, enclave)
    check_name(topic, "topic")
    return (f"{head}/{mangle(topic)}/{dds_type_name(msgtype)}/{type_hash(msgtype, distro)}/"
            f"{qos.keyexpr()}")


@dataclass(frozen=True)
class Token:
    """A liveliness token read back (what a ROS 2 graph cache learns from it)."""

    domain: int
    zid: str
    node_id: int
    entity_id: int
    kind: str
    enclave: str
    namespace: str
    node_name: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: QoS | None = None


def parse_token(key: str) -> Token:
    """Read a token of `node_token` or `endpoint_token`; ValueError names what is wrong."""
    parts = key.split("/")
    if parts[0] != ADMIN_SPACE:
        raise ValueError(f"token {key!r}: not under {ADMIN_SPACE}")
    if len(parts) not in (9, 13) or not all(parts):
        raise ValueError(f"token {key!r}: {len(parts)} chunks, expected 9 (node) or 13")
    kind = parts[5]
    if kind not in ENTITY_KINDS or (kind == NODE) != (len(parts) == 9):
        raise ValueError(f"token {key!r}: entity kind {kind!r} with {len(parts)} chunks")
    try:
        domain, node_id, entity_id = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        raise ValueError(f"token {key!r}: domain and ids must be integers") from None
    base = dict(domain=domain, zid=parts[2], node_id=node_id, entity_id=entity_id, kind=kind,
                enclave=demangle(parts[6]), namespace=demangle(parts[7]),
                node_name=demangle(parts[8]))
    if kind == NODE:
        return Token(**base)  # type: ignore[arg-type]  # mypy cannot type a dict of mixed values as kwargs
    return Token(**base, topic=demangle(parts[9]), dds_type=demangle(parts[10]),  # type: ignore[arg-type]  # as above
                 type_hash=parts[11], qos=parse_qos(parts[12]))


def gid(token: str) -> bytes:
    """An entity's GID: XXH3-128 of its liveliness token, low 64 bits first, each little
    endian (rmw_zenoh copies the hash's two halves in that order)."""
    import xxhash

    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_BYTES, "little")


def attachment(seq: int, source_ns: int, publisher_gid: bytes) -> bytes:
    """The attachment of one sample: sequence number, source timestamp [ns], GID."""
    if len(publisher_gid) != GID_BYTES:
        raise ValueError(f"GID of {len(publisher_gid)} bytes, expected {GID_BYTES}")
    return _ATTACHMENT_HEAD.pack(seq, source_ns, GID_BYTES) + bytes(publisher_gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], GID) of an attachment."""
    if len(data) != ATTACHMENT_BYTES:
        raise ValueError(f"attachment of {len(data)} bytes, expected {ATTACHMENT_BYTES}")
    seq, stamp, size = _ATTACHMENT_HEAD.unpack_from(data)
    if size != GID_BYTES:
        raise ValueError(f"attachment GID length {size}, expected {GID_BYTES}")
    return seq, stamp, bytes(data[_ATTACHMENT_HEAD.size:])
