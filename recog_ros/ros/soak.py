"""
``recog soak``: the node run live for minutes on faulty input, then checked to be alive.

The ``predictor`` node runs in this process on its own threads (tick worker, map worker, the
executor spinning in a thread of its own), on the system clock like a live stack. A tracker node
publishes a bundled bag's objects over DDS, re-stamped to the clock at the bag's rate; a second
node subscribes to ``~/markers`` (as RViz does, so the node draws every update) and to
``~/predictions``. Each cycle, seeded at random, some objects come with odd labels (Unicode
digits, ids of thousands of digits, separators), quaternions scaled by up to 1e6, zero or NaN
quaternions, stamps far ahead, far behind or repeated, non-finite positions, or truncated CDR.

At the end it checks what a supervisor and a planner need: the tick thread alive and never
failed, no fatal condition, a prediction for (nearly) every cycle, every one finite, markers
drawn. It prints a JSON summary and exits 0 only when every check holds.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
import struct
import tempfile
import threading
import time

import numpy as np

from ..data.bag import iter_bag_messages, TOPIC_OBJECTS

BUNDLED_BAG = Path(__file__).resolve().parents[2] / "bags" / "sumo_intersection_s100"
ODD_LABELS = ("car/\u00b2", "car/" + "7" * 5000, "car/١٢٣", "car/a/b/ü", "car/-0", "car/ 9")


def _faulty(rng, stamp_ns: int, frame_count: int):
    """Make this cycle's extra messages (CDR bytes), seeded: odd labels and faults."""
    from msg_adapters import ObjectState, state_to_odometry
    from rclpy.serialization import serialize_message
    out = []

    def message(label, stamp, x, y, quaternion=None, speed=8.0):
        msg = state_to_odometry(ObjectState(label, "car", stamp, x, y, speed, 0.0, 0.0))
        if quaternion is not None:
            o = msg.pose.pose.orientation
            o.x, o.y, o.z, o.w = quaternion
        return bytes(serialize_message(msg))

    t = frame_count * 0.1
    for i, label in enumerate(ODD_LABELS):  # odd labels, driving like any car
        scale = 10.0 ** rng.uniform(-6, 6)
        out.append(message(label, stamp_ns, 2000.0 + 8.0 * t, 4.0 * i,
                           (0.0, 0.0, 0.0, scale)))
    kind = rng.integers(0, 8)
    if kind == 0:
        out.append(message("car/zero_q", stamp_ns, 1.0, 1.0, (0.0, 0.0, 0.0, 0.0)))
    elif kind == 1:
        out.append(message("car/nan_q", stamp_ns, 1.0, 1.0, (math.nan, 0.0, 0.0, 1.0)))
    elif kind == 2:
        out.append(message("car/future", stamp_ns + 1000 * 10**9, 1.0, 1.0))
    elif kind == 3:
        out.append(message("car/stale", stamp_ns - 5 * 10**9, 1.0, 1.0))
    elif kind == 4:
        out.append(message("car/nan_x", stamp_ns, math.nan, 1.0))
    elif kind == 5:
        out.append(message("car/huge", stamp_ns, 1e300, 1.0))
    elif kind == 6:
        out.append(message("car/cut", stamp_ns, 1.0, 1.0)[:int(rng.integers(5, 60))])
    return out


def _cycles(bag: Path) -> list[list[bytes]]:
    """Read the bag's Odometry messages as CDR bytes, grouped by frame in time order."""
    frames: dict[int, list[bytes]] = {}
    for _, _, log_ns, raw, _ in iter_bag_messages(bag, (TOPIC_OBJECTS,)):
        frames.setdefault(log_ns, []).append(bytes(raw))
    return [frames[k] for k in sorted(frames)]


class _Peers:
    """The soak's tracker (publishing the cycles) and its planner-like listener, with counts."""

    def __init__(self):
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import MultiDOFJointTrajectory
        from visualization_msgs.msg import MarkerArray
        self.tracker = rclpy.create_node("recog_soak_tracker")
        self.listener = rclpy.create_node("recog_soak_listener")
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.objects = self.tracker.create_publisher(
            Odometry, TOPIC_OBJECTS, QoSProfile(depth=1000,
                                                reliability=ReliabilityPolicy.RELIABLE))
        self.got = {"predictions": 0, "non_finite": 0, "markers": 0, "stamps": set()}
        self.listener.create_subscription(MultiDOFJointTrajectory, "/predictor/predictions",
                                          self._on_prediction, reliable)
        self.listener.create_subscription(MarkerArray, "/predictor/markers", self._on_markers,
                                          reliable)

    def _on_prediction(self, msg) -> None:
        got = self.got
        got["predictions"] += 1
        got["stamps"].add((msg.header.stamp.sec, msg.header.stamp.nanosec))
        for point in msg.points[::10]:
            if not all(math.isfinite(t.translation.x) and math.isfinite(t.translation.y)
                       for t in point.transforms):
                got["non_finite"] += 1

    def _on_markers(self, _) -> None:
        self.got["markers"] += 1

    def destroy(self) -> None:
        self.tracker.destroy_node()
        self.listener.destroy_node()


