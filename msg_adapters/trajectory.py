"""
Predictions -> trajectory_msgs/MultiDOFJointTrajectory, as a message or as ready CDR bytes.

Building thousands of Python message objects per tick (targets x points x fields) would cost
more than the rest of the tick. :func:`encode_predictions_cdr` writes the same message's CDR
serialization straight from the numpy arrays into one buffer: every point after the first starts
at the same offset modulo 8, so they share one layout, and each field of theirs is one strided
write over all points; the labels' CDR strings are cached, since the same objects come back tick
after tick. The node publishes those bytes; the tests check that rclpy deserializes them to the
message :func:`predictions_to_trajectory` builds (rclpy's own serializer leaves its padding bytes
unset, so its bytes are not compared).
"""
from __future__ import annotations

import struct

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Transform, Twist
import numpy as np
from numpy.lib.stride_tricks import as_strided
from recog_ros.common.frames import STEP_NS
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from .cdr import CDR_LE, string_block, Writer
from .time import ns_to_stamp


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


# one trajectory point's fields: (alignment, size in bytes per object, fixed size)
_POINT_FIELDS = ((4, 0, 4),    # transforms count
                 (8, 56, 0),   # transforms: 7 float64 each
                 (4, 0, 4),    # velocities count
                 (8, 48, 0),   # velocities: 6 float64 each
                 (4, 0, 4),    # accelerations count (0)
                 (4, 0, 8))    # time_from_start: int32 sec, uint32 nanosec


def _point_layout(start: int, count: int) -> tuple[list[int], int]:
    """Offsets (from ``start``) of a point's fields and its size, for a point at ``start``."""
    pos, offsets = start, []
    for alignment, per_object, fixed in _POINT_FIELDS:
        pos += (-pos) % alignment
        offsets.append(pos - start)
        pos += per_object * count + fixed
    return offsets, pos - start


def encode_predictions_cdr(stamp_ns: int, frame_id: str, labels, paths, yaws, velocities) -> bytes:
    """CDR bytes of the MultiDOFJointTrajectory that :func:`predictions_to_trajectory` builds."""
    w = Writer()
    w.raw(struct.pack("<iI", stamp_ns // 10**9, stamp_ns % 10**9), 4)
    w.raw(string_block(frame_id), 4)  # a 4-aligned count follows: its padding is the block's
    w.u32(len(labels))
    w.raw(b"".join(map(string_block, labels)), 4)
    if not len(labels) or paths is None or np.shape(paths)[1] == 0:
        w.u32(0)
        return w.getvalue()
    paths, yaws, velocities = np.asarray(paths), np.asarray(yaws), np.asarray(velocities)
    count, points = paths.shape[:2]
    w.u32(points)
    # offsets from here on count from the end of the encapsulation header, as CDR aligns them
    start = w.size
    first, first_size = _point_layout(start, count)
    # a point that starts 4 mod 8 is 0 mod 8 long, so every point after the first shares one
    # layout: point k > 0 starts at start + first_size + (k - 1) * size
    rest, size = _point_layout(start + first_size, count)
    end = start + first_size + size * (points - 1)
    out = np.zeros(len(CDR_LE) + end + 8, np.uint8)  # the spare bytes allow whole-word views
    head = w.getvalue()
    out[:len(head)] = np.frombuffer(head, np.uint8)
    body = out[len(CDR_LE):]
    words = body[:end // 4 * 4 + 4].view(np.uint32)
    doubles = body[:end // 8 * 8 + 8].view(np.float64)
    transforms, twists = point_arrays(paths.transpose(1, 0, 2), yaws.T,
                                      velocities.transpose(1, 0, 2))  # (points, count, 7 / 6)
    ns = np.arange(points, dtype=np.int64) * STEP_NS
    fields = (("count", count), ("transforms", transforms), ("count", count),
              ("twists", twists), ("count", 0), ("time", ns))
    # (first point, how many, stride, layout, where the first of them starts)
    for k, n, step, layout, base in ((0, 1, 0, first, start),
                                     (1, points - 1, size, rest, start + first_size)):
        if n == 0:
            continue
        for (kind, value), offset in zip(fields, layout):
            at = base + offset
            if kind == "count":
                as_strided(words[at // 4:], (n,), (step,))[:] = value
            elif kind == "time":
                view = as_strided(words[at // 4:], (n, 2), (step, 4))
                view[:, 0], view[:, 1] = value[k:k + n] // 10**9, value[k:k + n] % 10**9
            else:  # float64 arrays, one row of all objects per point
                as_strided(doubles[at // 8:], (n, value[0].size), (step, 8))[:] = (
                    value[k:k + n].reshape(n, -1))
    return out[:len(CDR_LE) + end].tobytes()
