"""Wire messages: frozen dataclasses with `encode() -> bytes` and `decode(bytes)`.

Every payload is a msgpack map with a `v` (protocol version) and a `type` field. `decode`
is the one validating decoder per type: wrong type, shape, range, size or sender raises
`MessageError` with a short reason code; nothing else escapes it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from swarm.core.errors import MessageError

PROTOCOL_VERSION = 2  # the wire protocol: the share plan rides in `sense`
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
MAX_ROBOTS = 4096
T = TypeVar("T", bound="Message")


# -- field checks ---------------------------------------------------------------------

def _int(name: str, v: Any, lo: int | None = None, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise MessageError("type", f"{name} must be an integer, got {type(v).__name__}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise MessageError("value", f"{name}={v} outside [{lo}, {hi}]")
    return v


def _float(name: str, v: Any, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageError("type", f"{name} must be a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise MessageError("value", f"{name} is not finite")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise MessageError("value", f"{name}={v} outside [{lo}, {hi}]")
    return v


def _bool(name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise MessageError("type", f"{name} must be true/false")
    return v


def _str(name: str, v: Any, max_len: int = 4096) -> str:
    if not isinstance(v, str):
        raise MessageError("type", f"{name} must be text")
    if len(v) > max_len:
        raise MessageError("oversized", f"{name} longer than {max_len}")
    return v


def _bytes(name: str, v: Any, max_len: int = MAX_MESSAGE_BYTES) -> bytes:
    if not isinstance(v, bytes):
        raise MessageError("type", f"{name} must be bytes")
    if len(v) > max_len:
        raise MessageError("oversized", f"{name} longer than {max_len} bytes")
    return v


def _pose(name: str, v: Any) -> tuple[float, float, float]:
    if type(v) is list and len(v) == 3:
        x, y, th = v
        if (type(x) is float and -1e6 <= x <= 1e6 and type(y) is float and -1e6 <= y <= 1e6
                and type(th) is float and -10.0 <= th <= 10.0):
            return (x, y, th)  # what the checks below return for it
    if not isinstance(v, list) or len(v) != 3:
        raise MessageError("shape", f"{name} must be [x, y, theta]")
    return (_float(f"{name}.x", v[0], -1e6, 1e6), _float(f"{name}.y", v[1], -1e6, 1e6),
            _float(f"{name}.theta", v[2], -10.0, 10.0))


def _list(name: str, v: Any, max_len: int) -> list:
    if not isinstance(v, list):
        raise MessageError("type", f"{name} must be a list")
    if len(v) > max_len:
        raise MessageError("oversized", f"{name} has more than {max_len} items")
    return v


def _ids(name: str, v: Any) -> tuple[int, ...]:
    if type(v) is list and not v:
        return ()
    items = _list(name, v, MAX_ROBOTS)
    out = tuple(_int(f"{name}[{i}]", x, 0, MAX_ROBOTS - 1) for i, x in enumerate(items))
    if len(set(out)) != len(out):
        raise MessageError("value", f"{name} repeats an id")
    return out


# -- base -----------------------------------------------------------------------------

@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """A message class's field names in declaration order, which is the order of the
    encoded map (`dataclasses.fields` is slow on every message)."""
    return tuple(f.name for f in dataclasses.fields(cls))


@functools.cache
def _field_set(cls: type) -> frozenset[str]:
    return frozenset(_field_names(cls))


@functools.cache
def _wire_keys(cls: type) -> frozenset[str]:
    """The keys of a well-formed encoded map: the fields, `v` and `type`."""
    return _field_set(cls) | {"v", "type"}


@dataclass(frozen=True)
class Message:
    """Base of every wire message."""

    TYPE: ClassVar[str] = ""
    # fields left off the wire at these values and read as them when absent: a field added
    # this way leaves the bytes of every message that does not use it, and old logs, as
    # they were
    OPTIONAL: ClassVar[dict[str, Any]] = {}

    def to_wire(self) -> dict[str, Any]:
        out: dict[str, Any] = {"v": PROTOCOL_VERSION, "type": self.TYPE}
        cls: type = type(self)  # widened: mypy sees no class as Hashable (python/mypy#11470)
        optional = self.OPTIONAL
        for name in _field_names(cls):
            value = getattr(self, name)
            if optional and name in optional and value == optional[name]:
                continue
            out[name] = _plain(value)
        return out

    def encode(self) -> bytes:
        return msgpack.packb(self.to_wire(), use_bin_type=True)

    @classmethod
    def _unpack(cls, data: bytes, max_bytes: int) -> dict[Any, Any]:
        """The payload's map, of this message type and protocol version."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise MessageError("type", "payload is not bytes")
        if len(data) > max_bytes:
            raise MessageError("oversized", f"{len(data)} bytes exceed {max_bytes}")
        try:
            obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True,
                                  max_bin_len=max_bytes, max_str_len=1 << 20,
                                  max_array_len=1 << 20, max_map_len=1 << 16)
        except Exception as exc:  # msgpack raises many unrelated types
            raise MessageError("msgpack", f"not msgpack: {type(exc).__name__}") from None
        if not isinstance(obj, dict):
            raise MessageError("shape", "payload is not a map")
        if obj.get("v") != PROTOCOL_VERSION:
            raise MessageError("version", f"protocol version {obj.get('v')!r}, "
                                          f"expected {PROTOCOL_VERSION}")
        if obj.get("type") != cls.TYPE:
            raise MessageError("wrong-type", f"type {obj.get('type')!r}, expected {cls.TYPE!r}")
        return obj

    @classmethod
    def decode(cls: type[T], data: bytes, *, sender: int | None = None,
               max_bytes: int = MAX_MESSAGE_BYTES) -> T:
        """Validate and build; `sender` is the robot id the key expression says sent it."""
        obj = cls._unpack(data, max_bytes)
        klass: type = cls  # widened: mypy sees no class as Hashable (python/mypy#11470)
        names = _field_set(klass)
        if obj.keys() != _wire_keys(klass):  # else say which field is wrong
            extra = set(obj) - names - {"v", "type"}
            if extra:
                raise MessageError("shape", f"unexpected field {sorted(map(str, extra))[0]!r}")
            missing = names - set(obj) - cls.OPTIONAL.keys()
            if missing:
                raise MessageError("shape", f"missing field {sorted(missing)[0]!r}")
            obj = {**cls.OPTIONAL, **obj}
        msg = cls(**cls._check({k: obj[k] for k in names}))
        if sender is not None and msg.origin() != sender:
            raise MessageError("sender", f"message from robot {msg.origin()} on robot "
                                         f"{sender}'s key")
        return msg

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        raise NotImplementedError

    def origin(self) -> int | None:
        """The robot that sent this message (None for the world's messages)."""
        return None


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tobytes()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


