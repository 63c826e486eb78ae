"""rmw_zenoh's formats: golden values from its design document and the type hashes."""

from __future__ import annotations

import pytest
import xxhash
from rosbags.typesys import Stores, get_typestore

from swarm.ros2 import rmw

pytestmark = pytest.mark.unit

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
# ../shared/NOTES-ros2.md, computed there with rosbags 0.11.9
GOLDEN = {
    "std_msgs/msg/String": STRING_HASH,
    "sensor_msgs/msg/LaserScan":
        "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "nav_msgs/msg/Odometry":
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/Twist":
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped":
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "nav_msgs/msg/OccupancyGrid":
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    # the two more this bridge publishes, from the same rosbags
    "tf2_msgs/msg/TFMessage":
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "rosgraph_msgs/msg/Clock":
        "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
}


@pytest.mark.parametrize("msgtype", sorted(GOLDEN))
def test_type_hashes_are_the_golden_ones_and_rosbags_in_every_store(msgtype: str) -> None:
    assert rmw.type_hash(msgtype) == GOLDEN[msgtype]
    for store in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY, Stores.ROS2_KILTED):
        assert get_typestore(store).hash_rihs01(msgtype) == GOLDEN[msgtype], store


def test_humble_writes_type_hash_not_supported() -> None:
    assert rmw.type_hash("sensor_msgs/msg/LaserScan", "humble") == "TypeHashNotSupported"
    assert rmw.topic_key(0, "/robot_0/scan", "sensor_msgs/msg/LaserScan", "humble") == \
        "0/robot_0/scan/sensor_msgs::msg::dds_::LaserScan_/TypeHashNotSupported"


def test_topic_keys_are_design_md_examples() -> None:
    assert rmw.topic_key(0, "/chatter", "std_msgs/msg/String") == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.topic_key(0, "/robot1/chatter", "std_msgs/msg/String") == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.dds_type_name("example_interfaces/srv/AddTwoInts") == \
        "example_interfaces::srv::dds_::AddTwoInts_"


def test_liveliness_tokens_are_design_md_examples() -> None:
    assert rmw.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    sub = rmw.endpoint_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, rmw.SUBSCRIPTION,
                             "/", "listener", "/chatter", "std_msgs/msg/String",
                             rmw.QoS(depth=10))
    assert sub == ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                   f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
    pub = rmw.endpoint_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, rmw.PUBLISHER, "/",
                             "talker", "/chatter", "std_msgs/msg/String", rmw.QoS(depth=7))
    assert pub == ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                   f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
    back = rmw.parse_token(pub)
    assert (back.kind, back.namespace, back.node_name, back.topic, back.qos) == \
        ("MP", "/", "talker", "/chatter", rmw.QoS(depth=7))


def test_a_namespaced_node_and_its_publisher() -> None:
    zid = "59d5e850c40d1228985a3ca68078a3d1"
    token = rmw.endpoint_token(0, zid, 4, 7, rmw.PUBLISHER, "/robot_0", "agent", "/robot_0/map",
                               "nav_msgs/msg/OccupancyGrid", rmw.QoS(durability=1, depth=1))
    assert token == (f"@ros2_lv/0/{zid}/4/7/MP/%/%robot_0/agent/%robot_0%map/"
                     f"nav_msgs::msg::dds_::OccupancyGrid_/{GOLDEN['nav_msgs/msg/OccupancyGrid']}"
                     "/:1:,1:,:,:,,")
    assert rmw.node_token(0, zid, 4, "/robot_0", "agent") == \
        f"@ros2_lv/0/{zid}/4/4/NN/%/%robot_0/agent"
    assert rmw.parse_token(token).namespace == "/robot_0"


@pytest.mark.parametrize(("qos", "text"), [
    (rmw.QoS(), "::,:,:,:,,"),
    (rmw.QoS(depth=10), "::,10:,:,:,,"),
    (rmw.QoS(durability=rmw.TRANSIENT_LOCAL, depth=1), ":1:,1:,:,:,,"),
    (rmw.QoS(reliability=rmw.BEST_EFFORT, depth=5), "2::,5:,:,:,,"),
    (rmw.QoS(history=rmw.KEEP_ALL), "::2,:,:,:,,"),
])
def test_qos_fields_as_qos_to_keyexpr_writes_them(qos: rmw.QoS, text: str) -> None:
    assert qos.keyexpr() == text
    assert rmw.parse_qos(text) == qos


def test_attachment_is_33_bytes_as_zenoh_ext_serialises_it() -> None:
    from zenoh.ext import Int64, UInt8, z_serialize

    gid = bytes(range(16))
    att = rmw.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(att) == rmw.ATTACHMENT_BYTES == 33
    assert att == z_serialize((Int64(7), Int64(1_700_000_000_123_456_789),
                               [UInt8(b) for b in gid])).to_bytes()
    assert rmw.parse_attachment(att) == (7, 1_700_000_000_123_456_789, gid)


def test_gid_is_the_xxh3_128_of_the_token_low_half_first() -> None:
    token = rmw.node_token(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener")
    digest = xxhash.xxh3_128(token.encode()).digest()  # canonical form: high half first
    gid = rmw.gid(token)
    assert gid[:8] == digest[8:][::-1] and gid[8:] == digest[:8][::-1]


@pytest.mark.parametrize(("call", "words"), [
    (lambda: rmw.topic_key(233, "/scan", "sensor_msgs/msg/LaserScan"), "domain"),
    (lambda: rmw.topic_key(0, "scan", "sensor_msgs/msg/LaserScan"), "topic"),
    (lambda: rmw.topic_key(0, "/robot 0/scan", "sensor_msgs/msg/LaserScan"), "topic"),
    (lambda: rmw.topic_key(0, "/scan", "LaserScan"), "type"),
    (lambda: rmw.type_hash("sensor_msgs/msg/LaserScan", "foxy"), "distribution"),
    (lambda: rmw.node_token(0, "zz", 0, "/", "n"), "session id"),
    (lambda: rmw.parse_token("@ros2_lv/0/ab/0/0/MP/%/%/n"), "kind"),
    (lambda: rmw.parse_attachment(b"\x00" * 32), "33"),
    (lambda: rmw.parse_qos("1:2"), "QoS"),
])
def test_bad_input_is_refused_naming_the_field(call, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        call()
