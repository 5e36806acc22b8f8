"""
Predictions -> trajectory_msgs/MultiDOFJointTrajectory, as a message or as ready CDR bytes.

Building thousands of Python message objects per tick (targets x points x fields) would cost
more than the rest of the tick. :func:`encode_predictions_cdr` writes the same message's CDR
serialization straight from the numpy arrays (one ``tobytes`` per point); the node publishes
those bytes, and the tests check them byte for byte against rclpy's own serializer.
"""
from __future__ import annotations

import struct

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Transform, Twist
import numpy as np
from recog_ros.common.frames import STEP_NS
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from .time import ns_to_stamp

_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian


def point_arrays(paths: np.ndarray, yaws: np.ndarray, velocities: np.ndarray):
    """(K, P, 7) transforms (x, y, z, qx, qy, qz, qw) and (K, P, 6) twists of the predictions."""
    k, p = paths.shape[:2]
    transforms = np.zeros((k, p, 7), np.float64)
    transforms[..., 0:2] = paths
    transforms[..., 5] = np.sin(yaws / 2.0)
    transforms[..., 6] = np.cos(yaws / 2.0)
    twists = np.zeros((k, p, 6), np.float64)
    twists[..., 0:2] = velocities
    return transforms, twists


def predictions_to_trajectory(stamp_ns: int, frame_id: str, labels, paths, yaws, velocities
                              ) -> MultiDOFJointTrajectory:
    """Build the message object (for tests and tools; the node publishes the CDR bytes)."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(labels)
    transforms, twists = point_arrays(np.asarray(paths), np.asarray(yaws), np.asarray(velocities))
    points = []
    for k in range(transforms.shape[1] if len(labels) else 0):
        point = MultiDOFJointTrajectoryPoint()
        tr = []
        for row in transforms[:, k].tolist():
            t = Transform()
            t.translation.x, t.translation.y, t.translation.z = row[0], row[1], row[2]
            t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = row[3], row[4], row[5], row[6]
            tr.append(t)
        tw = []
        for row in twists[:, k].tolist():
            v = Twist()
            v.linear.x, v.linear.y, v.linear.z = row[0], row[1], row[2]
            v.angular.x, v.angular.y, v.angular.z = row[3], row[4], row[5]
            tw.append(v)
        point.transforms, point.velocities = tr, tw
        point.time_from_start = Duration(sec=(k * STEP_NS) // 10**9, nanosec=(k * STEP_NS) % 10**9)
        points.append(point)
    msg.points = points
    return msg


class _Writer:
    """Little-endian CDR with alignment relative to the end of the encapsulation header."""

    def __init__(self):
        self.parts = [_CDR_LE]
        self.size = 0

    def align(self, n: int) -> None:
        pad = (-self.size) % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.size += pad

    def raw(self, data: bytes, alignment: int) -> None:
        self.align(alignment)
        self.parts.append(data)
        self.size += len(data)

    def u32(self, value: int) -> None:
        self.raw(struct.pack("<I", value), 4)

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self.raw(data, 1)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def encode_predictions_cdr(stamp_ns: int, frame_id: str, labels, paths, yaws, velocities) -> bytes:
    """CDR bytes of the MultiDOFJointTrajectory that :func:`predictions_to_trajectory` builds."""
    w = _Writer()
    w.raw(struct.pack("<iI", stamp_ns // 10**9, stamp_ns % 10**9), 4)
    w.string(frame_id)
    w.u32(len(labels))
    for label in labels:
        w.string(label)
    if not len(labels) or paths is None:
        w.u32(0)
        return w.getvalue()
    transforms, twists = point_arrays(np.asarray(paths), np.asarray(yaws), np.asarray(velocities))
    count = transforms.shape[0]
    w.u32(transforms.shape[1])
    for k in range(transforms.shape[1]):
        w.u32(count)
        w.raw(np.ascontiguousarray(transforms[:, k]).tobytes(), 8)
        w.u32(count)
        w.raw(np.ascontiguousarray(twists[:, k]).tobytes(), 8)
        w.u32(0)  # accelerations
        ns = k * STEP_NS
        w.raw(struct.pack("<iI", ns // 10**9, ns % 10**9), 4)
    return w.getvalue()
