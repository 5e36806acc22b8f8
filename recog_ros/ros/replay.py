"""
``recog replay``: publish a rosbag2 MCAP bag's topics as ``ros2 bag play --clock`` does.

Each topic is offered with its recorded QoS and its messages are published as raw CDR bytes,
paced by log time, /clock included, for a node running with ``use_sim_time:=true``.
"""
from __future__ import annotations

import importlib
from pathlib import Path
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..common.errors import BagError
from ..data.bag import bag_connections, iter_bag_messages, TOPIC_OBJECTS as OBJECTS


def _message_class(msgtype: str):
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _qos(connection) -> QoSProfile:
    offered = getattr(connection.ext, "offered_qos_profiles", None) or []
    depth = 100
    reliable, transient = True, False
    if offered:
        q = offered[0]
        depth = max(int(q.depth), 1)
        reliable = q.reliability.name != "BEST_EFFORT"
        transient = q.durability.name == "TRANSIENT_LOCAL"
    if reliable and not transient:
        depth = max(depth, 1000)  # writer history: a briefly busy reader must not lose samples
    reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
    durability = DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=reliability,
                      durability=durability)


class BagPlayer(Node):
    def __init__(self, bag: Path, rate: float = 1.0, start_s: float = 0.0):
        super().__init__("recog_replay")
        if rate <= 0:
            raise BagError(bag, "--rate must be positive", value=rate)
        self.bag, self.rate, self.start_s = Path(bag), rate, start_s
        self.publishers_by_topic = {}
        for connection in bag_connections(self.bag):  # offer every topic before the first message
            if connection.topic not in self.publishers_by_topic:
                self.publishers_by_topic[connection.topic] = self.create_publisher(
                    _message_class(connection.msgtype), connection.topic, _qos(connection))

    def play_once(self, should_stop=lambda: False, duration_s: float | None = None,
                  before_frame=None) -> int:
        """
        Publish every message once (the first ``duration_s`` after start); return the count.

        ``before_frame(log_ns)``, if given, is called before the first ``/tracking/objects``
        message of each log time and may wait (a replay that waits for its reader); pacing by
        ``rate`` goes on from where the wait left off.
        """
        count, first_log, wall0, last_log = 0, None, None, None
        for topic, msgtype, log_ns, raw, connection in iter_bag_messages(self.bag):
            if topic not in self.publishers_by_topic:
                self.publishers_by_topic[topic] = self.create_publisher(_message_class(msgtype),
                                                                        topic, _qos(connection))
            if first_log is None:
                first_log, wall0 = log_ns, time.monotonic()
            offset_s = (log_ns - first_log) / 1e9
            if offset_s < self.start_s and msgtype != "nav_msgs/msg/OccupancyGrid":
                continue
            if duration_s is not None and offset_s >= self.start_s + duration_s:
                break
            if before_frame is not None and topic == OBJECTS and log_ns != last_log:
                waited = time.monotonic()
                before_frame(log_ns)
                wall0 += time.monotonic() - waited
                last_log = log_ns
            delay = wall0 + (offset_s - self.start_s) / self.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if should_stop():
                break
            self.publishers_by_topic[topic].publish(bytes(raw))
            count += 1
        return count


def replay(bag: Path, rate: float = 1.0, loop: bool = False, start_s: float = 0.0,
           wait_s: float = 1.0) -> int:
    rclpy.init()
    node = None
    total = 0
    try:
        node = BagPlayer(bag, rate, start_s)
        time.sleep(wait_s)  # let subscribers match before the first message
        while rclpy.ok():
            total += node.play_once(lambda: not rclpy.ok())
            if not loop:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return total
