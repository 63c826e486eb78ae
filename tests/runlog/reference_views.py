"""The reference of the views' encoder (swarm/runlog/view_bytes.py): each view message
built as `foxglove_schemas_protobuf` objects from the same values, field by field, by
Google's protobuf. Times are nanoseconds; lengths in metres, angles in radians (CCW)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from swarm.runlog.view_bytes import DEAD, LINK, SECTOR_EDGE, WALL, robot_color

__all__ = [
    "WORLD_FRAME",
    "frame_transforms",
    "grid",
    "laser_scan",
    "log",
    "scene_update",
]

WORLD_FRAME = "world"

RGBA = tuple[float, float, float, float]

# numpy dtype <-> PackedElementField.NumericType, for the grid layers we log.
_NUMERIC_TYPE: dict[np.dtype, PackedElementField.NumericType.ValueType] = {
    np.dtype(np.uint8): PackedElementField.UINT8,
    np.dtype(np.int8): PackedElementField.INT8,
    np.dtype("<f4"): PackedElementField.FLOAT32,
}

_DEAD, _WALL, _SECTOR_EDGE, _LINK = DEAD, WALL, SECTOR_EDGE, LINK


def _stamp(stamp_ns: int) -> Timestamp:
    seconds, nanos = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(seconds=seconds, nanos=nanos)


def _color(rgba: Sequence[float]) -> Color:
    r, g, b, a = (float(c) for c in rgba)
    return Color(r=r, g=g, b=b, a=a)


def _yaw(theta: float) -> Quaternion:
    """Rotation by theta [rad] about +z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float = 0.0, y: float = 0.0, theta: float = 0.0, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=_yaw(theta))


# --- grids -----------------------------------------------------------------------------


def grid(
    array: np.ndarray,
    *,
    frame_id: str,
    origin_xy: tuple[float, float],
    cell_size: float,
    stamp_ns: int,
    field_name: str,
) -> Grid:
    """A `foxglove.Grid` of one layer; `array[iy, ix]` with row 0 at the lowest y.

    `origin_xy` [m] is the grid's lower-left corner in `frame_id`; dtype int8 (occupancy
    percent, -1 unknown), uint8 (trace) or float32 (pheromone tau).
    """
    arr = np.asarray(array)
    if arr.ndim != 2:
        raise ValueError(f"grid needs a 2-D array [iy, ix], got shape {arr.shape}")
    dtype = arr.dtype.newbyteorder("<") if arr.dtype.kind == "f" else arr.dtype
    if dtype not in _NUMERIC_TYPE:
        raise ValueError(f"grid dtype must be int8, uint8 or float32, got {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=dtype)
    height, width = arr.shape
    cell = float(cell_size)
    return Grid(
        timestamp=_stamp(stamp_ns),
        frame_id=frame_id,
        pose=_pose(origin_xy[0], origin_xy[1]),
        column_count=width,
        cell_size=Vector2(x=cell, y=cell),
        row_stride=width * dtype.itemsize,
        cell_stride=dtype.itemsize,
        fields=[PackedElementField(name=field_name, offset=0, type=_NUMERIC_TYPE[dtype])],
        data=arr.tobytes(),
    )


# --- sensing and frames ----------------------------------------------------------------


def laser_scan(
    ranges: np.ndarray,
    *,
    frame_id: str,
    stamp_ns: int,
    start_angle: float,
    end_angle: float,
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> LaserScan:
    """A `foxglove.LaserScan`: ranges [m] at equal angles from start_angle to end_angle [rad]."""
    return LaserScan(
        timestamp=_stamp(stamp_ns),
        frame_id=frame_id,
        pose=_pose(*pose),
        start_angle=float(start_angle),
        end_angle=float(end_angle),
        ranges=np.asarray(ranges, dtype=np.float64).ravel().tolist(),
    )


def frame_transforms(
    transforms: Iterable[tuple[str, str, float, float, float]], stamp_ns: int
) -> FrameTransforms:
    """A `foxglove.FrameTransforms` from (parent, child, x, y, theta): child's pose in parent."""
    ts = _stamp(stamp_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=parent,
                child_frame_id=child,
                translation=Vector3(x=float(x), y=float(y), z=0.0),
                rotation=_yaw(float(theta)),
            )
            for parent, child, x, y, theta in transforms
        ]
    )


# --- the 3D scene ----------------------------------------------------------------------


