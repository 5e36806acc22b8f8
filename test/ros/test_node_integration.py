"""
The real node on real DDS (localhost, a private ROS_DOMAIN_ID), fed a bundled bag.

What a planner would receive is checked against the bag and against the offline evaluation. The
replay waits for the node (``lockstep``), so a slow host changes nothing of what is checked; a
stall of the node's process is ``test_stall.py``'s, through the input clock.
"""
from __future__ import annotations

import os
from pathlib import Path

from node_harness import unpredicted
import numpy as np
import pytest
from recog_ros.accel.predict import predict
from recog_ros.common.frames import local_to_map
from recog_ros.data.bag import iter_bag_messages, read_bag
from recog_ros.learning.samples import build_recording_samples, SampleSet
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED, packaged_no_map
from recog_ros.tools.demo import run_node_on_bag, summarise

BAG = Path(__file__).parents[2] / "bags" / "sumo_roundabout_s100"
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not PACKAGED.is_file(), reason="packaged model not built yet")]


WINDOW_S = 40.0  # of the bag, each frame waiting for the node's prediction (at most 4x)


@pytest.fixture(scope="module")
def replayed():
    domain = 100 + os.getpid() % 100  # parallel runs do not collide
    # frozen: each frame is compared with the model that predicted it
    return run_node_on_bag(BAG, rate=4.0, extra_params=["-p", "adaptation:=false"],
                           domain_id=domain, duration_s=WINDOW_S, lockstep=True)


def replayed_frames(tracks, window_s: float) -> list[int]:
    """List the stamps (ns) of the bag's frames the player sent in the window."""
    first_log_ns = next(iter_bag_messages(BAG))[2]  # the player's window starts there
    frames = np.unique(tracks.timestamp_ms) * 1_000_000
    return frames[frames < first_log_ns + window_s * 1e9].tolist()


def test_every_update_predicted_exactly_once_with_input_stamps_and_ids(replayed):
    """A replay that waits for the node: every frame predicted once, in order, complete."""
    tracks, _ = read_bag(BAG)
    predictions = [p for p in replayed["predictions"] if p[1]]
    stamps = [s for s, _, _ in predictions]
    frames = replayed_frames(tracks, WINDOW_S)
    last = replayed["diagnostics"][-1]
    counters = {k: last.get(k) for k in ("updates_skipped", "late_observations", "rejected_inputs",
                                         "ticks_skipped", "overruns", "rejected_detail")}
    assert stamps == frames, (sorted(set(frames) - set(stamps))[:12], counters)
    assert int(last["updates_skipped"]) == 0 and int(last["rejected_inputs"]) == 0, counters
    # every object of each frame is in its prediction, but for an object joining late in its
    # first frame (counted as a late member)
    missing, joining = unpredicted(tracks, {s // 1_000_000: names for s, names, _ in predictions})
    assert missing <= joining and len(missing) <= int(last["late_observations"]), missing
    assert all(set(names) <= set(f"car/{t}" for t in tracks.track_id[tracks.timestamp_ms == s
                                                                     // 1_000_000])
               for s, names, _ in predictions)
    # point 0 is the current pose of the object at the stamp
    errors = []
    for stamp, names, paths in predictions[::10]:
        for i, label in enumerate(names):
            row = np.flatnonzero((tracks.track_id == int(label.split("/")[1])) &
                                 (tracks.timestamp_ms == stamp // 1_000_000))
            errors.append(np.abs(paths[i, 0] - (tracks.x[row[0]], tracks.y[row[0]])).max())
    errors = np.array(errors)
    assert errors.size > 100 and errors.max() < 1e-6, np.sort(errors)[-5:]
    assert summarise(replayed)["targets_per_tick_mean"] > 1


def test_online_ade_equals_offline_eval_and_beats_constant_velocity(replayed):
    tracks, _ = read_bag(BAG)
    model, _ = load_checkpoint(None)
    th, tf = model.config.th, model.config.tf
    offline = build_recording_samples(tracks, th, tf, stride_frames=1)
    pairs = zip(offline["track_id"], offline["frame_id"])
    key = {(int(t), int(f)): i for i, (t, f) in enumerate(pairs)}
    online, matched, frames = [], [], []
    for stamp, names, paths in replayed["predictions"]:
        frame = stamp // 100_000_000
        for i, label in enumerate(names):
            k = key.get((int(label.split("/")[1]), int(frame)))
            if k is not None:
                online.append(paths[i, 1:])
                matched.append(k)
                frames.append(frame)
    assert len(matched) > 50
    matched, frames = np.array(matched), np.array(frames)
    samples = SampleSet.from_arrays(offline, ["bag"], [read_bag(BAG)[1]]).subset(matched)
    pose = samples.pose
    truth_map = local_to_map(samples.future.astype(np.float64), pose[:, :2], pose[:, 2])
    # until the bag's map is converted (in the background: later on a loaded host) the node
    # predicts with the no-map model; each frame is compared with the model that predicted it
    offline_map = [local_to_map(predict(m, samples).astype(np.float64), pose[:, :2], pose[:, 2])
                   for m in (model, load_checkpoint(packaged_no_map(model.config.modes))[0])]
    online = np.array(online)
    gap = np.stack([np.linalg.norm(online - o, axis=-1).mean(-1) for o in offline_map])
    by_frame = {f: int(gap[:, frames == f].mean(1).argmin()) for f in np.unique(frames)}
    used = np.array([by_frame[f] for f in frames])
    no_map_frames = [f for f, m in by_frame.items() if m == 1]
    main_frames = [f for f, m in by_frame.items() if m == 0]
    assert (used == 0).mean() > 0.5, no_map_frames  # the main model predicted most of it
    assert not no_map_frames or max(no_map_frames) < min(main_frames), by_frame
    online_ade = np.linalg.norm(online - truth_map, axis=-1).mean()
    chosen = np.where(used[:, None, None] == 0, offline_map[0], offline_map[1])
    offline_ade = np.linalg.norm(chosen - truth_map, axis=-1).mean()
    assert online_ade == pytest.approx(offline_ade, rel=0.01)
    velocity = offline["target_hist"][matched][:, -1, 2:4]
    cv_local = velocity[:, None, :] * (np.arange(1, tf + 1) * 0.1)[None, :, None]
    cv_ade = np.linalg.norm(local_to_map(cv_local, pose[:, :2], pose[:, 2]) - truth_map,
                            axis=-1).mean()
    assert online_ade < cv_ade


def test_a_frozen_node_gives_bit_identical_output_on_a_second_lockstep_replay(replayed):
    """
    The same bag again, frozen: every frame predicted by the same model has the same bytes.

    Only the start may differ: the bag's map is converted in the background, so the frame the
    map model takes over from its no-map model depends on the host. From then on nothing of
    the output may depend on timing (threads, the clock, the shadows of the model choice).
    """
    again = run_node_on_bag(BAG, rate=4.0, extra_params=["-p", "adaptation:=false"],
                            domain_id=100 + (os.getpid() + 50) % 100, duration_s=WINDOW_S / 2,
                            lockstep=True)
    first = {stamp: (names, paths) for stamp, names, paths in replayed["predictions"] if names}
    equal = []
    for stamp, names, paths in again["predictions"]:
        if names and stamp in first:
            equal.append(first[stamp][0] == names
                         and first[stamp][1].tobytes() == np.asarray(paths).tobytes())
    assert len(equal) > 100
    differing = [k for k, same in enumerate(equal) if not same]
    # the frames that differ are a prefix (until both had the map), at most half the window
    assert differing == list(range(len(differing))) and len(differing) < len(equal) / 2, \
        (len(differing), len(equal))