# -- join -----------------------------------------------------------------------------

@dataclass(frozen=True)
class JoinRequest(Message):
    """Agent -> world: robot k asks to take part in the run."""

    TYPE: ClassVar[str] = "join"
    robot: int
    protocol: int
    resume_tick: int = -1  # tick of the checkpoint the agent resumes from, -1 fresh

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        return {"robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                "protocol": _int("protocol", d["protocol"], 0, 1 << 16),
                "resume_tick": _int("resume_tick", d["resume_tick"], -1, 1 << 40)}

    def origin(self) -> int:
        return self.robot


@dataclass(frozen=True)
class JoinReply(Message):
    """World -> agent: accepted or not, the run's settings and the next tick."""

    TYPE: ClassVar[str] = "join-reply"
    accepted: bool
    reason: str
    settings: dict
    tick: int

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(d["settings"], dict):
            raise MessageError("type", "settings must be a map")
        return {"accepted": _bool("accepted", d["accepted"]),
                "reason": _str("reason", d["reason"]),
                "settings": d["settings"], "tick": _int("tick", d["tick"], 0, 1 << 40)}


# -- the tick ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Neighbour:
    robot: int
    range: float  # [m]
    bearing: float  # [rad] in the sensing robot's body frame


def _neighbour(i: int, n: Any) -> Neighbour:
    """neighbours[i] of a sense: [id, range, bearing]."""
    if type(n) is list and len(n) == 3:
        j, rng, b = n
        if (type(j) is int and 0 <= j < MAX_ROBOTS and type(rng) is float and 0.0 <= rng <= 1e6
                and type(b) is float and -10.0 <= b <= 10.0):
            return Neighbour(j, rng, b)  # what the checks below return for it
    if not isinstance(n, list) or len(n) != 3:
        raise MessageError("shape", f"neighbours[{i}] must be [id, range, bearing]")
    return Neighbour(_int(f"neighbours[{i}].id", n[0], 0, MAX_ROBOTS - 1),
                     _float(f"neighbours[{i}].range", n[1], 0.0, 1e6),
                     _float(f"neighbours[{i}].bearing", n[2], -10.0, 10.0))


