"""
Bad input through the running node's own callbacks.

Each bad input is logged and dropped, and every valid object is still predicted. The node is a
real rclpy Node; its publishers are tapped.
"""
from __future__ import annotations

import math

from msg_adapters import ObjectState, state_to_odometry
from nav_msgs.msg import OccupancyGrid
import pytest
import rclpy
from rclpy.serialization import deserialize_message
from recog_ros.model.checkpoint import save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from trajectory_msgs.msg import MultiDOFJointTrajectory

S, STEP = 1_000_000_000, 100_000_000


@pytest.fixture
def node(tmp_path, monkeypatch):
    from recog_ros.ros.node import PredictorNode
    checkpoint = tmp_path / "small.pt"
    save_checkpoint(checkpoint, ReCoG(ModelConfig(th=10, tf=10)), {})
    rclpy.init(args=["--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "min_history_steps:=5",
                     "-p", "history_timeout_s:=2.0"])
    node = PredictorNode()
    node.published = {"predictions": [], "diagnostics": []}

    def publish(raw):
        node.published["predictions"].append(deserialize_message(raw, MultiDOFJointTrajectory))
    monkeypatch.setattr(node.pub_predictions, "publish", publish)
    monkeypatch.setattr(node.pub_diagnostics, "publish",
                        lambda msg: node.published["diagnostics"].append(msg))
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def good(label, k, speed=10.0, lane=0.0):
    return state_to_odometry(ObjectState(label, label.rpartition("/")[0], k * STEP,
                                         speed * k * 0.1, lane, speed, 0.0, 0.0))


def diagnostics(node) -> dict:
    return {kv.key: kv.value for kv in node.published["diagnostics"][-1].status[0].values}


def test_bad_messages_are_dropped_and_valid_objects_still_predicted(node):
    for k in range(12):
        for v in range(3):
            node._on_odometry(good(f"car/{v}", k, lane=4.0 * v))
        bad = good("car/90", k)
        bad.pose.pose.position.x = math.nan
        node._on_odometry(bad)
        bad = good("car/91", k)
        bad.twist.twist.linear.x = math.inf
        node._on_odometry(bad)
        node._on_odometry(good("", k))                 # empty child_frame_id
        node._on_odometry(good("car", k))              # no track id
        wrong_frame = good("car/92", k)
        wrong_frame.header.frame_id = "odom"
        node._on_odometry(wrong_frame)
        node._on_odometry(good("car/0", k))            # duplicate stamp
        if k > 2:
            node._on_odometry(good("car/1", k - 2))    # out of order
    node._on_odometry(good("car/77", 11))              # appears for one frame only
    node._on_tick()
    predicted = node.published["predictions"][-1]
    assert predicted.header.stamp.sec * S + predicted.header.stamp.nanosec == 11 * STEP
    assert set(predicted.joint_names) == {"car/0", "car/1", "car/2", "car/77"}
    info = diagnostics(node)
    # car/77: constant velocity
    assert int(info["rejected_inputs"]) >= 5 * 12 + 9 and info["fallbacks"] == "1"


def test_stamp_jump_back_clears_history_and_node_keeps_serving(node):
    for k in range(20, 32):
        node._on_odometry(good("car/1", k))
    node._on_tick()
    assert node.published["predictions"][-1].joint_names == ["car/1"]
    for k in range(0, 8):  # the bag looped: stamps restart
        node._on_odometry(good("car/2", k))
    node._on_tick()
    last = node.published["predictions"][-1]
    assert last.joint_names == ["car/2"]
    assert last.header.stamp.sec * S + last.header.stamp.nanosec == 7 * STEP


def test_a_thousand_objects_in_one_tick(node):
    for k in range(6):
        for v in range(1000):
            node._on_odometry(good(f"car/{v}", k, lane=(v % 50) * 4.0, speed=5.0 + v % 7))
    node._on_tick()
    assert len(node.published["predictions"][-1].joint_names) == 1000
    assert len(node.published["predictions"][-1].points) == 11


def test_inconsistent_occupancy_grid_is_rejected_and_empty_ticks_still_publish(node):
    grid = OccupancyGrid()
    grid.info.width, grid.info.height, grid.info.resolution = 10, 10, 0.25
    grid.data = [0] * 50
    node._on_map(grid)
    assert node.core.raster is None
    node._on_tick()  # no objects, no map: an empty prediction, a WARN status
    assert node.published["predictions"][-1].joint_names == []
    status = node.published["diagnostics"][-1].status[0]
    assert status.level == status.WARN and "no map" in status.message


def test_invalid_parameter_is_refused(node):
    from rclpy.parameter import Parameter
    result = node.set_parameters([Parameter("fallback", value="teleport")])[0]
    assert not result.successful and "constant_velocity" in result.reason
    assert node.set_parameters([Parameter("neighbour_radius_m", value=30.0)])[0].successful
    assert node.core.settings.neighbour_radius_m == 30.0


@pytest.mark.parametrize("override", ["fallback:=teleport", "rate_hz:=500.0", "device:=tpu"])
def test_bad_start_up_parameters_are_refused(override):
    from rclpy.exceptions import InvalidParameterValueException

    from recog_ros.ros.node import PredictorNode
    rclpy.init(args=["--ros-args", "-p", override])
    try:
        with pytest.raises(InvalidParameterValueException):
            PredictorNode()
    finally:
        rclpy.try_shutdown()


def test_slow_ticks_are_skipped_not_queued_and_reported_as_overruns(node, monkeypatch):
    """
    A tick of 2.5 periods: the missed ticks are not run back to back afterwards.

    Every tick that runs still publishes predictions, and each one counts as an overrun.
    """
    import time
    for k in range(12):
        node._on_odometry(good("car/0", k))
    real_tick, starts = node.core.tick, []

    def slow_tick(*args, **kwargs):
        starts.append(time.monotonic())
        time.sleep(2.5 * node._period_ms / 1e3)
        return real_tick(*args, **kwargs)

    monkeypatch.setattr(node.core, "tick", slow_tick)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + 1.6
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    executor.remove_node(node)
    period_s = node._period_ms / 1e3
    # about 6, not the 16 of a 10 Hz queue
    assert 3 <= len(starts) <= 1.6 / (2.5 * period_s) + 1
    assert min(b - a for a, b in zip(starts, starts[1:])) >= 2.4 * period_s  # no catch-up bursts
    assert len(node.published["predictions"]) == len(starts)
    assert all(len(msg.joint_names) == 1 for msg in node.published["predictions"])
    assert int(diagnostics(node)["overruns"]) == len(starts)
