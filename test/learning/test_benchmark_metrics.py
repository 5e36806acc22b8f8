"""The INTERACTION benchmark's metrics: minADE_K, minFDE_K, miss rate, brier, calibration."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.common.metrics import miss_limits, misses
from recog_ros.learning.evaluate import benchmark_metrics, calibration, evaluate, write_tables
from recog_ros.learning.samples import build_samples
from recog_ros.model.checkpoint import save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG


def straight(speed: float, steps: int = 30, heading: float = 0.0) -> np.ndarray:
    t = np.arange(1, steps + 1) * 0.1 * speed
    return np.stack([t * np.cos(heading), t * np.sin(heading)], -1)[None]


def test_miss_limits_follow_interpret():
    np.testing.assert_allclose(miss_limits(np.array([0.0, 1.4, 6.2, 11.0, 30.0])),
                               [1.0, 1.0, 1.5, 2.0, 2.0])


@pytest.mark.parametrize("heading", [0.0, 1.1, -2.5])
def test_a_miss_is_judged_in_the_ground_truths_final_heading(heading):
    future = straight(11.0, heading=heading)  # 11 m/s: 2 m longitudinal, 1 m lateral
    along, across = np.array([np.cos(heading), np.sin(heading)]), np.array(
        [-np.sin(heading), np.cos(heading)])
    end = future[0, -1]
    for offset, missed in ((1.9 * along, False), (2.1 * along, True), (0.9 * across, False),
                           (1.1 * across, True), (-1.9 * along, False)):
        mode = future.copy()
        mode[0, -1] = end + offset
        assert misses(mode[:, None], future)[0, 0] == missed, (offset, missed)


def test_a_case_misses_only_when_every_mode_misses_and_brier_takes_the_best_mode():
    future = straight(5.0)
    near, far = future.copy(), future + [0.0, 3.0]
    modes = np.stack([far, near], 1)  # (1, 2, 30, 2): the second mode is exact
    out = benchmark_metrics(modes, np.array([[0.7, 0.3]]), future, 30)
    assert out["K"] == 2 and out["minADE"] == 0.0 and out["minFDE"] == 0.0
    assert out["miss_rate"] == 0.0
    assert out["brier_minFDE"] == pytest.approx((1 - 0.3) ** 2)
    # the most likely mode (listed first) is scored alone too: the far one here
    assert out["top_FDE"] == pytest.approx(3.0) and out["top_ADE"] == pytest.approx(3.0)
    only_far = benchmark_metrics(far[:, None], np.ones((1, 1)), future, 30)
    assert only_far["miss_rate"] == 1.0 and only_far["minFDE"] == pytest.approx(3.0)
    assert only_far["brier_minFDE"] == pytest.approx(3.0)  # one mode, p = 1
    # at a shorter horizon the same modes are scored on their first steps
    assert benchmark_metrics(modes, np.array([[0.7, 0.3]]), future, 10)["minFDE"] == 0.0


def test_calibration_bins_the_top_probability_against_how_often_it_was_best():
    future = np.concatenate([straight(5.0)] * 4)
    good, bad = future, future + [0.0, 2.0]
    modes = np.stack([np.stack([good[i], bad[i]]) for i in range(4)])
    modes[3] = modes[3][::-1]  # the top mode is the bad one once
    table = calibration(modes, np.array([[0.9, 0.1]] * 4), future, bins=5)
    last = table[-1]
    assert last["n"] == 4 and last["mean_p"] == pytest.approx(0.9)
    assert last["best_share"] == pytest.approx(0.75)
    assert sum(row["n"] for row in table) == 4


def test_recog_eval_prints_the_benchmark_table_at_3_and_5_s(toy_root, tmp_path):
    samples = build_samples(toy_root, None, th=10, tf=50, stride_s=0.5, progress=False)
    samples.save(tmp_path / "cache")
    save_checkpoint(tmp_path / "gh.pt", ReCoG(ModelConfig(variant="GH", th=10, tf=50)), {})
    rows = evaluate(tmp_path / "cache", [tmp_path / "gh.pt"])
    markdown = write_tables(rows, tmp_path / "table", None)
    assert "| CV | 3s | 1 |" in markdown and "| GH | 5s | 1 |" in markdown
    overall = [r for r in rows if r["scenario"] == "ALL" and r["method"] == "GH"][0]
    # one path: minADE_1 over the whole horizon is the ADE, and brier-minFDE the FDE
    assert overall["benchmark"]["5s"]["minADE"] == pytest.approx(overall["ADE"], rel=1e-5)
    assert overall["benchmark"]["5s"]["brier_minFDE"] == pytest.approx(overall["FDE"], rel=1e-5)
