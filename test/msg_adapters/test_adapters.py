"""Message adapters: Odometry, markers and the predictions CDR, as plain functions."""
from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from msg_adapters import AdapterError, ObjectState, odometry_to_state, state_to_odometry
from msg_adapters.markers import marker_array_to_states
import numpy as np
import pytest
from recog_ros.predictor.history import HistoryBuffers

S = 1_000_000_000


def test_odometry_round_trip_and_validation():
    state = ObjectState("pedestrian/bicycle/P3", "pedestrian/bicycle", 12 * S + 5, 1.5, -2.0, 3.0,
                        4.0, 0.7)
    back = odometry_to_state(state_to_odometry(state))
    assert back.label == state.label and back.agent_type == "pedestrian/bicycle"
    assert back.stamp_ns == state.stamp_ns
    assert (back.x, back.y) == (1.5, -2.0)
    assert back.vx == pytest.approx(3.0) and back.vy == pytest.approx(4.0)
    assert back.yaw == pytest.approx(0.7)
    msg = state_to_odometry(state)
    msg.child_frame_id = ""
    with pytest.raises(AdapterError, match="child_frame_id ''"):
        odometry_to_state(msg)
    msg = state_to_odometry(state)
    msg.header.frame_id = "odom"
    with pytest.raises(AdapterError, match="frame_id is 'odom', expected 'map'"):
        odometry_to_state(msg)
    msg = state_to_odometry(state)
    msg.pose.pose.position.x = math.nan
    with pytest.raises(AdapterError, match="pose.position.x is nan"):
        odometry_to_state(msg)
    msg = state_to_odometry(state)
    msg.twist.twist.linear.x = math.inf
    with pytest.raises(AdapterError, match="twist.linear.x is inf"):
        odometry_to_state(msg)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-1e5, 1e5), y=st.floats(-1e5, 1e5), vx=st.floats(-60, 60),
       vy=st.floats(-60, 60),
       yaw=st.floats(-math.pi + 1e-6, math.pi - 1e-6), stamp=st.integers(0, 2**62))
def test_odometry_adapter_property(x, y, vx, vy, yaw, stamp):
    state = ObjectState("car/1", "car", stamp, x, y, vx, vy, yaw)
    back = odometry_to_state(state_to_odometry(state))
    assert back.stamp_ns == stamp and back.yaw == pytest.approx(yaw, abs=1e-9)
    assert back.vx == pytest.approx(vx, abs=1e-6) and back.vy == pytest.approx(vy, abs=1e-6)


def test_markers_estimate_velocity_from_history_and_isolate_bad_markers():
    from visualization_msgs.msg import Marker, MarkerArray
    buffers = HistoryBuffers()
    buffers.add("car/4", "car", 1 * S, (10.0, 0.0, 0.0, 0.0, 0.0))

    def cube(ns, marker_id, x, frame="map"):
        m = Marker(ns=ns, id=marker_id, type=Marker.CUBE, action=Marker.ADD)
        m.header.frame_id = frame
        m.header.stamp.sec = 1
        m.header.stamp.nanosec = 500_000_000
        m.pose.position.x = x
        m.pose.orientation.w = 1.0
        return m
    msg = MarkerArray(markers=[cube("car", 4, 12.0), cube("car", 5, math.nan),
                               cube("car", 6, 1.0, "odom")])
    states, errors = marker_array_to_states(msg, buffers.last_observation)
    assert [s.label for s in states] == ["car/4"] and states[0].vx == pytest.approx(4.0)
    assert len(errors) == 2 and "car/5" in str(errors[0]) and "odom" in str(errors[1])


