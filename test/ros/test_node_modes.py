"""
``~/predictions/modes`` on real DDS, read by a client with no recog_ros code (``modes_client.py``).

The node runs its default model (the packaged six-mode GH) on a bundled bag, replayed frame by
frame as the node keeps up (``lockstep``), with the message bounded as a planner would ask
(``modes_max`` 4, the default probability floor and point stride); the client subscribes like a
planner would, and this test judges what it read: every frame, every object, every mode.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
import subprocess
import sys

from node_harness import unpredicted
import numpy as np
import pytest
from recog_ros.data.bag import iter_bag_messages, read_bag
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED_MODES, resolve
from recog_ros.predictor.parameters import BY_NAME
from recog_ros.tools.demo import run_node_on_bag

BAG = Path(__file__).parents[2] / "bags" / "sumo_roundabout_s100"
CLIENT = Path(__file__).with_name("modes_client.py")
WINDOW_S = 20.0
MODES_MAX = 4
FLOOR = BY_NAME["modes_probability_floor"].default
STRIDE = BY_NAME["modes_point_stride"].default
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not PACKAGED_MODES.is_file(), reason="no packaged K-mode model")]


@pytest.fixture(scope="module")
def read(tmp_path_factory):
    domain = 150 + os.getpid() % 50
    out = tmp_path_factory.mktemp("modes") / "client.json"
    client = subprocess.Popen([sys.executable, str(CLIENT), str(out), "120"],
                              env=dict(os.environ, ROS_DOMAIN_ID=str(domain)),
                              cwd="/")  # nothing of the project on its path
    try:
        params = ["-p", f"modes_max:={MODES_MAX}", "-p", "adaptation:=false"]
        replay = run_node_on_bag(BAG, rate=4.0, extra_params=params,
                                 domain_id=domain, duration_s=WINDOW_S, lockstep=True,
                                 # the client parses every point in Python and may lag: the
                                 # node stays up until it has read all and left
                                 before_stop=lambda: client.wait(timeout=60))
        assert client.wait(timeout=60) == 0
    finally:
        client.kill()
    return json.loads(out.read_text()), replay


def test_the_default_model_is_the_six_mode_one():
    assert resolve(None) == PACKAGED_MODES
    assert load_checkpoint(None)[0].config.modes == 6


def test_the_client_reads_bounded_modes_per_model_target_and_one_per_fallback(read):
    client, replay = read
    k = min(MODES_MAX, load_checkpoint(PACKAGED_MODES)[0].config.modes)
    modes, predictions, fallbacks = client["modes"], client["predictions"], client["fallbacks"]
    with_objects = [stamp for stamp, p in predictions.items() if p["labels"]]
    tracks, _ = read_bag(BAG)
    first_ms = next(iter_bag_messages(BAG))[2] // 1_000_000
    window = tracks.timestamp_ms < first_ms + WINDOW_S * 1000
    frames = np.unique(tracks.timestamp_ms[window])
    where = {(int(ms), f"car/{t}"): (x, y) for ms, t, x, y in
             zip(tracks.timestamp_ms, tracks.track_id, tracks.x, tracks.y)}
    # every replayed frame read, each with every object of it
    assert sorted(int(stamp) // 1_000_000 for stamp in with_objects) == frames.tolist(), (
        replay["log"][-2000:])
    # one modes message per update, with the ~/predictions message's stamp
    assert set(modes) == set(predictions)
    seen_fallback = seen_model = 0
    counts = []
    for stamp in with_objects:
        labels = predictions[stamp]["labels"]
        objects = modes[stamp]["objects"]
        assert modes[stamp]["frame_id"] == "map"
        assert sorted(objects, key=int) == [str(i) for i in range(len(labels))]
        fallback = set(fallbacks[stamp])
        for i, label in enumerate(labels):
            mine = objects[str(i)]
            assert sorted(mine, key=int) == [str(m) for m in range(len(mine))]
            assert (len(mine) == 1) if label in fallback else (1 <= len(mine) <= k), (stamp, label)
            # ~/markers draws the modes the message carries, a line each
            assert client["drawn"][stamp][label] == len(mine), (stamp, label)
            seen_fallback += label in fallback
            seen_model += label not in fallback
            if label not in fallback:
                counts.append(len(mine))
            probabilities = [mine[str(m)]["probability"] for m in range(len(mine))]
            assert all(math.isfinite(p) and 0.0 <= p <= 1.0 for p in probabilities)
            assert all(p >= FLOOR - 1e-6 for p in probabilities[1:])  # the floor, past mode 0
            assert sum(probabilities) <= 1.0 + 1e-5
            assert probabilities == sorted(probabilities, reverse=True)
            path = predictions[stamp]["paths"][i]
            steps = sorted({*range(0, len(path), STRIDE), len(path) - 1})
            now = where[(int(stamp) // 1_000_000, label)]
            kept = []
            for m in range(len(mine)):
                points = mine[str(m)]["points"]
                assert sorted(points, key=int) == [str(j) for j in steps], (stamp, label, m)
                xy = np.array([points[str(j)] for j in steps])
                assert np.isfinite(xy).all()
                # every mode starts where the object is now
                np.testing.assert_allclose(xy[0], now, atol=1e-2, rtol=0)
                kept.append(xy)
            # mode 0 is the ~/predictions path, at the stride's points
            np.testing.assert_allclose([mine["0"]["points"][str(j)] for j in steps],
                                       [path[j] for j in steps], atol=1e-3, rtol=0)
            if len(kept) > 1 and np.linalg.norm(np.subtract(path[-1], path[0])) > 2.0:
                # the modes of a moving object differ: no two are one path (within 5 cm at
                # every point); two may end close together and part on the way
                kept = np.array(kept)
                apart = np.linalg.norm(kept[:, None] - kept[None], axis=-1).max(-1)
                assert apart[np.triu_indices(len(kept), 1)].min() > 0.05, (stamp, label)
    # every object of every frame, but for one joining late in its first frame (a late member)
    missing, joining = unpredicted(tracks.select(window), {
        int(stamp) // 1_000_000: p["labels"] for stamp, p in predictions.items() if p["labels"]})
    assert missing <= joining and seen_model + seen_fallback + len(missing) == window.sum()
    assert seen_model and seen_fallback  # both kinds were on the bag
    # the floor and the bound both acted: some objects sent fewer modes than the bound, some it
    assert min(counts) < k and max(counts) == k, np.bincount(counts)
    # diagnostics report the size of a message the client read: its points and a header
    sizes = np.array([modes[stamp]["data_bytes"] for stamp in with_objects])
    reported = [int(d["modes_message_bytes"]) for d in replay["diagnostics"]
                if int(d.get("modes_message_bytes", 0)) > sizes.min()]
    assert reported and all(((0 < size - sizes) & (size - sizes < 512)).any()
                            for size in reported), (reported[:5], sizes[:5])
