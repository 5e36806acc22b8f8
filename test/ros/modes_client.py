"""
A planner's client of ``~/predictions/modes`` with no recog_ros code: rclpy and messages only.

Run as a script beside a replay: it subscribes to the predictor's ``~/predictions``,
``~/predictions/modes`` and ``~/markers``, reads every mode and probability by the cloud's own
field descriptions (name, offset, datatype), counts the lines ``~/markers`` draws per object,
matches the three topics by header stamp, and writes what it found as JSON
(``modes_client.py OUT.json SECONDS [NAMESPACE]``): after SECONDS, or 4 s after the last message
once any came. The test that starts it judges the JSON; this
file judges nothing, so that the reading is independent.
"""
import json
import math
import struct
import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2, PointField
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

FORMATS = {PointField.FLOAT32: "f", PointField.FLOAT64: "d", PointField.UINT32: "I",
           PointField.INT32: "i", PointField.UINT8: "B", PointField.UINT16: "H"}


def read_cloud(cloud):
    """Every point of the cloud as a dict of its fields, read by the cloud's field list."""
    order = "<" if not cloud.is_bigendian else ">"
    fields = [(f.name, f.offset, order + FORMATS[f.datatype]) for f in cloud.fields]
    data = bytes(cloud.data)
    points = []
    for i in range(cloud.width * cloud.height):
        base = i * cloud.point_step
        points.append({name: struct.unpack_from(fmt, data, base + offset)[0]
                       for name, offset, fmt in fields})
    return points


def stamp_of(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def main():
    out, seconds = sys.argv[1], float(sys.argv[2])
    name = sys.argv[3] if len(sys.argv) > 3 else "/predictor"
    rclpy.init()
    node = rclpy.create_node("independent_modes_client")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    paths, modes, fallbacks, drawn = {}, {}, {}, {}

    def on_predictions(msg):
        paths[stamp_of(msg.header)] = {
            "labels": list(msg.joint_names),
            "paths": [[[p.transforms[i].translation.x, p.transforms[i].translation.y]
                       for p in msg.points] for i in range(len(msg.joint_names))]}

    def on_modes(msg):
        objects = {}
        for point in read_cloud(msg):
            mode = objects.setdefault(str(point["object"]), {}).setdefault(
                str(point["mode"]), {"probability": point["probability"], "points": {}})
            mode["points"][str(point["step"])] = [point["x"], point["y"]]
            if mode["probability"] != point["probability"]:
                mode["probability"] = math.nan  # one mode, one probability: flag a change
        modes[stamp_of(msg.header)] = {
            "frame_id": msg.header.frame_id, "fields": [f.name for f in msg.fields],
            "data_bytes": len(msg.data), "objects": objects}

    def on_markers(msg):
        labels = [m.text for m in msg.markers if m.ns == "recog_label"]
        if labels:
            stamp = stamp_of(msg.markers[-1].header)
            fallbacks[stamp] = [
                text[:-len(" (cv)")] for text in labels if text.endswith(" (cv)")]
            lines = {}  # the lines drawn per marker id: one per mode
            for m in msg.markers:
                if m.type == m.LINE_STRIP:
                    lines[m.id] = lines.get(m.id, 0) + 1
            drawn[stamp] = {m.text.removesuffix(" (cv)"): lines.get(m.id, 0)
                            for m in msg.markers if m.ns == "recog_label"}

    deadline = time.monotonic() + seconds
    last = [None]

    def heard(callback):
        def wrapped(msg):
            last[0] = time.monotonic()
            callback(msg)
        return wrapped

    on_predictions, on_modes, on_markers = map(heard, (on_predictions, on_modes, on_markers))
    node.create_subscription(MultiDOFJointTrajectory, f"{name}/predictions", on_predictions, qos)
    node.create_subscription(PointCloud2, f"{name}/predictions/modes", on_modes, qos)
    node.create_subscription(MarkerArray, f"{name}/markers", on_markers, qos)
    while time.monotonic() < deadline and (last[0] is None or time.monotonic() < last[0] + 4.0):
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    with open(out, "w") as handle:
        json.dump({"predictions": {str(k): v for k, v in paths.items()},
                   "modes": {str(k): v for k, v in modes.items()},
                   "fallbacks": {str(k): v for k, v in fallbacks.items()},
                   "drawn": {str(k): v for k, v in drawn.items()}}, handle)


if __name__ == "__main__":
    main()
