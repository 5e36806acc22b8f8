"""
Every object's predicted modes -> one sensor_msgs/PointCloud2 per update (``~/predictions/modes``).

One point per object, mode and path point, so a client with nothing but common_interfaces reads
them (``sensor_msgs_py.point_cloud2.read_points``, or the fields below by offset), RViz draws
them as a point cloud and Foxglove colours them by ``probability``. The layout is
``docs/interface.md``'s:

- ``x``, ``y``, ``z`` (FLOAT32, metres in ``frame_id``; z = 0): the mode's point;
- ``probability`` (FLOAT32): the mode's probability, as the model's calibrated scores give it;
  an object's modes sum to 1 unless :func:`bound_modes` left some out;
- ``object`` (UINT32): the object's index in the ``~/predictions`` message of the same stamp
  (its ``joint_names``);
- ``mode`` (UINT32): 0 is the most likely, then in falling probability;
- ``step`` (UINT32): the point's index k in the path, at k x 0.1 s; 0 is the current position.

Points are ordered by object, then mode, then step; ``height`` 1, ``width`` the point count.
:func:`bound_modes` keeps a message planner-sized (the node's ``modes_max``,
``modes_probability_floor`` and ``modes_point_stride``): the modes left out are the least
likely, the probabilities are not renormalised (a planner sees how much was left out, and a
calibrated probability stays calibrated), and ``step`` keeps each point's time.
The node publishes :func:`encode_modes_cdr`'s bytes (the points are one numpy buffer; rclpy's
own serializer would take longer than the tick), which rclpy reads as :func:`modes_to_cloud`'s
message.
"""
from __future__ import annotations

import struct

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from .cdr import string_block, Writer
from .time import ns_to_stamp

POINT = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("probability", "<f4"),
                  ("object", "<u4"), ("mode", "<u4"), ("step", "<u4")])
_DATATYPES = {"<f4": PointField.FLOAT32, "<u4": PointField.UINT32}
FIELDS = [PointField(name=name, offset=POINT.fields[name][1],
                     datatype=_DATATYPES[POINT.fields[name][0].str], count=1)
          for name in POINT.names]


