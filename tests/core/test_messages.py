"""Wire messages: round trips and the validating decoders (swarm/core/messages.py)."""

from __future__ import annotations

import math

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core import messages, settings
from swarm.core.errors import MessageError
from swarm.core.messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Busy,
    Cmd,
    Event,
    FaultStep,
    JoinReply,
    JoinRequest,
    MapSnapshot,
    Neighbour,
    Progress,
    RobotTruth,
    RunInfo,
    Scan,
    Sense,
    Share,
    Status,
    Truth,
    decode_any,
)
from swarm.core.settings import Settings
from swarm.core.snapshot import encode_tiles

pytestmark = pytest.mark.unit

TILES = encode_tiles([("trace", 0, 0, np.zeros((32, 32), np.uint8))])

EXAMPLES = [
    JoinRequest(robot=3, protocol=PROTOCOL_VERSION, resume_tick=-1),
    JoinRequest(robot=0, protocol=PROTOCOL_VERSION, resume_tick=120),
    JoinReply(accepted=True, reason="", settings=Settings().to_dict(), tick=0),
    JoinReply(accepted=False, reason="robot 3 is taken", settings={}, tick=17),
    Sense(t=5, robot=1, pose=(1.0, -2.5, 0.3), ranges=np.linspace(0.1, 8.0, 181, dtype=np.float32),
          neighbours=(Neighbour(0, 3.5, -1.2), Neighbour(2, 7.9, 3.0)), collided=False,
          final=False, share_to=(0, 2), await_from=(2,)),
    Sense(t=0, robot=0, pose=(0.0, 0.0, 0.0), ranges=np.full(3, 8.0, np.float32), neighbours=(),
          collided=True, final=True),
    Sense(t=2, robot=0, pose=(0.2, 0.0, 0.0), ranges=np.full(3, 7.0, np.float32), neighbours=(),
          collided=False, final=False,
          sweep=(Scan(pose=(0.05, 0.0, 0.0), ranges=np.full(3, 7.9, np.float32)),
                 Scan(pose=(0.1, 0.0, 0.0), ranges=np.array([1, 2, 3], np.float32)))),
    Cmd(t=4, robot=1, heading=-3.0),
    Share(t=100, sender=1, to=0, pose=(4.0, 5.0, -0.5), bearing=1.25, map_time=99, tiles=TILES,
          tile_count=1, full_bytes=len(TILES), seq=0, base=-1, want_full=False),
    Share(t=151, sender=0, to=1, pose=(0.0, 0.0, 3.0), bearing=-0.5, map_time=150, tiles=TILES,
          tile_count=0, full_bytes=900, seq=3, base=2, want_full=True),
    MapSnapshot(t=10, robot=2, keyframe=True, pose=(0.5, 0.5, 0.0), map_time=9, tiles=TILES,
                tile_count=1),
    Status(t=7, robot=0, counters={"integrations": 2, "rejected.stale": 1, "load": 0.5}),
    Busy(t=151, robot=4, done=17, of=99),
    Truth(t=3, robots=(RobotTruth(0, 1.0, 2.0, 0.1, True, 4, False),
                       RobotTruth(1, 5.0, 6.0, -2.0, False, -1, True)),
          starts=((0, 1.0, 2.0, 0.0), (1, 4.0, 6.0, 1.5)), links=((0, 1),)),
    Event(t=0, kind="join", robot=2, source="world", reason="", text="robot 2 joined"),
    RunInfo(run_id="abc123", settings={"robots": 3}, world='name = "w"\n', tick=42),
    FaultStep(t=149, robot=2, action="hold"),
    Progress(t=151, done=(0, 3), waiting=(7,)),
    FaultStep(t=148, robot=2, action="hold", ok=True, value=148, detail=""),
]


def test_every_type_has_an_example():
    assert {type(m) for m in EXAMPLES} == set(MESSAGE_TYPES.values())


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = msg.encode()
    back = type(msg).decode(data, sender=msg.origin())
    assert back == msg
    assert type(decode_any(data)) is type(msg)
    if isinstance(msg, Sense):
        np.testing.assert_array_equal(back.ranges, msg.ranges)
        assert back.ranges.dtype == np.float32
    assert back.encode() == data  # canonical: encoding is stable


