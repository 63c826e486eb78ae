"""A run's data as ROS 2 messages in CDR, built with `rosbags`' types and serialiser.

Pure builders: each returns the message's CDR bytes (the 4-byte encapsulation header
`00 01 00 00`, little endian, then the body), which is what rmw_zenoh puts on the wire and
what rosbag2 stores. Frames follow REP-105 per robot k: `robot_k/map` (its map frame M_k),
`robot_k/odom` (the same place: the robot's pose estimate is its odometry, with no
correction), `robot_k/base_link`; the world's frame is `world`. Stamps are simulated time.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

WORLD_FRAME = "world"

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CLOCK = "rosgraph_msgs/msg/Clock"
MESSAGE_TYPES = (LASER_SCAN, ODOMETRY, OCCUPANCY_GRID, TF_MESSAGE, CLOCK)

Transform2D = tuple[str, str, float, float, float]  # parent, child, x, y, theta


def frames(k: int) -> tuple[str, str, str]:
    """(map, odom, base_link) frame ids of robot k."""
    return f"robot_{k}/map", f"robot_{k}/odom", f"robot_{k}/base_link"


@functools.cache
def typestore():
    """rosbags' Jazzy store: the five types here have the same definition (and hash) in
    its Humble, Jazzy and Kilted stores."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _t(name: str) -> Any:
    return typestore().types[name]


def serialize(msg: object, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype, little_endian=True))


def deserialize(data: bytes, msgtype: str) -> Any:
    return typestore().deserialize_cdr(data, msgtype)


def _time(stamp_ns: int) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return _t("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def _header(frame: str, stamp_ns: int) -> Any:
    return _t("std_msgs/msg/Header")(stamp=_time(stamp_ns), frame_id=frame)


def _yaw(theta: float) -> Any:
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(theta / 2.0),
                                              w=math.cos(theta / 2.0))


def _vec(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _pose(x: float, y: float, theta: float) -> Any:
    point = _t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    return _t("geometry_msgs/msg/Pose")(position=point, orientation=_yaw(theta))


def yaw_of(q: Any) -> float:
    """The rotation about +z of a (planar) quaternion message."""
    return 2.0 * math.atan2(q.z, q.w)


def laser_scan(k: int, ranges: np.ndarray, *, angle_min: float, angle_max: float,
               range_max: float, stamp_ns: int, scan_time: float) -> bytes:
    """Robot k's laser in `robot_k/base_link`. A beam without a return reads the laser's
    range on our wire; here it is +inf, as REP-117 asks."""
    r = np.asarray(ranges, dtype=np.float32)
    r = np.where(r >= np.float32(range_max), np.float32(np.inf), r).astype(np.float32)
    n = len(r)
    msg = _t(LASER_SCAN)(
        header=_header(frames(k)[2], stamp_ns), angle_min=float(angle_min),
        angle_max=float(angle_max),
        angle_increment=float((angle_max - angle_min) / (n - 1)) if n > 1 else 0.0,
        time_increment=0.0, scan_time=float(scan_time), range_min=0.0,
        range_max=float(range_max), ranges=r, intensities=np.zeros(0, dtype=np.float32))
    return serialize(msg, LASER_SCAN)


def odometry(k: int, pose: tuple[float, float, float], twist: tuple[float, float],
             stamp_ns: int) -> bytes:
    """Robot k's own pose estimate: `robot_k/base_link` in `robot_k/odom`, with its body
    frame's forward speed [m/s] and yaw rate [rad/s]; the covariances are left zero (the
    run knows none)."""
    odom, base = frames(k)[1:]
    cov = np.zeros(36, dtype=np.float64)
    pwc = _t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(*pose), covariance=cov)
    tw = _t("geometry_msgs/msg/Twist")(linear=_vec(twist[0]), angular=_vec(z=twist[1]))
    twc = _t("geometry_msgs/msg/TwistWithCovariance")(twist=tw, covariance=cov.copy())
    msg = _t(ODOMETRY)(header=_header(odom, stamp_ns), child_frame_id=base, pose=pwc, twist=twc)
    return serialize(msg, ODOMETRY)


def occupancy_grid(frame: str, cells: np.ndarray, origin_xy: tuple[float, float],
                   resolution: float, stamp_ns: int) -> bytes:
    """An OccupancyGrid of int8 cells `[iy, ix]` (row 0 at the lowest y, as ROS stores
    them), -1 unknown, 0..100 otherwise; `origin_xy` [m] is cell (0, 0)'s outer corner."""
    arr = np.ascontiguousarray(cells, dtype=np.int8)
    if arr.ndim != 2:
        raise ValueError(f"occupancy grid needs a 2-D array, got shape {arr.shape}")
    height, width = arr.shape
    info = _t("nav_msgs/msg/MapMetaData")(
        map_load_time=_time(stamp_ns), resolution=float(resolution), width=width,
        height=height, origin=_pose(origin_xy[0], origin_xy[1], 0.0))
    msg = _t(OCCUPANCY_GRID)(header=_header(frame, stamp_ns), info=info, data=arr.ravel())
    return serialize(msg, OCCUPANCY_GRID)


def tau_percent(tau: np.ndarray) -> np.ndarray:
    """Pheromone τ in [0, 1] -> int8 0..100, -1 where unknown (NaN)."""
    t = np.asarray(tau, dtype=np.float32)
    out = np.rint(np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0) * 100.0).astype(np.int8)
    out[np.isnan(t)] = -1
    return out


def tf_message(transforms: Iterable[Transform2D], stamp_ns: int) -> bytes:
    """A TFMessage of planar transforms: child's pose in parent (x, y [m], theta [rad])."""
    stamped = _t("geometry_msgs/msg/TransformStamped")
    tf = _t("geometry_msgs/msg/Transform")
    msg = _t(TF_MESSAGE)(transforms=[
        stamped(header=_header(parent, stamp_ns), child_frame_id=child,
                transform=tf(translation=_vec(x, y), rotation=_yaw(th)))
        for parent, child, x, y, th in transforms])
    return serialize(msg, TF_MESSAGE)


def clock(stamp_ns: int) -> bytes:
    return serialize(_t(CLOCK)(clock=_time(stamp_ns)), CLOCK)
