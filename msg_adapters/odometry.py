"""nav_msgs/Odometry (one tracked object) <-> ObjectState."""
from __future__ import annotations

from dataclasses import dataclass
import math

from nav_msgs.msg import Odometry
from recog_ros.common.errors import RecogError
from recog_ros.common.frames import (body_to_world, MAP_FRAME, quaternion_to_yaw, world_to_body,
                                     yaw_to_quaternion)

from .time import ns_to_stamp, stamp_to_ns


class AdapterError(RecogError):
    """A message that cannot become a core state; the text names the object and field."""


@dataclass(frozen=True)
class ObjectState:
    """One observation of one object in the map frame."""

    label: str        # child_frame_id, e.g. "car/17"
    agent_type: str   # the part before the first "/"
    stamp_ns: int
    x: float
    y: float
    vx: float         # map frame
    vy: float
    yaw: float
    length: float = math.nan
    width: float = math.nan


def split_label(label: str, field: str = "child_frame_id") -> str:
    """Agent type of ``<agent_type>/<track_id>``; raises AdapterError for an unusable id."""
    agent, sep, track = label.rpartition("/")  # agent types may hold "/"
    if not label or not sep or not agent or not track:
        raise AdapterError(f"{field} {label!r} is not '<agent_type>/<track_id>' (e.g. 'car/17')")
    return agent


def check_finite(label: str, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise AdapterError(f"object {label!r}: {name} is {value} (not finite)")


def odometry_to_state(msg: Odometry, expected_frame: str = MAP_FRAME) -> ObjectState:
    label = msg.child_frame_id
    agent = split_label(label)
    if msg.header.frame_id != expected_frame:
        raise AdapterError(f"object {label!r}: header.frame_id is {msg.header.frame_id!r}, "
                           f"expected {expected_frame!r} (no tf lookup is done)")
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin = msg.twist.twist.linear
    check_finite(label, **{"pose.position.x": p.x, "pose.position.y": p.y,
                           "pose.orientation.x": o.x, "pose.orientation.y": o.y,
                           "pose.orientation.z": o.z, "pose.orientation.w": o.w,
                           "twist.linear.x": lin.x, "twist.linear.y": lin.y})
    if o.x == o.y == o.z == o.w == 0.0:
        raise AdapterError(f"object {label!r}: pose.orientation is the zero quaternion")
    yaw = float(quaternion_to_yaw(o.x, o.y, o.z, o.w))
    vx, vy = body_to_world(lin.x, lin.y, yaw)
    return ObjectState(label, agent, stamp_to_ns(msg.header.stamp), float(p.x), float(p.y),
                       float(vx), float(vy), yaw)


def state_to_odometry(state: ObjectState, frame_id: str = MAP_FRAME) -> Odometry:
    msg = Odometry()
    msg.header.stamp = ns_to_stamp(state.stamp_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = state.label
    msg.pose.pose.position.x = float(state.x)
    msg.pose.pose.position.y = float(state.y)
    qx, qy, qz, qw = (float(v) for v in yaw_to_quaternion(state.yaw))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    forward, left = world_to_body(state.vx, state.vy, state.yaw)
    msg.twist.twist.linear.x = float(forward)
    msg.twist.twist.linear.y = float(left)
    return msg