def wire(msg) -> dict:
    obj = msgpack.unpackb(msg.encode(), raw=False)
    assert obj["v"] == PROTOCOL_VERSION and obj["type"] == msg.TYPE
    return obj


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def refused(cls, data, reason: str, **kw) -> MessageError:
    with pytest.raises(MessageError) as exc:
        cls.decode(data, **kw)
    assert exc.value.reason == reason, exc.value
    return exc.value


def names(msg) -> list[str]:
    """The fields of a message as the wire has them (`type` is checked apart)."""
    return [f.name for f in msgspec.structs.fields(msg) if f.name != "type"]


def optional(msg) -> set[str]:
    """The fields the message's class leaves off the wire at their defaults (every field
    left off at `UNSET`)."""
    unset = {f.name for f in msgspec.structs.fields(msg) if f.default is msgspec.UNSET}
    if not msg.__struct_config__.omit_defaults:
        return unset
    return {f.name for f in msgspec.structs.fields(msg) if not f.required and f.name != "type"}


def first(cls):
    return next(m for m in EXAMPLES if type(m) is cls)


CMD = Cmd(t=4, robot=1, heading=0.5)
SHARE, SENSE, REPLY, STATUS, TRUTH, EVENT, INFO, JOIN = (
    first(c) for c in (Share, Sense, JoinReply, Status, Truth, Event, RunInfo, JoinRequest))


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_missing_and_extra_fields(msg):
    obj = wire(msg)
    for name in names(msg):
        if name in optional(msg):  # may be absent: test_optional_field_off_the_wire
            continue
        short = {k: v for k, v in obj.items() if k != name}
        err = refused(type(msg), pack(short), "shape")
        assert name in err.detail
    refused(type(msg), pack({**obj, "surprise": 1}), "shape")


def test_optional_field_off_the_wire():
    """A cmd that drives leaves `still` off the wire (its bytes, and old logs, are those
    of a cmd without the field); one that stands still carries it."""
    drive, stand = Cmd(t=4, robot=1, heading=0.5), Cmd(t=4, robot=1, heading=0.5, still=True)
    assert "still" not in wire(drive) and wire(stand)["still"] is True
    assert drive.encode() == pack({"v": PROTOCOL_VERSION, "type": "cmd", "t": 4, "robot": 1,
                                   "heading": 0.5})
    assert Cmd.decode(drive.encode()) == drive and Cmd.decode(stand.encode()) == stand
    assert Cmd.decode(pack({**wire(drive), "still": False})) == drive
    refused(Cmd, pack({**wire(drive), "still": 1}), "type")


def test_a_sense_without_a_sweep_has_the_bytes_of_protocol_2():
    """`sweep` is on the wire only when the sense has scans along the last command, so a
    sense of an iteration of one scan, and the logs of such runs, are protocol 2's."""
    plain = first(Sense)
    assert "sweep" not in wire(plain) and plain.swept() == ()
    assert list(wire(plain)) == ["v", "type", "t", "robot", "pose", "ranges", "neighbours",
                                 "collided", "final", "share_to", "await_from"]
    swept = next(m for m in EXAMPLES if isinstance(m, Sense) and m.swept())
    assert [sc.pose for sc in Sense.decode(swept.encode()).swept()] == [(0.05, 0.0, 0.0),
                                                                       (0.1, 0.0, 0.0)]
    refused(Sense, pack({**wire(swept), "sweep": [[(0.0, 0.0, 0.0)]]}), "shape")
    refused(Sense, pack({**wire(swept), "sweep": [[(0.0, 0.0, 0.0), b"\0\0"]]}), "shape")


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_wrong_version_and_type(msg):
    obj = wire(msg)
    refused(type(msg), pack({**obj, "v": PROTOCOL_VERSION + 1}), "version")
    refused(type(msg), pack({k: v for k, v in obj.items() if k != "v"}), "version")
    other = "cmd" if msg.TYPE != "cmd" else "sense"
    refused(type(msg), pack({**obj, "type": other}), "wrong-type")


