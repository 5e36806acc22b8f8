"""
``~/predictions/modes`` on real DDS, read by a client with no recog_ros code (``modes_client.py``).

The node runs the packaged six-mode GH on a bundled bag, replayed frame by frame as the node
keeps up (``lockstep``); the client subscribes like a planner would, and this test judges what it
read: every frame, every object, every mode.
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
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED_MODES
from recog_ros.tools.demo import run_node_on_bag

BAG = Path(__file__).parents[2] / "bags" / "sumo_roundabout_s100"
CLIENT = Path(__file__).with_name("modes_client.py")
WINDOW_S = 20.0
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
        replay = run_node_on_bag(BAG, rate=4.0, checkpoint=str(PACKAGED_MODES),
                                 domain_id=domain, duration_s=WINDOW_S, lockstep=True,
                                 # the client parses every point in Python and may lag: the
                                 # node stays up until it has read all and left
                                 before_stop=lambda: client.wait(timeout=60))
        assert client.wait(timeout=60) == 0
    finally:
        client.kill()
    return json.loads(out.read_text()), replay


def test_the_client_reads_k_modes_per_model_target_and_one_per_fallback(read):
    client, replay = read
    k = load_checkpoint(PACKAGED_MODES)[0].config.modes
    modes, predictions, fallbacks = client["modes"], client["predictions"], client["fallbacks"]
    with_objects = [stamp for stamp, p in predictions.items() if p["labels"]]
    tracks, _ = read_bag(BAG)
    first_ms = next(iter_bag_messages(BAG))[2] // 1_000_000
    window = tracks.timestamp_ms < first_ms + WINDOW_S * 1000
    frames = np.unique(tracks.timestamp_ms[window])
    # every replayed frame read, each with every object of it
    assert sorted(int(stamp) // 1_000_000 for stamp in with_objects) == frames.tolist(), (
        replay["log"][-2000:])
    # one modes message per update, with the ~/predictions message's stamp
    assert set(modes) == set(predictions)
    seen_fallback = seen_model = 0
    for stamp in with_objects:
        labels = predictions[stamp]["labels"]
        objects = modes[stamp]["objects"]
        assert modes[stamp]["frame_id"] == "map"
        assert sorted(objects, key=int) == [str(i) for i in range(len(labels))]
        fallback = set(fallbacks[stamp])
        for i, label in enumerate(labels):
            mine = objects[str(i)]
            assert len(mine) == (1 if label in fallback else k), (stamp, label)
            seen_fallback += label in fallback
            seen_model += label not in fallback
            probabilities = [mine[str(m)]["probability"] for m in range(len(mine))]
            assert all(math.isfinite(p) and 0.0 <= p <= 1.0 for p in probabilities)
            assert abs(sum(probabilities) - 1.0) < 1e-5
            assert probabilities == sorted(probabilities, reverse=True)
            path = predictions[stamp]["paths"][i]
            mode0 = mine["0"]["points"]
            assert sorted(mode0, key=int) == [str(j) for j in range(len(path))]
            np.testing.assert_allclose([mode0[str(j)] for j in range(len(path))], path,
                                       atol=1e-3, rtol=0)
    # every object of every frame, but for one joining late in its first frame (a late member)
    missing, joining = unpredicted(tracks.select(window), {
        int(stamp) // 1_000_000: p["labels"] for stamp, p in predictions.items() if p["labels"]})
    assert missing <= joining and seen_model + seen_fallback + len(missing) == window.sum()
    assert seen_model and seen_fallback  # both kinds were on the bag
