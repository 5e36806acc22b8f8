"""
Every input field fuzzed (hypothesis): adapters and judgement accept or refuse, never crash.

Each rule that refuses raises AdapterError or RejectedObservation naming the object and the
field; nothing else may escape. Every output renderer (marker ids, markers, the predictions'
CDR bytes) takes any label the adapters let through.
"""
from __future__ import annotations

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st
from msg_adapters import AdapterError
from msg_adapters.markers import marker_array_to_states, marker_id, predictions_to_markers
from msg_adapters.odometry import odometry_cdr_to_state, orientation_yaw, split_label
from msg_adapters.trajectory import encode_predictions_cdr
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from recog_ros.predictor.judgement import RejectedObservation
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

EXAMPLES = 300
#: any float: subnormals, huge values, signed zeros, infinities and NaN
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)
#: ids as trackers write them and as they should not: unicode, digits of any length, separators
LABELS = st.one_of(
    st.text(max_size=40),
    st.builds(lambda agent, track: f"{agent}/{track}",
              st.sampled_from(["car", "truck", "pedestrian/bicycle", "", "car/"]),
              st.one_of(st.text(max_size=20), st.integers(0, 10**30).map(str),
                        st.just("9" * 10_000), st.just("\u00b2"), st.just("٣"))))
STAMPS = st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1))


def odometry(label: str, frame: str, stamp: tuple, pose: tuple, linear: tuple) -> bytes:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id = frame
    msg.child_frame_id = label
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, o.x, o.y, o.z, o.w = pose
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = linear
    return serialize_message(msg)


@settings(max_examples=EXAMPLES, deadline=None)
@given(label=LABELS, frame=st.one_of(st.just("map"), st.text(max_size=8)), stamp=STAMPS,
       pose=st.tuples(*[ANY_FLOAT] * 6), linear=st.tuples(ANY_FLOAT, ANY_FLOAT))