@pytest.mark.parametrize("field, value, reason", [
    ("t", "4", "type"),
    ("t", 4.0, "type"),
    ("t", True, "type"),  # bool is not an int
    ("t", -1, "value"),
    ("robot", 5000, "value"),
    ("robot", None, "type"),
    ("heading", float("nan"), "value"),
    ("heading", float("inf"), "value"),
    ("heading", -float("inf"), "value"),
    ("heading", 11.0, "value"),
    ("heading", False, "type"),
    ("heading", "0.5", "type"),
])
def test_cmd_field_checks(field, value, reason):
    obj = wire(CMD)
    err = refused(Cmd, pack({**obj, field: value}), reason)
    assert field in err.detail


def test_an_integral_heading_is_accepted_as_a_number():
    assert Cmd.decode(pack({**wire(CMD), "heading": 1})).heading == 1.0


@pytest.mark.parametrize("field, value, reason", [
    ("pose", [1.0, 2.0], "shape"),
    ("pose", (1.0, 2.0, float("nan")), "value"),
    ("pose", "here", "shape"),
    ("bearing", float("inf"), "value"),
    ("tiles", "not bytes", "type"),
    ("tile_count", -1, "value"),
    ("map_time", True, "type"),
    ("sender", 1.0, "type"),
    ("seq", -1, "value"),
    ("base", -2, "value"),
    ("base", 0, "value"),  # base must come before seq (seq is 0 here)
    ("want_full", 0, "type"),
])
def test_share_field_checks(field, value, reason):
    refused(Share, pack({**wire(SHARE), field: value}), reason)


@pytest.mark.parametrize("field, value, reason", [
    ("ranges", b"", "shape"),
    ("ranges", b"\x00\x00\x80", "shape"),  # not a whole float32
    ("ranges", np.array([1.0, np.nan], "<f4").tobytes(), "value"),
    ("ranges", np.array([1.0, -0.5], "<f4").tobytes(), "value"),
    ("ranges", [1.0, 2.0], "type"),
    ("neighbours", [[0, 1.0]], "shape"),
    ("neighbours", [[0, float("nan"), 0.0]], "value"),
    ("neighbours", [[True, 1.0, 0.0]], "type"),
    ("neighbours", {"0": 1}, "type"),
    ("collided", 0, "type"),
    ("final", "no", "type"),
])
def test_sense_field_checks(field, value, reason):
    refused(Sense, pack({**wire(SENSE), field: value}), reason)


@pytest.mark.parametrize("msg, field, value, reason", [
    (SENSE, "share_to", [1, 1], "value"),  # repeated id
    (SENSE, "await_from", [1, "2"], "type"),
    (SENSE, "await_from", [-1], "value"),
    (REPLY, "settings", [1], "type"),
    (REPLY, "accepted", 1, "type"),
    (STATUS, "counters", {"a": "x"}, "type"),
    (STATUS, "counters", {"a": -1}, "value"),
    (STATUS, "counters", {"a": float("nan")}, "value"),
    (STATUS, "counters", [1], "shape"),
    (TRUTH, "robots", [[0, 1.0, 2.0]], "shape"),
    (TRUTH, "robots", [[0, 1.0, 2.0, 0.1, 1, 4, False]], "type"),
    (TRUTH, "links", [[0]], "shape"),
    (EVENT, "kind", "x" * 65, "oversized"),
    (INFO, "run_id", 7, "type"),
])
def test_other_field_checks(msg, field, value, reason):
    refused(type(msg), pack({**wire(msg), field: value}), reason)


def test_sender_mismatch():
    data = SHARE.encode()
    refused(Share, data, "sender", sender=SHARE.sender + 1)
    assert Share.decode(data, sender=SHARE.sender) == SHARE
    refused(Cmd, CMD.encode(), "sender", sender=0)
    refused(JoinRequest, JOIN.encode(), "sender", sender=JOIN.robot + 1)


