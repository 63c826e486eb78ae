"""The Foxglove messages of a run's views, serialised straight to protobuf bytes.

This is the one encoder of the log's Foxglove topics (the recorder, `swarm log views`,
`swarm replay --serve`). A protobuf message is the concatenation of its fields, so
`ViewEncoder` serialises each constant part of a run's messages once (frame names, colours,
primitive sizes) and per message joins it with the parts that change (timestamps, poses,
ranges, points, grid data), packed with `struct`, or as numpy records for the poses and
points of a whole message at once. The field numbers are those of Foxglove's
schemas, whose descriptors the channels declare (`SCHEMAS`, from the Foxglove SDK), so a
reader decodes these bytes with the schema in the file. Decoded, each message equals the
one `foxglove_schemas_protobuf` builds from the same values (tests check each).
Times are nanoseconds of sim time; lengths in metres, angles in radians (CCW).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import foxglove
import numpy as np
from foxglove import messages as fm

__all__ = ["LOG_LEVELS", "SCHEMAS", "WORLD_FRAME", "ViewEncoder", "robot_color"]

WORLD_FRAME = "world"

# the schema of each message type the views write: (name, encoding "protobuf", descriptors)
SCHEMAS: dict[str, foxglove.Schema] = {
    name: getattr(fm, name).get_schema()
    for name in ("FrameTransforms", "Grid", "LaserScan", "Log", "SceneUpdate")}

LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}  # foxglove.Log.Level

RGBA = tuple[float, float, float, float]

# robot colours (matplotlib tab10), so that robot k looks the same in every panel
PALETTE: tuple[RGBA, ...] = (
    (0.12, 0.47, 0.71, 1.0), (1.00, 0.50, 0.05, 1.0), (0.17, 0.63, 0.17, 1.0),
    (0.84, 0.15, 0.16, 1.0), (0.58, 0.40, 0.74, 1.0), (0.55, 0.34, 0.29, 1.0),
    (0.89, 0.47, 0.76, 1.0), (0.50, 0.50, 0.50, 1.0), (0.74, 0.74, 0.13, 1.0),
    (0.09, 0.75, 0.81, 1.0),
)
DEAD: RGBA = (0.3, 0.3, 0.3, 0.6)
WHITE: RGBA = (1.0, 1.0, 1.0, 1.0)
WALL: RGBA = (0.9, 0.9, 0.9, 1.0)
SECTOR_EDGE: RGBA = (0.6, 0.6, 0.6, 0.5)
LINK: RGBA = (0.2, 0.9, 0.3, 0.9)
LINE_LIST = 2  # foxglove.LinePrimitive.Type


def robot_color(robot_id: int) -> RGBA:
    """Robot k's display colour (also usable by plots)."""
    return PALETTE[robot_id % len(PALETTE)]


# -- protobuf fields ----------------------------------------------------------------------

def _encode_varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


_SMALL = [_encode_varint(n) for n in range(1 << 14)]  # every length below a grid's


def _varint(n: int) -> bytes:
    return _SMALL[n] if n < 16384 else _encode_varint(n)


def _len_field(number: int, data: bytes) -> bytes:
    """A length-delimited field: a sub-message, a string, bytes or a packed array."""
    return _varint(number << 3 | 2) + _varint(len(data)) + data


def _text(number: int, text: str) -> bytes:
    """A string field, left out when empty (proto3's default)."""
    return _len_field(number, text.encode()) if text else b""


def _double(number: int, value: float) -> bytes:
    """A double field, left out when it is +0.0 (proto3's default)."""
    value = float(value)
    if value == 0.0 and math.copysign(1.0, value) > 0:
        return b""
    return _varint(number << 3 | 1) + struct.pack("<d", value)


def _flag(number: int, value: bool) -> bytes:
    return bytes((number << 3, 1)) if value else b""


def _color(number: int, rgba: Sequence[float]) -> bytes:
    """foxglove.Color r, g, b, a = 1..4."""
    return _len_field(number, b"".join(_double(i + 1, c) for i, c in enumerate(rgba)))


def _size(number: int, x: float, y: float, z: float) -> bytes:
    """A foxglove.Vector3 of sizes (constant parts: defaults left out)."""
    return _len_field(number, _double(1, x) + _double(2, y) + _double(3, z))