@pytest.mark.parametrize("targets, points", [(0, 6), (1, 6), (3, 6), (1, 1), (2, 2), (40, 51)])
@pytest.mark.parametrize("frame_id", ["map", "m", "ma", "mapx"])  # each alignment of the points
def test_cdr_encoded_predictions_deserialize_to_the_message(targets, points, frame_id, rng):
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from msg_adapters.trajectory import encode_predictions_cdr, predictions_to_trajectory
    labels = (["car/1", "pedestrian/bicycle/P2", "car/300"]
              + [f"car/{'x' * (k % 5)}{k}" for k in range(3, targets)])[:targets]
    arrays = (rng.normal(size=(targets, points, 2)), rng.normal(size=(targets, points)),
              rng.normal(size=(targets, points, 2)))
    expected = predictions_to_trajectory(12_345_600_000, frame_id, labels, *arrays)
    raw = encode_predictions_cdr(12_345_600_000, frame_id, labels, *arrays)
    decoded = deserialize_message(raw, MultiDOFJointTrajectory)
    assert decoded == expected
    # the same bytes again (the labels' cached strings), and nothing after the message
    assert encode_predictions_cdr(12_345_600_000, frame_id, labels, *arrays) == raw
    assert len(raw) == len(serialize_message(expected))
    if targets and points == 6:
        assert decoded.points[5].time_from_start.nanosec == 500_000_000
        assert decoded.points[2].transforms[0].translation.x == pytest.approx(arrays[0][0, 2, 0])


def test_marker_ids_are_track_ids_or_a_stable_hash():
    """Track ids that are numbers are the marker ids; other ids hash the same in every run."""
    import subprocess
    import sys

    from msg_adapters.markers import marker_id, predictions_to_markers
    assert marker_id("car/17") == 17
    code = "from msg_adapters.markers import marker_id; print(marker_id('pedestrian/bicycle/P3'))"
    hashed = marker_id("pedestrian/bicycle/P3")
    runs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env={"PYTHONHASHSEED": seed}).stdout for seed in ("1", "2")}
    assert runs == {f"{hashed}\n"}  # not Python's hash(), which changes with the seed
    paths = np.zeros((2, 11, 2))
    msg = predictions_to_markers(5 * S, "map", ["car/17", "pedestrian/bicycle/P3"], paths,
                                 np.array([False, True]))
    assert [m.id for m in msg.markers[1:]] == [17, 17, hashed, hashed]
    assert msg.markers[4].text.endswith("(cv)") and len(msg.markers[1].points) == 3


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-1e7, 1e7), y=st.floats(-1e7, 1e7), vx=st.floats(-60, 60),
       vy=st.floats(-60, 60), yaw=st.floats(-math.pi + 1e-6, math.pi - 1e-6),
       stamp=st.integers(0, 2**62),
       label=st.sampled_from(["car/1", "pedestrian/bicycle/P17", "truck/123456789"]),
       frame=st.sampled_from(["map", "odom", ""]))
def test_odometry_read_from_cdr_bytes_equals_the_message_adapter(x, y, vx, vy, yaw, stamp, label,
                                                                 frame):
    """The raw subscription's reader gives what odometry_to_state gives on rclpy's message."""
    from rclpy.serialization import deserialize_message, serialize_message

    from msg_adapters.odometry import odometry_cdr_to_state
    from nav_msgs.msg import Odometry
    msg = state_to_odometry(ObjectState(label, label.rpartition("/")[0], stamp, x, y, vx, vy, yaw))
    msg.header.frame_id = frame
    raw = serialize_message(msg)
    try:
        expected = odometry_to_state(deserialize_message(raw, Odometry))
    except AdapterError as error:
        with pytest.raises(AdapterError, match=str(error).split(":")[0]):
            odometry_cdr_to_state(raw)
        return
    assert odometry_cdr_to_state(raw) == expected


def test_unreadable_odometry_bytes_are_an_adapter_error():
    from rclpy.serialization import serialize_message

    from msg_adapters.odometry import odometry_cdr_to_state
    raw = serialize_message(state_to_odometry(ObjectState("car/1", "car", 5, 1, 2, 3, 4, 0.5)))
    for broken in (raw[:30], raw[:8], b"\x00\x00" + raw[2:]):
        with pytest.raises(AdapterError, match="Odometry"):
            odometry_cdr_to_state(broken)
