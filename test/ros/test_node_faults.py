"""
The node under real-world timing, load and faults: one bad object never hurts the others.

Most tests drive a real PredictorNode through its own callbacks (``_on_odometry``, ``_on_map``,
...) on sim time set by the test, and run its tick (``step``) by hand; the published messages
are tapped. A few run the node on its own threads and talk to it over DDS.
"""
from __future__ import annotations

import array
import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import OccupancyGrid, Odometry
from node_harness import (BASE, finite, frame, header_of_cdr, odometry, S, send, set_clock,
                          stamp_of, status, STEP)
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from recog_ros.predictor.result import REASONS
from trajectory_msgs.msg import MultiDOFJointTrajectory

CARS = ["car/0", "car/1", "car/2"]


def test_one_object_far_behind_is_dropped_for_itself_only(make_node):
    node = make_node()
    for k in range(12):
        frame(node, k, CARS)
        node.step()
    bad = odometry("car/1", BASE + (11 - 20) * STEP, 0.0)  # 2 s behind, others normal
    for k in range(12, 16):
        frame(node, k, CARS)
        send(node, bad)
        node.step()
    outputs = node.published["predictions"][-5:]
    assert all(set(m.joint_names) == set(CARS) for m in outputs)
    assert [stamp_of(m) for m in outputs] == [BASE + k * STEP for k in range(11, 16)]
    rejections = node.core.inputs.rejections
    assert node.core.history_resets == 0 and set(rejections.by_object) == {"car/1"}
    assert status(node)[1] == "no map: map node empty"  # the only condition (a GH model, no map)


@pytest.mark.parametrize("bad_stamp", ["future", "zero"])
def test_one_object_stamped_far_ahead_or_zero_does_not_take_the_others_down(make_node, bad_stamp):
    node = make_node()
    for k in range(15):
        frame(node, k, CARS)
        stamp = BASE + k * STEP + 1000 * S if bad_stamp == "future" else 0
        send(node, odometry("car/9", stamp, 5.0))
        node.step()
    outputs = node.published["predictions"]
    assert len(outputs) >= 14 and all(set(m.joint_names) == set(CARS) for m in outputs[1:])
    assert [stamp_of(m) for m in outputs] == sorted({stamp_of(m) for m in outputs})
    assert all(BASE <= stamp_of(m) <= BASE + 15 * STEP for m in outputs)  # never wall clock
    reason = "future" if bad_stamp == "future" else "stale"
    assert node.core.inputs.rejections.by_reason == {reason: 15} and node.core.history_resets == 0


def test_asynchronous_tracker_every_object_of_every_update_predicted_once(make_node):
    """Objects of one cycle stamped 0-90 ms apart, arriving in time order, ticks in between."""
    node = make_node()
    labels = [f"car/{i}" for i in range(4)]
    offsets = [0, 30_000_000, 60_000_000, 90_000_000]
    events = sorted((BASE + k * STEP + offsets[i], labels[i], i) for k in range(30)
                    for i in range(4))
    next_tick = BASE + 45_000_000
    for stamp, label, i in events:
        while stamp > next_tick:  # the node's timer fires between messages of one cycle
            set_clock(node, next_tick)
            node.step()
            next_tick += STEP
        set_clock(node, stamp)
        send(node, odometry(label, stamp, 10.0 * (stamp - BASE) / S, 4.0 * i))
    set_clock(node, next_tick + 2 * STEP)
    node.step()
    outputs = node.published["predictions"]
    stamps = [stamp_of(m) for m in outputs]
    assert len(set(stamps)) == len(stamps) == 30  # every update once, none repeated
    assert stamps == [BASE + k * STEP + 90_000_000 for k in range(30)]  # its newest stamp
    assert all(sorted(m.joint_names) == labels for m in outputs)
    # each object brought to the update's time from its own stamp: x = 10 m/s * t
    last = outputs[-1]
    for i, label in enumerate(last.joint_names):
        assert last.points[0].transforms[i].translation.x == pytest.approx(
            10.0 * (stamps[-1] - BASE) / S, abs=1e-6)