def _stamp(ns: int) -> bytes:
    """Field 1 of every timestamped message: google.protobuf.Timestamp."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    body = (b"\x08" + _varint(seconds) if seconds else b"") + (
        b"\x10" + _varint(nanos) if nanos else b"")
    return b"\x0a" + _varint(len(body)) + body


_VEC3 = struct.Struct("<BdBdBd")  # foxglove.Vector3 / Point3: x = 1, y = 2, z = 3 (doubles)
_QUAT = struct.Struct("<BdBdBdBd")  # foxglove.Quaternion: x, y, z, w = 1..4 (doubles)
_FIXED32 = struct.Struct("<BI")
# the identity pose as protobuf writes it: an empty position and w = 1
_ORIGIN = b"\x0a\x00\x12\x09\x21" + struct.pack("<d", 1.0)


def _vec3(x: float, y: float, z: float) -> bytes:
    return _VEC3.pack(0x09, x, 0x11, y, 0x19, z)


def _yaw(theta: float) -> bytes:
    """A rotation by theta [rad] about +z."""
    return _QUAT.pack(0x09, 0.0, 0x11, 0.0, 0x19, math.sin(theta / 2.0), 0x21,
                      math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> bytes:
    """foxglove.Pose: position = 1 (Vector3), orientation = 2 (Quaternion about +z)."""
    return b"\x0a\x1b" + _vec3(x, y, z) + b"\x12\x24" + _yaw(theta)


def _pose_field(number: int, x: float, y: float, theta: float, z: float = 0.0) -> bytes:
    return bytes((number << 3 | 2, 0x43)) + _pose(x, y, theta, z)


def _line_list(thickness: float, rgba: RGBA, points: bytes) -> bytes:
    """A foxglove.LinePrimitive of type LINE_LIST in the frame's origin."""
    return (bytes((0x08, LINE_LIST)) + _len_field(2, _ORIGIN) + _double(3, thickness)
            + points + _color(6, rgba))


# The fixed-size fields that the per-tick views repeat, as packed numpy records filled for a
# whole message at once: a line list's point (field 5, a Point3), and a pose (a field tag
# and length, or none, then its position and its rotation about +z)
_POINT = np.dtype([("head", "u1", (3,)), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"),
                   ("tz", "u1"), ("z", "<f8")])


def _pose_dtype(head: int) -> np.dtype:
    return np.dtype([("head", "u1", (head,)), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"),
                     ("tz", "u1"), ("z", "<f8"), ("rot", "u1", (3,)), ("qx", "<f8"),
                     ("tqy", "u1"), ("qy", "<f8"), ("tqz", "u1"), ("qz", "<f8"),
                     ("tqw", "u1"), ("qw", "<f8")])


# a FrameTransform's translation (4) and rotation (5); a Pose field 1 of a primitive
_TF_POSE, _TF_HEAD, _TF_ROT = _pose_dtype(3), (0x22, 0x1B, 0x09), (0x2A, 0x24, 0x09)
_POSE_FIELD, _POSE_HEAD, _POSE_ROT = _pose_dtype(5), (0x0A, 0x43, 0x0A, 0x1B, 0x09), \
    (0x12, 0x24, 0x09)


def _poses(dtype: np.dtype, head: tuple[int, ...], rot: tuple[int, ...],
           rows: Sequence[tuple[float, float, float, float]]) -> bytes:
    """The packed poses (x, y, z, theta) of `rows`, each `dtype.itemsize` bytes: what
    `_vec3` and `_yaw` write after `head`, with `rot` between (the same doubles)."""
    out = np.empty(len(rows), dtype)
    out["head"] = head
    out["rot"] = rot
    out["ty"], out["tz"], out["tqy"], out["tqz"], out["tqw"] = 0x11, 0x19, 0x11, 0x19, 0x21
    if rows:
        x, y, z, theta = zip(*rows, strict=True)
        out["x"], out["y"], out["z"] = x, y, z
        out["qx"] = out["qy"] = 0.0
        out["qz"] = [math.sin(t / 2.0) for t in theta]
        out["qw"] = [math.cos(t / 2.0) for t in theta]
    return out.tobytes()


def _points(segments: Sequence[Sequence[float]] | np.ndarray) -> bytes:
    """The points (field 5) of a line list: both ends of each segment, at z = 0."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    out = np.empty(2 * len(seg), _POINT)
    out["head"] = (0x2A, 0x1B, 0x09)
    out["ty"], out["tz"], out["z"] = 0x11, 0x19, 0.0
    out["x"] = seg[:, 0::2].ravel()
    out["y"] = seg[:, 1::2].ravel()
    return out.tobytes()


def _entity(entity_id: str) -> bytes:
    """A foxglove.SceneEntity's frame and id (its timestamp goes first, per message)."""
    return _text(2, WORLD_FRAME) + _text(3, entity_id)


