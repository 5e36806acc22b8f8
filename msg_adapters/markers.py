"""visualization_msgs/MarkerArray object lists (one CUBE per object) -> ObjectState.

``ns`` is the agent type, ``id`` the track id, pose the centre; velocity is estimated from the
object's previous observation in the history buffers (zero for a first sighting).
"""
from __future__ import annotations


from visualization_msgs.msg import Marker, MarkerArray

from recog_ros.geometry import quaternion_to_yaw

from .odometry import AdapterError, ObjectState, check_finite
from .time import stamp_to_ns


def marker_array_to_states(msg: MarkerArray, buffers=None, expected_frame: str = "map"):
    """(states, errors): one bad marker becomes an error and the rest still convert."""
    states, errors = [], []
    for marker in msg.markers:
        if marker.action != Marker.ADD or marker.type != Marker.CUBE:
            continue
        label = f"{marker.ns}/{marker.id}"
        try:
            if not marker.ns:
                raise AdapterError(f"marker id {marker.id}: empty ns (the agent type)")
            if marker.header.frame_id != expected_frame:
                raise AdapterError(f"object {label!r}: header.frame_id is {marker.header.frame_id!r}, "
                                   f"expected {expected_frame!r}")
            p, o = marker.pose.position, marker.pose.orientation
            check_finite(label, **{"pose.position.x": p.x, "pose.position.y": p.y,
                                   "pose.orientation.z": o.z, "pose.orientation.w": o.w})
            stamp = stamp_to_ns(marker.header.stamp)
            yaw = float(quaternion_to_yaw(o.x, o.y, o.z, o.w))
            vx = vy = 0.0
            slot = buffers.slot_of.get(label) if buffers is not None else None
            if slot is not None and buffers.count[slot]:
                last = (buffers.head[slot] - 1) % buffers.capacity
                dt = (stamp - buffers.stamps[slot, last]) / 1e9
                if dt > 0:
                    vx = (p.x - buffers.states[slot, last, 0]) / dt
                    vy = (p.y - buffers.states[slot, last, 1]) / dt
            states.append(ObjectState(label, marker.ns, stamp, float(p.x), float(p.y), vx, vy, yaw,
                                      float(marker.scale.x), float(marker.scale.y)))
        except AdapterError as error:
            errors.append(error)
    return states, errors