@dataclass(frozen=True)
class Sense(Message):
    """World -> agent k at tick t: odometry pose in M_k, laser, neighbours, contact, and
    this tick's share plan (Algorithm 1, kept by the world for the whole swarm): the peers
    k sends a share to (`share_to`) and the peers whose shares k waits for (`await_from`)."""

    TYPE: ClassVar[str] = "sense"
    t: int
    robot: int
    pose: tuple[float, float, float]
    ranges: np.ndarray = field(compare=False)  # float32 [m]
    neighbours: tuple[Neighbour, ...]
    collided: bool
    final: bool  # the last tick of the run
    share_to: tuple[int, ...] = ()
    await_from: tuple[int, ...] = ()

    def to_wire(self) -> dict[str, Any]:
        out = super().to_wire()
        out["ranges"] = np.ascontiguousarray(self.ranges, dtype="<f4").tobytes()
        out["neighbours"] = [[n.robot, n.range, n.bearing] for n in self.neighbours]
        return out

    @staticmethod
    def _ranges(v: Any) -> np.ndarray:
        raw = _bytes("ranges", v, 4 * 10_000)
        if len(raw) % 4 or not raw:
            raise MessageError("shape", "ranges must be float32 values")
        ranges = np.frombuffer(raw, dtype="<f4")
        if not (ranges.min() >= 0 and ranges.max() < np.inf):  # a NaN fails both
            raise MessageError("value", "ranges must be finite and >= 0")
        return ranges

    @classmethod
    def decode_scan(cls, data: bytes, max_bytes: int = MAX_MESSAGE_BYTES
                    ) -> tuple[int, int, tuple[float, float, float], np.ndarray]:
        """(t, robot, pose, ranges) of a sense, each checked as `decode` checks it, the
        other fields left unread: what the log's views need, for a fraction of the cost of
        the neighbours' checks at many robots."""
        d = cls._unpack(data, max_bytes)
        missing = [name for name in ("t", "robot", "pose", "ranges") if name not in d]
        if missing:
            raise MessageError("shape", f"missing field {missing[0]!r}")
        return (_int("t", d["t"], 0, 1 << 40), _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                _pose("pose", d["pose"]), cls._ranges(d["ranges"]))

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        ranges = cls._ranges(d["ranges"])
        nbs = [_neighbour(i, n) for i, n in
               enumerate(_list("neighbours", d["neighbours"], MAX_ROBOTS))]
        return {"t": _int("t", d["t"], 0, 1 << 40), "robot": _int("robot", d["robot"], 0,
                                                                   MAX_ROBOTS - 1),
                "pose": _pose("pose", d["pose"]), "ranges": ranges, "neighbours": tuple(nbs),
                "collided": _bool("collided", d["collided"]), "final": _bool("final", d["final"]),
                "share_to": _ids("share_to", d["share_to"]),
                "await_from": _ids("await_from", d["await_from"])}

    def neighbour(self, j: int) -> Neighbour | None:
        for n in self.neighbours:
            if n.robot == j:
                return n
        return None


