"""Fixtures of the node tests: a small checkpoint, and real PredictorNodes with tapped outputs."""
from __future__ import annotations

import pytest
import rclpy
from rclpy.serialization import deserialize_message
from recog_ros.model.checkpoint import save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from trajectory_msgs.msg import MultiDOFJointTrajectory


@pytest.fixture
def checkpoint(tmp_path):
    path = tmp_path / "small.pt"
    save_checkpoint(path, ReCoG(ModelConfig(th=10, tf=10)), {})
    return path


@pytest.fixture
def make_node(checkpoint, monkeypatch):
    """Make tapped nodes on sim time (set by set_clock), with the ROS args given."""
    from recog_ros.ros.node import PredictorNode
    nodes = []

    def make(*params, start_worker=False, sim_time=True, frozen=True):
        # frozen unless a test turns learning on (a later -p wins), or asks for the defaults
        args = ["--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "min_history_steps:=5",
                "-p", f"use_sim_time:={'true' if sim_time else 'false'}"]
        if frozen:
            args += ["-p", "adaptation:=false"]
        for param in params:
            args += ["-p", param]
        rclpy.init(args=args)
        node = PredictorNode(start_worker=start_worker)
        nodes.append(node)
        node.published = {"predictions": [], "diagnostics": []}

        def publish(raw):
            node.published["predictions"].append(deserialize_message(raw, MultiDOFJointTrajectory))
        monkeypatch.setattr(node.outputs.predictions, "publish", publish)
        monkeypatch.setattr(node.outputs.diagnostics, "publish",
                            lambda msg: node.published["diagnostics"].append(msg))
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown()
