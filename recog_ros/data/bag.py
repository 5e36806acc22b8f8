"""
rosbag2 MCAP bags of INTERACTION scenes, written and read with rosbags (docs/interface.md).

Pure Python (no rclpy): a bag holds ``/clock`` and ``/tracking/objects`` (Odometry per agent per
frame, stamped with the dataset's own clock) and ``/map`` once, with the offered QoS that
``ros2 bag play`` re-offers (transient local for the map). Reading a bag back gives the same
:class:`Tracks` the CSV gave, which is what the round-trip tests check.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .interaction.tracks import AGENT_TYPES, parse_track_label, Tracks, tracks_from_arrays
from .raster import grid_values, MapRaster, raster_from_grid_values
from ..common.errors import BagError
from ..common.frames import (body_to_world, MAP_FRAME, quaternion_to_yaw, world_to_body,
                             yaw_to_quaternion)

TOPIC_OBJECTS = "/tracking/objects"
TOPIC_MAP = "/map"
TOPIC_CLOCK = "/clock"
ODOMETRY = "nav_msgs/msg/Odometry"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
CLOCK = "rosgraph_msgs/msg/Clock"
NS_PER_MS = 1_000_000


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _qos(reliable: bool, transient_local: bool, depth: int):
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    infinite = QosTime(9223372036, 854775807)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               infinite, infinite, QosLiveliness.AUTOMATIC, infinite, False)


def _window(tracks: Tracks, start_s: float | None, duration_s: float | None) -> Tracks:
    """Keep the rows of ``tracks`` inside the --start / --duration window (all by default)."""
    t_ms = tracks.timestamp_ms
    keep = np.ones(len(tracks), bool)
    if start_s is not None:
        keep &= t_ms >= t_ms.min() + round(start_s * 1000)
    if duration_s is not None:
        first = t_ms[keep].min() if keep.any() else 0
        keep &= t_ms < first + round(duration_s * 1000)
    if not keep.any():
        raise BagError(tracks.source, "the chosen --start/--duration window holds no rows")
    return tracks.select(keep)


class _SceneMessages:
    """The bag's messages of one scene, as rosbags' typestore builds and serializes them."""

    def __init__(self, scene: Tracks):
        self.ts = _typestore()
        self.types = self.ts.types
        self.geometry = {name: self.types[f"geometry_msgs/msg/{name}"] for name in (
            "Point", "Quaternion", "Pose", "PoseWithCovariance", "Vector3", "Twist",
            "TwistWithCovariance")}
        self.scene = scene
        heading = scene.headings
        self.forward, self.left = world_to_body(scene.vx, scene.vy, heading)
        self.quaternion = yaw_to_quaternion(heading)
        self.zero_cov = np.zeros(36, np.float64)

    def stamp(self, ns: int):
        time = self.types["builtin_interfaces/msg/Time"]
        return time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))

    def header(self, ns: int):
        return self.types["std_msgs/msg/Header"](stamp=self.stamp(ns), frame_id=MAP_FRAME)

    def clock(self, ns: int) -> bytes:
        return self.ts.serialize_cdr(self.types[CLOCK](clock=self.stamp(ns)), CLOCK)

    def grid(self, raster: MapRaster, ns: int) -> bytes:
        g = self.geometry
        height, width = raster.image.shape
        grid = self.types[OCCUPANCY_GRID](
            header=self.header(ns),
            info=self.types["nav_msgs/msg/MapMetaData"](
                map_load_time=self.stamp(ns), resolution=np.float32(raster.resolution),
                width=width, height=height,
                origin=g["Pose"](position=g["Point"](x=raster.x_min, y=raster.y_min, z=0.0),
                                 orientation=g["Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
            data=grid_values(raster))
        return self.ts.serialize_cdr(grid, OCCUPANCY_GRID)

    def odometry(self, i: int, ns: int) -> bytes:
        g, scene, (qx, qy, qz, qw) = self.geometry, self.scene, self.quaternion
        msg = self.types[ODOMETRY](
            header=self.header(ns), child_frame_id=scene.label(i),
            pose=g["PoseWithCovariance"](
                pose=g["Pose"](
                    position=g["Point"](x=float(scene.x[i]), y=float(scene.y[i]), z=0.0),
                    orientation=g["Quaternion"](x=float(qx[i]), y=float(qy[i]), z=float(qz[i]),
                                                w=float(qw[i]))),
                covariance=self.zero_cov),
            twist=g["TwistWithCovariance"](
                twist=g["Twist"](
                    linear=g["Vector3"](x=float(self.forward[i]), y=float(self.left[i]), z=0.0),
                    angular=g["Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=self.zero_cov))
        return self.ts.serialize_cdr(msg, ODOMETRY)


def write_scene_bag(tracks: Tracks, raster: MapRaster, out_dir: str | Path,
                    start_s: float | None = None, duration_s: float | None = None) -> dict:
    """
    Write one recording (optionally a time window of it) as a rosbag2 MCAP bag.

    Returns a small summary (messages per topic, time span). Stamps are ``timestamp_ms / 1000``.
    """
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    out_dir = Path(out_dir)
    if out_dir.exists():
        raise BagError(out_dir, "output bag folder exists already; remove it or choose another")
    scene = _window(tracks, start_s, duration_s)
    messages = _SceneMessages(scene)
    ts = messages.ts
    by_time = np.argsort(scene.timestamp_ms, kind="stable")
    frames, frame_start = np.unique(scene.timestamp_ms[by_time], return_index=True)
    counts = {TOPIC_CLOCK: 0, TOPIC_OBJECTS: 0, TOPIC_MAP: 0}
    writer = Writer(out_dir, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        clock_conn = writer.add_connection(TOPIC_CLOCK, CLOCK, typestore=ts,
                                           offered_qos_profiles=[_qos(False, False, 1)])
        map_conn = writer.add_connection(TOPIC_MAP, OCCUPANCY_GRID, typestore=ts,
                                         offered_qos_profiles=[_qos(True, True, 1)])
        obj_conn = writer.add_connection(TOPIC_OBJECTS, ODOMETRY, typestore=ts,
                                         offered_qos_profiles=[_qos(True, False, 100)])
        first_ns = int(frames[0]) * NS_PER_MS
        writer.write(clock_conn, first_ns, messages.clock(first_ns))
        writer.write(map_conn, first_ns, messages.grid(raster, first_ns))
        counts[TOPIC_MAP] += 1
        bounds = list(frame_start) + [len(scene)]
        for k, frame_ms in enumerate(frames):
            ns = int(frame_ms) * NS_PER_MS
            if k:
                writer.write(clock_conn, ns, messages.clock(ns))
            counts[TOPIC_CLOCK] += 1
            for i in by_time[bounds[k]:bounds[k + 1]]:
                writer.write(obj_conn, ns, messages.odometry(i, ns))
                counts[TOPIC_OBJECTS] += 1
    return {"path": str(out_dir), "messages": counts,
            "agents": int(np.unique(scene.track_id).size),
            "start_s": float(frames[0]) / 1000.0, "end_s": float(frames[-1]) / 1000.0}


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader
    path = Path(path)
    if not path.exists():
        raise BagError(path, "bag not found")
    if not (path / "metadata.yaml").is_file() and path.is_dir():
        raise BagError(path, "not a rosbag2 folder: metadata.yaml missing")
    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except Exception as error:  # rosbags raises several unrelated types for damaged files
        raise BagError(path, f"cannot open bag: {error}") from None
    return reader


def bag_connections(path: str | Path) -> list:
    """Return the bag's connections (topic, msgtype, offered QoS in ``ext``), not the messages."""
    reader = _open_reader(Path(path))
    try:
        return list(reader.connections)
    finally:
        reader.close()


