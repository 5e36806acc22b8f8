"""nav_msgs/Odometry (one tracked object) <-> ObjectState."""
from __future__ import annotations

from dataclasses import dataclass
import math
import struct

from nav_msgs.msg import Odometry
from recog_ros.common.errors import RecogError
from recog_ros.common.frames import MAP_FRAME, world_to_body, yaw_to_quaternion

from .time import ns_to_stamp, stamp_to_ns


class AdapterError(RecogError):
    """A message that cannot become a core state; the text names the object and field."""

    label = "?"  # the object's label where the message had one

    @classmethod
    def of(cls, label: str, text: str) -> "AdapterError":
        """Make an error about the object ``label`` (``object 'label': text``), label kept."""
        error = cls(f"object {label!r}: {text}")
        error.label = label
        return error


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
        raise AdapterError(f"{field} {label[:80]!r} is not '<agent_type>/<track_id>' "
                           "(e.g. 'car/17')")
    if any(ord(c) < 32 or ord(c) == 127 for c in label):
        # a NUL would cut the id short in C readers of the output: two objects could merge
        raise AdapterError(f"{field} {label[:80]!r} holds a control character")
    return agent


def check_finite(label: str, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise AdapterError.of(label, f"{name} is {value} (not finite)")


#: a quaternion whose squared length is this close to 1 is taken as unit length as it is
UNIT_TOLERANCE = 1e-9


def orientation_yaw(label: str, qx: float, qy: float, qz: float, qw: float,
                    field: str = "pose.orientation") -> float:
    """
    Yaw of a finite orientation quaternion of any non-zero length, or AdapterError.

    A tracker may send a quaternion that is not unit length (scaled, or drifted); the yaw
    formula assumes a unit one, so any other is normalised first: scaled by its largest
    component (no overflow or underflow for huge or subnormal values), then divided by its
    length. The zero quaternion is no rotation at all and is refused.
    """
    norm2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not abs(norm2 - 1.0) <= UNIT_TOLERANCE:
        scale = max(abs(qx), abs(qy), abs(qz), abs(qw))
        if scale == 0.0:
            raise AdapterError.of(label, f"{field} is the zero quaternion")
        qx, qy, qz, qw = qx / scale, qy / scale, qz / scale, qw / scale
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def odometry_to_state(msg: Odometry, expected_frame: str = MAP_FRAME) -> ObjectState:
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin = msg.twist.twist.linear
    return _state(msg.child_frame_id, msg.header.frame_id, stamp_to_ns(msg.header.stamp),
                  (p.x, p.y, o.x, o.y, o.z, o.w, lin.x, lin.y), expected_frame)


_STAMP = struct.Struct("<iI")
_LENGTH = struct.Struct("<I")
_POSE = struct.Struct("<7d")
_LINEAR = struct.Struct("<2d")
_POSE_TO_TWIST = (7 + 36) * 8  # position, orientation, then the 6 x 6 covariance


def odometry_cdr_to_state(raw: bytes, expected_frame: str = MAP_FRAME) -> ObjectState:
    """
    Read the fields the node uses straight from an Odometry's CDR bytes (a raw subscription).

    The same validation and result as :func:`odometry_to_state`, without building the message
    object and its two 36-element covariance arrays (most of the cost at a thousand objects per
    update). Raises AdapterError for bytes that are not a little-endian Odometry.
    """
    try:
        if raw[1] != 1:
            raise AdapterError("Odometry: not little-endian CDR")
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        offset = 12
        (n,) = _LENGTH.unpack_from(raw, offset)
        frame = raw[offset + 4:offset + 3 + n].decode()
        offset += 4 + n
        offset += -(offset - 4) % 4
        (n,) = _LENGTH.unpack_from(raw, offset)
        label = raw[offset + 4:offset + 3 + n].decode()
        offset += 4 + n
        offset += -(offset - 4) % 8
        x, y, _, qx, qy, qz, qw = _POSE.unpack_from(raw, offset)
        forward, left = _LINEAR.unpack_from(raw, offset + _POSE_TO_TWIST)
    except (struct.error, UnicodeDecodeError, IndexError) as error:
        raise AdapterError(f"Odometry: unreadable CDR ({error})") from None
    return _state(label, frame, sec * 1_000_000_000 + nanosec,
                  (x, y, qx, qy, qz, qw, forward, left), expected_frame)


def _state(label: str, frame: str, stamp_ns: int, values: tuple,
           expected_frame: str) -> ObjectState:
    try:
        agent = split_label(label)
    except AdapterError as error:
        error.label = label or "?"
        raise
    if frame != expected_frame:
        raise AdapterError.of(label, f"header.frame_id is {frame!r}, expected "
                                     f"{expected_frame!r} (no tf lookup is done)")
    x, y, qx, qy, qz, qw, forward, left = values
    check_finite(label, **{"pose.position.x": x, "pose.position.y": y,
                           "pose.orientation.x": qx, "pose.orientation.y": qy,
                           "pose.orientation.z": qz, "pose.orientation.w": qw,
                           "twist.linear.x": forward, "twist.linear.y": left})
    yaw = orientation_yaw(label, qx, qy, qz, qw)
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = c * forward - s * left, s * forward + c * left
    # two finite components near the largest float can sum past it in the rotation
    check_finite(label, **{"twist.linear rotated into map (x)": vx,
                           "twist.linear rotated into map (y)": vy})
    return ObjectState(label, agent, stamp_ns, float(x), float(y), vx, vy, yaw)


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
