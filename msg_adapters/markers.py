"""
visualization_msgs/MarkerArray in and out.

In: object lists of one CUBE per object (``ns`` = agent type, ``id`` = track id, pose = centre);
velocity is estimated from the object's previous observation, which the caller looks up.
Out: the predictions drawn for RViz / Foxglove, one LINE_STRIP and one TEXT label per target.
"""
from __future__ import annotations

from typing import Callable
import zlib

from geometry_msgs.msg import Point
import numpy as np
from recog_ros.common.frames import MAP_FRAME
from visualization_msgs.msg import Marker, MarkerArray

from .odometry import AdapterError, check_finite, ObjectState, orientation_yaw, split_label
from .time import ns_to_stamp, stamp_to_ns

LastObservation = Callable[[str], "tuple[int, np.ndarray] | None"]
MARKER_POINT_STRIDE = 5  # every 0.5 s: enough for a line in RViz, a fifth of the message


def marker_array_to_states(msg: MarkerArray, last_observation: LastObservation | None = None,
                           expected_frame: str = MAP_FRAME):
    """
    Convert the CUBE markers of an object list; return (states, errors).

    One bad marker becomes an error and the rest still convert. ``last_observation(label)``
    gives (stamp ns, state) of the object's newest observation, for the velocity estimate
    (``HistoryBuffers.last_observation``); without it, or for a first sighting, velocity is 0.
    """
    states, errors = [], []
    for marker in msg.markers:
        if marker.action != Marker.ADD or marker.type != Marker.CUBE:
            continue
        label = f"{marker.ns}/{marker.id}"
        try:
            if not marker.ns:
                raise AdapterError(f"marker id {marker.id}: empty ns (the agent type)")
            split_label(label, "ns/id")
            if marker.header.frame_id != expected_frame:
                raise AdapterError(f"object {label!r}: header.frame_id is "
                                   f"{marker.header.frame_id!r}, expected {expected_frame!r}")
            p, o = marker.pose.position, marker.pose.orientation
            check_finite(label, **{"pose.position.x": p.x, "pose.position.y": p.y,
                                   "pose.orientation.x": o.x, "pose.orientation.y": o.y,
                                   "pose.orientation.z": o.z, "pose.orientation.w": o.w})
            yaw = orientation_yaw(label, o.x, o.y, o.z, o.w)
            stamp = stamp_to_ns(marker.header.stamp)
            vx = vy = 0.0
            last = last_observation(label) if last_observation is not None else None
            if last is not None:
                dt = (stamp - last[0]) / 1e9
                if dt > 0:
                    vx = (p.x - last[1][0]) / dt
                    vy = (p.y - last[1][1]) / dt
            states.append(ObjectState(label, marker.ns, stamp, float(p.x), float(p.y), vx, vy, yaw,
                                      float(marker.scale.x), float(marker.scale.y)))
        except AdapterError as error:
            error.label = label
            errors.append(error)
    return states, errors


#: the longest track id read as a number; longer digit strings are hashed like any other id
MAX_ID_DIGITS = 18


def marker_id(label: str) -> int:
    """
    Return the marker id of an object: its track id where that is a number, else a hash.

    A number is up to ``MAX_ID_DIGITS`` ASCII digits (``str.isdigit`` also accepts '²' and other
    Unicode digits, which ``int`` refuses). The hash is CRC-32 of the label's UTF-8 bytes, the
    same in every run (Python's ``hash`` of a string is not). Any string gives an id in
    [0, 2**31).
    """
    track = label.rpartition("/")[2]
    if track.isascii() and track.isdigit() and len(track) <= MAX_ID_DIGITS:
        return int(track) % 2**31
    return zlib.crc32(label.encode("utf-8", "surrogatepass")) % 2**31


def predictions_to_markers(stamp_ns: int, frame_id: str, labels, paths: np.ndarray,
                           fallback: np.ndarray, modes: np.ndarray | None = None,
                           probabilities: np.ndarray | None = None,
                           counts: np.ndarray | None = None) -> MarkerArray:
    """
    DELETEALL, then per target a LINE_STRIP (ns ``recog``) and a TEXT (ns ``recog_label``).

    With ``modes`` (N, K, P, 2), ``probabilities`` (N, K) and ``counts`` (N,), each object's
    mode k >= 1 is one more LINE_STRIP (ns ``recog_mode_<k>``, same id), and every mode's line
    has its probability as alpha (the one path of a single-mode object: 1).
    """
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    markers = [clear]
    stamp = ns_to_stamp(stamp_ns)
    for i, label in enumerate(labels):
        ident = marker_id(label)
        count = 1 if counts is None else int(counts[i])
        for k in range(count):
            line = Marker(ns="recog" if k == 0 else f"recog_mode_{k}", id=ident,
                          type=Marker.LINE_STRIP, action=Marker.ADD)
            line.header.frame_id, line.header.stamp = frame_id, stamp
            line.scale.x = 0.3 if k == 0 else 0.2
            line.color.a = 1.0 if probabilities is None else float(probabilities[i, k])
            line.color.r, line.color.g = float(fallback[i]), 0.6
            line.pose.orientation.w = 1.0
            points = paths[i] if k == 0 or modes is None else modes[i, k]
            line.points = [Point(x=x, y=y) for x, y in points[::MARKER_POINT_STRIDE].tolist()]
            markers.append(line)
        text = Marker(ns="recog_label", id=ident, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        text.header.frame_id, text.header.stamp = frame_id, stamp
        text.pose.position.x, text.pose.position.y = float(paths[i, 0, 0]), float(paths[i, 0, 1])
        text.pose.position.z = 2.0
        text.pose.orientation.w = 1.0
        text.scale.z = 1.5
        text.color.a = text.color.r = text.color.g = text.color.b = 1.0
        text.text = label + (" (cv)" if fallback[i] else "")
        markers.append(text)
    return MarkerArray(markers=markers)
