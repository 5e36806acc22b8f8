"""
The node's QoS and publishers, and what one tick publishes on them (docs/interface.md).

``~/predictions`` carries every target's most likely path, ``~/predictions/modes`` its modes
bounded by the ``modes_*`` parameters, ``~/markers`` both for RViz (only while someone watches),
``~/debug/processing_time_ms`` the tick's time; ``/diagnostics`` is published by the node.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters.markers import predictions_to_markers
from msg_adapters.modes import bound_modes, encode_modes_cdr
from msg_adapters.trajectory import encode_predictions_cdr
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from ..predictor.result import TickResult

INPUT_QUEUE_DEPTH = 10000  # one message per object per update: 10 updates of 1000 objects
# one message per object per update: room for 1 s of 100+ objects while a tick runs
INPUTS = QoSProfile(depth=INPUT_QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                    history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
OUTPUTS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)


class Outputs:
    """The node's publishers (made on ``node``) and the publishing of one tick's result."""

    def __init__(self, node, settings, health, frame: str):
        self.settings, self.health, self.frame = settings, health, frame
        self.predictions = node.create_publisher(MultiDOFJointTrajectory, "~/predictions",
                                                 OUTPUTS)
        self.modes = node.create_publisher(PointCloud2, "~/predictions/modes", OUTPUTS)
        self.markers = node.create_publisher(MarkerArray, "~/markers", OUTPUTS)
        self.diagnostics = node.create_publisher(DiagnosticArray, "/diagnostics", OUTPUTS)
        self.processing_time = node.create_publisher(Float64, "~/debug/processing_time_ms",
                                                     OUTPUTS)

    def publish(self, result: TickResult, started: float) -> None:
        """Publish a tick's result once on every output (``started``: its perf_counter)."""
        self.predictions.publish(encode_predictions_cdr(
            result.stamp_ns, self.frame, result.labels, result.paths, result.yaws,
            result.velocities))
        modes, probabilities, counts = (result.modes, result.mode_probabilities,
                                        result.mode_counts)
        s = self.settings
        kept, kept_p, kept_counts, steps = bound_modes(modes, probabilities, counts, s.modes_max,
                                                       s.modes_probability_floor,
                                                       s.modes_point_stride)
        cloud = encode_modes_cdr(result.stamp_ns, self.frame, kept, kept_p, kept_counts, steps)
        self.health.modes_message_bytes = len(cloud)
        self.modes.publish(cloud)
        if self.markers.get_subscription_count():  # visual only: skip when unwatched
            self.markers.publish(predictions_to_markers(  # every point of the kept modes
                result.stamp_ns, self.frame, result.labels, result.paths, result.fallback,
                modes, probabilities, kept_counts))
        self.processing_time.publish(Float64(data=(time.perf_counter() - started) * 1e3))
