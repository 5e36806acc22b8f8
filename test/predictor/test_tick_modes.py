"""A K-mode model in the tick: every object's modes, the path being the most likely one."""
from __future__ import annotations

import numpy as np
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from recog_ros.predictor.result import MODEL
from test_core import feed_straight_road
import torch


def _predictor(k=4, **settings):
    torch.manual_seed(3)
    return Predictor(ReCoG(ModelConfig(th=10, tf=12, modes=k)), None, min_history_steps=10,
                     **settings)


def test_model_targets_get_k_ranked_modes_and_fallbacks_one():
    predictor = _predictor()
    feed_straight_road(predictor, vehicles=4, steps=20)
    result = predictor.tick()
    modes, probabilities, counts = result.modes, result.mode_probabilities, result.mode_counts
    model = result.reason == MODEL
    assert model.sum() == 4 and (~model).sum() == 1  # the pedestrian: constant velocity
    assert modes.shape == (5, 4, 13, 2) and probabilities.shape == (5, 4)
    assert counts[model].tolist() == [4] * 4 and counts[~model].tolist() == [1]
    np.testing.assert_array_equal(modes[:, 0], result.paths)  # mode 0 is the published path
    # every mode starts at the current position
    np.testing.assert_array_equal(modes[model, :, 0], result.paths[model, None, 0].repeat(4, 1))
    assert np.isfinite(modes).all() and np.isfinite(probabilities).all()
    assert np.allclose(probabilities.sum(1), 1.0)
    assert (probabilities[:, :-1] >= probabilities[:, 1:]).all()
    assert probabilities[~model].tolist() == [[1.0, 0.0, 0.0, 0.0]]
    assert (np.abs(modes[model, 1:] - modes[model, :1]).max(axis=(2, 3)) > 1e-4).all()


def test_a_single_mode_model_has_one_mode_per_object():
    predictor = _predictor(k=1)
    feed_straight_road(predictor, vehicles=3, steps=20)
    result = predictor.tick()
    assert result.modes.shape[1] == 1
    modes, probabilities, counts = result.modes, result.mode_probabilities, result.mode_counts
    assert modes.shape[1] == 1 and (probabilities == 1).all() and (counts == 1).all()


def test_under_the_guard_every_object_is_one_constant_velocity_mode():
    predictor = _predictor()
    predictor.guard.state.engaged = True
    feed_straight_road(predictor, vehicles=3, steps=20)
    result = predictor.tick()
    probabilities, counts = result.mode_probabilities, result.mode_counts
    assert (counts == 1).all() and (probabilities[:, 0] == 1).all()


def test_online_scoring_reports_min_ade_over_the_modes_and_the_miss_rate():
    predictor = _predictor()
    feed_straight_road(predictor, vehicles=4, steps=20)
    while predictor.tick() is not None:
        pass
    for k in range(20, 40):  # the futures come in
        feed_straight_road(predictor, vehicles=4, steps=1, start=k)
        while predictor.tick() is not None:
            predictor.score_pending()
    score = predictor.online_score
    ade, _, n = score.model.summary()
    min_ade, _, n_modes = score.best_mode.summary()
    assert n > 0 and n_modes == n and min_ade <= ade + 1e-12
    assert 0.0 <= score.miss_rate() <= 1.0


def test_a_non_finite_mode_or_probability_sends_that_object_to_constant_velocity(monkeypatch):
    """Any non-finite number among an object's modes: nothing of the model goes out for it."""
    from recog_ros.predictor.result import NON_FINITE
    predictor = _predictor()
    real = type(predictor.sharded).__call__

    def broken(self, *args):
        paths, probabilities = real(self, *args)
        paths[0, 3, 5] = np.nan        # the least likely mode of the first target
        probabilities[1, 2] = np.inf   # a score of the second
        return paths, probabilities
    monkeypatch.setattr(type(predictor.sharded), "__call__", broken)
    feed_straight_road(predictor, vehicles=4, steps=20)
    result = predictor.tick()
    modes, probabilities, counts = result.modes, result.mode_probabilities, result.mode_counts
    assert (result.reason == NON_FINITE).sum() == 2
    assert np.isfinite(modes).all() and np.isfinite(probabilities).all()
    assert counts[result.reason == NON_FINITE].tolist() == [1, 1]