@dataclass(frozen=True)
class Cmd(Message):
    """Agent k -> world: the heading (in M_k) to drive at during tick t, or stand still."""

    TYPE: ClassVar[str] = "cmd"
    OPTIONAL: ClassVar[dict[str, Any]] = {"still": False}
    t: int
    robot: int
    heading: float  # [rad] in the robot's own map frame
    still: bool = False  # stand still this tick (a merge's cost, `merge_cost_*`)

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        return {"t": _int("t", d["t"], 0, 1 << 40),
                "robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                "heading": _float("heading", d["heading"], -10.0, 10.0),
                "still": _bool("still", d["still"])}

    def origin(self) -> int:
        return self.robot


@dataclass(frozen=True)
class Share(Message):
    """Agent k -> agent j: k's pose in M_k, k's bearing to j and k's changed tiles."""

    TYPE: ClassVar[str] = "share"
    t: int
    sender: int
    to: int
    pose: tuple[float, float, float]
    bearing: float  # [rad] bearing of j in k's body frame (b_kj)
    map_time: int
    tiles: bytes  # a tile list of `swarm.core.share`
    tile_count: int
    full_bytes: int  # what a whole compressed map would have cost
    seq: int  # the sender's share counter to this peer
    base: int  # seq of the copy the tiles are coded against, -1: full map
    want_full: bool  # the sender could not decode the peer's last share

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        seq = _int("seq", d["seq"], 0, 1 << 40)
        base = _int("base", d["base"], -1, 1 << 40)
        if base >= seq:
            raise MessageError("value", f"base {base} must come before seq {seq}")
        return {"t": _int("t", d["t"], 0, 1 << 40), "seq": seq, "base": base,
                "want_full": _bool("want_full", d["want_full"]),
                "sender": _int("sender", d["sender"], 0, MAX_ROBOTS - 1),
                "to": _int("to", d["to"], 0, MAX_ROBOTS - 1), "pose": _pose("pose", d["pose"]),
                "bearing": _float("bearing", d["bearing"], -10.0, 10.0),
                "map_time": _int("map_time", d["map_time"], -1, 1 << 40),
                "tiles": _bytes("tiles", d["tiles"]),
                "tile_count": _int("tile_count", d["tile_count"], 0, 1 << 30),
                "full_bytes": _int("full_bytes", d["full_bytes"], 0, 1 << 40)}

    def origin(self) -> int:
        return self.sender


@dataclass(frozen=True)
class MapSnapshot(Message):
    """Agent k -> recorder: tiles changed since the last snapshot (all of them on a keyframe)."""

    TYPE: ClassVar[str] = "map"
    t: int
    robot: int
    keyframe: bool
    pose: tuple[float, float, float]
    map_time: int
    tiles: bytes
    tile_count: int

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        return {"t": _int("t", d["t"], 0, 1 << 40),
                "robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                "keyframe": _bool("keyframe", d["keyframe"]), "pose": _pose("pose", d["pose"]),
                "map_time": _int("map_time", d["map_time"], -1, 1 << 40),
                "tiles": _bytes("tiles", d["tiles"]),
                "tile_count": _int("tile_count", d["tile_count"], 0, 1 << 30)}

    def origin(self) -> int:
        return self.robot