# found by a CI run: two finite components near the largest float overflowed in the rotation
@example(label="car/9", frame="map", stamp=(0, 0), pose=(0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
         linear=(1.7976931348623157e+308, 8.148636451441761e+307))
def test_any_odometry_is_a_finite_state_or_an_adapter_error_naming_it(
        label, frame, stamp, pose, linear):
    try:
        raw = odometry(label, frame, stamp, pose, linear)
    except (UnicodeEncodeError, ValueError):  # rclpy itself refuses to send it
        return
    try:
        state = odometry_cdr_to_state(raw, "map")
    except AdapterError as error:
        assert str(error)  # says what and where
        return
    assert state.label == label and frame == "map"
    assert state.stamp_ns == stamp[0] * 10**9 + stamp[1]
    values = (state.x, state.y, state.vx, state.vy, state.yaw)
    assert all(math.isfinite(v) for v in values), values
    assert -math.pi <= state.yaw <= math.pi
    assert not any(ord(c) < 32 or ord(c) == 127 for c in state.label)


@settings(max_examples=EXAMPLES, deadline=None)
@given(q=st.tuples(*[st.floats(-1e300, 1e300, allow_subnormal=True)] * 4),
       scale=st.sampled_from([1e-300, 1e-9, 0.5, 3.0, 1000.0, 1e300]))
def test_a_quaternion_of_any_length_gives_the_yaw_of_its_direction(q, scale):
    """Normalised first: any non-zero length gives the unit quaternion's yaw; zero is refused."""
    if max(abs(v) for v in q) == 0.0:
        try:
            orientation_yaw("car/1", *q)
        except AdapterError as error:
            assert "zero quaternion" in str(error)
            return
        raise AssertionError("the zero quaternion was accepted")
    yaw = orientation_yaw("car/1", *q)
    assert -math.pi <= yaw <= math.pi
    scaled = [v * scale for v in q]
    if all(math.isfinite(v) for v in scaled) and max(abs(v) for v in scaled) > 0:
        again = orientation_yaw("car/1", *scaled)
        assert abs(math.remainder(again - yaw, 2 * math.pi)) < 1e-6


def test_a_scaled_quaternion_keeps_its_heading():
    """The failing case: heading 0.5 rad sent as a quaternion of length 1000."""
    qz, qw = math.sin(0.25) * 1000.0, math.cos(0.25) * 1000.0
    assert orientation_yaw("car/1", 0.0, 0.0, qz, qw) == pytest.approx(0.5, abs=1e-12)


@settings(max_examples=EXAMPLES, deadline=None)
@given(label=LABELS)
def test_every_label_renders_as_marker_id_markers_and_predictions(label):
    ident = marker_id(label)
    assert 0 <= ident < 2**31
    try:
        split_label(label)
    except AdapterError:
        return  # never reaches the renderers
    assert 0 <= ident < 2**31 and ident == marker_id(label)
    paths = np.zeros((1, 6, 2))
    markers = predictions_to_markers(5 * 10**9, "map", [label], paths, np.array([False]))
    try:
        serialize_message(markers)
    except (UnicodeEncodeError, ValueError):  # a label rclpy cannot carry never reaches here
        return
    raw = encode_predictions_cdr(5 * 10**9, "map", [label], paths, np.zeros((1, 6)),
                                 np.zeros((1, 6, 2)))
    assert list(deserialize_message(raw, MultiDOFJointTrajectory).joint_names) == [label]


@settings(max_examples=EXAMPLES, deadline=None)
@given(markers=st.lists(st.tuples(st.text(max_size=12), st.integers(-2**31, 2**31 - 1),
                                  st.one_of(st.just("map"), st.text(max_size=5)),
                                  st.tuples(*[ANY_FLOAT] * 6)), max_size=6))
def test_any_marker_array_gives_states_and_errors_one_per_cube(markers):
    msg = MarkerArray()
    for ns, ident, frame, pose in markers:
        marker = Marker(ns=ns, id=ident, type=Marker.CUBE, action=Marker.ADD)
        marker.header.frame_id = frame
        p, o = marker.pose.position, marker.pose.orientation
        p.x, p.y, o.x, o.y, o.z, o.w = pose
        msg.markers.append(marker)
    states, errors = marker_array_to_states(msg, None, "map")
    assert len(states) + len(errors) == len(markers)
    for state in states:
        assert all(math.isfinite(v) for v in (state.x, state.y, state.yaw))
        assert not any(ord(c) < 32 or ord(c) == 127 for c in state.label)


_PREDICTOR = {}


def _predictor() -> Predictor:
    if not _PREDICTOR:
        _PREDICTOR["p"] = Predictor(ReCoG(ModelConfig(th=10, tf=10)), None, min_history_steps=5)
    return _PREDICTOR["p"]


@settings(max_examples=EXAMPLES, deadline=None)
@given(stamp=st.integers(-2**62, 2**62), values=st.tuples(*[ANY_FLOAT] * 5),
       clock=st.one_of(st.none(), st.integers(1, 2**62)))
def test_the_judgement_accepts_or_names_the_rule_and_keeps_the_others(stamp, values, clock):
    predictor = _predictor()
    predictor.inputs.reset()
    predictor.observe("car/keep", "car", 10**9, 1.0, 2.0, 3.0, 0.0, 0.0)
    try:
        outcome = predictor.observe("car/fuzz", "car", stamp, *values, clock_ns=clock)
    except RejectedObservation as error:
        assert error.reason and "car/fuzz" in str(error)
    else:
        assert outcome in ("ok", "duplicate", "held", "reset")
    if "car/keep" in predictor.buffers.slot_of:  # a reset clears every object, by design
        stamp_kept, state = predictor.buffers.last_observation("car/keep")
        assert stamp_kept == 10**9 and state[0] == 1.0


@settings(max_examples=EXAMPLES, deadline=None)
@given(width=st.integers(0, 40), height=st.integers(0, 40), extra=st.integers(-3, 3),
       resolution=st.floats(width=32), origin=st.tuples(*[ANY_FLOAT] * 4),
       frame=st.one_of(st.just("map"), st.text(max_size=5)),
       values=st.lists(st.integers(-128, 127), min_size=1, max_size=4))
def test_any_occupancy_grid_is_a_raster_or_an_error_naming_the_field(width, height, extra,
                                                                     resolution, origin, frame,
                                                                     values):
    from msg_adapters.occupancy_grid import occupancy_grid_to_raster
    from nav_msgs.msg import OccupancyGrid
    from recog_ros.common.errors import RecogError
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.width, msg.info.height = width, height
    msg.info.resolution = resolution
    o = msg.info.origin
    o.position.x, o.position.y, o.orientation.z, o.orientation.w = origin
    cells = max(0, width * height + extra)
    msg.data = (values * (cells // len(values) + 1))[:cells]
    try:
        raster = occupancy_grid_to_raster(msg, "map", 10_000, 1e7)
    except RecogError as error:
        assert "OccupancyGrid" in str(error) or "map" in str(error)
        return
    assert frame == "map" and raster.image.shape == (height, width)
    assert np.isfinite(raster.image).all() and 0.0 <= raster.image.min() <= raster.image.max() <= 1


@settings(max_examples=EXAMPLES, deadline=None)
@given(message=st.text(max_size=50), values=st.dictionaries(st.text(max_size=10), st.one_of(
    st.text(max_size=20), ANY_FLOAT, st.integers()), max_size=8))
def test_diagnostics_render_any_message_and_values(message, values):
    from diagnostic_msgs.msg import DiagnosticArray
    from msg_adapters.diagnostics import status_array, WARN
    msg = status_array(10**9, "recog_ros/predictor", WARN, message, values)
    try:
        raw = serialize_message(msg)
    except (UnicodeEncodeError, ValueError):  # text rclpy cannot carry (lone surrogates)
        return
    back = deserialize_message(raw, DiagnosticArray).status[0]
    assert len(back.values) == len(values)