def test_payload_level_refusals():
    refused(Cmd, b"\xc1", "msgpack")
    refused(Cmd, CMD.encode()[:-3], "msgpack")
    refused(Cmd, pack([1, 2, 3]), "shape")
    refused(Cmd, pack({1: 2}), "msgpack")  # non-text map keys
    refused(Cmd, "text", "type")
    refused(Cmd, CMD.encode(), "oversized", max_bytes=10)
    refused(Share, SHARE.encode(), "oversized", max_bytes=len(SHARE.encode()) - 1)


def test_decode_any_refusals():
    for data, reason in ((b"\xc1", "msgpack"), (pack({"v": 1, "type": "nope"}), "wrong-type"),
                         (pack([1]), "wrong-type"), (pack({"v": 1}), "wrong-type")):
        with pytest.raises(MessageError) as exc:
            decode_any(data)
        assert exc.value.reason == reason


@pytest.mark.parametrize("kind", [[1], {"a": 1}])
def test_decode_any_unhashable_type(kind):
    with pytest.raises(MessageError):
        decode_any(pack({"v": 1, "type": kind}))


# -- fuzz -----------------------------------------------------------------------------------

DECODERS = list(MESSAGE_TYPES.values())


@hsettings(max_examples=150, deadline=None)
@given(st.sampled_from(DECODERS), st.binary(max_size=256), st.none() | st.integers(0, 5))
def test_random_bytes_only_raise_message_error(cls, data, sender):
    try:
        cls.decode(data, sender=sender)
    except MessageError:
        pass


scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                    st.text(max_size=8), st.binary(max_size=24))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=7)
                      | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)


@st.composite
def near_valid(draw):
    """A valid message with some fields replaced by random values."""
    msg = draw(st.sampled_from(EXAMPLES))
    obj = wire(msg)
    for name in draw(st.lists(st.sampled_from(names(msg)), min_size=1, max_size=3,
                              unique=True)):
        obj[name] = draw(values)
    return type(msg), pack(obj)


@hsettings(max_examples=150, deadline=None)
@given(near_valid())
def test_random_field_values_only_raise_message_error(case):
    cls, data = case
    try:
        cls.decode(data)
    except MessageError:
        pass


# -- the declared bounds agree with the field checks, at and around every edge ------------
# These are the checks the decoders made field by field before the fields were declared
# with msgspec: the rows of a sense, a share and a truth must be refused for the same
# reason, or accepted with the same values, as they were.

def _int(v, lo, hi):
    if isinstance(v, bool) or not isinstance(v, int):
        raise MessageError("type", "not an integer")
    if v < lo or v > hi:
        raise MessageError("value", "out of bounds")
    return v


def _float(v, lo=-math.inf, hi=math.inf):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageError("type", "not a number")
    v = float(v)
    if not math.isfinite(v) or v < lo or v > hi:
        raise MessageError("value", "not finite or out of bounds")
    return v


def _bool(v):
    if not isinstance(v, bool):
        raise MessageError("type", "not true/false")
    return v


def _row(r, n):
    if not isinstance(r, list) or len(r) != n:
        raise MessageError("shape", f"not a row of {n}")
    return r


def _reference_pose(v):
    x, y, th = _row(v, 3)
    return (_float(x, -1e6, 1e6), _float(y, -1e6, 1e6), _float(th, -10.0, 10.0))


def _reference_neighbour(n):
    j, rng, b = _row(n, 3)
    return (_int(j, 0, messages.MAX_ROBOTS - 1), _float(rng, 0.0, 1e6), _float(b, -10.0, 10.0))


def _reference_robot_truth(r):
    k, x, y, th, alive, sector, collided = _row(r, 7)
    return (_int(k, 0, messages.MAX_ROBOTS - 1), _float(x), _float(y), _float(th), _bool(alive),
            _int(sector, -1, 1 << 20), _bool(collided))


