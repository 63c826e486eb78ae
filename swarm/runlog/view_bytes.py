"""The recorder's per-tick Foxglove messages, serialised straight to protobuf bytes.

`views.py` builds each message as protobuf objects; at 20 robots that is thousands of
small objects a tick. A protobuf message is the concatenation of its fields, so
`ViewEncoder` serialises each constant part once, with the builders of `views.py`, and
per message joins them with the parts that change (timestamps, poses, ranges, points,
grid data), packed with `struct`. Every method returns what the matching builder's
message serialises to, up to field order: decoded, the two are equal (tests check each).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2

from swarm.runlog import views as fg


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


def _stamp(ns: int) -> bytes:
    """Field 1 of every timestamped message: google.protobuf.Timestamp."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    body = (b"\x08" + _varint(seconds) if seconds else b"") + (
        b"\x10" + _varint(nanos) if nanos else b"")
    return b"\x0a" + _varint(len(body)) + body


_VEC3 = struct.Struct("<BdBdBd")  # foxglove.Vector3 / Point3: x = 1, y = 2, z = 3 (doubles)
_QUAT = struct.Struct("<BdBdBdBd")  # foxglove.Quaternion: x, y, z, w = 1..4 (doubles)


def _vec3(x: float, y: float, z: float) -> bytes:
    return _VEC3.pack(0x09, x, 0x11, y, 0x19, z)


