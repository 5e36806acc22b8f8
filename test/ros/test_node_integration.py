"""
The real node on real DDS (localhost, a private ROS_DOMAIN_ID), fed a bundled bag.

What a planner would receive is checked against the bag and against the offline evaluation.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import time

import numpy as np
import pytest
from recog_ros.common.frames import local_to_map
from recog_ros.data.bag import iter_bag_messages, read_bag
from recog_ros.learning.samples import build_recording_samples, SampleSet
from recog_ros.learning.train import predict
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED
from recog_ros.tools.demo import run_node_on_bag, summarise

BAG = Path(__file__).parents[2] / "bags" / "sumo_roundabout_s100"
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not PACKAGED.is_file(), reason="packaged model not built yet")]


WINDOW_S = 40.0  # of the bag, replayed at 1x


@pytest.fixture(scope="module")
def replayed():
    domain = 100 + os.getpid() % 100  # parallel runs do not collide
    return run_node_on_bag(BAG, rate=1.0, domain_id=domain, duration_s=WINDOW_S)


def account_for_missed(replayed: dict, window_s: float) -> tuple[list, list, list, tuple]:
    """
    Check that every replayed frame without a prediction is counted, and return what was seen.

    A frame goes unpredicted only as a skipped update (the node fell behind) or when every one of
    its objects was rejected (a stalled node finds them too far behind its clock); rejections are
    counted per observation, so the unexplained frames' objects must be among them.
    Returns (missed frames, predicted stamps, replayed frames, the counters for a message).
    """
    tracks, _ = read_bag(BAG)
    stamps = [s for s, names, _ in replayed["predictions"] if names]
    first_log_ns = next(iter_bag_messages(BAG))[2]  # the player's window starts there
    frames = np.unique(tracks.timestamp_ms) * 1_000_000
    replayed_frames = frames[frames < first_log_ns + window_s * 1e9].tolist()
    missed = sorted(set(replayed_frames) - set(stamps))
    last = replayed["diagnostics"][-1]
    counters = {k: last.get(k) for k in ("updates_skipped", "late_observations", "rejected_inputs",
                                         "ticks_skipped", "overruns", "rejected_detail")}
    why = (missed[:12], len(stamps), len(replayed_frames), counters)
    # none repeated, in order, none invented
    assert stamps == sorted(set(stamps)) and set(stamps) <= set(replayed_frames), why
    skipped, rejected = int(last["updates_skipped"]), int(last["rejected_inputs"])
    unexplained = len(missed) - skipped
    assert unexplained >= 0, why
    sizes = sorted(np.count_nonzero(tracks.timestamp_ms == m // 1_000_000) for m in missed)
    assert sum(sizes[:unexplained]) <= rejected, why
    return missed, stamps, replayed_frames, why


def test_every_update_predicted_exactly_once_with_input_stamps_and_ids(replayed):
    tracks, _ = read_bag(BAG)
    predictions = [p for p in replayed["predictions"] if p[1]]
    # a stalled host may make the node skip an update that waited too long (design: long ticks
    # never starve input), but never silently, and the node kept up with nearly all of them
    missed, stamps, replayed_frames, why = account_for_missed(replayed, WINDOW_S)
    assert len(missed) <= 0.05 * len(replayed_frames), why
    assert stamps[-1] == replayed_frames[-1], why  # no backlog left at the end
    input_stamps = set((tracks.timestamp_ms * 1_000_000).tolist())
    assert all(int(s) in input_stamps for s in stamps)  # copied from the inputs, never wall clock
    # every object of each frame is in its prediction
    for stamp, names, _ in predictions[::25]:
        rows = tracks.timestamp_ms == stamp // 1_000_000
        assert sorted(names) == sorted(f"car/{t}" for t in tracks.track_id[rows])
    labels = {f"car/{t}" for t in np.unique(tracks.track_id)}
    seen = {label for _, names, _ in predictions for label in names}
    assert seen and seen <= labels
    # point 0 is the current pose of the object at the stamp (DDS may, rarely, lose a sample;
    # the node then interpolates between its neighbours, so allow a few cm on 1 % of the checks)
    errors = []
    for stamp, names, paths in predictions[::10]:
        for i, label in enumerate(names):
            row = np.flatnonzero((tracks.track_id == int(label.split("/")[1])) &
                                 (tracks.timestamp_ms == stamp // 1_000_000))
            errors.append(np.abs(paths[i, 0] - (tracks.x[row[0]], tracks.y[row[0]])).max())
    errors = np.array(errors)
    worst = np.sort(errors)[-5:]
    assert errors.size > 100 and np.mean(errors < 1e-6) >= 0.99 and errors.max() < 0.5, worst
    assert summarise(replayed)["targets_per_tick_mean"] > 1


def test_online_ade_equals_offline_eval_and_beats_constant_velocity(replayed):
    tracks, _ = read_bag(BAG)
    model, _ = load_checkpoint(None)
    th, tf = model.config.th, model.config.tf
    offline = build_recording_samples(tracks, th, tf, stride_frames=1)
    pairs = zip(offline["track_id"], offline["frame_id"])
    key = {(int(t), int(f)): i for i, (t, f) in enumerate(pairs)}
    online, matched = [], []
    for stamp, names, paths in replayed["predictions"]:
        frame = stamp // 100_000_000
        for i, label in enumerate(names):
            k = key.get((int(label.split("/")[1]), int(frame)))
            if k is not None:
                online.append(paths[i, 1:])
                matched.append(k)
    assert len(matched) > 50
    matched = np.array(matched)
    samples = SampleSet.from_arrays(offline, ["bag"], [read_bag(BAG)[1]]).subset(matched)
    local = predict(model, samples)
    pose = samples.pose
    offline_map = local_to_map(local.astype(np.float64), pose[:, :2], pose[:, 2])
    truth_map = local_to_map(samples.future.astype(np.float64), pose[:, :2], pose[:, 2])
    online = np.array(online)
    online_ade = np.linalg.norm(online - truth_map, axis=-1).mean()
    offline_ade = np.linalg.norm(offline_map - truth_map, axis=-1).mean()
    assert online_ade == pytest.approx(offline_ade, rel=0.01)
    velocity = offline["target_hist"][matched][:, -1, 2:4]
    cv_local = velocity[:, None, :] * (np.arange(1, tf + 1) * 0.1)[None, :, None]
    cv_ade = np.linalg.norm(local_to_map(cv_local, pose[:, :2], pose[:, 2]) - truth_map,
                            axis=-1).mean()
    assert online_ade < cv_ade


STALL_AT_S, STALL_S, STALL_WINDOW_S = 6.0, 1.6, 14.0
CATCH_UP_S = 3.0


def test_a_stalled_node_counts_what_it_dropped_and_catches_up():
    """The node's process stopped for 1.6 s (an overloaded host): it names what it lost."""
    def stall(process):
        time.sleep(STALL_AT_S)
        process.send_signal(signal.SIGSTOP)
        time.sleep(STALL_S)
        process.send_signal(signal.SIGCONT)

    replayed = run_node_on_bag(BAG, rate=1.0, domain_id=231, duration_s=STALL_WINDOW_S,
                               during_replay=stall)
    missed, stamps, replayed_frames, why = account_for_missed(replayed, STALL_WINDOW_S)
    first_s = replayed_frames[0] / 1e9
    # the input queued during the stall is over the history timeout when the node gets to it
    assert missed and "stale" in why[3]["rejected_detail"], why
    # what is lost was stamped during the stall or the catch-up after it: from a second before it
    # (start-up jitter) to CATCH_UP_S after it (a slow host works through the backlog for longer)
    offsets = [round(m / 1e9 - first_s, 1) for m in missed]
    assert all(STALL_AT_S - 1 <= t <= STALL_AT_S + STALL_S + CATCH_UP_S for t in offsets), (
        offsets, why)
    assert stamps[-1] == replayed_frames[-1], why  # caught up: nothing left behind at the end
    assert "dropped input (stale)" in replayed["log"], replayed["log"][-2000:]
    # the tick worker saw that it had not run: that step forgot no object for want of input
    assert int(replayed["diagnostics"][-1]["stalls"]) >= 1, why