def _reference_start(s):
    k, x, y, th = _row(s, 4)
    return (_int(k, 0, messages.MAX_ROBOTS - 1), _float(x), _float(y), _float(th))


def _outcome(f, *args):
    try:
        out = tuple(f(*args))
    except MessageError as err:
        return ("refused", err.reason)
    return ("ok", out, [type(x) for x in out])


def _decoded(cls, msg, field, value, pick):
    """`pick` of the message `msg` with `field` set to `value`, as decoded from the wire."""
    return pick(cls.decode(pack({**wire(msg), field: value})))


def _edges(lo, hi):
    """Values at, just inside and just outside [lo, hi], and of the wrong kinds."""
    inside = [lo, hi, (lo + hi) / 2, math.nextafter(lo, hi), math.nextafter(hi, lo)]
    outside = [math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), lo - 1e7,
               hi * 10 + 1, math.nan, math.inf, -math.inf]
    return inside + outside + [int(lo), int(hi), True, None, "1"]


POS, ANG, RANGE = _edges(-1e6, 1e6), _edges(-10.0, 10.0), _edges(0.0, 1e6)
IDS = [0, 1, messages.MAX_ROBOTS - 1, messages.MAX_ROBOTS, -1, 2 ** 64 - 1, -2 ** 63, True,
       False, 3.0, None]
ODD_ROWS = [None, 3, [], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0], "abc", {"x": 1.0}]


def test_truth_rows_agree_with_the_field_checks():
    finite = [0.0, -0.0, 1e300, -1e300, 2.5, 3, math.nan, math.inf, -math.inf, True, None, "1"]
    flags = [True, False, 0, 1, None]
    sectors = [-1, 0, 1 << 20, (1 << 20) + 1, -2, 3.0, True]
    rows = [[k, x, 2.0, th, a, sec, c] for k in IDS for x in finite for th in finite[:4]
            for a in flags[:3] for sec in sectors for c in flags[:3:2]]
    rows += [[0, 1.0, y, 0.5, True, 0, False] for y in finite]
    rows += [[0, 1.0, 2.0, 0.5, a, 0, c] for a in flags for c in flags]
    robot = lambda m: msgspec.structs.astuple(m.robots[0])  # noqa: E731
    for row in rows + ODD_ROWS + [[0, 1.0, 2.0, 0.5, True, 0, False, 1]]:
        assert (_outcome(_decoded, Truth, TRUTH, "robots", [row], robot)
                == _outcome(_reference_robot_truth, row)), row
    for row in [[k, x, y, th] for k in IDS for x in finite for y in finite[:4] for th in finite] \
            + ODD_ROWS:
        assert (_outcome(_decoded, Truth, TRUTH, "starts", [row], lambda m: m.starts[0])
                == _outcome(_reference_start, row)), row


def test_pose_bounds_agree_with_the_field_checks():
    for row in [[x, y, th] for x in POS for y in POS for th in ANG] + ODD_ROWS:
        assert (_outcome(_decoded, Share, SHARE, "pose", row, lambda m: m.pose)
                == _outcome(_reference_pose, row)), row


def test_neighbour_bounds_agree_with_the_field_checks():
    neighbour = lambda m: msgspec.structs.astuple(m.neighbours[0])  # noqa: E731
    for row in [[j, r, b] for j in IDS for r in RANGE for b in ANG] + ODD_ROWS:
        assert (_outcome(_decoded, Sense, SENSE, "neighbours", [row], neighbour)
                == _outcome(_reference_neighbour, row)), row


def test_one_robot_bound_for_the_run_and_the_wire():
    assert messages.MAX_ROBOTS is settings.MAX_ROBOTS
    top = messages.MAX_ROBOTS - 1
    assert Cmd.decode(pack({**wire(CMD), "robot": top})).robot == top
    refused(Cmd, pack({**wire(CMD), "robot": top + 1}), "value")
    every_pair = [[i, j] for i in range(top + 1) for j in range(i + 1, top + 1)]
    assert len(Truth.decode(pack({**wire(TRUTH), "links": every_pair})).links) == len(every_pair)
    refused(Truth, pack({**wire(TRUTH), "links": every_pair + [[0, 1]]}), "oversized")


