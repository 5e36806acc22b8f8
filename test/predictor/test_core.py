"""History buffers, input judgement and the tick, as plain logic (no ROS graph running)."""
from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from recog_ros.common.frames import STEP_NS
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from recog_ros.predictor.factory import warm_up
from recog_ros.predictor.history import HistoryBuffers
from reference_arrays import last_at_or_before, ordered
import torch

S = 1_000_000_000


def test_buffers_resample_duplicates_out_of_order_and_prune():
    b = HistoryBuffers(capacity=8)
    for k in range(5):
        assert b.add("car/1", "car", k * STEP_NS, (k * 1.0, 0, 10.0, 0, 0)) == "ok"
    assert b.add("car/1", "car", 4 * STEP_NS, (4.5, 0, 10.0, 0, 0)) == "duplicate"
    assert b.add("car/1", "car", 2 * STEP_NS, (9.0, 0, 0, 0, 0)) == "out_of_order"
    states, valid = b.resample(b.active(),
                               np.array([-STEP_NS, 0, STEP_NS // 2, 3 * STEP_NS, 4 * STEP_NS]))
    assert valid.tolist() == [[False, True, True, True, True]]
    # interpolated, duplicate replaced
    np.testing.assert_allclose(states[0, 1:, 0], [0.0, 0.5, 3.0, 4.5])
    # on from the newest observation at its velocity, only within extrapolate_ns
    states, valid = b.resample(b.active(), np.array([4 * STEP_NS + 90_000_000, 6 * STEP_NS]),
                               extrapolate_ns=STEP_NS)
    assert valid.tolist() == [[True, False]] and states[0, 0, 0] == pytest.approx(4.5 + 0.9)
    for k in range(5, 20):  # ring wraps: only the newest 8 remain
        b.add("car/1", "car", k * STEP_NS, (k * 1.0, 0, 10.0, 0, 0), received_s=19.0)
    _, valid = b.resample(b.active(), np.arange(10, 20) * STEP_NS)
    assert valid.tolist() == [[False, False] + [True] * 8]
    b.add("car/2", "car", 19 * STEP_NS, (0, 0, 0, 0, 0), received_s=10.0)
    # by stamps nothing is stale yet; by the wall clock car/2 is (0.5 s timeout)
    b.timeout_ns = S // 2
    assert b.prune(19 * STEP_NS + S // 4, now_s=19.2) == ["car/2"] and list(b.slot_of) == ["car/1"]
    assert b.prune(19 * STEP_NS + S) == ["car/1"] and len(b) == 0


def test_a_restart_without_a_clock_resets_once_a_whole_update_jumped_back():
    """
    Stamps far behind every object's newest, without a clock to judge them by.

    One object alone is dropped (counted); a whole update's worth in a row is the source
    restarting (a looped bag without /clock): everything resets and they are kept.
    """
    predictor = Predictor(ReCoG(ModelConfig(th=10, tf=12)), None, min_history_steps=10)
    feed_straight_road(predictor, vehicles=4, steps=30, start=100)
    assert predictor.tick() is not None
    assert predictor.observe("car/1", "car", 5 * STEP_NS, 0, 0, 10, 0, 0) == "held"
    predictor.observe("car/0", "car", 130 * STEP_NS, 0, 0, 10, 0, 0)  # normal: not a restart
    assert predictor.status().rejected_by_reason == {"jumped_back": 1}
    assert predictor.history_resets == 0
    outcomes = [predictor.observe(f"car/{v}", "car", 5 * STEP_NS, 8.0 * v, 0, 10, 0, 0)
                for v in range(4)]
    outcomes.append(predictor.observe("pedestrian/bicycle/P1", "pedestrian/bicycle", 5 * STEP_NS,
                                      5, 5, 0, 1, 1.5))
    assert outcomes == ["held"] * 4 + ["reset"]  # the last update had 5 objects
    assert predictor.history_resets == 1 and len(predictor.buffers) == 5
    # the held ones were kept
    assert predictor.buffers.last_observation("car/3")[0] == 5 * STEP_NS


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["car/1", "car/2", "car/3"]), st.integers(0, 60)),
                min_size=1, max_size=80))