# numpy dtype -> foxglove.PackedElementField.NumericType, the layers the grids log
GRID_TYPES: dict[np.dtype, int] = {np.dtype(np.uint8): 1, np.dtype(np.int8): 2,
                                   np.dtype("<f4"): 7}


# a robot's scene entity without its poses: its head, then the field head and the rest of
# its cylinder, arrow and label, and its length without timestamp
RobotParts = tuple[bytes, bytes, bytes, bytes, bytes, bytes, bytes, int]


class ViewEncoder:
    """Byte encoders of the views of one run (its cell size, its laser's span), each
    constant part serialised once and kept."""

    def __init__(self, cell_size: float, scan_span: tuple[float, float]):
        self.cell_size = float(cell_size)
        self.scan_span = scan_span
        self._scan: dict[int, bytes] = {}
        self._tf: dict[tuple[str, str], bytes] = {}
        self._robot: dict[tuple[int, bool, float], RobotParts] = {}
        self._grid: dict[tuple[str, str, np.dtype], bytes] = {}
        self._static: list[bytes] = []
        self._links = _entity("links")
        self._link_head = bytes((0x08, LINE_LIST)) + _len_field(2, _ORIGIN) + _double(3, 0.04)
        self._link_color = _color(6, LINK)

    # -- /robot_k/scan ---------------------------------------------------------------------
    def laser_scan(self, robot: int, ranges: np.ndarray, ns: int) -> bytes:
        """A foxglove.LaserScan of robot k's laser, in frame `robot_<k>`: `ranges` [m] at
        equal angles over the run's span."""
        const = self._scan.get(robot)
        if const is None:
            const = self._scan[robot] = (_text(2, f"robot_{robot}") + _len_field(3, _ORIGIN)
                                         + _double(4, self.scan_span[0])
                                         + _double(5, self.scan_span[1]))
        packed = np.asarray(ranges, dtype="<f8").tobytes()
        return _stamp(ns) + const + (_len_field(6, packed) if packed else b"")

    # -- /tf -------------------------------------------------------------------------------
    def frame_transforms(self, transforms: Sequence[tuple[str, str, float, float, float]],
                         ns: int) -> bytes:
        """A foxglove.FrameTransforms of (parent, child, x, y, theta): child's pose in
        parent."""
        stamp = _stamp(ns)
        size = _TF_POSE.itemsize
        poses = _poses(_TF_POSE, _TF_HEAD, _TF_ROT,
                       [(x, y, 0.0, theta) for _, _, x, y, theta in transforms])
        parts: list[bytes] = []
        for i, (parent, child, *_) in enumerate(transforms):
            names = self._tf.get((parent, child))
            if names is None:
                names = self._tf[(parent, child)] = _text(2, parent) + _text(3, child)
            parts += (b"\x0a", _varint(len(stamp) + len(names) + size), stamp, names,
                      poses[i * size:(i + 1) * size])
        return b"".join(parts)

    # -- /scene ----------------------------------------------------------------------------
    def set_static(self, walls: np.ndarray | None, sectors: Sequence[Sequence[float]]) -> None:
        """The run's static entities: `walls` (n, 4) segments -> entity `walls`, sectors'
        bounds (x0, y0, x1, y1) -> entity `sectors` (their outlines); without their
        timestamp, which each message adds."""
        self._static = []
        if walls is not None:
            segments = np.asarray(walls, dtype=np.float64).reshape(-1, 4).tolist()
            self._static.append(_entity("walls") + _len_field(
                11, _line_list(0.05, WALL, _points(segments))))
        if sectors:
            edges: list[tuple[float, float, float, float]] = []
            for sector in sectors:
                x0, y0, x1, y1 = (float(v) for v in sector[:4])
                edges += [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1),
                          (x0, y1, x0, y0)]
            self._static.append(_entity("sectors") + _len_field(
                11, _line_list(0.02, SECTOR_EDGE, _points(edges))))

    def _robot_parts(self, robot: int, alive: bool, radius: float) -> RobotParts:
        """Robot k's entity head, then its cylinder, arrow and label after their poses, each
        with the tag and length of its field before the pose; and the entity's length
        without its timestamp."""
        key = (robot, alive, radius)
        parts = self._robot.get(key)
        if parts is None:
            rgba = robot_color(robot) if alive else DEAD
            d = 2.0 * radius
            cylinder = (_size(2, d, d, 0.2) + _double(3, 1.0) + _double(4, 1.0)
                        + _color(5, rgba))
            arrow = (_double(2, radius) + _double(3, 0.2 * radius) + _double(4, 0.6 * radius)
                     + _double(5, 0.5 * radius) + _color(6, WHITE))
            label = (_flag(2, True) + _double(3, 14.0) + _flag(4, True) + _color(5, rgba)
                     + _text(6, str(robot)))
            pose = _POSE_FIELD.itemsize
            heads = [_varint(number << 3 | 2) + _varint(pose + len(rest))
                     for number, rest in ((10, cylinder), (7, arrow), (13, label))]
            entity = _entity(f"robot_{robot}")
            parts = self._robot[key] = (
                entity, heads[0], cylinder, heads[1], arrow, heads[2], label,
                len(entity) + sum(map(len, heads)) + 3 * pose + len(cylinder) + len(arrow)
                + len(label))
        return parts

    def scene_update(self, ns: int, *, static: bool,
                     robots: Sequence[tuple[int, float, float, float, float, bool]],
                     links: Sequence[Sequence[float]] | np.ndarray) -> bytes:
        """A foxglove.SceneUpdate in frame "world" with stable entity ids: the entities of
        `set_static` when `static`; robots (id, x, y, theta, radius, alive) -> `robot_<id>`
        (cylinder, heading arrow, label); `links` segments -> `links` (always sent, so that
        an empty list clears the old links)."""
        stamp = _stamp(ns)
        out = [_len_field(2, stamp + e) for e in self._static] if static else []
        # each robot's cylinder, arrow and label poses, all in one pass
        size = _POSE_FIELD.itemsize
        poses = _poses(_POSE_FIELD, _POSE_HEAD, _POSE_ROT, [
            pose for _, x, y, theta, _, _ in robots
            for pose in ((x, y, 0.1, theta), (x, y, 0.21, theta), (x, y, 0.4, 0.0))])
        for i, (robot, _, _, _, radius, alive) in enumerate(robots):
            entity, h_cyl, cyl, h_arrow, arrow, h_text, text, n = self._robot_parts(
                int(robot), bool(alive), float(radius))
            at = 3 * i * size
            out += (b"\x12", _varint(len(stamp) + n), stamp, entity,
                    h_cyl, poses[at:at + size], cyl,
                    h_arrow, poses[at + size:at + 2 * size], arrow,
                    h_text, poses[at + 2 * size:at + 3 * size], text)
        body = stamp + self._links
        if len(links):
            body += _len_field(11, self._link_head + _points(links) + self._link_color)
        out.append(_len_field(2, body))
        return b"".join(out)

    # -- /robot_k/<layer> ------------------------------------------------------------------
    def grid(self, array: np.ndarray, *, frame_id: str, origin_xy: tuple[float, float],
             ns: int, field_name: str) -> bytes:
        """A foxglove.Grid of one layer at the run's cell size: `array[iy, ix]` (int8,
        uint8 or float32) with row 0 at the lowest y, its lower-left corner at `origin_xy`
        [m] in `frame_id`."""
        arr = np.ascontiguousarray(array)
        if arr.ndim != 2 or arr.dtype not in GRID_TYPES:
            raise ValueError(f"grid needs a 2-D int8, uint8 or float32 array, got "
                             f"{arr.dtype} {arr.shape}")
        key = (frame_id, field_name, arr.dtype)
        const = self._grid.get(key)
        if const is None:
            field = _text(1, field_name) + bytes((0x18, GRID_TYPES[arr.dtype]))
            const = self._grid[key] = (
                _text(2, frame_id)
                + _len_field(5, _double(1, self.cell_size) + _double(2, self.cell_size))
                + _FIXED32.pack(0x3D, arr.dtype.itemsize) + _len_field(8, field))
        width = arr.shape[1]
        head = (_stamp(ns) + const + _pose_field(3, origin_xy[0], origin_xy[1], 0.0)
                + _FIXED32.pack(0x25, width) + _FIXED32.pack(0x35, width * arr.dtype.itemsize)
                + b"\x4a" + _varint(arr.nbytes))
        return b"".join((head, arr.data))

    # -- /log ------------------------------------------------------------------------------
    @staticmethod
    def log(text: str, ns: int, *, level: str = "INFO", name: str = "swarm") -> bytes:
        """A foxglove.Log line; `level` is DEBUG, INFO, WARNING, ERROR or FATAL."""
        number = LOG_LEVELS.get(level.upper())
        if number is None:
            raise ValueError(f"unknown log level {level!r}; use "
                             f"{', '.join(LOG_LEVELS)}")
        return _stamp(ns) + bytes((0x10, number)) + _text(3, text) + _text(4, name)
