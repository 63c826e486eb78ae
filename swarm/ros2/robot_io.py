"""A ROS 2 robot's topics as the agent's senses, and its commands as `cmd_vel`: pure.

LaserScan -> the agent's laser model (`laser_beams` over `laser_fov`, `laser_range`), by
resampling: each model beam takes the scan's beam nearest to it in angle (a 360° scan wraps
around), so that any beam count, field of view and direction of a scan feeds the same
brain. Per beam, as REP-117 says: +inf is no return (the model's range); NaN, -inf and a
finite value outside [range_min, range_max] are no information. A model beam with no
information (or outside the scan's field of view) takes the range of the nearest model
beam that has some, since the brain maps and steers on every beam; a scan with none at
all is refused. The laser is taken to sit at `base_link`, facing along it.

A whole message that can not be trusted (not CDR, `ranges` not matching its angle span, a
zero or non-finite increment, an odometry jump) raises `MessageError`, which the caller
drops, counts and logs, and the robot stops rather than steers on it.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.geometry import wrap_angle
from swarm.core.messages import Neighbour
from swarm.ros2 import msgs

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOM_JUMP = 1.0  # [m] an odometry sample farther than this from the last one is refused
_PEER = re.compile(r"(\d+)/base_link$")


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def decode(data: bytes, msgtype: str) -> Any:
    """CDR bytes -> a rosbags message; MessageError("cdr") when they are not one."""
    if len(data) < 4 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise MessageError("cdr", f"{msgtype}: no CDR encapsulation header")
    try:
        return msgs.deserialize(data, msgtype)
    except Exception as exc:  # rosbags raises assorted errors on a short or bad body
        raise MessageError("cdr", f"{msgtype}: {type(exc).__name__}: {exc}") from None


@dataclass(frozen=True)
class Scan:
    """A LaserScan on the agent's model: ranges [m] per model beam, with what it held."""

    stamp_ns: int
    ranges: np.ndarray  # float32, one per model beam, finite and in [0, laser_range]
    informed: int  # model beams that had information of their own
    nearest: float  # [m] the nearest valid return of the scan (inf: none)


def scan_beams(msg: Any) -> np.ndarray:
    """The angles [rad] of a LaserScan's beams, after checking that its fields agree."""
    a0, a1, inc = float(msg.angle_min), float(msg.angle_max), float(msg.angle_increment)
    n = len(msg.ranges)
    if not (math.isfinite(a0) and math.isfinite(a1)):
        raise MessageError("scan-angles", "angle_min and angle_max must be finite")
    if not math.isfinite(inc) or inc == 0.0:
        raise MessageError("angle_increment", f"angle_increment {inc} is zero or not finite")
    steps = (a1 - a0) / inc
    if steps < -1e-6:
        raise MessageError("angle_increment", f"angle_increment {inc} points away from "
                           f"angle_max {a1} (angle_min {a0})")
    # n beams span n - 1 increments; a full circle may also be given as n increments
    if n < 2 or not (abs(n - 1 - steps) < 0.5 or abs(n - steps) < 0.5):
        raise MessageError("ranges", f"{n} ranges for an angle span of {steps:.2f} "
                           "increments")
    if not (math.isfinite(msg.range_max) and msg.range_max > 0):
        raise MessageError("range_max", f"range_max {msg.range_max} is not a positive number")
    return a0 + inc * np.arange(n, dtype=np.float64)


@functools.lru_cache(maxsize=16)
def _beam_map(a0: float, inc: float, n: int, angles: tuple[float, ...]
              ) -> tuple[np.ndarray, np.ndarray]:
    """For each model beam, the scan's nearest beam and whether it lies within one
    increment of it (a scan's geometry rarely changes: computed once per geometry)."""
    model = np.asarray(angles)
    beams = a0 + inc * np.arange(n, dtype=np.float64)
    gap = np.abs(np.angle(np.exp(1j * (model[:, None] - beams[None, :]))))
    nearest = np.argmin(gap, axis=1)
    return nearest, gap[np.arange(len(model)), nearest] <= abs(inc) + 1e-9


def scan_to_model(msg: Any, angles: np.ndarray, laser_range: float) -> Scan:
    """A decoded LaserScan resampled onto the model beams `angles` (see the module)."""
    beams = scan_beams(msg)
    r = np.asarray(msg.ranges, dtype=np.float64)
    lo = float(msg.range_min) if math.isfinite(msg.range_min) else 0.0
    hi = float(msg.range_max)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= lo) & (r <= hi)
        no_return = np.isposinf(r)
    nearest, covered = _beam_map(float(msg.angle_min), float(msg.angle_increment),
                                 len(beams), tuple(angles.tolist()))
    pick = r[nearest]
    informed = covered & (valid[nearest] | no_return[nearest])
    if not informed.any():
        raise MessageError("scan-empty", "no beam of the scan holds information")
    out = np.where(no_return[nearest], laser_range, np.minimum(pick, laser_range))
    idx = np.flatnonzero(informed)
    # each uninformed model beam holds the range of the nearest informed one
    pos = np.searchsorted(idx, np.arange(len(angles)))
    left = idx[np.clip(pos - 1, 0, len(idx) - 1)]
    right = idx[np.clip(pos, 0, len(idx) - 1)]
    here = np.arange(len(angles))
    fill = np.where(np.abs(here - left) <= np.abs(right - here), left, right)
    out = np.where(informed, out, out[fill])
    hits = r[valid]
    return Scan(stamp_ns(msg.header), np.clip(out, 0.0, laser_range).astype(np.float32),
                int(informed.sum()), float(hits.min()) if hits.size else math.inf)