def test_buffers_property_stamps_stay_sorted(events):
    b = HistoryBuffers(capacity=16, timeout_s=100.0)
    for label, step in events:
        b.add(label, "car", step * STEP_NS, (float(step), 0.0, 0.0, 0.0, 0.0))
    slots = b.active()
    stamps, states, valid = ordered(b, slots)
    for row in range(len(slots)):
        kept = stamps[row][valid[row]]
        assert np.all(np.diff(kept) > 0)  # strictly increasing: no duplicate or out-of-order entry
        np.testing.assert_allclose(states[row][valid[row], 0] * STEP_NS,
                                   kept)  # state matches its stamp


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.lists(st.integers(-10**12, 10**12), max_size=12), min_size=1, max_size=6),
       base=st.sampled_from([0, 1_700_000_000 * S]), start=st.integers(-10**12, 10**12),
       steps=st.integers(1, 40), spacing=st.sampled_from([STEP_NS, 10**12]))
def test_last_at_or_before_matches_comparing_every_stamp(rows, base, start, steps, spacing):
    """
    The banded searchsorted gives what counting stamps <= t gives (the definition).

    Also for epoch-sized stamps, unfilled slots and grids too long for the bands (the fallback).
    """
    capacity = 12
    stamps = np.full((len(rows), capacity), -(np.iinfo(np.int64).max // 4), np.int64)
    for r, row in enumerate(rows):  # right-aligned, sorted, like reference_arrays.ordered
        if row:
            stamps[r, capacity - len(row):] = base + np.sort(np.array(row, np.int64))
    times = base + start + np.arange(steps, dtype=np.int64) * spacing
    expected = (stamps[:, None, :] <= times[None, :, None]).sum(-1) - 1
    np.testing.assert_array_equal(last_at_or_before(stamps, times), expected)
    assert last_at_or_before(stamps[:0], times).shape == (0, steps)
    assert last_at_or_before(stamps, times[:0]).shape == (len(rows), 0)


def newest_tick(predictor):
    """Tick until no complete update is left; return the last result."""
    result = None
    while (newer := predictor.tick()) is not None:
        result = newer
    return result


def feed_straight_road(predictor, vehicles=4, steps=40, start=0):
    for k in range(start, start + steps):
        for v in range(vehicles):
            predictor.observe(f"car/{v}", "car", k * STEP_NS, 10.0 * k * 0.1 + 8.0 * v,
                              3.5 * (v % 2), 10.0, 0.0, 0.0)
        predictor.observe("pedestrian/bicycle/P1", "pedestrian/bicycle", k * STEP_NS, 5.0, 5.0,
                          0.0, 1.0, 1.57)


def test_sharded_forward_gives_the_single_forward_paths():
    """
    Shards of the targets, one forward pass per thread, give the one-pass result row for row.

    inference_threads > 1 splits the targets into shards, each with its own neighbours.
    """
    model = ReCoG(ModelConfig(th=10, tf=12))
    single = Predictor(model, None, min_history_steps=10)
    sharded = Predictor(model, None, min_history_steps=10, inference_threads=3)
    try:
        for predictor in (single, sharded):
            warm_up(predictor)
            feed_straight_road(predictor, vehicles=30, steps=12)
        one, three = newest_tick(single), newest_tick(sharded)
    finally:
        sharded.close()
    assert one.labels == three.labels and len(one.labels) == 31
    assert three.fallback.sum() == 1  # the pedestrian: constant velocity
    np.testing.assert_allclose(three.paths, one.paths, rtol=1e-5, atol=1e-5)
    assert sharded.sharded.threads == 1  # closed: later ticks run on the calling thread
    for predictor in (single, sharded):
        feed_straight_road(predictor, vehicles=30, steps=1, start=12)
    np.testing.assert_allclose(newest_tick(sharded).paths, newest_tick(single).paths, rtol=1e-5,
                               atol=1e-5)


def test_map_patches_as_lit_pixel_lists_give_the_dense_crops_paths(monkeypatch):
    """
    The node's GH ticks crop each shard's patches as lit-pixel lists; dense crops, bit for bit.

    A random GH model on the toy road's raster, two inference threads; the second run takes
    dense crops everywhere (what any other engine gets).
    """
    from recog_ros.accel import map_kernels
    from recog_ros.accel.runner import PreparedModel
    from recog_ros.data.raster import MapRaster
    from scenes import toy_map
    torch.manual_seed(0)
    model = ReCoG(ModelConfig(th=10, tf=12))
    raster = MapRaster.from_lanelet_map(toy_map())
    listed_calls = []
    listed_conv = map_kernels.first_conv_leaky_listed
    monkeypatch.setattr(map_kernels, "first_conv_leaky_listed",
                        lambda *a, **k: listed_calls.append(len(a[0])) or listed_conv(*a, **k))
    results = []
    for listed in (True, False):
        if not listed:
            monkeypatch.setattr(PreparedModel, "reads_listed_patches", property(lambda _: False))
        predictor = Predictor(model, raster, min_history_steps=10, inference_threads=2)
        try:
            warm_up(predictor)
            listed_calls.clear()
            feed_straight_road(predictor, vehicles=24, steps=12)
            results.append(newest_tick(predictor))
        finally:
            predictor.close()
        assert (set(listed_calls) == {12}) == listed  # the 24 model targets in two shards
    listed, dense = results
    assert listed.labels == dense.labels and len(listed.labels) == 25
    np.testing.assert_array_equal(listed.paths, dense.paths)


def test_tick_predicts_every_present_target_in_one_pass():
    config = ModelConfig(th=10, tf=12)
    predictor = Predictor(ReCoG(config), None, min_history_steps=10)
    assert predictor.tick() is None  # nothing received: nothing to publish, not an error
    feed_straight_road(predictor, steps=8)
    assert predictor.tick().stamp_ns == 3 * STEP_NS  # five complete updates wait, oldest first
    early = newest_tick(predictor)
    assert early.stamp_ns == 7 * STEP_NS and predictor.status().updates_skipped == 3
    assert early.fallback.all() and len(early.labels) == 5  # too little history: constant velocity
    cars = [i for i, label in enumerate(early.labels) if label.startswith("car/")]
    np.testing.assert_allclose(early.paths[cars, -1, 0] - early.paths[cars, 0, 0], 12.0,
                               atol=1e-6)
    assert predictor.tick() is None  # the same update is never predicted twice
    feed_straight_road(predictor, steps=20, start=8)
    while (newer := predictor.tick()) is not None:
        result = newer
    # every tracked object: the cars by the model, the pedestrian (not a target type) by CV
    assert result.labels[:4] == [f"car/{v}" for v in range(4)]
    assert result.labels[4] == "pedestrian/bicycle/P1"
    assert result.reason.tolist() == [0, 0, 0, 0, 2]
    assert result.paths.shape == (5, 13, 2) and result.stamp_ns == 27 * STEP_NS
    # point 0 is the current pose
    for i, label in enumerate(result.labels[:4]):
        v = int(label.split("/")[1])
        np.testing.assert_allclose(result.paths[i, 0], (10.0 * 2.7 + 8.0 * v, 3.5 * (v % 2)))
    predictor.set_parameter("max_targets", 2)
    predictor.set_parameter("fallback", "none")
    feed_straight_road(predictor, steps=1, start=28)
    assert len(predictor.tick().labels) == 2


def test_realized_accuracy_is_measured_once_the_future_arrives():
    config = ModelConfig(variant="R", th=5, tf=10)
    predictor = Predictor(ReCoG(config), None, min_history_steps=5)
    feed_straight_road(predictor, steps=10)
    predictor.tick()
    assert predictor.online_score.constant_velocity.summary()[2] == 0
    feed_straight_road(predictor, steps=10, start=10)
    predictor.tick()
    # scored after the output is out
    assert predictor.online_score.constant_velocity.summary()[2] == 0
    predictor.score_pending()
    ade, fde, n = predictor.online_score.constant_velocity.summary()
    assert n == 4 and ade == pytest.approx(0.0,
                                           abs=1e-9)  # constant velocity is exact on this road
    assert predictor.online_score.model.summary()[2] == 4


def test_inference_threads_split_the_cores_between_the_shards(monkeypatch):
    import torch
    from recog_ros.predictor import runtime
    from recog_ros.predictor.runtime import AUTO_INFERENCE_THREADS_MAX, configure_inference_threads
    before = torch.get_num_threads()
    try:
        assert configure_inference_threads(1) == (
            1, f"inference: 1 thread(s), one shard of the targets each, torch at {before} "
               "intra-op thread(s)")
        assert torch.get_num_threads() == before  # one forward pass keeps torch's own threads
        monkeypatch.setattr(runtime, "default_inference_threads", lambda: 2)
        # the reference VM
        assert configure_inference_threads(0)[0] == 2 and torch.get_num_threads() == 1
        monkeypatch.setattr(runtime, "default_inference_threads", lambda: 16)
        assert configure_inference_threads(0)[0] == AUTO_INFERENCE_THREADS_MAX
        assert torch.get_num_threads() == 16 // AUTO_INFERENCE_THREADS_MAX
        assert configure_inference_threads(3)[0] == 3 and torch.get_num_threads() == 5
        with pytest.raises(ValueError, match="inference_threads must be >= 0"):
            configure_inference_threads(-1)
    finally:
        torch.set_num_threads(before)


def test_a_slow_tick_does_not_make_the_objects_look_unheard_of():
    """A tick longer than history_timeout_s (a first forward pass compiling) keeps the history."""
    import time
    predictor = Predictor(ReCoG(ModelConfig(variant="R", th=5, tf=5)), None,
                          min_history_steps=5, history_timeout_s=0.2)
    runner = predictor.models.main

    class SlowRunner:
        config, engine = runner.config, runner.engine

        def __call__(self, graph):
            time.sleep(0.3)
            return runner(graph)

    predictor.models.swap(SlowRunner())
    feed_straight_road(predictor, steps=8)
    results = []
    while (result := predictor.tick()) is not None:  # the caller drains, as the node does
        results.append(result)
    assert len(results) >= 2 and len(predictor.buffers) == 5
    predictor.models.swap(runner)
    feed_straight_road(predictor, steps=1, start=8)
    assert newest_tick(predictor).reason.tolist() == [0, 0, 0, 0, 2]  # the cars by the model


def test_the_neighbour_radius_comes_from_the_checkpoint_unless_set():
    from recog_ros.common.frames import NEIGHBOUR_RADIUS_M
    from recog_ros.model.checkpoint import load_checkpoint, PACKAGED
    model = ReCoG(ModelConfig(th=10, tf=12, neighbour_radius_m=12.0))
    assert Predictor(model, None, min_history_steps=10).neighbour_radius_m == 12.0
    assert Predictor(model, None, min_history_steps=10,
                     neighbour_radius_m=30.0).neighbour_radius_m == 30.0
    # a checkpoint written before the config held the radius: the paper's 20 m
    assert load_checkpoint(PACKAGED)[0].config.neighbour_radius_m == NEIGHBOUR_RADIUS_M == 20.0


def test_a_map_changed_while_running_is_used_from_the_next_tick_and_wholly():
    """After ``use_map`` the tick predicts as a core started on the new map would, nothing kept."""
    from recog_ros.learning.sanity import straight_road_raster
    torch.manual_seed(0)
    model = ReCoG(ModelConfig(variant="GH", th=10, tf=12)).eval()
    road = straight_road_raster()
    other = straight_road_raster()
    other.image = np.roll(road.image, 12, axis=0)  # the lanes 3 m further south
    cores = {name: Predictor(model, raster, min_history_steps=10, model_choice=False)
             for name, raster in (("changed", road), ("kept", road), ("fresh", other))}
    try:
        feed_straight_road(cores["changed"], steps=20)
        newest_tick(cores["changed"])
        cores["changed"].use_map(other)
        feed_straight_road(cores["changed"], steps=1, start=20)
        for name in ("kept", "fresh"):
            feed_straight_road(cores[name], steps=21)
        paths = {name: newest_tick(core).paths for name, core in cores.items()}
        assert np.abs(paths["changed"] - paths["kept"]).max() > 1e-5  # the new map was read
        np.testing.assert_allclose(paths["changed"], paths["fresh"], rtol=0, atol=1e-7)
    finally:
        for core in cores.values():
            core.close()