@dataclass(frozen=True)
class Status(Message):
    """Agent k -> all: counters (integrations, bytes, rejected messages by reason...)."""

    TYPE: ClassVar[str] = "status"
    t: int
    robot: int
    counters: dict

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        c = d["counters"]
        if not isinstance(c, dict) or len(c) > 256:
            raise MessageError("shape", "counters must be a map of at most 256 entries")
        out = {}
        for k, v in c.items():
            out[_str("counter name", k, 128)] = (_float(f"counters.{k}", v) if isinstance(v, float)
                                                 else _int(f"counters.{k}", v, 0, 1 << 62))
        return {"t": _int("t", d["t"], 0, 1 << 40),
                "robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1), "counters": out}

    def origin(self) -> int:
        return self.robot


@dataclass(frozen=True)
class Busy(Message):
    """Agent k -> world: tick t is still being worked on, `done` of its `of` steps made
    (the shares due that came in, or the merges of them).
    The world waits for a robot that says so rather than skipping it (`tick_timeout`
    bounds the silence between two of these, not the tick)."""

    TYPE: ClassVar[str] = "busy"
    t: int
    robot: int
    done: int
    of: int

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        return {"t": _int("t", d["t"], 0, 1 << 40),
                "robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                "done": _int("done", d["done"], 0, MAX_ROBOTS),
                "of": _int("of", d["of"], 0, MAX_ROBOTS)}

    def origin(self) -> int:
        return self.robot


@dataclass(frozen=True)
class RobotTruth:
    robot: int
    x: float
    y: float
    theta: float
    alive: bool
    sector: int
    collided: bool


def _plain_id_pose(k: Any, x: Any, y: Any, th: Any) -> bool:
    """A robot id in range and three finite floats: the rows the truth checks pass as
    they are (the quick paths of `_robot_truth` and `_start`)."""
    return (type(k) is int and 0 <= k < MAX_ROBOTS and type(x) is float and math.isfinite(x)
            and type(y) is float and math.isfinite(y) and type(th) is float
            and math.isfinite(th))


def _robot_truth(i: int, r: Any) -> RobotTruth:
    """robots[i] of a truth: [id, x, y, theta, alive, sector, collided]."""
    if type(r) is list and len(r) == 7:
        k, x, y, th, alive, sector, collided = r
        if (_plain_id_pose(k, x, y, th) and type(alive) is bool and type(sector) is int
                and -1 <= sector <= 1 << 20 and type(collided) is bool):
            return RobotTruth(k, x, y, th, alive, sector, collided)  # as the checks below
    if not isinstance(r, list) or len(r) != 7:
        raise MessageError("shape", f"robots[{i}] must have 7 fields")
    return RobotTruth(_int("id", r[0], 0, MAX_ROBOTS - 1), _float("x", r[1]), _float("y", r[2]),
                      _float("theta", r[3]), _bool("alive", r[4]),
                      _int("sector", r[5], -1, 1 << 20), _bool("collided", r[6]))


def _start(i: int, s: Any) -> tuple[int, float, float, float]:
    """starts[i] of a truth: [id, x, y, theta] in W."""
    if type(s) is list and len(s) == 4:
        k, x, y, th = s
        if _plain_id_pose(k, x, y, th):
            return (k, x, y, th)  # as the checks below
    if not isinstance(s, list) or len(s) != 4:
        raise MessageError("shape", f"starts[{i}] must be [id, x, y, theta]")
    return (_int("id", s[0], 0, MAX_ROBOTS - 1), _float("x", s[1]), _float("y", s[2]),
            _float("theta", s[3]))


@dataclass(frozen=True)
class Truth(Message):
    """World -> recorder at tick t: ground truth of every robot and the radio links."""

    TYPE: ClassVar[str] = "truth"
    t: int
    robots: tuple[RobotTruth, ...]
    starts: tuple[tuple[int, float, float, float], ...]  # (id, x, y, theta) in W
    links: tuple[tuple[int, int], ...]

    def to_wire(self) -> dict[str, Any]:
        return {"v": PROTOCOL_VERSION, "type": self.TYPE, "t": self.t,
                "robots": [[r.robot, r.x, r.y, r.theta, r.alive, r.sector, r.collided]
                           for r in self.robots],
                "starts": [list(s) for s in self.starts],
                "links": [list(link) for link in self.links]}

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        robots = [_robot_truth(i, r) for i, r in
                  enumerate(_list("robots", d["robots"], MAX_ROBOTS))]
        starts = [_start(i, s) for i, s in enumerate(_list("starts", d["starts"], MAX_ROBOTS))]
        links = []
        for i, pair in enumerate(_list("links", d["links"], MAX_ROBOTS * 64)):
            if type(pair) is list and len(pair) == 2:
                a, b = pair
                if type(a) is int and type(b) is int and 0 <= a < MAX_ROBOTS \
                        and 0 <= b < MAX_ROBOTS:
                    links.append((a, b))  # what the checks below return for it
                    continue
            if not isinstance(pair, list) or len(pair) != 2:
                raise MessageError("shape", f"links[{i}] must be [i, j]")
            links.append((_int("i", pair[0], 0, MAX_ROBOTS - 1),
                          _int("j", pair[1], 0, MAX_ROBOTS - 1)))
        return {"t": _int("t", d["t"], 0, 1 << 40), "robots": tuple(robots),
                "starts": tuple(starts), "links": tuple(links)}


@dataclass(frozen=True)
class Event(Message):
    """Any process -> recorder: joins, leaves, deaths, restarts, rejected input, the end."""

    TYPE: ClassVar[str] = "event"
    t: int
    kind: str
    robot: int  # -1 when not about one robot
    source: str  # "world", "robot/3", "recorder", ...
    reason: str
    text: str

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        return {"t": _int("t", d["t"], 0, 1 << 40), "kind": _str("kind", d["kind"], 64),
                "robot": _int("robot", d["robot"], -1, MAX_ROBOTS - 1),
                "source": _str("source", d["source"], 64), "reason": _str("reason", d["reason"], 128),
                "text": _str("text", d["text"])}


@dataclass(frozen=True)
class RunInfo(Message):
    """World -> anyone asking `world/info`: the run's settings and world file."""

    TYPE: ClassVar[str] = "run-info"
    run_id: str
    settings: dict
    world: str  # the world file's TOML text
    tick: int

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(d["settings"], dict):
            raise MessageError("type", "settings must be a map")
        return {"run_id": _str("run_id", d["run_id"], 64), "settings": d["settings"],
                "world": _str("world", d["world"], 1 << 20), "tick": _int("tick", d["tick"], 0,
                                                                           1 << 40)}


FAULT_STEPS = ("hold", "resume", "kill", "restart", "freeze", "thaw", "receipt")


@dataclass(frozen=True)
class FaultStep(Message):
    """One step of a planned fault bound to the clock (DESIGN section 7), as a query and
    its reply. World -> agent `robot/<k>/hold`: `hold` t, reply once tick t is done (cmd
    out, snapshot and status put, a due checkpoint on disk), `value` = the tick of the
    checkpoint on disk, `logged` = the tick of its last snapshot and status; `resume` t,
    take sense t next (after a freeze). World -> launcher `launcher/fault`: kill, restart,
    freeze or thaw robot k's process, reply once done. World -> recorder
    `recorder/receipt`: `ok` once it has received robot k's status of tick t."""

    TYPE: ClassVar[str] = "fault-step"
    t: int
    robot: int
    action: str
    ok: bool = True
    value: int = -1
    logged: int = -1
    detail: str = ""

    @classmethod
    def _check(cls, d: dict[str, Any]) -> dict[str, Any]:
        if d["action"] not in FAULT_STEPS:
            raise MessageError("value", f"action {d['action']!r} not one of {FAULT_STEPS}")
        return {"t": _int("t", d["t"], -1, 1 << 40),
                "robot": _int("robot", d["robot"], 0, MAX_ROBOTS - 1),
                "action": d["action"], "ok": _bool("ok", d["ok"]),
                "value": _int("value", d["value"], -1, 1 << 40),
                "logged": _int("logged", d["logged"], -1, 1 << 40),
                "detail": _str("detail", d["detail"], 4096)}


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (JoinRequest, JoinReply, Sense, Cmd, Share,
                              MapSnapshot, Status, Busy, Truth, Event, RunInfo, FaultStep)
}


def decode_any(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """Decode a message of any type (for tools that read logs)."""
    try:
        head = msgpack.unpackb(bytes(data), raw=False, max_bin_len=max_bytes)
    except Exception:
        raise MessageError("msgpack", "not msgpack") from None
    kind = head.get("type") if isinstance(head, dict) else None
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError("wrong-type", f"unknown message type {kind!r}")
    return cls.decode(data, max_bytes=max_bytes)