def odom_pose(msg: Any) -> tuple[int, tuple[float, float, float]]:
    """(stamp [ns], (x, y, yaw)) of a decoded Odometry: base_link in odom."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    vals = (p.x, p.y, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(v) for v in vals) or q.z * q.z + q.w * q.w < 1e-12:
        raise MessageError("odom-value", "Odometry pose is not finite or its quaternion is "
                           "not a rotation about z")
    return stamp_ns(msg.header), (float(p.x), float(p.y), wrap_angle(msgs.yaw_of(q)))


def check_jump(last: tuple[float, float, float] | None, pose: tuple[float, float, float],
               limit: float = ODOM_JUMP) -> None:
    if last is not None and math.hypot(pose[0] - last[0], pose[1] - last[1]) > limit:
        raise MessageError("odom-jump", f"odometry moved {math.hypot(pose[0] - last[0], pose[1] - last[1]):.2f} m "
                           f"in one message (more than {limit} m)")


def peer_of(frame: str) -> int | None:
    """A peer's robot id from its base frame: `robot_3/base_link` -> 3."""
    m = _PEER.search(frame)
    return int(m.group(1)) if m else None


def neighbours_of(msg: Any, base_frame: str, me: int) -> tuple[int | None, tuple[Neighbour, ...]]:
    """A rendezvous TFMessage -> (its stamp [ns] or None, this robot's neighbours: range and
    bearing in its body frame): every transform from `base_frame` to another robot's base
    frame, the last per peer. The identity `base_frame -> base_frame` stamps a detection
    cycle that saw no peer."""
    found: dict[int, Neighbour] = {}
    stamp = None
    for tf in msg.transforms:
        if tf.header.frame_id.lstrip("/") != base_frame:
            continue
        stamp = max(stamp or 0, stamp_ns(tf.header))
        if tf.child_frame_id.lstrip("/") == base_frame:
            continue
        j = peer_of(tf.child_frame_id)
        x, y = float(tf.transform.translation.x), float(tf.transform.translation.y)
        if j is None or j == me or not (math.isfinite(x) and math.isfinite(y)):
            raise MessageError("rendezvous", f"transform to {tf.child_frame_id!r} names no "
                               "peer robot or is not finite")
        # to the micrometre: the two ends of a rendezvous, which each read their own
        # transform, then agree on the range (and on whether it is within the radius)
        found[j] = Neighbour(j, round(math.hypot(x, y), 6), math.atan2(y, x))
    return stamp, tuple(found[j] for j in sorted(found))


def rendezvous_tf(base_frame: str, peers: list[tuple[str, float, float]], stamp: int) -> bytes:
    """The rendezvous TFMessage a detector publishes: (peer base frame, range, bearing),
    after the identity transform that stamps the cycle."""
    return msgs.tf_message([(base_frame, base_frame, 0.0, 0.0, 0.0)]
                           + [(base_frame, child, d * math.cos(b), d * math.sin(b), 0.0)
                              for child, d, b in peers], stamp)


def twist(v: float, w: float, *, stamped: bool = False, stamp: int = 0,
          frame: str = "") -> tuple[str, bytes]:
    """(type, CDR) of a velocity command: forward v [m/s], yaw rate w [rad/s]."""
    t = msgs.typestore().types
    tw = t[TWIST](linear=t["geometry_msgs/msg/Vector3"](x=float(v), y=0.0, z=0.0),
                  angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(w)))
    if not stamped:
        return TWIST, msgs.serialize(tw, TWIST)
    sec, nsec = divmod(int(stamp), 1_000_000_000)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec,
                                                                              nanosec=nsec),
                                      frame_id=frame)
    return TWIST_STAMPED, msgs.serialize(t[TWIST_STAMPED](header=header, twist=tw),
                                         TWIST_STAMPED)


def read_twist(data: bytes, stamped: bool) -> tuple[int | None, float, float]:
    """(stamp [ns] or None, v, w) of a Twist or TwistStamped."""
    msg = decode(data, TWIST_STAMPED if stamped else TWIST)
    tw = msg.twist if stamped else msg
    v, w = float(tw.linear.x), float(tw.angular.z)
    if not (math.isfinite(v) and math.isfinite(w)):
        raise MessageError("cmd-value", "cmd_vel is not finite")
    return (stamp_ns(msg.header) if stamped else None), v, w


def heading_to_twist(heading: float, theta: float, dt: float, speed: float
                     ) -> tuple[float, float]:
    """The brain's heading (in its map frame) for the next dt -> (v, w): turn by its
    difference to the current heading over dt, driving at `speed`."""
    return speed, wrap_angle(heading - theta) / dt