def test_inputs_that_stop_are_not_republished_and_end_in_one_empty_message(make_node):
    node = make_node("input_timeout_s:=0.3", "history_timeout_s:=0.5")
    steady = [node.input_clock.now()]  # the node's steady clock, driven here: no sleeping
    node.input_clock.now = lambda: steady[0]
    for k in range(15):
        frame(node, k, CARS)
        node.step()
    published = len(node.published["predictions"])
    for _ in range(5):  # nothing new: nothing published
        node.step()
    assert len(node.published["predictions"]) == published
    steady[0] += 0.35
    level, message, values = status(node)
    assert level == DiagnosticStatus.WARN and "no input for" in message
    assert float(values["input_age_s"]) >= 0.3
    steady[0] += 0.25  # past history_timeout_s on the steady clock: every track times out
    for _ in range(3):
        node.step()
    outputs = node.published["predictions"]
    assert len(outputs) == published + 1 and outputs[-1].joint_names == []
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in outputs]
    assert stamps[-1] > stamps[-2]  # a later time than the last update, never the same stamp
    level, message, _ = status(node)
    assert level == DiagnosticStatus.ERROR and "every track timed out" in message


@pytest.mark.parametrize("field, value, text", [
    ("x", 1e155, "position x"), ("speed", 1e39, "speed"), ("y", -3e7, "position y")])
def test_values_outside_physical_bounds_are_dropped_before_any_arithmetic(make_node, field, value,
                                                                          text):
    node = make_node()
    for k in range(12):
        frame(node, k, CARS)
        bad = odometry("car/5", BASE + k * STEP, 3.0, 3.0)
        if field == "speed":
            bad.twist.twist.linear.x = value
        else:
            setattr(bad.pose.pose.position, field, value)
        send(node, bad)
        node.step()
    outputs = node.published["predictions"]
    assert all(set(m.joint_names) == set(CARS) and finite(m) for m in outputs)
    assert node.core.inputs.rejections.by_reason == {"out_of_bounds": 12}
    rejections = node.core.inputs.rejections
    assert text in rejections.summary() or rejections.by_object["car/5"] == 12


def test_non_finite_model_output_falls_back_to_constant_velocity(make_node, monkeypatch):
    node = make_node()
    real = node.core.sharded.__class__.__call__

    def broken(self, *args):
        paths, probabilities = real(self, *args)
        paths[0, 0, 3] = np.nan
        return paths, probabilities
    monkeypatch.setattr(node.core.sharded.__class__, "__call__", broken)
    for k in range(12):
        frame(node, k, CARS)
        node.step()
    last = node.published["predictions"][-1]
    assert set(last.joint_names) == set(CARS) and finite(last)
    assert node.health.last_result.reason.tolist().count(REASONS.index("non_finite")) == 1
    assert status(node)[2]["fallback_non_finite"] == 1


def test_every_tracked_object_is_predicted_unknown_types_logged_once(make_node, capfd):
    node = make_node()
    labels = ["car/1", "truck/2", "pedestrian/3", "spaceship/4"]
    for k in range(12):
        frame(node, k, labels)
        node.step()
    last = node.published["predictions"][-1]
    assert sorted(last.joint_names) == sorted(labels) and finite(last)
    reasons = dict(zip(node.health.last_result.labels, node.health.last_result.reason.tolist()))
    assert reasons["car/1"] == 0
    assert {reasons[label] for label in labels[1:]} == {REASONS.index("other_type")}
    values = status(node)[2]
    assert values["fallback_other_type"] == 3 and values["unknown_agent_types"] == "spaceship"
    assert capfd.readouterr().err.count("unknown agent type 'spaceship'") == 1


def test_a_stalled_node_skips_stale_updates_counted_and_logged(make_node, capfd):
    """Ten updates arrive while the node cannot tick: the newest are predicted, the rest said."""
    from recog_ros.predictor.updates import MAX_WAITING
    node = make_node()
    labels = ["car/1", "car/2"]
    for k in range(10):
        frame(node, k, labels)
    node.step()
    stamps = [stamp_of(m) for m in node.published["predictions"] if m.joint_names]
    assert stamps == [BASE + k * STEP for k in range(10 - MAX_WAITING, 10)]
    values = status(node)[2]
    assert values["updates_skipped"] == 10 - MAX_WAITING
    assert capfd.readouterr().err.count("fell behind the input: skipped 5 complete update") == 1
    frame(node, 10, labels)
    node.step()  # caught up: nothing more to say
    assert "fell behind" not in capfd.readouterr().err


