"""The demo's scoring of what a planner received, by part of the replay."""
from __future__ import annotations

import numpy as np
from recog_ros.data.bag import read_bag
from recog_ros.learning.samples import dense_states
from recog_ros.tools.cli import main as recog
from recog_ros.tools.demo import realized_by_part


def test_realized_ade_by_part_scores_against_the_bags_own_future(toy_root, tmp_path, capsys):
    bag = tmp_path / "bag"
    assert recog(["bag", "--root", str(toy_root), "--scenario", "toy_road", "--file", "0",
                  "--out", str(bag)]) == 0
    capsys.readouterr()
    tracks, _ = read_bag(bag)
    grid, ids, _, first = dense_states(tracks)
    labels = ["car/1", "car/3"]
    rows = np.searchsorted(ids, [1, 3])
    predictions = []
    for frame in range(5, 60):
        column = frame - int(first)
        future = grid[rows, column:column + 11, :2]  # point 0 and 10 steps, all inside the bag
        predictions.append((frame * 100_000_000, labels, future + [1.0, 0.0]))  # 1 m ahead
    parts = realized_by_part({"predictions": predictions}, bag)
    assert [p["part"] for p in parts] == [1, 2, 3]
    for part in parts:
        assert part["points"] > 0 and abs(part["ade_m"] - 1.0) < 1e-6
        assert part["cv_ade_m"] > 0  # the toy cars accelerate: constant velocity is off