def _line_list(segments: Iterable[Sequence[float]], rgba: RGBA, thickness: float) -> LinePrimitive:
    points: list[Point3] = []
    for x0, y0, x1, y1 in segments:
        points.append(Point3(x=float(x0), y=float(y0), z=0.0))
        points.append(Point3(x=float(x1), y=float(y1), z=0.0))
    return LinePrimitive(
        type=LinePrimitive.LINE_LIST,
        pose=_pose(),
        thickness=thickness,
        scale_invariant=False,
        points=points,
        color=_color(rgba),
    )


def _entity(entity_id: str, ts: Timestamp) -> SceneEntity:
    return SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=entity_id, frame_locked=False)


def scene_update(
    *,
    stamp_ns: int,
    walls: np.ndarray | None = None,
    sectors: Sequence[tuple] = (),
    robots: Sequence[tuple[int, float, float, float, float, bool]] = (),
    links: Sequence[tuple[float, float, float, float]] = (),
) -> SceneUpdate:
    """A `foxglove.SceneUpdate` in frame "world" with stable entity ids.

    `walls` (n, 4) segments -> entity `walls` (omitted if None); `sectors` (x0, y0, x1, y1)
    or (x0, y0, x1, y1, rgba) -> entity `sectors` (outlines, plus a translucent tile where
    a colour is given); `robots` (id, x, y, theta, radius, alive) -> entity `robot_<id>`
    (cylinder, heading arrow, label); `links` segments -> entity `links` (always sent, so
    an empty list clears the old links).
    """
    ts = _stamp(stamp_ns)
    entities: list[SceneEntity] = []

    if walls is not None:
        wall_arr = np.asarray(walls, dtype=np.float64).reshape(-1, 4)
        e = _entity("walls", ts)
        e.lines.append(_line_list(wall_arr.tolist(), _WALL, thickness=0.05))
        entities.append(e)

    if sectors:
        e = _entity("sectors", ts)
        edges: list[tuple[float, float, float, float]] = []
        for sector in sectors:
            x0, y0, x1, y1 = (float(v) for v in sector[:4])
            edges += [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]
            if len(sector) > 4 and sector[4] is not None:
                e.cubes.append(
                    CubePrimitive(
                        pose=_pose((x0 + x1) / 2.0, (y0 + y1) / 2.0, z=-0.01),
                        size=Vector3(x=abs(x1 - x0), y=abs(y1 - y0), z=0.005),
                        color=_color(sector[4]),
                    )
                )
        e.lines.append(_line_list(edges, _SECTOR_EDGE, thickness=0.02))
        entities.append(e)

    for robot_id, x, y, theta, radius, alive in robots:
        rgba = robot_color(int(robot_id)) if alive else _DEAD
        e = _entity(f"robot_{int(robot_id)}", ts)
        d = 2.0 * float(radius)
        e.cylinders.append(
            CylinderPrimitive(
                pose=_pose(x, y, theta, z=0.1),
                size=Vector3(x=d, y=d, z=0.2),
                bottom_scale=1.0,
                top_scale=1.0,
                color=_color(rgba),
            )
        )
        e.arrows.append(
            ArrowPrimitive(
                pose=_pose(x, y, theta, z=0.21),
                shaft_length=float(radius),
                shaft_diameter=0.2 * float(radius),
                head_length=0.6 * float(radius),
                head_diameter=0.5 * float(radius),
                color=_color((1.0, 1.0, 1.0, 1.0)),
            )
        )
        e.texts.append(
            TextPrimitive(
                pose=_pose(x, y, z=0.4),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_color(rgba),
                text=str(int(robot_id)),
            )
        )
        entities.append(e)

    e = _entity("links", ts)
    if links:
        e.lines.append(_line_list(links, _LINK, thickness=0.04))
    entities.append(e)

    return SceneUpdate(entities=entities)


def log(text: str, *, stamp_ns: int, level: str = "INFO", name: str = "swarm") -> Log:
    """A `foxglove.Log` line; level is DEBUG, INFO, WARNING, ERROR or FATAL."""
    try:
        lvl = Log.Level.Value(level.upper())
    except ValueError:
        raise ValueError(
            f"unknown log level {level!r}; use DEBUG, INFO, WARNING, ERROR, FATAL"
        ) from None
    return Log(timestamp=_stamp(stamp_ns), level=lvl, message=text, name=name)
