"""
Soak: a bundled bag looped through the node's own callbacks, with faults injected.

Every frame of the bag is fed as its recorded CDR bytes, plus a truncated message, a NaN, a stamp
of 0, one 1000 s ahead and an object of an unknown type; the clock loops with the bag. Memory,
and the state held must stay flat from loop to loop, and nothing non-finite is published (tick
times are ``recog bench``'s and ``recog soak``'s to report, not a test's to judge).
"""
from __future__ import annotations

from pathlib import Path
import resource

from msg_adapters import ObjectState, state_to_odometry
import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.time import Time
from recog_ros.data.bag import iter_bag_messages, TOPIC_OBJECTS
from recog_ros.model.checkpoint import save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from trajectory_msgs.msg import MultiDOFJointTrajectory

pytestmark = pytest.mark.slow
BAG = Path(__file__).parents[2] / "bags" / "sumo_intersection_s100"


def rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * resource.getpagesize() / 2**20


def faults(stamp_ns: int) -> list[bytes]:
    def raw(label, stamp, x=1.0):
        return bytes(serialize_message(state_to_odometry(
            ObjectState(label, label.rpartition("/")[0], stamp, x, 2.0, 3.0, 0.0, 0.1))))
    good = raw("car/9000", stamp_ns)
    return [good[:40], raw("car/9001", stamp_ns, float("nan")), raw("car/9002", 0),
            raw("car/9003", stamp_ns + 1000 * 10**9), raw("spaceship/9004", stamp_ns)]


def test_looped_bag_with_faults_stays_flat(tmp_path):
    from recog_ros.ros.node import PredictorNode
    checkpoint = tmp_path / "small.pt"
    save_checkpoint(checkpoint, ReCoG(ModelConfig(th=10, tf=10)), {})
    frames: dict[int, list[bytes]] = {}
    for _, _, log_ns, raw, _ in iter_bag_messages(BAG, (TOPIC_OBJECTS,)):
        frames.setdefault(log_ns, []).append(bytes(raw))
    rclpy.init(args=["--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "min_history_steps:=5",
                     "-p", "use_sim_time:=true"])
    node = PredictorNode(start_worker=False)
    published, kept = [0], []

    def publish(raw):  # count them all, keep a sample (keeping all would grow this test's memory)
        published[0] += 1
        if published[0] % 97 == 0:
            kept.append(raw)
    node.outputs.predictions.publish = publish
    loops = []
    try:
        for loop in range(3):  # the bag looped, as `ros2 bag play --loop` does, /clock with it
            held, first = [], published[0]
            for k, (stamp, messages) in enumerate(sorted(frames.items())):
                node.get_clock().set_ros_time_override(Time(nanoseconds=stamp))
                for raw in messages + (faults(stamp) if k % 10 == 0 else []):
                    node._on_odometry(raw)
                node.step()
                held.append(len(node.core.buffers))
            loops.append({"rss": rss_mb(), "held": max(held),
                          "pending": len(node.core.online_score.pending),
                          "slots": node.core.buffers.stamps.shape[0],
                          "predictions": published[0] - first})
        rejected = dict(node.core.inputs.rejections.by_reason)
        resets = node.core.history_resets
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    first, last = loops[1], loops[-1]  # loop 0 warms caches and allocators
    assert last["rss"] - first["rss"] < 20.0, loops
    assert last["slots"] == first["slots"] and last["held"] == first["held"], loops
    assert last["pending"] <= 10 + 2, loops
    assert resets == 2  # once per loop, from the clock
    # every frame predicted once per loop, and one empty message when the loop cleared it all
    assert all(loop["predictions"] == len(frames) + 1 for loop in loops), loops
    injected = 3 * len(range(0, len(frames), 10))
    assert rejected["malformed"] == 2 * injected and rejected["future"] == injected, rejected
    # stamp 0 is within history_timeout_s of the clock at the first frame of each loop
    assert injected - 3 <= rejected["stale"] <= injected, rejected
    for raw in kept:
        msg = deserialize_message(raw, MultiDOFJointTrajectory)
        values = [(t.translation.x, t.translation.y, t.rotation.z, t.rotation.w)
                  for p in msg.points for t in p.transforms]
        assert np.isfinite(np.array(values)).all()