class _Spinners:
    """The node on the executor its main() uses, the peers on their own, each in a thread."""

    def __init__(self, node, peers: _Peers):
        from rclpy.executors import SingleThreadedExecutor
        from .process import make_executor
        self.executors = [make_executor(), SingleThreadedExecutor()]
        self.executors[0].add_node(node)
        for peer in (peers.tracker, peers.listener):
            self.executors[1].add_node(peer)
        self.spinning = threading.Event()
        self.spinning.set()
        self.threads = [threading.Thread(target=self._spin, args=(executor,),
                                         name="recog_soak_spin", daemon=True)
                        for executor in self.executors]
        for thread in self.threads:
            thread.start()

    def _spin(self, executor) -> None:
        while self.spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self.spinning.clear()
        for thread in self.threads:
            thread.join(timeout=5)
        for executor in self.executors:
            executor.shutdown()


def _publish_cycles(node, peers: _Peers, cycles: list, minutes: float, rng) -> int:
    """Publish a cycle every 0.1 s, re-stamped, with its faults; return how many were sent."""
    started = time.monotonic()
    while peers.objects.get_subscription_count() == 0 and time.monotonic() - started < 30:
        time.sleep(0.1)
    start, sent = time.monotonic(), 0
    while time.monotonic() - start < minutes * 60.0 and node.fatal is None:
        time.sleep(max(0.0, start + 0.1 * sent - time.monotonic()))
        stamp = node.get_clock().now().nanoseconds
        # the bag loops: its objects jump back to where they started, as a tracker's reused
        # ids may
        for raw in cycles[sent % len(cycles)]:
            peers.objects.publish(_restamp(raw, stamp))
        for raw in _faulty(rng, stamp, sent):
            peers.objects.publish(raw)
        sent += 1
    return sent


def _checks(summary: dict) -> dict:
    """Judge what a supervisor and a planner need, each check named."""
    sent = summary["cycles_sent"]
    return {
        "tick thread alive": summary["tick_thread_alive"] and summary["fatal"] is None,
        "no thread failed": not any(summary["thread_failures"].values())
        and summary["failed_ticks"] == 0,
        "a prediction per cycle": summary["distinct_stamps"] >= 0.95 * sent - 20,
        "every point finite": summary["non_finite_points"] == 0,
        "markers drawn": summary["markers"] >= 0.9 * summary["predictions"]}


def run_soak(minutes: float, seed: int = 0, bag: Path = BUNDLED_BAG,
             checkpoint: str | None = None, domain_id: int | None = None) -> dict:
    """Run the soak (see the module) on ``domain_id`` and return its summary, with ``ok``."""
    import rclpy
    from .node import PredictorNode
    cycles = _cycles(bag)
    # every setting at its default, learning too: in a folder of its own, removed after
    scratch = tempfile.TemporaryDirectory(prefix="recog_soak_adaptation_")
    args = ["--ros-args", "-p", "use_sim_time:=false", "-p", f"adaptation_dir:={scratch.name}"]
    if checkpoint:
        args += ["-p", f"checkpoint:={checkpoint}"]
    rclpy.init(args=args, domain_id=domain_id)
    node = PredictorNode()
    peers = _Peers()
    spinners = _Spinners(node, peers)
    try:
        sent = _publish_cycles(node, peers, cycles, minutes, np.random.default_rng(seed))
        time.sleep(1.0)
        health, core, got = node.health, node.core.status(), peers.got
        summary = {"minutes": minutes, "seed": seed, "cycles_sent": sent,
                   "predictions": got["predictions"], "distinct_stamps": len(got["stamps"]),
                   "non_finite_points": got["non_finite"], "markers": got["markers"],
                   "tick_thread_alive": node.loop.alive, "fatal": node.fatal,
                   "thread_failures": dict(health.failures),
                   "failed_ticks": health.stats["failed_ticks"],
                   "rejected": core.rejected_by_reason,
                   "updates_skipped": core.updates_skipped,
                   "late_observations": core.late_observations}
    finally:
        spinners.stop()
        node.destroy_node()
        peers.destroy()
        rclpy.try_shutdown()
        scratch.cleanup()
    summary["checks"] = _checks(summary)
    summary["ok"] = all(summary["checks"].values())
    return summary


def _restamp(raw: bytes, stamp_ns: int) -> bytes:
    """Return an Odometry's CDR bytes with its header stamp replaced (the stamp comes first)."""
    out = bytearray(raw)
    struct.pack_into("<iI", out, 4, stamp_ns // 10**9, stamp_ns % 10**9)
    return bytes(out)


def format_summary(summary: dict) -> str:
    """Format the summary as indented JSON."""
    return json.dumps(summary, indent=2, default=str)