def test_a_map_in_another_key_order_reads_the_same():
    """The decoders read any msgpack map; `encode` puts `v` and `type` first."""
    for msg in EXAMPLES:
        obj = wire(msg)
        assert type(msg).decode(pack(dict(reversed(obj.items())))) == msg
        refused(type(msg), pack({**dict(reversed(obj.items())), "v": 1}), "version")


def test_every_type_field_is_the_class_type():
    for msg in EXAMPLES:
        assert msg.type == msg.TYPE and msg.encode()[1:4] == b"\xa1v\x02"


def test_a_field_with_a_default_is_still_required_on_the_wire():
    for msg, name in ((JOIN, "resume_tick"), (SENSE, "share_to"), (first(FaultStep), "detail")):
        obj = wire(msg)
        del obj[name]
        assert f"missing field {name!r}" in refused(type(msg), pack(obj), "shape").detail
        # the entry count is right, the field still missing
        refused(type(msg), pack({**obj, "surprise": 1}), "shape")


def test_cross_field_checks_hold_for_built_messages_too():
    with pytest.raises(MessageError, match="value: base 3 must come before seq 3"):
        Share(**{**msgspec.structs.asdict(SHARE), "seq": 3, "base": 3})
    with pytest.raises(MessageError, match="repeats"):
        Sense(**{**msgspec.structs.asdict(SENSE), "share_to": (1, 1)})


@hsettings(max_examples=200, deadline=None)
@given(st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=1,
                max_size=20))
def test_sense_ranges_check_refuses_exactly_the_nonfinite_and_negative(values):
    ranges = np.array(values, "<f4")
    bad = not np.all(np.isfinite(ranges)) or np.any(ranges < 0)
    data = pack({**wire(SENSE), "ranges": ranges.tobytes()})
    if bad:
        refused(Sense, data, "value")
    else:
        assert np.array_equal(Sense.decode(data).ranges, ranges)


def test_decode_scan_checks_the_scan_fields_as_decode_does():
    t, robot, pose, ranges = Sense.decode_scan(SENSE.encode())
    assert (t, robot, pose) == (SENSE.t, SENSE.robot, SENSE.pose)
    assert np.array_equal(ranges, SENSE.ranges)
    for field, value in (("t", -1), ("robot", "0"), ("pose", [0.0, 0.0]), ("ranges", b"\x00"),
                         ("ranges", np.array([np.nan], "<f4").tobytes())):
        data = pack({**wire(SENSE), field: value})
        with pytest.raises(MessageError) as scan_err:
            Sense.decode_scan(data)
        assert scan_err.value.reason == refused(Sense, data, scan_err.value.reason).reason
    no_pose = wire(SENSE)
    del no_pose["pose"]
    with pytest.raises(MessageError, match="missing field 'pose'"):
        Sense.decode_scan(pack(no_pose))
    with pytest.raises(MessageError, match="type"):
        Sense.decode_scan(CMD.encode())
    # what the scan does not read is not checked: a sense whose neighbours are malformed
    # still gives its scan
    odd = pack({**wire(SENSE), "neighbours": [[0, float("nan"), 0.0]]})
    refused(Sense, odd, "value")
    assert Sense.decode_scan(odd)[0] == SENSE.t


def test_truth_links_quick_path_agrees_with_the_checks():
    for links, ok in (([[0, 1], [2, 3]], True), ([[True, 1]], False), ([[0, messages.MAX_ROBOTS]], False),
                      ([[0, -1]], False), ([[0, 1.0]], False), ([[0, 1, 2]], False)):
        data = pack({**wire(TRUTH), "links": links})
        if ok:
            assert Truth.decode(data).links == tuple(tuple(p) for p in links)
        else:
            with pytest.raises(MessageError):
                Truth.decode(data)