def _yaw(theta: float) -> bytes:
    return _QUAT.pack(0x09, 0.0, 0x11, 0.0, 0x19, math.sin(theta / 2.0), 0x21,
                      math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> bytes:
    """foxglove.Pose: position = 1 (Vector3), orientation = 2 (Quaternion about +z)."""
    return b"\x0a\x1b" + _vec3(x, y, z) + b"\x12\x24" + _yaw(theta)


def _pose_field(number: int, x: float, y: float, theta: float, z: float = 0.0) -> bytes:
    return bytes((number << 3 | 2, 0x43)) + _pose(x, y, theta, z)


# numpy dtype -> (PackedElementField type, item size), the layers `views.grid` logs
_GRID_TYPES = {np.dtype(np.int8): PackedElementField.INT8,
               np.dtype(np.uint8): PackedElementField.UINT8,
               np.dtype("<f4"): PackedElementField.FLOAT32}
_FIXED32 = struct.Struct("<BI")


class ViewEncoder:
    """Byte encoders of the recorder's views for one run (its cell size, its robots' frames),
    each constant part serialised once and kept."""

    def __init__(self, cell_size: float, scan_span: tuple[float, float]):
        self.cell_size = float(cell_size)
        self.scan_span = scan_span
        self._scan: dict[int, bytes] = {}
        self._tf: dict[tuple[str, str], bytes] = {}
        self._robot: dict[tuple[int, bool, float], tuple[bytes, bytes, bytes, bytes]] = {}
        self._grid: dict[tuple[str, str, np.dtype], bytes] = {}
        self._static: list[bytes] = []
        links = fg.scene_update(stamp_ns=0).entities[-1]
        links.ClearField("timestamp")
        self._links = links.SerializeToString()
        line = fg._line_list([], fg._LINK, thickness=0.04)
        self._link_line = line.SerializeToString()

    # -- /robot_k/scan ---------------------------------------------------------------------
    def laser_scan(self, robot: int, ranges: np.ndarray, ns: int) -> bytes:
        """`views.laser_scan` of robot k's laser, in frame `robot_<k>`."""
        const = self._scan.get(robot)
        if const is None:
            msg = fg.laser_scan(np.zeros(0), frame_id=f"robot_{robot}", stamp_ns=0,
                                start_angle=self.scan_span[0], end_angle=self.scan_span[1])
            const = self._scan[robot] = msg.SerializeToString()
        packed = np.asarray(ranges, dtype="<f8").tobytes()
        return _stamp(ns) + const + _len_field(6, packed)

    # -- /tf -------------------------------------------------------------------------------
    def frame_transforms(self, transforms: Sequence[tuple[str, str, float, float, float]],
                         ns: int) -> bytes:
        """`views.frame_transforms`: (parent, child, x, y, theta) each."""
        stamp = _stamp(ns)
        parts = []
        for parent, child, x, y, theta in transforms:
            names = self._tf.get((parent, child))
            if names is None:
                names = self._tf[(parent, child)] = (_len_field(2, parent.encode())
                                                     + _len_field(3, child.encode()))
            body = (stamp + names + b"\x22\x1b" + _vec3(x, y, 0.0) + b"\x2a\x24"
                    + _yaw(theta))
            parts.append(_len_field(1, body))
        return b"".join(parts)

    # -- /scene ----------------------------------------------------------------------------
    def set_static(self, walls: np.ndarray | None, sectors: Sequence[tuple]) -> None:
        """The entities `scene_update` sends with `walls` and `sectors` (without their
        timestamp, which each message adds)."""
        msg = fg.scene_update(stamp_ns=0, walls=walls, sectors=sectors)
        self._static = []
        for entity in msg.entities[:-1]:  # the last one is `links`
            entity.ClearField("timestamp")
            self._static.append(entity.SerializeToString())

    def _robot_parts(self, robot: int, alive: bool, radius: float
                     ) -> tuple[bytes, bytes, bytes, bytes]:
        key = (robot, alive, radius)
        parts = self._robot.get(key)
        if parts is None:
            entity = fg.scene_update(stamp_ns=0, robots=[(robot, 0.0, 0.0, 0.0, radius,
                                                          alive)]).entities[0]
            prims = (entity.cylinders[0], entity.arrows[0], entity.texts[0])
            for prim in prims:
                prim.ClearField("pose")
            cyl, arrow, text = (p.SerializeToString() for p in prims)
            for name in ("timestamp", "cylinders", "arrows", "texts"):
                entity.ClearField(name)
            parts = self._robot[key] = (entity.SerializeToString(), cyl, arrow, text)
        return parts

    def scene_update(self, ns: int, *, static: bool,
                     robots: Sequence[tuple[int, float, float, float, float, bool]],
                     links: Sequence[tuple[float, float, float, float]]) -> bytes:
        """`views.scene_update`, with the walls and sectors of `set_static` when `static`."""
        stamp = _stamp(ns)
        out = [_len_field(2, stamp + e) for e in self._static] if static else []
        for robot, x, y, theta, radius, alive in robots:
            entity, cyl, arrow, text = self._robot_parts(int(robot), bool(alive), float(radius))
            body = (stamp + entity
                    + _len_field(10, _pose_field(1, x, y, theta, 0.1) + cyl)
                    + _len_field(7, _pose_field(1, x, y, theta, 0.21) + arrow)
                    + _len_field(13, _pose_field(1, x, y, 0.0, 0.4) + text))
            out.append(_len_field(2, body))
        body = stamp + self._links
        if links:
            points = b"".join(b"\x2a\x1b" + _vec3(px, py, 0.0) for x0, y0, x1, y1 in links
                              for px, py in ((x0, y0), (x1, y1)))
            body += _len_field(11, self._link_line + points)
        out.append(_len_field(2, body))
        return b"".join(out)

    # -- /robot_k/<layer> ------------------------------------------------------------------
    def grid(self, array: np.ndarray, *, frame_id: str, origin_xy: tuple[float, float],
             ns: int, field_name: str) -> bytes:
        """`views.grid` of a 2-D int8, uint8 or float32 array [iy, ix] at the run's cell size."""
        arr = np.ascontiguousarray(array)
        if arr.ndim != 2 or arr.dtype not in _GRID_TYPES:
            raise ValueError(f"grid needs a 2-D int8, uint8 or float32 array, got "
                             f"{arr.dtype} {arr.shape}")
        key = (frame_id, field_name, arr.dtype)
        const = self._grid.get(key)
        if const is None:
            const = self._grid[key] = Grid(
                frame_id=frame_id, cell_size=Vector2(x=self.cell_size, y=self.cell_size),
                cell_stride=arr.dtype.itemsize,
                fields=[PackedElementField(name=field_name, offset=0,
                                           type=_GRID_TYPES[arr.dtype])]).SerializeToString()
        width = arr.shape[1]
        head = (_stamp(ns) + const + _pose_field(3, origin_xy[0], origin_xy[1], 0.0)
                + _FIXED32.pack(0x25, width) + _FIXED32.pack(0x35, width * arr.dtype.itemsize)
                + b"\x4a" + _varint(arr.nbytes))
        return b"".join((head, arr.data))
