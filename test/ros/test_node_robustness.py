"""
The node never dies silently: the inputs that once broke it, and its threads supervised.

Each of the first tests is a row of the failures found against a running node (odd labels with a
markers subscriber, a scaled quaternion, an object rejoining an asynchronous stream, a 20 Hz
tracker), driven through the node's real callbacks. Then every worker's work is killed by an
injected exception and the node is checked to log it, count it, report it and go on.
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from msg_adapters import ObjectState, state_to_odometry
from node_harness import BASE, frame, odometry, S, send, set_clock, stamp_of, status, STEP
import numpy as np
import pytest
from rclpy.serialization import serialize_message

CARS = ["car/0", "car/1", "car/2"]


def watched(node, monkeypatch):
    """Pretend RViz subscribes to ~/markers, and keep what the node publishes there."""
    markers = []
    monkeypatch.setattr(node.outputs.markers, "get_subscription_count", lambda: 1)
    monkeypatch.setattr(node.outputs.markers, "publish", lambda msg: markers.append(
        serialize_message(msg)))
    return markers


@pytest.mark.parametrize("odd", ["car/\u00b2", "car/" + "7" * 10_000, "car/١٢", "car/a/b/ü"])
def test_odd_labels_with_a_markers_subscriber_are_predicted_and_drawn(make_node, monkeypatch,
                                                                      odd):
    node = make_node()
    markers = watched(node, monkeypatch)
    labels = CARS + [odd]
    for k in range(12):
        frame(node, k, labels)
        assert node.loop.supervised_step() is not None or k < 1
    last = node.published["predictions"][-1]
    assert sorted(last.joint_names) == sorted(labels)
    assert len(markers) == len(node.published["predictions"])  # every update drawn
    assert node.health.failures["tick"] == 0 and status(node)[0] != DiagnosticStatus.ERROR


def test_a_quaternion_that_is_not_unit_length_keeps_its_heading(make_node):
    """
    Heading 0.5 rad at 10 m/s, the quaternion scaled by 1000: predicted along 0.5 rad.

    A truck, so that constant velocity predicts it (the test's model is untrained): the twist is
    in the body frame, so a wrong yaw would turn the velocity, and the path, with it.
    """
    node = make_node()
    heading = 0.5
    for k in range(15):
        stamp = BASE + k * STEP
        set_clock(node, stamp)
        t = k * STEP / S
        msg = state_to_odometry(ObjectState("truck/1", "truck", stamp,
                                            10.0 * t * math.cos(heading),
                                            10.0 * t * math.sin(heading),
                                            10.0 * math.cos(heading), 10.0 * math.sin(heading),
                                            heading))
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = o.x * 1000, o.y * 1000, o.z * 1000, o.w * 1000
        send(node, msg)
        node.step()
    _, state = node.core.buffers.last_observation("truck/1")
    assert state[4] == pytest.approx(heading, abs=1e-9)
    result = node.health.last_result
    path = result.paths[0]
    travelled = path[-1] - path[0]
    assert math.atan2(travelled[1], travelled[0]) == pytest.approx(heading, abs=0.05)
    assert np.hypot(*travelled) > 5.0


def test_an_object_rejoining_an_asynchronous_stream_is_predicted_from_its_first_update(make_node):
    """Others 0-80 ms behind the clock, at random; it 73 ms, after 2 s of stale stamps."""
    node = make_node()
    rng = np.random.default_rng(3)
    others = [f"car/{i}" for i in range(6)]
    seen = []
    for k in range(80):
        clock = BASE + k * STEP
        set_clock(node, clock)
        messages = [(label, clock - int(rng.uniform(0, 80e6)), 4.0 * i)
                    for i, label in enumerate(others)]
        if 20 <= k < 40:    # rejected: 2 s behind the clock
            messages.append(("car/x", clock - 2 * S - 73_000_000, 30.0))
        elif k >= 40:       # back, 73 ms behind
            messages.append(("car/x", clock - 73_000_000, 30.0))
        for label, stamp, lane in messages:
            send(node, odometry(label, stamp, 10.0 * (stamp - BASE) / S, lane))
        node.step()
        seen.append(set(node.published["predictions"][-1].joint_names)
                    if node.published["predictions"] else set())
    assert node.core.inputs.rejections.by_reason.get("stale", 0) == 20
    # from its first complete update on (its history is short: constant velocity first)
    missing = [k for k in range(41, 80) if "car/x" not in seen[k]]
    assert not missing, missing
    assert all(set(others) <= names for names in seen[2:])


@pytest.mark.parametrize("rate_hz", [5, 20, 30])
def test_a_tracker_at_any_rate_from_5_to_30_hz_has_every_update_predicted(make_node, rate_hz):
    """Ticks at 10 Hz; every update predicted once, none counted late or skipped."""
    node = make_node()
    period = S // rate_hz
    next_tick = BASE + STEP
    for k in range(int(6 * rate_hz)):  # 6 s of input
        stamp = BASE + k * period
        while stamp >= next_tick:
            set_clock(node, next_tick)
            node.step()
            next_tick += STEP
        set_clock(node, stamp)
        for i, label in enumerate(CARS):
            send(node, odometry(label, stamp, 10.0 * (stamp - BASE) / S, 4.0 * i))
    set_clock(node, next_tick + 3 * STEP)
    node.step()
    stamps = [stamp_of(m) for m in node.published["predictions"]]
    updates = int(6 * rate_hz)
    values = status(node)[2]
    assert values["late_observations"] == 0
    assert len(stamps) == len(set(stamps))  # none twice
    assert stamps == [BASE + k * period for k in range(updates)]
    assert values["updates_skipped"] == 0


# ------------------------------------------------------------------ supervised threads
def test_a_tick_that_raises_is_logged_once_counted_and_the_loop_goes_on(
        make_node, monkeypatch, capfd):
    node = make_node()
    markers = watched(node, monkeypatch)
    real = node.loop.publish
    fail = {"left": 3}

    def flaky(result, started):
        if fail["left"]:
            fail["left"] -= 1
            raise ValueError("injected publish failure")
        real(result, started)
    monkeypatch.setattr(node.loop, "publish", flaky)
    for k in range(12):
        frame(node, k, CARS)
        node.loop.supervised_step()
    err = capfd.readouterr().err
    assert err.count("Traceback") == 1 and "injected publish failure" in err
    assert node.health.failures["tick"] == 3 and node.health.in_a_row["tick"] == 0
    assert len(markers) == len(node.published["predictions"]) >= 8  # it went on
    values = status(node)[2]
    assert values["tick_thread_failures"] == 3


def test_a_failure_that_repeats_is_an_error_naming_it_then_ends_the_process(
        make_node, monkeypatch):
    from recog_ros.ros import tick_loop
    node = make_node()
    monkeypatch.setattr(tick_loop, "MAX_FAILED_STEPS", 4)
    monkeypatch.setattr(node.loop, "_drain", lambda: (_ for _ in ()).throw(
        RuntimeError("injected drain failure")))
    for _ in range(3):
        node.loop.supervised_step()
    level, message, _ = status(node)
    assert level == DiagnosticStatus.ERROR
    assert "tick thread failed 3 times in a row" in message and "injected drain" in message
    assert node.fatal is None
    node.loop.supervised_step()
    assert node.fatal is not None and "4 times in a row" in node.fatal


def test_a_map_conversion_that_raises_keeps_the_previous_map_and_says_so(
        make_node, monkeypatch, toy_root):
    from msg_adapters import raster_to_occupancy_grid
    from recog_ros.data.interaction import read_lanelet_map
    from recog_ros.data.raster import MapRaster
    from recog_ros.ros import map_worker
    node = make_node()
    raster = MapRaster.from_lanelet_map(read_lanelet_map(toy_root / "maps" / "toy_road.osm"))
    grid = raster_to_occupancy_grid(raster, BASE)
    node._on_map(grid)
    node.maps.future.result(timeout=30)
    first = node.core.raster
    monkeypatch.setattr(map_worker, "raster_of_grid", lambda *a: (_ for _ in ()).throw(
        MemoryError("injected conversion failure")))
    node._on_map(grid)
    node.maps.future.exception(timeout=30)
    assert node.core.raster is first and node.health.failures["map"] == 1
    level, message, _ = status(node)
    assert level == DiagnosticStatus.ERROR and "map thread failed" in message
    assert "injected conversion failure" in message


def test_diagnostics_that_fail_are_published_as_an_error(make_node, monkeypatch):
    node = make_node()
    monkeypatch.setattr(node.health, "status", lambda *a: 1 / 0)
    msg = node.publish_diagnostics()
    assert msg.status[0].level == DiagnosticStatus.ERROR
    assert "diagnostics failed: ZeroDivisionError" in msg.status[0].message
    assert node.health.failures["diagnostics"] == 1


def test_the_tick_thread_survives_an_injected_exception_on_its_own(make_node, monkeypatch):
    """The real worker thread: an exception inside it is caught at its top, the thread lives."""
    import time
    node = make_node(start_worker=True)
    calls = {"n": 0}
    real = node.loop.step

    def sometimes(*args):
        calls["n"] += 1
        if calls["n"] % 2:
            raise KeyError("injected")
        return real(*args)
    monkeypatch.setattr(node.loop, "step", sometimes)
    deadline = time.monotonic() + 10
    while calls["n"] < 6 and time.monotonic() < deadline:
        node.loop.request()
        time.sleep(0.05)
    assert calls["n"] >= 6 and node.loop.alive and node.health.failures["tick"] >= 3


def test_the_guard_switching_both_ways_is_logged_without_failing(make_node, monkeypatch, capfd):
    """Found by ``recog soak``: rclpy refuses one call site logging at two severities."""
    node = make_node()
    guard = node.core.guard

    def switch(_score):
        guard.state.engaged = not guard.state.engaged
        return "model guard " + ("engaged" if guard.state.engaged else "released") + " (test)"
    monkeypatch.setattr(guard, "decide", switch)
    for k in range(12):
        frame(node, k, CARS)
        node.loop.supervised_step()
    err = capfd.readouterr().err
    assert node.health.failures["tick"] == 0, err[-2000:]
    assert "engaged (test)" in err and "released (test)" in err