def test_predictions_go_out_before_scoring_and_guard_changes_are_logged(
        make_node, capfd, monkeypatch):
    node = make_node()
    order = []
    publish = node.loop.publish
    monkeypatch.setattr(node.loop, "publish", lambda *a: order.append("publish") or publish(*a))
    score = node.core.online_score.score
    monkeypatch.setattr(node.core.online_score, "score",
                        lambda *a: order.append("score") or score(*a))
    monkeypatch.setattr(node.core.guard, "decide", lambda _: "model guard engaged (test)")
    for k in range(12):
        frame(node, k, ["car/1", "car/2"])
        node.step()
    assert order and order == ["publish", "score"] * (len(order) // 2)
    assert capfd.readouterr().err.count("model guard engaged (test)") == len(order) // 2


def test_bad_maps_are_refused_and_the_previous_map_is_kept(make_node, toy_root):
    from msg_adapters import raster_to_occupancy_grid
    from recog_ros.data.interaction import read_lanelet_map
    from recog_ros.data.raster import MapRaster
    node = make_node()
    raster = MapRaster.from_lanelet_map(read_lanelet_map(toy_root / "maps" / "toy_road.osm"))
    good = raster_to_occupancy_grid(raster, BASE)
    node._on_map(good)
    node.maps.future.result(timeout=30)
    assert node.core.raster is not None
    assert node.core.raster._lit is not None  # listed in the map's thread, before any tick
    kept = node.core.raster
    for change in ("nan_origin", "odom", "inconsistent"):
        bad = raster_to_occupancy_grid(raster, BASE)
        if change == "nan_origin":
            bad.info.origin.position.x = math.nan
        elif change == "odom":
            bad.header.frame_id = "odom"
        else:
            bad.data = bad.data[:-1]
        node._on_map(bad)
        if node.maps.future is not None:
            node.maps.future.exception(timeout=30)
        assert node.core.raster is kept
        level, message, _ = status(node)
        assert level == DiagnosticStatus.WARN and "last /map rejected" in message


def test_a_huge_map_is_refused_by_max_map_cells_or_converted_off_the_tick_path(make_node):
    node = make_node("max_map_cells:=70000000")
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.info.width = grid.info.height = 8000
    grid.info.resolution = 0.25
    grid.info.origin.orientation.w = 1.0
    grid.data = array.array("b", bytes(8000 * 8000))
    for k in range(12):
        frame(node, k, CARS)
        node.step()
    node._on_map(grid)
    converting = 0
    for k in range(12, 40):
        frame(node, k, CARS)
        node.step()
        converting += not node.maps.future.done()
    assert converting > 0  # ticks went on while the map converted
    node.maps.future.result(timeout=120)
    assert node.core.raster.image.shape == (8000, 8000)
    assert len(node.published["predictions"]) >= 39
    node.set_parameters([Parameter("max_map_cells", value=50_000_000)])
    node._on_map(grid)
    assert "more than max_map_cells" in status(node)[1]


def test_markers_with_a_bad_quaternion_are_dropped(make_node):
    from visualization_msgs.msg import Marker, MarkerArray
    node = make_node()

    def cube(marker_id, k, qx=0.0):
        m = Marker(ns="car", id=marker_id, type=Marker.CUBE, action=Marker.ADD)
        m.header.frame_id = "map"
        m.header.stamp = Time(nanoseconds=BASE + k * STEP).to_msg()
        m.pose.position.x = 1.0 * k
        m.pose.position.y = 4.0 * marker_id
        m.pose.orientation.x, m.pose.orientation.w = qx, 1.0
        return m
    for k in range(12):
        set_clock(node, BASE + k * STEP)
        node._on_markers(MarkerArray(markers=[cube(1, k), cube(2, k, qx=math.nan)]))
        node.step()
    last = node.published["predictions"][-1]
    assert last.joint_names == ["car/1"] and finite(last)
    assert node.core.inputs.rejections.by_object == {"car/2": 12}


def test_sim_time_without_clock_says_so_and_keeps_publishing_diagnostics(make_node, capfd):
    node = make_node(start_worker=True)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + 30  # a bound on a hang, not a timing: two of its periods
    while len(node.published["diagnostics"]) < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    executor.remove_node(node)
    diagnostics = node.published["diagnostics"]
    assert len(diagnostics) >= 2  # the steady 1 Hz timer, without /clock
    assert "waiting for /clock" in diagnostics[-1].status[0].message
    assert "waiting for /clock" in capfd.readouterr().err


def test_incompatible_qos_on_an_input_is_reported(make_node, capfd):
    node = make_node(start_worker=True, sim_time=False)
    other = rclpy.create_node("best_effort_tracker")
    other.create_publisher(Odometry, "/tracking/objects",
                           QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(other)
    end = time.monotonic() + 10
    while time.monotonic() < end and "/tracking/objects" not in node.health.incompatible_qos:
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    other.destroy_node()
    level, message, _ = status(node)
    assert level == DiagnosticStatus.WARN and "incompatible QoS on /tracking/objects" in message
    assert "RELIABILITY" in message and "incompatible" in capfd.readouterr().err


def test_min_history_above_th_is_refused_at_start_and_at_run_time(make_node, checkpoint):
    from recog_ros.common.errors import RecogError
    from recog_ros.ros.node import PredictorNode
    node = make_node("rate_hz:=10", "neighbour_radius_m:=15")  # integers for float parameters
    assert node.get_parameter("rate_hz").value == 10 and node.core.settings.rate_hz == 10.0
    result = node.set_parameters([Parameter("min_history_steps", value=11)])[0]
    assert not result.successful and "Th = 10" in result.reason
    assert node.set_parameters([Parameter("neighbour_radius_m", value=30)])[0].successful
    assert node.core.settings.neighbour_radius_m == 30.0
    node.destroy_node()
    rclpy.try_shutdown()
    rclpy.init(args=["--ros-args", "-p", f"checkpoint:={checkpoint}", "-p",
                     "min_history_steps:=11"])
    try:
        with pytest.raises(RecogError, match="Th = 10"):
            PredictorNode(start_worker=False)
    finally:
        rclpy.try_shutdown()


@pytest.mark.parametrize("override, text", [("min_history_steps:=abc", "min_history_steps"),
                                            ("rate_hz:=500", "rate_hz"),
                                            ("fallback:=teleport", "fallback")])
@pytest.mark.slow
def test_bad_start_up_parameters_end_in_a_message_not_a_traceback(override, text, checkpoint):
    import subprocess
    import sys
    run = subprocess.run([sys.executable, "-m", "recog_ros.ros.node", "--ros-args", "-p",
                          f"checkpoint:={checkpoint}", "-p", override],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr[-2000:]
    assert "predictor: error:" in run.stderr and text in run.stderr


def test_a_failed_tick_is_an_error_even_without_a_map(make_node, monkeypatch):
    node = make_node()
    for k in range(12):
        frame(node, k, CARS)
    monkeypatch.setattr(node.core, "tick", lambda *a, **k: 1 / 0)
    node.step()
    level, message, values = status(node)
    assert level == DiagnosticStatus.ERROR and message.startswith("tick failed")
    assert "no map" in message and values["failed_ticks"] == 1


def test_clock_jump_back_clears_history_and_the_node_keeps_serving(make_node):
    node = make_node()
    for k in range(30, 42):
        frame(node, k, ["car/1"])
        node.step()
    assert node.published["predictions"][-1].joint_names == ["car/1"]
    for k in range(0, 8):  # the bag looped: the clock and the stamps restart
        frame(node, k, ["car/2"])
        node.step()
    last = node.published["predictions"][-1]
    assert last.joint_names == ["car/2"] and stamp_of(last) == BASE + 7 * STEP
    assert node.core.history_resets == 1


def test_bad_messages_are_dropped_and_valid_objects_still_predicted(make_node):
    node = make_node()
    for k in range(12):
        frame(node, k, CARS)
        stamp = BASE + k * STEP
        for label, change in (("car/90", "nan_x"), ("car/91", "inf_speed"), ("", None),
                              ("car", None), ("car/92", "odom")):
            msg = odometry(label, stamp, 1.0)
            if change == "nan_x":
                msg.pose.pose.position.x = math.nan
            elif change == "inf_speed":
                msg.twist.twist.linear.x = math.inf
            elif change == "odom":
                msg.header.frame_id = "odom"
            send(node, msg)
        send(node, odometry("car/0", stamp, 10.0 * k * 0.1))  # duplicate stamp
        if k > 2:
            send(node, odometry("car/1", stamp - 2 * STEP, 0.0))  # out of order
        node.step()
    assert set(node.published["predictions"][-1].joint_names) == set(CARS)
    assert node.core.inputs.rejections.total == 5 * 12 + 9
    assert node.core.inputs.rejections.by_reason["out_of_order"] == 9


TRACKER = """
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from nav_msgs.msg import Odometry
from msg_adapters import ObjectState, state_to_odometry
rclpy.init()
node = rclpy.create_node("busy_tracker")
pub = node.create_publisher(Odometry, "/tracking/objects",
                            QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
sent = []
for k in range(int(sys.argv[1])):
    started = time.monotonic()
    stamp = node.get_clock().now().nanoseconds
    sent.append(stamp)
    for v in range(1000):
        state = ObjectState(f"car/{v}", "car", stamp, 0.5 * k + 30.0 * (v // 50), 4.0 * (v % 50),
                            5.0, 0.0, 0.0)
        pub.publish(state_to_odometry(state))
    time.sleep(max(0.0, float(sys.argv[2]) - (time.monotonic() - started)))
print(json.dumps(sent))
time.sleep(1.0)
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.slow
def test_a_thousand_objects_per_update_all_predicted_over_dds(make_node, monkeypatch):
    """
    1000 objects per update from another process, each tick longer than the node's period.

    The tracker cycles at 2 Hz (2000 messages/s, within what one rclpy executor takes; see
    docs/design-notes.md). Every object of each update predicted is in it, through the model
    (no max_targets); updates the node had no time for are skipped and counted; and the node
    is not left behind: the newest update reaches the output once the input stops (waited for,
    however long this host takes; 60 s is a hang guard).
    """
    import json
    import os
    import random
    import subprocess
    import sys
    domain = str(random.randint(1, 200))
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    from recog_ros.ros.process import make_executor
    node = make_node(start_worker=True, sim_time=False)
    # the bytes as published, parsed after the run: rclpy takes seconds to deserialize one
    # message of 1000 objects x 51 points on a slow host, the harness's time, not the node's
    published = []
    monkeypatch.setattr(node.outputs.predictions, "publish", published.append)
    executor = make_executor()
    executor.add_node(node)
    tracker = subprocess.Popen([sys.executable, "-c", TRACKER, "12", "0.5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=dict(os.environ, ROS_DOMAIN_ID=domain))
    try:
        deadline = time.monotonic() + 90
        while tracker.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        out, err = tracker.communicate(timeout=30)
        assert tracker.returncode == 0, err[-2000:]
        sent = json.loads(out.strip().splitlines()[-1])
        # the last update closes after a quiet spell, then publishes
        end = time.monotonic() + 60.0
        while (time.monotonic() < end
               and not any(header_of_cdr(raw)[0] == sent[-1] for raw in published[-5:])):
            executor.spin_once(timeout_sec=0.02)
    finally:
        if tracker.poll() is None:
            tracker.kill()
        executor.remove_node(node)
    outputs = [(raw, *header_of_cdr(raw)) for raw in published]
    outputs = [(raw, stamp, names) for raw, stamp, names in outputs if names]
    stamps = [stamp for _, stamp, _ in outputs]
    assert stamps[-1] == sent[-1]  # the newest update reached the output: no backlog
    assert stamps == sorted(set(stamps)) and set(stamps) <= set(sent)  # none twice, in order
    assert all(names == 1000 for _, _, names in outputs)
    last = [deserialize_message(raw, MultiDOFJointTrajectory) for raw, _, _ in outputs[-3:]]
    assert all(len(m.joint_names) == 1000 and finite(m) for m in last)
    assert stamp_of(last[-1]) == sent[-1]
    _, _, values = status(node)
    # a reduced rate if it must, and said so: every update predicted or counted as skipped
    assert len(outputs) + values["updates_skipped"] == len(sent)
    assert values["rejected_inputs"] == 0


def test_max_targets_sends_the_rest_to_constant_velocity_flagged(make_node):
    node = make_node("max_targets:=200")
    labels = [f"car/{v}" for v in range(1000)]
    for k in range(7):
        frame(node, k, labels, lane_m=0.5)
        node.step()
    last = node.published["predictions"][-1]
    assert len(last.joint_names) == 1000 and finite(last)
    values = status(node)[2]
    assert values["fallback_over_max_targets"] == 800 and values["fallbacks"] == 800