def iter_bag_messages(path: str | Path, topics: tuple[str, ...] | None = None):
    """
    (topic, msgtype, log time ns, raw CDR bytes, connection) in log-time order.

    A damaged file raises BagError naming the bag and the message count reached.
    """
    reader = _open_reader(Path(path))
    count = 0
    try:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        for connection, timestamp, raw in reader.messages(connections=connections):
            count += 1
            yield connection.topic, connection.msgtype, timestamp, raw, connection
    except BagError:
        raise
    except Exception as error:
        raise BagError(path,
                       f"bag is corrupt or truncated after {count} messages: {error}") from None
    finally:
        reader.close()


def read_bag(path: str | Path) -> tuple[Tracks, MapRaster | None]:
    """Read the tracks and the map raster of a scene bag (inverse of :func:`write_scene_bag`)."""
    ts = _typestore()
    columns = {k: [] for k in ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y",
                               "vx", "vy", "psi")}
    raster = None
    messages = iter_bag_messages(path, (TOPIC_OBJECTS, TOPIC_MAP))
    for index, (topic, msgtype, _, raw, _) in enumerate(messages):
        msg = ts.deserialize_cdr(raw, msgtype)
        if msgtype == OCCUPANCY_GRID:
            info = msg.info
            raster = raster_from_grid_values(msg.data, info.width, info.height,
                                             float(info.resolution),
                                             info.origin.position.x, info.origin.position.y,
                                             where=f"{path} {topic}")
            continue
        if msgtype != ODOMETRY:
            continue
        agent, _, label = msg.child_frame_id.rpartition("/")
        if agent not in AGENT_TYPES:
            raise BagError(path, f"message {index} on {topic}: child_frame_id must be "
                           "<agent_type>/<track_id>", column="child_frame_id",
                           value=msg.child_frame_id)
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        o = msg.pose.pose.orientation
        yaw = float(quaternion_to_yaw(o.x, o.y, o.z, o.w))
        vx, vy = body_to_world(msg.twist.twist.linear.x, msg.twist.twist.linear.y, yaw)
        columns["track_id"].append(parse_track_label(label))
        columns["timestamp_ms"].append(int(round(ns / NS_PER_MS)))
        columns["frame_id"].append(int(round(ns / (100 * NS_PER_MS))))
        columns["agent_type"].append(AGENT_TYPES.index(agent))
        columns["x"].append(msg.pose.pose.position.x)
        columns["y"].append(msg.pose.pose.position.y)
        columns["vx"].append(vx)
        columns["vy"].append(vy)
        columns["psi"].append(yaw)
    n = len(columns["track_id"])
    nan = np.full(n, np.nan)
    tracks = tracks_from_arrays(str(path), **{k: np.asarray(v) for k, v in columns.items()},
                                length=nan, width=nan.copy())
    return tracks, raster


def bag_summary(path: str | Path) -> dict:
    """Topics, types, counts, offered QoS and time span of a bag (``recog bag``, the demo)."""
    reader = _open_reader(Path(path))
    try:
        topics = {}
        for connection in reader.connections:
            qos = getattr(connection.ext, "offered_qos_profiles", None) or []
            topics[connection.topic] = {
                "type": connection.msgtype, "count": connection.msgcount,
                "durability": [q.durability.name for q in qos],
                "reliability": [q.reliability.name for q in qos]}
        return {"path": str(path), "topics": topics, "start_s": reader.start_time / 1e9,
                "end_s": reader.end_time / 1e9, "duration_s": reader.duration / 1e9}
    finally:
        reader.close()


__all__ = ["TOPIC_CLOCK", "TOPIC_MAP", "TOPIC_OBJECTS", "bag_connections", "bag_summary",
           "iter_bag_messages", "read_bag", "write_scene_bag"]
