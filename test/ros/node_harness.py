"""Helpers of the node tests: a tracker's messages through the node's own callbacks."""
from __future__ import annotations

import math
import struct

from msg_adapters import ObjectState, state_to_odometry
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rclpy.time import Time

S, STEP = 1_000_000_000, 100_000_000
BASE = 100 * S  # the sim clock of these tests starts at 100 s


def set_clock(node, ns: int) -> None:
    node.get_clock().set_ros_time_override(Time(nanoseconds=ns))


def odometry(label, stamp_ns, x, y=0.0, speed=10.0) -> Odometry:
    agent = label.rpartition("/")[0]
    return state_to_odometry(ObjectState(label, agent, stamp_ns, x, y, speed, 0.0, 0.0))


def frame(node, k, labels, offsets_ns=None, lane_m=4.0):
    """One tracker cycle at BASE + k steps: every object in its lane, 10 m/s along x."""
    stamp = BASE + k * STEP
    set_clock(node, stamp + (max(offsets_ns) if offsets_ns else 0))
    for i, label in enumerate(labels):
        offset = offsets_ns[i] if offsets_ns else 0
        send(node, odometry(label, stamp + offset, 10.0 * (stamp + offset - BASE) / S, lane_m * i))


def send(node, msg: Odometry) -> None:
    """Hand the node CDR bytes, as its raw /tracking/objects subscription does."""
    node._on_odometry(serialize_message(msg))


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * S + msg.header.stamp.nanosec


def header_of_cdr(raw: bytes) -> tuple[int, int]:
    """Stamp (ns) and joint-name count of a MultiDOFJointTrajectory's CDR bytes, unparsed."""
    sec, nanosec, length = struct.unpack_from("<iII", raw, 4)
    at = 12 + length  # past frame_id, from the end of the encapsulation header
    at += -at % 4
    return sec * S + nanosec, struct.unpack_from("<I", raw, 4 + at)[0]


def finite(msg) -> bool:
    values = [v for p in msg.points for t in p.transforms
              for v in (t.translation.x, t.translation.y, t.rotation.z, t.rotation.w)]
    values += [v for p in msg.points for t in p.velocities for v in (t.linear.x, t.linear.y)]
    return all(math.isfinite(v) for v in values)


def status(node):
    level, message, values = node.status()
    return level, message, values


def unpredicted(tracks, predicted: dict[int, list[str]]) -> tuple[set, set]:
    """
    (frame ms, label) of the bag's objects missing from their frame's prediction, and joiners.

    ``predicted`` maps a frame's stamp (ms) to the labels predicted in it. An object's first
    frame may go unpredicted by the update rule (docs/interface.md): a synchronous tracker's
    cycle is complete once every object of the previous one reported, so an object joining
    after them is a late member of it, counted in ``late_observations``; the second set holds
    every object's first frame.
    """
    labels = [f"car/{t}" for t in tracks.track_id]
    missing = {(int(ms), label) for ms, label in zip(tracks.timestamp_ms, labels)
               if int(ms) in predicted and label not in predicted[int(ms)]}
    first = {}
    for ms, label in zip(tracks.timestamp_ms, labels):
        first[label] = min(first.get(label, int(ms)), int(ms))
    return missing, {(ms, label) for label, ms in first.items()}