def bound_modes(modes: np.ndarray, probabilities: np.ndarray, counts: np.ndarray,
                max_modes: int, floor: float, stride: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Keep at most ``max_modes`` modes per object, none under ``floor``, every ``stride``-th point.

    ``modes`` (N, K, P, 2) most likely first, ``probabilities`` (N, K), ``counts`` (N,).
    Returns (modes, probabilities, counts, steps): the most likely mode of an object is always
    kept; ``steps`` are the kept points' indices in the path, 0 and the last always among them.
    """
    p = modes.shape[2]
    kept_k = max(1, min(int(max_modes), modes.shape[1]))
    steps = np.unique(np.r_[np.arange(0, p, max(1, int(stride))), p - 1]) if p else \
        np.zeros(0, np.int64)
    return (modes[:, :kept_k][:, :, steps], probabilities[:, :kept_k],
            kept_counts(probabilities, counts, max_modes, floor), steps)


def kept_counts(probabilities: np.ndarray, counts: np.ndarray, max_modes: int,
                floor: float) -> np.ndarray:
    """Count the modes ``bound_modes`` keeps per object (``~/markers`` draws the same ones)."""
    kept_k = max(1, min(int(max_modes), probabilities.shape[1]))
    likely = (probabilities[:, :kept_k] >= floor) | (np.arange(kept_k) == 0)[None]
    # modes come most likely first: those over the floor are a prefix
    new_counts = np.minimum(np.minimum(counts, kept_k), likely.cumprod(1).sum(1))
    return new_counts.astype(np.asarray(counts).dtype)


def modes_to_points(modes: np.ndarray, probabilities: np.ndarray,
                    counts: np.ndarray, steps: np.ndarray | None = None) -> np.ndarray:
    """
    Lay the cloud's points out as a structured array of ``POINT``.

    ``modes`` (N, K, P, 2), ``probabilities`` (N, K), ``counts`` (N,): object i has its first
    ``counts[i]`` modes; ``steps`` (P,) the points' indices in the path (default 0..P-1).
    """
    n, k, p = modes.shape[:3]
    kept = np.arange(k)[None, :] < np.asarray(counts)[:, None]          # (N, K)
    points = np.zeros((n, k, p), POINT)
    points["x"], points["y"] = modes[..., 0], modes[..., 1]
    points["probability"] = probabilities[:, :, None]
    points["object"] = np.arange(n)[:, None, None]
    points["mode"] = np.arange(k)[None, :, None]
    points["step"] = (np.arange(p) if steps is None else steps)[None, None, :]
    return points[kept].reshape(-1)


def modes_to_cloud(stamp_ns: int, frame_id: str, modes: np.ndarray, probabilities: np.ndarray,
                   counts: np.ndarray, steps: np.ndarray | None = None) -> PointCloud2:
    """Build the ``~/predictions/modes`` message of one update (see the module)."""
    points = modes_to_points(modes, probabilities, counts, steps)
    cloud = PointCloud2(height=1, width=len(points), fields=FIELDS, is_bigendian=False,
                        point_step=POINT.itemsize, row_step=POINT.itemsize * len(points),
                        is_dense=True)
    cloud.header.frame_id = frame_id
    cloud.header.stamp = ns_to_stamp(stamp_ns)
    cloud.data = points.tobytes()
    return cloud


def _fields_cdr() -> bytes:
    """Write the CDR of ``FIELDS`` (a sequence of PointField), from a 4-aligned offset."""
    w = Writer()
    w.u32(len(FIELDS))
    for field in FIELDS:
        w.raw(string_block(field.name), 4)
        w.u32(field.offset)
        w.raw(bytes([field.datatype]), 1)
        w.u32(field.count)
    return w.getvalue()[4:]  # without the encapsulation header


_FIELDS_CDR = _fields_cdr()


def encode_modes_cdr(stamp_ns: int, frame_id: str, modes: np.ndarray, probabilities: np.ndarray,
                     counts: np.ndarray, steps: np.ndarray | None = None) -> bytes:
    """CDR bytes of the PointCloud2 that :func:`modes_to_cloud` builds."""
    points = modes_to_points(modes, probabilities, counts, steps)
    w = Writer()
    w.raw(struct.pack("<iI", stamp_ns // 10**9, stamp_ns % 10**9), 4)
    w.raw(string_block(frame_id), 4)
    w.raw(struct.pack("<II", 1, len(points)), 4)    # height, width
    w.raw(_FIELDS_CDR, 4)                           # ends on a count, 4-aligned
    w.raw(b"\x00", 1)                               # is_bigendian
    w.raw(struct.pack("<III", POINT.itemsize, POINT.itemsize * len(points),
                      points.nbytes), 4)            # point_step, row_step, len(data)
    w.raw(points.tobytes(), 1)
    w.raw(b"\x01", 1)                               # is_dense
    return w.getvalue()


def encode_bounded_modes_cdr(stamp_ns: int, frame_id: str, modes: np.ndarray,
                             probabilities: np.ndarray, counts: np.ndarray, max_modes: int,
                             floor: float, stride: int) -> bytes:
    """CDR bytes of the cloud of :func:`bound_modes`' modes: what the node publishes."""
    kept, kept_p, kept_counts, steps = bound_modes(modes, probabilities, counts, max_modes,
                                                   floor, stride)
    return encode_modes_cdr(stamp_ns, frame_id, kept, kept_p, kept_counts, steps)


def cloud_to_modes(cloud: PointCloud2) -> np.ndarray:
    """Read the points of a ``~/predictions/modes`` cloud as a structured array of ``POINT``."""
    return np.frombuffer(bytes(cloud.data), POINT, count=cloud.width * cloud.height)
